"""LibraryRenderer ``raster``: the body model drawn with numpy and OpenCV, for speed.

Every part is the convex hull of two ellipsoidal end caps (``recogpose_core._body``), so
under the library's orthographic projection its outline is *exactly* the convex hull of the
two projected cap ellipses. The renderer computes that hull for all parts at once from the
support function (for K directions, the cap with the larger support value gives the hull's
boundary point in that direction, already in angular order), draws each part's convex
polygon with ``cv2.fillConvexPoly`` (sub-pixel coordinates) into the part-id map with the
painter's algorithm (key: the part's point nearest to the camera), once far-to-near and
once near-to-far; where the two differ two parts overlap, and a per-pixel depth test
between them decides. Depth comes from the parts' analytic surfaces: the front of the cap
ellipsoids and of ellipsoids interpolated between them along the bone. Flow comes from the
same :func:`recogpose_core.part_flow` as the ``pyrender`` renderer.

Cost per 128x128 view (2 cores shared with other work): about 0.3-0.6 ms without flow,
0.6-1 ms with flow (``benchmarks/bench_render.py``).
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
_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


class RasterRenderer(LibraryRenderer):
    """Fast vectorized numpy/OpenCV rasterizer of the body model (agrees with ``pyrender``)."""

    name = "raster"

    class Params(RenderParams):
        """Params of the ``raster`` library renderer (see :class:`RenderParams`)."""

        n_directions: int = pydantic.Field(
            48, ge=8, le=512, description="outline vertices per part (support directions)"
        )
        depth_samples: int = pydantic.Field(
            6, ge=2, le=64,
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

    def _pose_data(self, pose):
        """Per-pose precomputation in the body frame, shared by the pose's views.

        Returns a dict with the cap centres ``cap_c`` (n, 2, 3) and cap shape matrices
        ``cap_a`` (n, 2, 3, 3) (``A = axes axes^T``) and, for the T ellipsoids along each bone used for depth, their centres ``ell_c``
        (3, T, n) and the six distinct entries ``ell_q`` (6, T, n) of their inverse shape
        matrices ``Q = R diag(1/a^2) R^T`` (order xx, xy, xz, yy, yz, zz).
        """
        _, frames, lengths, extras = self._view.body_frames(pose)
        data = extras.get("raster")
        if data is None:
            model = self._view.model
            cap_c, axes = model.caps_from_frames(frames, lengths)
            rot = frames[:, :3, :3]
            ell_c = frames[:, None, :3, 3] + (self._at * lengths[:, None])[..., None] * rot[:, None, :, 1]
            ell_q = np.einsum("pij,ptj,pkj->tpik", rot, 1.0 / self._semi**2, rot)  # (T, n, 3, 3)
            data = extras["raster"] = {
                "cap_c": cap_c, "cap_a": axes @ np.swapaxes(axes, -1, -2),
                "ell_c": np.ascontiguousarray(np.moveaxis(ell_c, 2, 0).transpose(0, 2, 1)),  # (3, T, n)
                "ell_q": np.stack([ell_q[..., i, j] for i, j in _SYM]),  # (6, T, n)
            }
        return data

    def _outlines(self, data, cos, sin):
        """Part outline polygons in pixels (n, K, 2) and the parts' camera depth (n,).

        Only the image-plane block of each cap's shape matrix is needed; for a rotation about
        +y it has closed form (X = c x + s z, Y = y).
        """
        view = self._view
        k = view.scale
        c, a = data["cap_c"], data["cap_a"]
        x_cam = cos * c[..., 0] + sin * c[..., 2]
        cx = view.center[0] + k * x_cam
        cy = view.center[1] - k * c[..., 1]
        k2 = k * k
        s11 = k2 * (cos * cos * a[..., 0, 0] + 2 * cos * sin * a[..., 0, 2] + sin * sin * a[..., 2, 2])
        s12 = -k2 * (cos * a[..., 0, 1] + sin * a[..., 1, 2])
        s22 = k2 * a[..., 1, 1]
        dx, dy = self._dirs[:, 0], self._dirs[:, 1]
        snx = s11[..., None] * dx + s12[..., None] * dy  # (n, 2, K)
        sny = s12[..., None] * dx + s22[..., None] * dy
        width = np.sqrt(np.maximum(snx * dx + sny * dy, 1e-18))
        support = cx[..., None] * dx + cy[..., None] * dy + width
        pick = support[:, 1] > support[:, 0]  # (n, K): the distal cap is outermost
        px = cx[..., None] + snx / width
        py = cy[..., None] + sny / width
        poly = np.stack([np.where(pick, px[:, 1], px[:, 0]), np.where(pick, py[:, 1], py[:, 0])], -1)
        poly -= _INSET_PX * self._dirs
        # painter's key: the part's nearest point to the camera, max over its caps of
        # centre z + the cap's z half-extent sqrt(A'_zz)
        z_front = (-sin * c[..., 0] + cos * c[..., 2]) + np.sqrt(
            sin * sin * a[..., 0, 0] - 2 * cos * sin * a[..., 0, 2] + cos * cos * a[..., 2, 2]
        )
        return poly, z_front.max(axis=1)

    def _surface_z(self, pid, xs, ys, data, cos, sin):
        """Camera-frame z of the front surface of part ``pid[i]`` at pixel ``(xs[i], ys[i])``.

        For each of the T ellipsoids along the part's bone (the caps and ellipsoids with
        linearly interpolated centre and semi-axes between them), the front root of
        ``d^T Q d = 1`` in z; the front-most hit wins. Pixels inside the hull but outside
        every sampled ellipsoid take the rim depth of the nearest one (largest
        discriminant).

        Parameters
        ----------
        pid, xs, ys : ndarray of shape (N,), integer
        data : dict
            :meth:`_pose_data`.
        cos, sin : float
            Of the view azimuth.

        Returns
        -------
        ndarray of shape (N,), float32
        """
        view = self._view
        c, q = data["ell_c"], data["ell_q"]  # (3, T, n), (6, T, n)
        xc = cos * c[0] + sin * c[2]
        zc = -sin * c[0] + cos * c[2]
        # Q' = R Q R^T for R = rotation_y: its six entries are linear in Q's
        cs, c2, s2 = cos * sin, cos * cos, sin * sin
        rot6 = np.array([
            [c2, 0, 2 * cs, 0, 0, s2],
            [0, cos, 0, 0, sin, 0],
            [-cs, 0, c2 - s2, 0, 0, cs],
            [0, 0, 0, 1, 0, 0],
            [0, -sin, 0, 0, cos, 0],
            [s2, 0, -2 * cs, 0, 0, c2],
        ])
        rxx, rxy, rxz, ryy, ryz, rzz = np.tensordot(rot6, q, axes=1)
        # z(X, Y) = zc + beta dx + gamma dy + sqrt(D),  D = a dx^2 + 2 b dx dy + e dy^2 + f
        # (dx, dy from the ellipsoid centre); coefficient rows gathered per pixel into
        # contiguous (T, N) arrays.
        inv = 1.0 / rzz
        inv2 = inv * inv
        table = np.stack([
            xc, c[1], zc, -rxz * inv, -ryz * inv,
            (rxz * rxz - rzz * rxx) * inv2, (rxz * ryz - rzz * rxy) * inv2,
            (ryz * ryz - rzz * ryy) * inv2, inv,
        ]).astype(np.float32)  # (9, T, n)
        n_t, n_parts = table.shape[1:]
        # pixels sorted by part: the per-pixel coefficients are then runs of np.repeat
        # (contiguous, much faster than a gather)
        order = np.argsort(pid, kind="stable")
        counts = np.bincount(pid, minlength=n_parts)
        g = np.repeat(table.reshape(9 * n_t, n_parts), counts, axis=1).reshape(9, n_t, -1)  # (9, T, N)
        ddx = ((xs[order] - view.center[0]) / view.scale).astype(np.float32) - g[0]
        ddy = ((view.center[1] - ys[order]) / view.scale).astype(np.float32) - g[1]
        zl = g[2] + g[3] * ddx + g[4] * ddy
        disc = ddx * (g[5] * ddx + 2.0 * g[6] * ddy) + g[7] * ddy * ddy + g[8]
        z = zl + np.sqrt(np.maximum(disc, 0.0))
        z_hit = np.where(disc >= 0, z, -np.inf).max(axis=0)
        z_rim = np.take_along_axis(z, disc.argmax(axis=0)[None], axis=0)[0]
        out = np.empty(pid.shape[0], dtype=np.float32)
        out[order] = np.where(z_hit > -np.inf, z_hit, z_rim)
        return out

    def _rasterize(self, data, cos, sin):
        """Part-id map and depth map of one view (see the module docstring).

        Occlusion: the part polygons are drawn twice, far to near and near to far by the
        painter's key. Where the two results differ, two parts overlap; there both parts'
        surface depths are compared per pixel and the nearer one is kept (a depth test on
        the overlaps only, which is where a pure painter's algorithm errs: at joints, the
        waist, the neck).
        """
        view = self._view
        s = view.size
        poly, part_z = self._outlines(data, cos, sin)
        fixed = np.round(poly * (1 << _SHIFT)).astype(np.int32)
        order = np.argsort(part_z, kind="stable")
        near = np.zeros((s, s), dtype=np.uint8)
        far = np.zeros((s, s), dtype=np.uint8)
        for k in order:  # far to near: the nearest key wins
            cv2.fillConvexPoly(near, fixed[k], int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
        for k in order[::-1]:  # near to far: the farthest key wins
            cv2.fillConvexPoly(far, fixed[k], int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
        flat = np.flatnonzero(near)
        depth = np.full((s, s), np.nan, dtype=np.float32)
        part_id = near.astype(np.int16) - 1
        if flat.size == 0:
            return part_id, depth
        pid_near = near.ravel()[flat].astype(np.intp) - 1
        pid_far = far.ravel()[flat].astype(np.intp) - 1
        both = np.flatnonzero(pid_near != pid_far)
        ys, xs = np.divmod(flat, s)
        z = self._surface_z(
            np.concatenate([pid_near, pid_far[both]]),
            np.concatenate([xs, xs[both]]), np.concatenate([ys, ys[both]]), data, cos, sin,
        )
        z_near, z_far = z[: flat.size], z[flat.size:]
        swap = z_far > z_near[both]
        pid = pid_near.copy()
        pid[both[swap]] = pid_far[both[swap]]
        z_near[both[swap]] = z_far[swap]
        part_id.ravel()[flat] = pid
        depth.ravel()[flat] = z_near
        return part_id, depth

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
        rot = view.view_rotation(azimuth_deg)
        cos, sin = rot[0, 0], rot[0, 2]
        data = self._pose_data(pose)
        part_id, depth = self._rasterize(data, cos, sin)
        flow = None
        if previous is not None:
            frames_cam = rot @ view.body_frames(pose)[1]
            flow = view.flow(part_id, depth, frames_cam, previous, azimuth_deg)
        return RenderedView(
            silhouette=part_id >= 0, part_id=part_id, depth=depth, scale=view.scale,
            center=view.center.copy(), flow=flow,
        )
