"""Optical flow of a scene of rigid body parts (rendered library flow, synthetic ground truth).

Every visible pixel belongs to one rigid part. Its 3D point is taken into the part's local
frame with the part's *current* transform and back out with the *previous* one, which gives
where that surface point was one frame earlier; reprojecting both and subtracting gives the
flow in the convention of :class:`recogpose_core.Flow` (field on the current frame's grid,
displacement since the previous frame). This is the rendered flow F_psi of the flow term of
eq 15 and the flow moments of eq 10 stored in the library.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["group_order", "part_flow", "rigid_point_flow"]


def group_order(keys, n_groups: int) -> np.ndarray:
    """The stable sort order of small non-negative integer keys (points grouped by part).

    A stable sort is one permutation whatever the keys' dtype, so keys that fit 16 bits are
    sorted as ``uint16``, for which NumPy's stable sort is a radix sort (linear time; timsort
    otherwise): the same result as ``np.argsort(keys, kind="stable")``, faster.

    Parameters
    ----------
    keys : ndarray of shape (N,), integer
        Values in ``[0, n_groups)``.
    n_groups : int
        An upper bound of the keys (exclusive).

    Returns
    -------
    ndarray of shape (N,), intp
    """
    k = np.asarray(keys)
    if 0 < n_groups <= 1 << 16:
        k = k.astype(np.uint16)
    return np.argsort(k, kind="stable")


def _check_frames(fc, fp):
    if fc.ndim != 3 or fc.shape[1:] != (4, 4) or fp.shape != fc.shape:
        raise ValueError(
            f"frames_cur and frames_prev must both have shape (n, 4, 4), got {fc.shape} and {fp.shape}"
        )


def rigid_point_flow(
    ids,
    points_cam,
    frames_cur,
    frames_prev,
    *,
    project: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """Image displacement of points attached to rigid parts (the point-list core of
    :func:`part_flow`).

    Parameters
    ----------
    ids : ndarray of shape (N,), integer
        Part of each point (index into the frames' first axis), all ``>= 0``.
    points_cam : ndarray of shape (N, 3), float
        Current camera-frame position of each point.
    frames_cur, frames_prev : ndarray of shape (n, 4, 4)
        Rigid transforms part -> camera in the current and the previous frame.
    project : callable
        Camera points (M, 3) -> pixels (M, 2).

    Returns
    -------
    ndarray of shape (N, 2), float64
        ``project(p_cur) - project(p_prev)``.
    """
    ids = np.asarray(ids)
    p_cur = np.asarray(points_cam, dtype=np.float64)
    fc = np.asarray(frames_cur, dtype=np.float64)
    fp = np.asarray(frames_prev, dtype=np.float64)
    _check_frames(fc, fp)
    if ids.ndim != 1 or ids.dtype.kind not in "iu" or p_cur.shape != (ids.shape[0], 3):
        raise ValueError(f"ids must be (N,) integers and points_cam (N, 3), got {ids.shape} {ids.dtype} and {p_cur.shape}")
    n = ids.shape[0]
    if n == 0:
        return np.zeros((0, 2))
    if ids.min() < 0 or ids.max() >= fc.shape[0]:
        raise ValueError(f"ids must be in [0, {fc.shape[0]}) (one frame per part), got {ids.min()}..{ids.max()}")
    # previous <- current for each part: M = F_prev @ F_cur^-1 (rigid inverse)
    rc_t = np.swapaxes(fc[:, :3, :3], 1, 2)
    rot = fp[:, :3, :3] @ rc_t
    trans = fp[:, :3, 3] - np.einsum("nij,nj->ni", rot, fc[:, :3, 3])
    table = np.concatenate([rot, trans[:, :, None]], axis=2).reshape(-1, 12).T  # (12, n)
    # points sorted by part: the per-point transforms are runs of np.repeat (contiguous,
    # much faster than a gather)
    order = group_order(ids, fc.shape[0])
    g = np.repeat(table, np.bincount(ids, minlength=fc.shape[0]), axis=1)  # (12, N)
    p_sorted = p_cur[order]
    x, y, z = p_sorted.T
    p_prev = np.stack([
        g[0] * x + g[1] * y + g[2] * z + g[3],
        g[4] * x + g[5] * y + g[6] * z + g[7],
        g[8] * x + g[9] * y + g[10] * z + g[11],
    ], -1)
    both = np.asarray(project(np.concatenate([p_sorted, p_prev])), dtype=np.float64)
    if both.shape != (2 * n, 2):
        raise ValueError(f"project must map (N, 3) points to (N, 2) pixels, got {both.shape}")
    out = np.empty((n, 2))
    out[order] = both[:n] - both[n:]
    return out


def part_flow(
    part_id,
    points_cam,
    frames_cur,
    frames_prev,
    *,
    project: Callable[[np.ndarray], np.ndarray],
) -> np.ndarray:
    """Flow of rigidly moving parts, from the previous frame to the current one.

    Parameters
    ----------
    part_id : ndarray of shape (H, W), integer
        Part index per pixel (into the frames' first axis), negative on background.
    points_cam : ndarray of shape (H, W, 3), float
        Camera-frame 3D point seen at each pixel in the current frame (any values on
        background).
    frames_cur, frames_prev : ndarray of shape (n, 4, 4)
        Rigid transforms part -> camera of every part in the current and the previous frame
        (``BodyModel.part_frames`` of the camera-frame poses).
    project : callable
        Maps camera points (N, 3) to pixels (N, 2) ``(x right, y down)``: orthographic for
        the library (``recogpose_core.project_orthographic``), perspective for synthetic
        clips.

    Returns
    -------
    ndarray of shape (H, W, 2), float32
        ``flow[y, x] = project(p_cur) - project(p_prev)`` in pixels; 0 where
        ``part_id < 0``.

    Raises
    ------
    ValueError
        Inconsistent shapes, a part id without a frame, or a ``project`` returning the wrong
        shape.
    """
    pid = np.asarray(part_id)
    pts = np.asarray(points_cam)
    if pid.ndim != 2 or pid.dtype.kind not in "iu":
        raise ValueError(f"part_id must be an (H, W) integer array, got {pid.shape} {pid.dtype}")
    if pts.shape != pid.shape + (3,):
        raise ValueError(f"points_cam must have shape {pid.shape + (3,)}, got {pts.shape}")
    _check_frames(np.asarray(frames_cur), np.asarray(frames_prev))
    flow = np.zeros(pid.shape + (2,), dtype=np.float32)
    flat = np.flatnonzero(pid.ravel() >= 0)
    if flat.size == 0:
        return flow
    ids = pid.ravel()[flat].astype(np.intp)
    if ids.max() >= np.shape(frames_cur)[0]:
        raise ValueError(f"part_id contains part {ids.max()} but only {np.shape(frames_cur)[0]} frames were given")
    flow.reshape(-1, 2)[flat] = rigid_point_flow(
        ids, pts.reshape(-1, 3)[flat], frames_cur, frames_prev, project=project
    )
    return flow
