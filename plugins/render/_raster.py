"""LibraryRenderer ``raster``: the body model drawn with numpy and OpenCV, for speed.

Every part is the convex hull of two ellipsoidal end caps (``recogpose_core._body``), so
under the library's orthographic projection its outline is *exactly* the convex hull of the
two projected cap ellipses. The renderer computes that hull for all parts at once from the
support function (for K directions, the cap with the larger support value gives the hull's
boundary point in that direction, already in angular order), draws each part's convex
polygon with ``cv2.fillConvexPoly`` (sub-pixel coordinates) into the part-id map far to
near (painter's algorithm on the parts' mean camera depth), and fills the depth of every
foreground pixel from the part's analytic surface: the front of the cap ellipsoids and of
ellipsoids interpolated between them along the bone. Flow comes from the same
:func:`recogpose_core.part_flow` as the ``pyrender`` renderer.
"""

from __future__ import annotations

import cv2
import numpy as np
import pydantic

from recogpose_core import LibraryRenderer, RenderedView

from ._view import RenderParams, ViewSetup

__all__ = ["RasterRenderer"]

_SHIFT = 4  # fillConvexPoly fractional bits: vertices at 1/16 px
# cv2.fillConvexPoly also fills pixels whose centres lie up to about half a pixel outside the
# polygon (it draws the outline too). Insetting the outline by half a pixel makes the filled
# set match the pixel-centre coverage of an OpenGL rasterizer (measured IoU with the exact
# coverage: 0.90 without the inset, 0.985-0.99 with it).
_INSET_PX = 0.5


class RasterRenderer(LibraryRenderer):
    """Fast vectorized numpy/OpenCV rasterizer of the body model (agrees with ``pyrender``)."""

    name = "raster"

    class Params(RenderParams):
        """Params of the ``raster`` library renderer (see :class:`RenderParams`)."""

        n_directions: int = pydantic.Field(
            48, ge=8, le=512, description="outline vertices per part (support directions)"
        )
        depth_samples: int = pydantic.Field(
            5, ge=2, le=64,
            description="ellipsoids along each bone (caps included) whose front surface gives the depth",
        )

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._view = ViewSetup(self.params)
        k = self.params.n_directions
        theta = 2.0 * np.pi * np.arange(k) / k
        self._dirs = np.stack([np.cos(theta), np.sin(theta)], -1)  # (K, 2)
        t = np.linspace(0.0, 1.0, self.params.depth_samples)
        self._t = t
        model = self._view.model
        # semi-axes of the ellipsoids along each bone (n, T, 3), linear between the caps
        self._semi = (1 - t)[None, :, None] * model.cap_semi_axes[:, None, 0] + t[None, :, None] * model.cap_semi_axes[:, None, 1]
        self._at = (1 - t)[None, :] * model.cap_at[:, None, 0] + t[None, :] * model.cap_at[:, None, 1]

    @property
    def body_model(self):
        """The :class:`recogpose_core.BodyModel` drawn."""
        return self._view.model

    def _outlines(self, frames_cam, lengths):
        """Part outline polygons in pixels (n, K, 2) and the parts' mean depth (n,)."""
        view = self._view
        centres, axes = view.model.caps_from_frames(frames_cam, lengths)  # (n,2,3), (n,2,3,3)
        s = view.scale
        c_px = np.stack([view.center[0] + s * centres[..., 0], view.center[1] - s * centres[..., 1]], -1)
        a2 = axes[..., :2, :] * np.array([s, -s])[:, None]  # projected semi-axis matrix, pixels (y down)
        shape = a2 @ np.swapaxes(a2, -1, -2)  # (n, 2, 2, 2): the projected ellipse x^T S^-1 x <= 1
        sn = np.einsum("pcij,kj->pcki", shape, self._dirs)  # (n, 2, K, 2)
        width = np.sqrt(np.maximum(np.einsum("pcki,ki->pck", sn, self._dirs), 1e-18))
        support = np.einsum("pci,ki->pck", c_px, self._dirs) + width
        pts = c_px[:, :, None, :] + sn / width[..., None]
        pick = (support[:, 1] > support[:, 0])[..., None]
        poly = np.where(pick, pts[:, 1], pts[:, 0]) - _INSET_PX * self._dirs
        return poly, centres[..., 2].mean(axis=1)

    def _depth(self, part_id, frames_cam, lengths):
        """Camera-frame z of the front surface at every foreground pixel (NaN elsewhere)."""
        view = self._view
        depth = np.full(part_id.shape, np.nan, dtype=np.float32)
        fg = part_id >= 0
        if not fg.any():
            return depth
        pid = part_id[fg].astype(np.intp)
        xy = view.grid_xy[fg][:, :2]  # (N, 2) camera units
        rot = frames_cam[:, :3, :3]
        centres = frames_cam[:, None, :3, 3] + (self._at * lengths[:, None])[..., None] * rot[:, None, :, 1]
        # inverse shape matrices Q = R diag(1/a^2) R^T of the (n, T) ellipsoids: only the
        # entries needed for the front root in z
        inv = 1.0 / self._semi**2  # (n, T, 3)
        q = np.einsum("pij,ptj,pkj->ptik", rot, inv, rot)  # (n, T, 3, 3)
        c = centres[pid]  # (N, T, 3)
        qq = q[pid]
        dx = xy[:, None, 0] - c[..., 0]
        dy = xy[:, None, 1] - c[..., 1]
        qzz = qq[..., 2, 2]
        b = qq[..., 0, 2] * dx + qq[..., 1, 2] * dy
        cc = qq[..., 0, 0] * dx * dx + 2.0 * qq[..., 0, 1] * dx * dy + qq[..., 1, 1] * dy * dy - 1.0
        disc = b * b - qzz * cc
        z = c[..., 2] + (-b + np.sqrt(np.maximum(disc, 0.0))) / qzz
        hit = disc >= 0
        # front-most hit; pixels inside the hull but outside every sampled ellipsoid take the
        # rim depth of the nearest one (largest discriminant)
        z_hit = np.where(hit, z, -np.inf).max(axis=1)
        z_rim = z[np.arange(z.shape[0]), disc.argmax(axis=1)]
        depth[fg] = np.where(hit.any(axis=1), z_hit, z_rim)
        return depth

    def render(self, pose, *, azimuth_deg, previous=None) -> RenderedView:
        """Render one view: silhouette, part ids, depth and (with ``previous``) flow.

        Parameters
        ----------
        pose : ndarray of shape (20, 3)
            Canonical joints, body frame, units.
        azimuth_deg : float
        previous : ndarray of shape (20, 3), optional
            Predecessor pose in the same body frame.

        Returns
        -------
        RenderedView
            (S, S) maps, ``S = size``; depth is camera-frame z in units (NaN on background).
        """
        view = self._view
        frames_cam, lengths = view.camera_frames(pose, azimuth_deg)
        poly, part_z = self._outlines(frames_cam, lengths)
        img = np.zeros((view.size, view.size), dtype=np.uint8)
        fixed = np.round(poly * (1 << _SHIFT)).astype(np.int32)
        for k in np.argsort(part_z, kind="stable"):  # far to near
            cv2.fillConvexPoly(img, fixed[k], int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
        part_id = img.astype(np.int16) - 1
        depth = self._depth(part_id, frames_cam, lengths)
        flow = None
        if previous is not None:
            flow = view.flow(part_id, depth, frames_cam, previous, azimuth_deg)
        return RenderedView(
            silhouette=part_id >= 0, part_id=part_id, depth=depth, scale=view.scale,
            center=view.center.copy(), flow=flow,
        )
