"""What the two library renderers share: params, the orthographic view, rendered flow.

Both renderers draw :class:`recogpose_core.BodyModel` under the library's orthographic
camera (zero pitch; azimuth ``a`` shows the body rotated by ``rotation_y(a)``; pixel
``u = cx + scale * X``, ``v = cy - scale * Y`` with pixel centres at integer coordinates),
so their outputs can be compared pixel by pixel.
"""

from __future__ import annotations

import math

import numpy as np
import pydantic

from recogpose_core import (
    BodyModel,
    BodyModelParams,
    InputError,
    StageParams,
    part_flow,
    project_orthographic,
)

__all__ = ["RenderParams", "ViewSetup"]

# Vertical span (units) the default scale fits into the view: every pose of the bundled CMU
# walk and run clips, caps included, spans less than ~270 units at any azimuth.
_SPAN_UNITS = 128 / 0.44


class RenderParams(StageParams):
    """Params common to the library renderers."""

    size: int = pydantic.Field(
        128, ge=16, le=4096,
        description="side of the square view, pixels (the default fits any walking/running pose)",
    )
    scale: float | None = pydantic.Field(
        None, gt=0, le=100,
        description="pixels per body unit; default size / 290 (0.44 at 128 px: the ~290 units a running pose spans fit)",
    )
    pelvis_row: float = pydantic.Field(
        0.35, ge=0.0, le=1.0,
        description="pelvis row as a fraction of the view height from the top (the pelvis is centred horizontally)",
    )
    body: BodyModelParams = pydantic.Field(
        default_factory=BodyModelParams, description="body model dimensions (a [body] sub-table)"
    )


class ViewSetup:
    """Body model, pose frames and the orthographic projection of one renderer.

    Caches the part frames of the last few poses, since a library renders every pose at
    ``n_views`` azimuths in a row.
    """

    def __init__(self, params: RenderParams):
        self.params = params
        self.model = BodyModel(params.body)
        s = params.size
        self.size = s
        self.scale = float(params.scale) if params.scale is not None else s / _SPAN_UNITS
        self.center = np.array([(s - 1) / 2.0, params.pelvis_row * (s - 1)], dtype=np.float64)
        self._cache: dict[bytes, tuple] = {}
        v, u = np.mgrid[0:s, 0:s].astype(np.float64)
        grid = np.zeros((s, s, 3))
        grid[..., 0] = (u - self.center[0]) / self.scale
        grid[..., 1] = (self.center[1] - v) / self.scale
        grid.flags.writeable = False
        self.grid_xy = grid
        """(S, S, 3): camera-frame (X, Y, 0) of every pixel centre."""
        self._points = None

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> pixels (N, 2) of this view."""
        return project_orthographic(points_cam, scale=self.scale, center=self.center)

    def body_frames(self, pose) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """``(pose (20, 3), frames (n_parts, 4, 4), lengths (n_parts,), extras)``, body frame.

        ``extras`` is a dict cached with the pose, where a renderer keeps its own per-pose
        precomputation (reused by the pose's other views).
        """
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (20, 3):
            raise InputError(f"pose must have shape (20, 3) (canonical joints, body frame, units), got {p.shape}")
        key = p.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            hit = self._cache[key] = (p, self.model.part_frames(p), self.model.bone_lengths(p), {})
        return hit

    @staticmethod
    def view_rotation(azimuth_deg: float) -> np.ndarray:
        """4x4 rigid transform body frame -> camera frame of a library view."""
        a = float(azimuth_deg)
        if not math.isfinite(a):
            raise InputError(f"azimuth_deg must be a finite number, got {azimuth_deg!r}")
        c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
        # rotation_y(a), written out: this runs once per view
        return np.array([[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]])

    def camera_frames(self, pose, azimuth_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """``(frames_cam (n_parts, 4, 4), lengths (n_parts,))`` of ``pose`` in the view."""
        _, frames, lengths, _ = self.body_frames(pose)
        return self.view_rotation(azimuth_deg) @ frames, lengths

    def pixel_points(self, depth: np.ndarray) -> np.ndarray:
        """Camera-frame 3D point of each pixel from its depth (H, W) -> (H, W, 3).

        Returns a buffer owned by this object and overwritten by the next call (z is NaN on
        background, which :func:`part_flow` never reads).
        """
        if self._points is None:
            self._points = np.array(self.grid_xy)
        self._points[..., 2] = depth
        return self._points

    def flow(self, part_id, depth, frames_cam, previous, azimuth_deg) -> np.ndarray:
        """Rendered flow from ``previous`` to the current pose (section 2.4, eq 10/15).

        Parameters
        ----------
        part_id : ndarray of shape (S, S), int16
        depth : ndarray of shape (S, S), float32 (NaN on background)
        frames_cam : ndarray of shape (n_parts, 4, 4)
            Current part frames in the camera frame.
        previous : ndarray of shape (20, 3)
            Predecessor pose in the same body frame.
        azimuth_deg : float

        Returns
        -------
        ndarray of shape (S, S, 2), float32
        """
        if np.shape(previous) != (20, 3):
            raise InputError(f"previous must have shape (20, 3) like pose, got {np.shape(previous)}")
        frames_prev = self.view_rotation(azimuth_deg) @ self.body_frames(previous)[1]
        return part_flow(part_id, self.pixel_points(depth), frames_cam, frames_prev, project=self.project)
