"""Export a :class:`PoseTrack` as a BVH file: 15 HumanEva joints, T-pose rest skeleton, constant bone lengths, cm."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = ["TRACK_BVH_PARENTS", "write_track_bvh", "track_bvh_text", "bone_lengths", "tpose_offsets", "pose_rotations",
           "forward_kinematics", "constant_length_joints", "fill_nearest"]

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


def fill_nearest(a: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``a`` with the rows where ``ok`` is False taken from the nearest row where it is True.

    a: (F, ...); ok: (F,) bool with at least one True -> (F, ...)
    """
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        raise ValueError("fill_nearest needs at least one valid row")
    t = np.arange(len(ok))
    after = idx[np.clip(np.searchsorted(idx, t), 0, idx.size - 1)]
    before = idx[np.clip(np.searchsorted(idx, t) - 1, 0, idx.size - 1)]
    return np.asarray(a)[np.where(np.abs(before - t) < np.abs(after - t), before, after)]


def _fill_invalid(track: PoseTrack) -> np.ndarray:
    """Joints with invalid frames filled by the nearest valid frame (BVH has no gaps)."""
    valid = np.asarray(track.valid)
    if not valid.any():
        raise ValueError("the track has no valid frame to export")
    return fill_nearest(np.array(track.joints_3d, dtype=np.float64), valid)


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` onto direction ``b``, per frame.

    a, b: (F, 3) (any length, nonzero) -> (F, 3, 3)
    """
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    vx = np.zeros((b.shape[0], 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx = vx - np.transpose(vx, (0, 2, 1))
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    r = np.eye(3)[None] + vx + np.einsum("fij,fjk->fik", vx, vx) * k[:, None, None]
    for f in np.flatnonzero(c < -1 + 1e-9):  # opposite vectors: rotate pi about a perpendicular axis
        perp = np.cross(a[f], [1.0, 0, 0]) if abs(a[f, 0]) < 0.9 else np.cross(a[f], [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        r[f] = 2 * np.outer(perp, perp) - np.eye(3)
    return r


def _kabsch(rest: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Rotation taking the rest vectors onto the current ones (least squares, Kabsch).

    rest: (C, 3); cur: (F, C, 3) -> (F, 3, 3)
    """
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


_IDX = {n: i for i, n in enumerate(HUMANEVA_JOINTS)}
_CHAINS = {  # single-child bones: their rest (T-pose) direction
    "l_elbow": (1.0, 0, 0), "l_wrist": (1.0, 0, 0), "r_elbow": (-1.0, 0, 0), "r_wrist": (-1.0, 0, 0),
    "l_knee": (0, -1.0, 0), "l_ankle": (0, -1.0, 0), "r_knee": (0, -1.0, 0), "r_ankle": (0, -1.0, 0),
}
# End Sites (the leaves' bone ends, so no bone has zero length): direction in the T-pose and
# length as a fraction of the leaf's own bone (head: of the neck, hand: of the forearm, foot:
# of the shank, pointing forward)
_END_SITES = {"head": ((0, 1.0, 0), 0.5), "l_wrist": ((1.0, 0, 0), 0.4), "r_wrist": ((-1.0, 0, 0), 0.4),
              "l_ankle": ((0, 0, 1.0), 0.45), "r_ankle": ((0, 0, 1.0), 0.45)}


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Median length of every joint's bone to its parent over the frames (0 for the root).

    joints: (F, 15, 3) -> (15,), NaN frames ignored.
    """
    j = np.asarray(joints, np.float64)
    par = np.array([max(p, 0) for p in TRACK_BVH_PARENTS])
    with np.errstate(invalid="ignore"):
        lengths = np.nanmedian(np.linalg.norm(j - j[:, par], axis=-1), axis=0)
    lengths[0] = 0.0
    return lengths


def _body_frame(j: np.ndarray, left: int, right: int, up: int, origin: int) -> np.ndarray:
    """Per-frame body axes (rows: x to the left, y up, z forward) from a left-right pair and an up joint.

    j: (F, 15, 3) -> (F, 3, 3)
    """
    x = j[:, left] - j[:, right]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = j[:, up] - j[:, origin]
    y = y - np.sum(y * x, axis=-1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def tpose_offsets(joints: np.ndarray) -> np.ndarray:
    """Bone offsets of the standard rest pose (T-pose), cm, from a track's joints.

    Zero rotations put the skeleton in this pose: facing +z, y up, its left on +x, spine and
    neck straight up, arms straight out sideways (left along +x), legs straight down. Every
    bone has the median length of the track's; the hips about the pelvis and the shoulders
    and head about the thorax keep their median placement in the body frame (left-right
    symmetric).

    joints: (F, 15, 3), pelvis-relative or world, NaN on invalid frames -> (15, 3)
    """
    j = np.asarray(joints, np.float64)
    j = j[np.all(np.isfinite(j), axis=(1, 2))]
    if j.shape[0] == 0:
        raise ValueError("the track has no valid frame to take bone lengths from")
    lengths = bone_lengths(j)
    off = np.zeros((len(HUMANEVA_JOINTS), 3))
    off[_IDX["thorax"]] = (0.0, lengths[_IDX["thorax"]], 0.0)
    for name, d in _CHAINS.items():
        off[_IDX[name]] = np.asarray(d) * lengths[_IDX[name]]
    for origin, up, pair in (("pelvis", "thorax", ("l_hip", "r_hip")), ("thorax", "head", ("l_shoulder", "r_shoulder"))):
        o = _IDX[origin]
        axes = _body_frame(j, _IDX[pair[0]], _IDX[pair[1]], _IDX[up], o)
        local = {n: np.median(np.einsum("fij,fj->fi", axes, j[:, _IDX[n]] - j[:, o]), axis=0) for n in (*pair, up)}
        lx, rx = local[pair[0]], local[pair[1]]
        mid = (lx + rx) / 2
        half = (lx[0] - rx[0]) / 2
        off[_IDX[pair[0]]] = (half, mid[1], mid[2])
        off[_IDX[pair[1]]] = (-half, mid[1], mid[2])
        if origin == "thorax":
            head = local["head"] * (0.0, 1.0, 1.0)  # centred
            off[_IDX["head"]] = head * lengths[_IDX["head"]] / max(np.linalg.norm(head), 1e-9)
    # the hips and shoulders at their median distance from their parent joint
    for n in ("l_hip", "r_hip", "l_shoulder", "r_shoulder"):
        off[_IDX[n]] *= lengths[_IDX[n]] / max(np.linalg.norm(off[_IDX[n]]), 1e-9)
    return off


def pose_rotations(joints: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Global rotation of every joint that poses the rest skeleton ``offsets`` like ``joints``.

    Joints with several children (pelvis, thorax) are fitted to them (Kabsch); a joint with
    one child turns its parent's frame by the smallest rotation that points the bone at the
    child (no spurious twist); a leaf keeps its parent's rotation.

    joints: (F, 15, 3) finite; offsets: (15, 3) -> (F, 15, 3, 3)
    """
    j = np.asarray(joints, np.float64)
    f = j.shape[0]
    glob = np.tile(np.eye(3), (f, len(HUMANEVA_JOINTS), 1, 1))
    for i, p in enumerate(TRACK_BVH_PARENTS):  # parents come first
        ch = _CHILDREN[i]
        parent = glob[:, p] if p >= 0 else np.tile(np.eye(3), (f, 1, 1))
        if len(ch) > 1:
            glob[:, i] = _kabsch(offsets[ch], j[:, ch] - j[:, i:i + 1])
        elif len(ch) == 1:
            rest_dir = np.einsum("fij,j->fi", parent, offsets[ch[0]])
            glob[:, i] = np.einsum("fij,fjk->fik", _swing(rest_dir, j[:, ch[0]] - j[:, i]), parent)
        else:
            glob[:, i] = parent
    return glob


def forward_kinematics(root: np.ndarray, glob: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Joint positions of the rest skeleton ``offsets`` posed by ``glob`` at ``root``.

    root: (F, 3); glob: (F, 15, 3, 3); offsets: (15, 3) -> (F, 15, 3)
    """
    pos = np.zeros(glob.shape[:2] + (3,))
    pos[:, 0] = root
    for i, p in enumerate(TRACK_BVH_PARENTS):
        if p >= 0:
            pos[:, i] = pos[:, p] + np.einsum("fij,j->fi", glob[:, p], offsets[i])
    return pos


def constant_length_joints(joints: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``joints`` re-posed on the rest skeleton ``offsets`` (every bone at its constant length).

    joints: (F, 15, 3) finite -> (F, 15, 3), same root positions.
    """
    j = np.asarray(joints, np.float64)
    return forward_kinematics(j[:, 0], pose_rotations(j, offsets), offsets)


def track_bvh_text(track: PoseTrack, *, world_joints: np.ndarray | None = None,
                   offsets: np.ndarray | None = None) -> str:
    """BVH text of a track: a T-pose rest skeleton with constant bone lengths, cm, y up.

    Parameters
    ----------
    track : PoseTrack
        Frame rate and, without ``world_joints``, the (pelvis-relative) joints to export.
    world_joints : ndarray (F, 15, 3), optional, keyword-only
        The joints to export, world cm (y up, ground at y = 0; e.g.
        :attr:`~recogpose_core._trajectory.GroundedTrack.joints_world`): the root's
        translation channels then walk the path. Must be finite.
    offsets : ndarray (15, 3), optional, keyword-only
        The rest skeleton (:func:`tpose_offsets` of the track's joints by default).

    Notes
    -----
    Every joint has three rotation channels ``Zrotation Xrotation Yrotation`` (R = Rz Rx Ry,
    local to the parent), the root also ``Xposition Yposition Zposition``. All rotations zero
    is the T-pose of :func:`tpose_offsets` (facing +z, left on +x). Leaves end in End Sites
    (head top, hands, feet forward) so no bone has zero length.
    """
    joints = _fill_invalid(track) if world_joints is None else np.asarray(world_joints, np.float64)
    if joints.shape != (len(track), len(HUMANEVA_JOINTS), 3) or not np.all(np.isfinite(joints)):
        raise ValueError(f"world_joints must be finite with shape ({len(track)}, 15, 3), got {joints.shape}")
    f = joints.shape[0]
    if offsets is None:
        offsets = tpose_offsets(joints)
    glob = pose_rotations(joints, offsets)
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
            d, frac = _END_SITES[HUMANEVA_JOINTS[i]]
            e = np.asarray(d) * frac * np.linalg.norm(offsets[i])
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}")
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
        local = glob[:, i] if p < 0 else np.einsum("fji,fjk->fik", glob[:, p], glob[:, i])
        if p < 0:
            cols.append(joints[:, 0, :])
        cols.append(_euler_zxy(local))
    data = np.concatenate(cols, axis=1)
    lines.extend(" ".join(f"{v:.6f}" for v in row) for row in data)
    return "\n".join(lines) + "\n"


def write_track_bvh(path, track: PoseTrack, *, world_joints: np.ndarray | None = None,
                    offsets: np.ndarray | None = None) -> Path:
    """Write :func:`track_bvh_text` atomically to ``path``."""
    from ._outdir import write_bytes_atomic

    path = Path(path)
    write_bytes_atomic(path, track_bvh_text(track, world_joints=world_joints, offsets=offsets).encode("utf-8"))
    return path
