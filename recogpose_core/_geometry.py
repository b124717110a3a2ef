"""Coordinate conventions and the orthographic view geometry of the pose library.

Conventions (used by every stage; see docs/formats.md):

* **Body frame** (internal poses): y up, pelvis at the origin, +z the direction the pelvis
  faces, +x the subject's left. Right-handed. Lengths in *units* (torso = 40 units).
* **Facing angle** ``phi`` (degrees): yaw about +y; the pelvis faces
  ``(sin phi, 0, cos phi)``, i.e. ``rotation_y(phi) @ (0, 0, 1)``.
* **Camera frame**: x right, y up, z toward the camera. A library view at azimuth ``a``
  shows the body rotated by ``rotation_y(a)``; at ``a = 0`` the subject faces the camera.
* **Image**: pixel ``(u, v)`` with u right, v down; orthographic projection
  ``u = cx + s * X``, ``v = cy - s * Y``.
"""

import numpy as np

from ._skeleton import LEFT_RIGHT_SWAP

__all__ = [
    "rotation_y",
    "to_camera",
    "project_orthographic",
    "mirror_los",
    "wrap_degrees",
]


def rotation_y(angle_deg):
    """Rotation matrix about +y.

    Parameters
    ----------
    angle_deg : float or ndarray of shape (N,)
        Angle(s) in degrees.

    Returns
    -------
    ndarray of shape (3, 3) or (N, 3, 3), float64
    """
    a = np.deg2rad(np.asarray(angle_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    m = np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)
    return m


def to_camera(points, azimuth_deg):
    """Body-frame points to the camera frame of a library view.

    Parameters
    ----------
    points : ndarray of shape (..., 3)
    azimuth_deg : float

    Returns
    -------
    ndarray of shape (..., 3), float64
    """
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {points.shape}")
    return points @ rotation_y(azimuth_deg).T


def project_orthographic(points_cam, *, scale, center):
    """Orthographic projection of camera-frame points to pixels.

    Parameters
    ----------
    points_cam : ndarray of shape (..., 3)
    scale : float
        Pixels per unit.
    center : array_like of shape (2,)
        Pixel ``(cx, cy)`` of the camera-frame origin.

    Returns
    -------
    ndarray of shape (..., 2), float64
        ``(u, v)`` with v pointing down.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    if p.shape[-1] != 3:
        raise ValueError(f"points_cam must have shape (..., 3), got {p.shape}")
    cx, cy = float(center[0]), float(center[1])
    return np.stack([cx + scale * p[..., 0], cy - scale * p[..., 1]], axis=-1)


def mirror_los(joints_cam):
    """Mirror line-of-sight inverse of a canonical pose given in the camera frame.

    Swaps left and right and reflects along the camera's line of sight (z). The result has
    the same orthographic silhouette as the input (section 2.3).

    Parameters
    ----------
    joints_cam : ndarray of shape (..., 20, 3)
        Canonical joints in the camera frame.

    Returns
    -------
    ndarray of shape (..., 20, 3), float64
    """
    j = np.asarray(joints_cam, dtype=np.float64)
    if j.shape[-2:] != (len(LEFT_RIGHT_SWAP), 3):
        raise ValueError(f"joints_cam must have shape (..., {len(LEFT_RIGHT_SWAP)}, 3), got {j.shape}")
    out = j[..., list(LEFT_RIGHT_SWAP), :].copy()
    out[..., 2] *= -1.0
    return out


def wrap_degrees(angle_deg):
    """Wrap angles to [-180, 180)."""
    a = np.asarray(angle_deg, dtype=np.float64)
    return (a + 180.0) % 360.0 - 180.0
