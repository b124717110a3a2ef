"""Placing the mocap motion in the synthetic scene: bent walking path and camera."""

from __future__ import annotations

import numpy as np

from .._geometry import rotation_y
from .._skeleton import joint_index

__all__ = ["bend_path", "travel_yaw_deg"]

_PELVIS = joint_index("pelvis")


def travel_yaw_deg(canonical: np.ndarray) -> float:
    """World yaw (deg) of a clip's overall horizontal travel (first to last pelvis position).

    Parameters
    ----------
    canonical : ndarray of shape (F, 20, 3)

    Returns
    -------
    float
        ``phi`` with travel direction ``(sin phi, 0, cos phi)``; 0 for a clip that does not
        travel (less than 10 cm).
    """
    d = canonical[-1, _PELVIS] - canonical[0, _PELVIS]
    if np.hypot(d[0], d[2]) < 10.0:
        return 0.0
    return float(np.degrees(np.arctan2(d[0], d[2])))


def bend_path(canonical: np.ndarray, *, heading_deg: float, radius_cm: float | None,
              turn: str = "left") -> np.ndarray:
    """Re-place a straight mocap walk so it starts with ``heading_deg`` and follows a circle.

    The clip's travel direction is first rotated onto +z. Each frame is then split into the
    pelvis's progress ``s`` along the path and the pose relative to it (which keeps the
    lateral sway), and re-placed rigidly at arc length ``s`` of a circle of radius
    ``radius_cm`` with the heading (and so the body's facing) turned by ``s / radius``: the
    subject turns progressively with the distance walked, as on the HumanEva circle.

    Parameters
    ----------
    canonical : ndarray of shape (F, 20, 3), float64
        Canonical joints, world cm, y up.
    heading_deg : float
        World yaw of the initial walking direction.
    radius_cm : float or None
        Circle radius; None keeps the path straight.
    turn : {"left", "right"}
        Turning direction (the subject's left or right).

    Returns
    -------
    ndarray of shape (F, 20, 3), float64
        The re-placed joints; the pelvis starts above the world origin.
    """
    j = np.asarray(canonical, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (20, 3):
        raise ValueError(f"canonical joints must have shape (F, 20, 3), got {j.shape}")
    if turn not in ("left", "right"):
        raise ValueError(f"turn must be 'left' or 'right', got {turn!r}")
    # travel onto +z, starting above the origin
    j = (j - j[0, _PELVIS] * np.array([1.0, 0.0, 1.0])) @ rotation_y(-travel_yaw_deg(j)).T
    s = j[:, _PELVIS, 2] - j[0, _PELVIS, 2]
    local = j.copy()
    local[..., 2] -= s[:, None]
    theta0 = np.deg2rad(heading_deg)
    if radius_cm is None:
        theta = np.full_like(s, theta0)
        cx, cz = s * np.sin(theta0), s * np.cos(theta0)
    else:
        k = (1.0 if turn == "left" else -1.0) / float(radius_cm)
        theta = theta0 + k * s
        cx = (np.cos(theta0) - np.cos(theta)) / k
        cz = (np.sin(theta) - np.sin(theta0)) / k
    rot = rotation_y(np.degrees(theta))                       # (F, 3, 3)
    out = np.einsum("fij,fkj->fki", rot, local)
    out[..., 0] += cx[:, None]
    out[..., 2] += cz[:, None]
    return out
