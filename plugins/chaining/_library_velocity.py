"""The library-velocity term of the chain (not in the paper).

Eq 14's Q_mom penalizes a change of momentum between successive frames, so a chain that stays
on one library entry (zero velocity, zero change) pays nothing for it: only Q_flow sees that the
person moves, and where the flow is small (a walk toward the camera) or the frames are far apart
(25 fps video against a 60 Hz library: 2.4 library frames between video frames) the chain can
freeze on one pose for half a second. Every library entry knows its own motion: its pose's
predecessor at the library's frame rate (``prev_poses``). The term compares the chain's
displacement from candidate j (frame f-1) to candidate k (frame f) with candidate k's own
library velocity, both per library frame:

    Q_vel(j, k) = mean over the joints of | r (J_k - J_j) - (J_k - J'_k) |^2      (units^2)

with ``J`` the pelvis-relative camera-frame joints (units), ``J'_k`` the entry's predecessor
seen from the same view (and mirrored with it), and ``r = video fps / library fps`` (the chain's
displacement over one video frame is ``1 / r`` library frames of motion). A frozen chain pays
the entry's own squared speed; a chain that moves as the library moved pays nothing. At any
frame rate the term measures the same velocity mismatch per library frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["library_velocities", "velocity_match_cost"]


def library_velocities(library, entries, mirrored) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis-relative camera-frame joints of entries and their own velocities per library frame.

    Parameters
    ----------
    library : PoseLibrary
    entries : array_like of shape (K,), int
    mirrored : array_like of shape (K,), bool

    Returns
    -------
    joints : ndarray of shape (K, 20, 3), float64
        Units, pelvis at the origin (as :meth:`PoseLibrary.joints_camera`).
    velocity : ndarray of shape (K, 20, 3), float64
        ``joints`` minus the entry's predecessor at the library's frame rate (pelvis-relative
        too, same view and mirror), units per library frame.
    """
    e = np.asarray(entries, np.int64).ravel()
    mir = np.asarray(mirrored, bool).ravel()
    if mir.shape != e.shape:
        raise ValueError(f"library_velocities: mirrored must have shape {e.shape} like entries, got {mir.shape}")
    joints = library.joints_camera(e, mir)
    prev = library.joints_camera(e, mir, previous=True)
    joints = joints - joints[:, :1]
    return joints, joints - (prev - prev[:, :1])


def velocity_match_cost(joints_prev: np.ndarray, joints_cur: np.ndarray, velocity_cur: np.ndarray, *,
                        rate: float) -> np.ndarray:
    """Q_vel (module docstring) of every pair (j at f-1, k at f).

    Parameters
    ----------
    joints_prev : ndarray of shape (K_j, J, 3)
        Pelvis-relative joints of the candidates of frame f-1 (units).
    joints_cur, velocity_cur : ndarray of shape (K_k, J, 3)
        Those of frame f and their library velocities (:func:`library_velocities`).
    rate : float, keyword-only
        ``video fps / library fps`` (> 0).

    Returns
    -------
    ndarray of shape (K_j, K_k), float64
        Mean squared joint velocity mismatch, units^2 per library frame^2.
    """
    a = np.asarray(joints_prev, np.float64)
    b = np.asarray(joints_cur, np.float64)
    u = np.asarray(velocity_cur, np.float64)
    if a.ndim != 3 or b.shape != u.shape or b.ndim != 3 or a.shape[1:] != b.shape[1:]:
        raise ValueError(f"velocity_match_cost: joints (K_j, J, 3), (K_k, J, 3) and velocities like the latter expected, "
                         f"got {a.shape}, {b.shape} and {u.shape}")
    if not rate > 0:
        raise ValueError(f"velocity_match_cost: rate must be positive, got {rate}")
    # |r b_k - u_k - r a_j|^2 = |c_k|^2 + r^2 |a_j|^2 - 2 r a_j . c_k, with c_k = r b_k - u_k
    c = (rate * b - u).reshape(b.shape[0], -1)
    a2 = a.reshape(a.shape[0], -1)
    q = np.einsum("kd,kd->k", c, c)[None, :] + (rate * rate) * np.einsum("jd,jd->j", a2, a2)[:, None]
    q -= (2.0 * rate) * (a2 @ c.T)
    np.maximum(q, 0.0, out=q)
    return q / b.shape[1]
