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
same rigid-part flow as the ``pyrender`` renderer (:func:`recogpose_core.part_flow`, here
its point-list core :func:`recogpose_core.rigid_point_flow` on the foreground pixels).

:meth:`RasterRenderer.render_views` renders one pose at several azimuths vectorized across
the views (what a library build needs), about 30% faster per view than :meth:`render`.
Timings: ``benchmarks/bench_render.py`` / ``docs/bench/render.md``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pydantic

from recogpose_core import InputError, LibraryRenderer, RenderedView, group_order, rigid_point_flow

from ._view import RenderParams, ViewSetup

__all__ = ["RasterRenderer"]

_SHIFT = 4  # fillConvexPoly fractional bits: vertices at 1/16 px
# cv2.fillConvexPoly also fills pixels whose centres lie up to about half a pixel outside the
# polygon (it draws the outline too). Insetting the outline by half a pixel makes the filled
# set match the pixel-centre coverage of an OpenGL rasterizer (measured IoU with the exact
# coverage: 0.90 without the inset, 0.985-0.99 with it).
_INSET_PX = 0.5
_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
# render_views works on this many views at once: enough to share the per-call overheads,
# few enough that the per-pixel arrays stay in cache (measured: 3-12 are ~30% faster per
# view than one at a time, all 36 at once is slower)
_VIEWS_PER_CHUNK = 6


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
        """Part outline polygons in pixels and the parts' painter's keys, for V views.

        Only the image-plane block of each cap's shape matrix is needed; for a rotation about
        +y it has closed form (X = c x + s z, Y = y).

        Parameters
        ----------
        data : dict
            :meth:`_pose_data`.
        cos, sin : ndarray of shape (V,)
            Of the view azimuths.

        Returns
        -------
        poly : ndarray of shape (V, n, K, 2), float64
        key : ndarray of shape (V, n), float64
            Camera z of each part's point nearest to the camera.
        """
        view = self._view
        k = view.scale
        c, a = data["cap_c"], data["cap_a"]  # (n, 2, 3), (n, 2, 3, 3)
        cos = cos[:, None, None]
        sin = sin[:, None, None]
        cx = view.center[0] + k * (cos * c[..., 0] + sin * c[..., 2])  # (V, n, 2)
        cy = np.broadcast_to(view.center[1] - k * c[..., 1], cx.shape)
        k2 = k * k
        s11 = k2 * (cos * cos * a[..., 0, 0] + 2 * cos * sin * a[..., 0, 2] + sin * sin * a[..., 2, 2])
        s12 = -k2 * (cos * a[..., 0, 1] + sin * a[..., 1, 2])
        s22 = np.broadcast_to(k2 * a[..., 1, 1], s11.shape)
        dx, dy = self._dirs[:, 0], self._dirs[:, 1]
        snx = s11[..., None] * dx + s12[..., None] * dy  # (V, n, 2, K)
        sny = s12[..., None] * dx + s22[..., None] * dy
        width = np.sqrt(np.maximum(snx * dx + sny * dy, 1e-18))
        support = cx[..., None] * dx + cy[..., None] * dy + width
        pick = support[..., 1, :] > support[..., 0, :]  # (V, n, K): the distal cap is outermost
        px = cx[..., None] + snx / width
        py = cy[..., None] + sny / width
        poly = np.stack([
            np.where(pick, px[..., 1, :], px[..., 0, :]), np.where(pick, py[..., 1, :], py[..., 0, :]),
        ], -1)
        poly -= _INSET_PX * self._dirs
        # painter's key: the part's nearest point to the camera, max over its caps of
        # centre z + the cap's z half-extent sqrt(A'_zz)
        z_front = (-sin * c[..., 0] + cos * c[..., 2]) + np.sqrt(
            sin * sin * a[..., 0, 0] - 2 * cos * sin * a[..., 0, 2] + cos * cos * a[..., 2, 2]
        )
        return poly, z_front.max(axis=-1)

    def _surface_z(self, vid, pid, xs, ys, data, cos, sin):
        """Camera z of the front surface of part ``pid[i]`` at pixel ``(xs[i], ys[i])`` of
        view ``vid[i]``.

        For each of the T ellipsoids along the part's bone (the caps and ellipsoids with
        linearly interpolated centre and semi-axes between them), the front root of
        ``d^T Q d = 1`` in z; the front-most hit wins. Pixels inside the hull but outside
        every sampled ellipsoid take the rim depth of the nearest one (largest
        discriminant).

        Parameters
        ----------
        vid, pid, xs, ys : ndarray of shape (N,), integer
        data : dict
            :meth:`_pose_data`.
        cos, sin : ndarray of shape (V,)

        Returns
        -------
        ndarray of shape (N,), float32
        """
        view = self._view
        c, q = data["ell_c"], data["ell_q"]  # (3, T, n), (6, T, n)
        n_t, n_parts = c.shape[1:]
        co, si = cos[:, None, None], sin[:, None, None]
        xc = co * c[0] + si * c[2]  # (V, T, n)
        zc = -si * c[0] + co * c[2]
        yc = np.broadcast_to(c[1], xc.shape)
        # Q' = R Q R^T for R = rotation_y: its six entries are linear in Q's
        cs, c2, s2 = cos * sin, cos * cos, sin * sin
        zero, one = np.zeros_like(cos), np.ones_like(cos)
        rot6 = np.stack([
            np.stack([c2, zero, 2 * cs, zero, zero, s2], -1),
            np.stack([zero, cos, zero, zero, sin, zero], -1),
            np.stack([-cs, zero, c2 - s2, zero, zero, cs], -1),
            np.stack([zero, zero, zero, one, zero, zero], -1),
            np.stack([zero, -sin, zero, zero, cos, zero], -1),
            np.stack([s2, zero, -2 * cs, zero, zero, c2], -1),
        ], 1)  # (V, 6, 6)
        rxx, rxy, rxz, ryy, ryz, rzz = np.einsum("vij,jtn->ivtn", rot6, q)  # each (V, T, n)
        # z(X, Y) = zc + beta dx + gamma dy + sqrt(D),  D = a dx^2 + 2 b dx dy + e dy^2 + f
        # (dx, dy from the ellipsoid centre)
        inv = 1.0 / rzz
        inv2 = inv * inv
        table = np.stack([
            xc, yc, zc, -rxz * inv, -ryz * inv,
            (rxz * rxz - rzz * rxx) * inv2, (rxz * ryz - rzz * rxy) * inv2,
            (ryz * ryz - rzz * ryy) * inv2, inv,
        ]).astype(np.float32)  # (9, V, T, n)
        table = np.swapaxes(table, 1, 2).reshape(9 * n_t, -1)  # columns: (view, part)
        # pixels sorted by (view, part): the per-pixel coefficients are then runs of
        # np.repeat (contiguous, much faster than a gather)
        key = vid * n_parts + pid
        order = group_order(key, table.shape[1])
        counts = np.bincount(key, minlength=table.shape[1])
        g = np.repeat(table, counts, axis=1).reshape(9, n_t, -1)  # (9, T, N)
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
        """Part-id maps (V, S, S) int16, depth maps (V, S, S) float32 of V views, and the
        foreground as lists ``(flat, vid, xs, ys, pid, z)`` (flat index into the maps, view,
        column, row, part, depth), for the flow.

        Occlusion: the part polygons are drawn twice, far to near and near to far by the
        painter's key. Where the two results differ, two parts overlap; there both parts'
        surface depths are compared per pixel and the nearer one is kept (a depth test on
        the overlaps only, which is where a pure painter's algorithm errs: at joints, the
        waist, the neck).
        """
        s = self._view.size
        n_views = cos.shape[0]
        poly, key = self._outlines(data, cos, sin)
        fixed = np.round(poly * (1 << _SHIFT)).astype(np.int32)
        orders = np.argsort(key, axis=1, kind="stable")
        near = np.zeros((n_views, s, s), dtype=np.uint8)
        far = np.zeros((n_views, s, s), dtype=np.uint8)
        for v in range(n_views):
            fv, nv, rv = fixed[v], near[v], far[v]
            for k in orders[v]:  # far to near: the nearest key wins
                cv2.fillConvexPoly(nv, fv[k], int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
            for k in orders[v, ::-1]:  # near to far: the farthest key wins
                cv2.fillConvexPoly(rv, fv[k], int(k) + 1, lineType=cv2.LINE_8, shift=_SHIFT)
        flat = np.flatnonzero(near)
        depth = np.full(near.shape, np.nan, dtype=np.float32)
        part_id = near.astype(np.int16) - 1
        if flat.size == 0:
            return part_id, depth, None
        pid_near = near.ravel()[flat].astype(np.intp) - 1
        pid_far = far.ravel()[flat].astype(np.intp) - 1
        both = np.flatnonzero(pid_near != pid_far)
        vid, rest = np.divmod(flat, s * s)
        ys, xs = np.divmod(rest, s)
        z = self._surface_z(
            np.concatenate([vid, vid[both]]), np.concatenate([pid_near, pid_far[both]]),
            np.concatenate([xs, xs[both]]), np.concatenate([ys, ys[both]]), data, cos, sin,
        )
        z_near, z_far = z[: flat.size], z[flat.size:]
        swap = z_far > z_near[both]
        pid = pid_near.copy()
        pid[both[swap]] = pid_far[both[swap]]
        z_near[both[swap]] = z_far[swap]
        part_id.ravel()[flat] = pid
        depth.ravel()[flat] = z_near
        return part_id, depth, (flat, vid, xs, ys, pid, z_near)

    def _flow(self, pose, previous, fg, shape, cos, sin):
        """Rendered flow (V, S, S, 2) float32 of V views at once: one
        :func:`rigid_point_flow` call on all foreground pixels (each view's parts get their
        own camera frames)."""
        view = self._view
        if np.shape(previous) != (20, 3):
            raise InputError(f"previous must have shape (20, 3) like pose, got {np.shape(previous)}")
        flow = np.zeros(shape + (2,), dtype=np.float32)
        if fg is None:
            return flow
        flat, vid, xs, ys, pid, z = fg
        n_views = cos.shape[0]
        rot = np.zeros((n_views, 4, 4))
        rot[:, 0, 0] = rot[:, 2, 2] = cos
        rot[:, 0, 2] = sin
        rot[:, 2, 0] = -sin
        rot[:, 1, 1] = rot[:, 3, 3] = 1.0
        cur = view.body_frames(pose)[1]
        prev = view.body_frames(previous)[1]
        n = cur.shape[0]
        points = np.stack([(xs - view.center[0]) / view.scale, (view.center[1] - ys) / view.scale, z], -1)
        flow.reshape(-1, 2)[flat] = rigid_point_flow(
            vid * n + pid, points,
            (rot[:, None] @ cur[None]).reshape(-1, 4, 4), (rot[:, None] @ prev[None]).reshape(-1, 4, 4),
            project=view.project,
        )
        return flow

    def render_views(self, pose, azimuths, *, previous=None) -> list[RenderedView]:
        """Render one pose at several azimuths at once (vectorized across the views).

        Same result as one :meth:`render` per azimuth, with the per-view overheads shared:
        a library build renders every pose at all ``n_views`` azimuths.

        Parameters
        ----------
        pose : ndarray of shape (20, 3)
        azimuths : array_like of shape (V,)
            Degrees.
        previous : ndarray of shape (20, 3), optional

        Returns
        -------
        list of V RenderedView
        """
        az = np.asarray(azimuths, dtype=np.float64).ravel()
        if az.size == 0 or not np.isfinite(az).all():
            raise InputError(f"azimuths must be one or more finite numbers (degrees), got {azimuths!r}")
        rad = np.deg2rad(az)
        data = self._pose_data(pose)
        view = self._view
        out = []
        for j in range(0, az.size, _VIEWS_PER_CHUNK):
            cos, sin = np.cos(rad[j: j + _VIEWS_PER_CHUNK]), np.sin(rad[j: j + _VIEWS_PER_CHUNK])
            part_id, depth, fg = self._rasterize(data, cos, sin)
            flow = None if previous is None else self._flow(pose, previous, fg, part_id.shape, cos, sin)
            out.extend(
                RenderedView(
                    silhouette=part_id[v] >= 0, part_id=part_id[v], depth=depth[v], scale=view.scale,
                    center=view.center.copy(), flow=None if flow is None else flow[v],
                )
                for v in range(cos.size)
            )
        return out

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
        if not np.isscalar(azimuth_deg) and np.ndim(azimuth_deg) != 0:
            raise InputError(f"azimuth_deg must be one number (degrees), got {azimuth_deg!r}; see render_views")
        return self.render_views(pose, [azimuth_deg], previous=previous)[0]
