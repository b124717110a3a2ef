"""Export a :class:`PoseTrack` as a BVH file (15 HumanEva joints, centimetres)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = ["TRACK_BVH_PARENTS", "write_track_bvh", "track_bvh_text"]

_PARENT_NAMES = {
    "pelvis": None, "thorax": "pelvis", "head": "thorax",
    "l_shoulder": "thorax", "l_elbow": "l_shoulder", "l_wrist": "l_elbow",
    "r_shoulder": "thorax", "r_elbow": "r_shoulder", "r_wrist": "r_elbow",
    "l_hip": "pelvis", "l_knee": "l_hip", "l_ankle": "l_knee",
    "r_hip": "pelvis", "r_knee": "r_hip", "r_ankle": "r_knee",
}
TRACK_BVH_PARENTS: tuple[int, ...] = tuple(
    -1 if _PARENT_NAMES[n] is None else HUMANEVA_JOINTS.index(_PARENT_NAMES[n]) for n in HUMANEVA_JOINTS
)
"""Parent of each HumanEva joint in the exported hierarchy."""

_CHILDREN = {i: [c for c, p in enumerate(TRACK_BVH_PARENTS) if p == i] for i in range(len(HUMANEVA_JOINTS))}


def _fill_invalid(track: PoseTrack) -> np.ndarray:
    """Joints with invalid frames filled by the nearest valid frame (BVH has no gaps)."""
    j = np.array(track.joints_3d, dtype=np.float64)
    valid = np.asarray(track.valid)
    if not valid.any():
        raise ValueError("the track has no valid frame to export")
    idx = np.flatnonzero(valid)
    nearest = idx[np.clip(np.searchsorted(idx, np.arange(len(valid))), 0, idx.size - 1)]
    before = idx[np.clip(np.searchsorted(idx, np.arange(len(valid))) - 1, 0, idx.size - 1)]
    pick = np.where(np.abs(before - np.arange(len(valid))) < np.abs(nearest - np.arange(len(valid))), before, nearest)
    return j[pick]


def _align(rest: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Rotation taking the rest vectors onto the current ones (Kabsch, or minimal swing).

    rest: (C, 3); cur: (F, C, 3) -> (F, 3, 3)
    """
    if rest.shape[0] == 1:
        a = rest[0] / np.linalg.norm(rest[0])
        b = cur[:, 0] / np.linalg.norm(cur[:, 0], axis=-1, keepdims=True)
        v = np.cross(a, b)
        c = b @ a
        vx = np.zeros((b.shape[0], 3, 3))
        vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
        vx = vx - np.transpose(vx, (0, 2, 1))
        k = 1.0 / np.maximum(1.0 + c, 1e-9)
        r = np.eye(3)[None] + vx + np.einsum("fij,fjk->fik", vx, vx) * k[:, None, None]
        anti = c < -1 + 1e-9  # opposite vectors: rotate pi about any perpendicular axis
        if np.any(anti):
            perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
            perp /= np.linalg.norm(perp)
            r[anti] = 2 * np.outer(perp, perp) - np.eye(3)
        return r
    h = np.einsum("ci,fcj->fij", rest, cur)
    u, _, vt = np.linalg.svd(h)
    v = np.transpose(vt, (0, 2, 1))
    ut = np.transpose(u, (0, 2, 1))
    d = np.sign(np.linalg.det(v @ ut))
    dm = np.tile(np.eye(3), (h.shape[0], 1, 1))
    dm[:, 2, 2] = d
    return v @ dm @ ut


def _euler_zxy(r: np.ndarray) -> np.ndarray:
    """Z, X, Y Euler angles (degrees) with R = Rz Rx Ry, the BVH channel order used."""
    x = np.arcsin(np.clip(r[:, 2, 1], -1, 1))
    z = np.arctan2(-r[:, 0, 1], r[:, 1, 1])
    y = np.arctan2(-r[:, 2, 0], r[:, 2, 2])
    return np.degrees(np.stack([z, x, y], -1))


def track_bvh_text(track: PoseTrack) -> str:
    """BVH text of a track; the rest pose is the first valid frame, joints in cm.

    The root carries the pelvis translation (the track is root-relative, so it stays at the
    origin) and every joint three rotation channels ``Zrotation Xrotation Yrotation``.
    """
    joints = _fill_invalid(track)
    f = joints.shape[0]
    rest = joints[int(np.flatnonzero(track.valid)[0])]
    offsets = {i: rest[i] - rest[p] if p >= 0 else np.zeros(3) for i, p in enumerate(TRACK_BVH_PARENTS)}
    glob = np.tile(np.eye(3), (len(HUMANEVA_JOINTS), f, 1, 1))
    for i in range(len(HUMANEVA_JOINTS)):
        ch = _CHILDREN[i]
        if not ch:
            glob[i] = glob[TRACK_BVH_PARENTS[i]]
            continue
        rest_v = np.stack([rest[c] - rest[i] for c in ch])
        cur_v = np.stack([joints[:, c] - joints[:, i] for c in ch], axis=1)
        glob[i] = _align(rest_v, cur_v)
    lines = ["HIERARCHY"]

    def emit(i, depth):
        pad = "  " * depth
        kind = "ROOT" if TRACK_BVH_PARENTS[i] < 0 else "JOINT"
        lines.append(f"{pad}{kind} {HUMANEVA_JOINTS[i]}")
        lines.append(f"{pad}{{")
        o = offsets[i]
        lines.append(f"{pad}  OFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if TRACK_BVH_PARENTS[i] < 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        if _CHILDREN[i]:
            for c in _CHILDREN[i]:
                emit(c, depth + 1)
        else:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET 0.000000 0.000000 0.000000")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    order: list[int] = []

    def collect(i):
        order.append(i)
        for c in _CHILDREN[i]:
            collect(c)

    emit(0, 0)
    collect(0)
    lines.append("MOTION")
    lines.append(f"Frames: {f}")
    lines.append(f"Frame Time: {1.0 / track.fps:.7f}")
    cols = []
    for i in order:
        p = TRACK_BVH_PARENTS[i]
        local = glob[i] if p < 0 else np.einsum("fji,fjk->fik", glob[p], glob[i])
        e = _euler_zxy(local)
        if p < 0:
            cols.append(joints[:, 0, :])
        cols.append(e)
    data = np.concatenate(cols, axis=1)
    lines.extend(" ".join(f"{v:.6f}" for v in row) for row in data)
    return "\n".join(lines) + "\n"


def write_track_bvh(path, track: PoseTrack) -> Path:
    """Write :func:`track_bvh_text` atomically to ``path``."""
    from ._outdir import write_bytes_atomic

    path = Path(path)
    write_bytes_atomic(path, track_bvh_text(track).encode("utf-8"))
    return path
