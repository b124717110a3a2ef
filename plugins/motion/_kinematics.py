"""Rotation and forward-kinematics helpers shared by the motion readers (vectorized over frames)."""

from __future__ import annotations

import numpy as np

__all__ = ["axis_rotation", "euler_matrix", "forward_kinematics"]

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_rotation(axis: str, angle_rad) -> np.ndarray:
    """Rotation matrices about one coordinate axis (right-handed, column vectors).

    Parameters
    ----------
    axis : {"x", "y", "z"}
    angle_rad : ndarray of shape (F,)

    Returns
    -------
    ndarray of shape (F, 3, 3), float64
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = _AXES[axis.lower()]
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def euler_matrix(angles_rad, axes: str) -> np.ndarray:
    """Product ``R_axes[0](a_0) @ R_axes[1](a_1) @ ...`` (the BVH channel-order rule).

    Parameters
    ----------
    angles_rad : ndarray of shape (F, K)
        One column per axis letter.
    axes : str of length K
        Axis letters, e.g. ``"zxy"``. An empty string gives identities.

    Returns
    -------
    ndarray of shape (F, 3, 3), float64
    """
    angles = np.asarray(angles_rad, dtype=np.float64)
    n = angles.shape[0]
    out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for col, ax in enumerate(axes):
        out = out @ axis_rotation(ax, angles[:, col])
    return out


def forward_kinematics(parents, translations, rotations):
    """Global transforms of a joint tree, vectorized over frames.

    ``R_j = R_parent @ rotations_j`` and ``p_j = p_parent + R_parent @ translations_j``
    (i.e. global = parent x translate(t_j) x rotation_j).

    Parameters
    ----------
    parents : sequence of int, length J
        Parent index of each joint, -1 for roots; every parent precedes its children.
    translations : ndarray of shape (F, J, 3)
        Local translation of each joint in its parent's frame (a root's is its position).
    rotations : ndarray of shape (F, J, 3, 3)
        Local rotation of each joint.

    Returns
    -------
    positions : ndarray of shape (F, J, 3), float64
    global_rotations : ndarray of shape (F, J, 3, 3), float64
    """
    t = np.asarray(translations, dtype=np.float64)
    r = np.asarray(rotations, dtype=np.float64)
    f, nj = t.shape[:2]
    pos = np.empty((f, nj, 3))
    glob = np.empty((f, nj, 3, 3))
    for j, p in enumerate(parents):
        if p < 0:
            pos[:, j] = t[:, j]
            glob[:, j] = r[:, j]
        else:
            if p >= j:
                raise ValueError(f"joint {j} appears before its parent {p}")
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", glob[:, p], t[:, j])
            glob[:, j] = glob[:, p] @ r[:, j]
    return pos, glob
