"""Pinhole camera of the synthetic clips (OpenCV convention).

World frame: y up, centimetres (the mocap frame after the path is placed). Camera frame
(OpenCV): x right, y down, z forward along the optical axis. A world point ``X`` maps to
``x_c = R @ X + t`` and to pixel ``(u, v) = (fx x/z + cx, fy y/z + cy)``; a pixel's integer
coordinate is its centre (docs/formats.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._geometry import rotation_y

__all__ = ["Camera", "look_at_camera", "camera_yaw_deg"]


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` (3, 3) and extrinsics ``R`` (3, 3), ``t`` (3,) (world cm -> camera cm)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        for name, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
            a = np.array(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"Camera.{name} must have shape {shape}, got {a.shape}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, shape (3,)."""
        return -self.R.T @ self.t

    def to_camera(self, points_world) -> np.ndarray:
        """World points (..., 3) to OpenCV camera coordinates (..., 3)."""
        p = np.asarray(points_world, dtype=np.float64)
        return p @ self.R.T + self.t

    def project_camera(self, points_cam) -> np.ndarray:
        """Perspective projection of camera-frame points (..., 3) to pixels (..., 2)."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[..., 2]
        return np.stack([self.K[0, 0] * p[..., 0] / z + self.K[0, 2],
                         self.K[1, 1] * p[..., 1] / z + self.K[1, 2]], axis=-1)

    def project(self, points_world) -> np.ndarray:
        """World points (..., 3) to pixels (..., 2) (u right, v down)."""
        return self.project_camera(self.to_camera(points_world))

    def unproject_depth(self, depth: np.ndarray) -> np.ndarray:
        """Camera-frame points (H, W, 3) of a z-depth map (H, W) (NaN or 0 = background)."""
        h, w = depth.shape
        v, u = np.mgrid[0:h, 0:w]
        d = depth.astype(np.float64)
        x = (u - self.K[0, 2]) / self.K[0, 0] * d
        y = (v - self.K[1, 2]) / self.K[1, 1] * d
        return np.stack([x, y, d], axis=-1)

    def gl_pose(self) -> np.ndarray:
        """Camera-to-world pose (4, 4) with OpenGL axes (x right, y up, z backward), for pyrender."""
        pose = np.eye(4)
        pose[:3, :3] = self.R.T @ np.diag([1.0, -1.0, -1.0])
        pose[:3, 3] = self.center
        return pose


def look_at_camera(*, target, yaw_deg: float, pitch_deg: float, distance: float, K, pan_deg: float = 0.0) -> Camera:
    """Camera on a horizontal bearing ``yaw_deg`` from ``target``, pitched down by ``pitch_deg``.

    Parameters
    ----------
    target : array_like of shape (3,)
        World point on the optical axis (cm).
    yaw_deg : float
        The camera sits in the world direction ``(sin yaw, 0, cos yaw)`` from the target
        (the same yaw convention as the facing angle: a subject with world facing ``yaw``
        faces the camera).
    pitch_deg : float
        Downward tilt of the optical axis.
    distance : float
        Distance from the camera centre to the target along the optical axis (cm).
    K : array_like of shape (3, 3)
    pan_deg : float
        The camera then turns left about its vertical axis by ``pan_deg`` so the target
        appears right of the image centre (negative: left); its yaw becomes ``yaw + pan``.

    Returns
    -------
    Camera
    """
    a, p = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    back = np.array([np.cos(p) * np.sin(a), np.sin(p), np.cos(p) * np.cos(a)])
    centre = np.asarray(target, dtype=np.float64) + distance * back
    fwd = rotation_y(pan_deg) @ -back
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    return Camera(K=np.asarray(K, dtype=np.float64), R=R, t=-R @ centre)


def camera_yaw_deg(R) -> float:
    """Yaw of a camera with the pitch removed (Figure 3 / section 3.1).

    The world rotation about the vertical axis that takes camera-aligned zero-pitch axes
    (x right, y up, z toward the camera) to world axes is ``rotation_y(yaw)``.

    Parameters
    ----------
    R : array_like of shape (3, 3)
        World-to-camera rotation (OpenCV axes).

    Returns
    -------
    float
        Degrees in [-180, 180).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {R.shape}")
    back = -R[2]
    if np.hypot(back[0], back[2]) < 1e-9:
        raise ValueError("camera looks straight up or down: its yaw is undefined")
    return float((np.degrees(np.arctan2(back[0], back[2])) + 180.0) % 360.0 - 180.0)
