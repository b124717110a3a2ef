"""Pose normalization, the pose distance D_psi (eq 7), library selection and neighbour lists.

Section 2.2 of the paper: "Preprocessing scales limbs to standardized lengths (e.g., torso
is always 40 units), and rotates the pose to a consistent pelvis orientation. [...] the
difference between two poses D_psi is taken as the maximal change in position over all the
joints. Selected poses must differ from all previous poses by more than d_L = 4 units."

A *body pose* is an array (..., 20, 3) of :data:`~recogpose_core.CANONICAL_JOINTS` in the
body frame of ``_geometry.py`` (y up, pelvis at the origin, +z the pelvis facing, +x the
subject's left), in units, every bone at its :data:`STANDARD_BONE_LENGTHS` length.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, NamedTuple

import numpy as np

from ._geometry import rotation_y, wrap_degrees
from ._skeleton import CANONICAL_JOINTS, CANONICAL_PARENTS, LEFT_RIGHT_SWAP
from ._types import MotionClip

__all__ = [
    "TORSO_UNITS",
    "StandardSkeleton",
    "STANDARD_SKELETONS",
    "DEFAULT_SKELETON",
    "standard_skeleton",
    "set_bone_lengths",
    "STANDARD_BONE_LENGTHS",
    "STANDARD_REST_POSE",
    "STANDARD_HEIGHT_UNITS",
    "CM_PER_UNIT",
    "normalize_pose",
    "denormalize_pose",
    "pose_distance",
    "pairwise_pose_distance",
    "select_library_poses",
    "NeighbourLists",
    "neighbour_lists",
    "resample_clip",
    "skeletal_height",
    "cm_per_unit",
    "mirror_body",
    "mirror_los_view",
]

_NJ = len(CANONICAL_JOINTS)
_IDX = {n: i for i, n in enumerate(CANONICAL_JOINTS)}

TORSO_UNITS = 40.0
"""Length of the torso bone pelvis -> thorax, in units (section 2.2)."""

# Rest-pose bone vectors (parent -> joint, cm) of the bundled CMU skeleton
# (recogpose_core/data/mocap/*.bvh, all angles zero = CMU T-pose), made left/right symmetric
# by averaging each left bone with the mirrored (x -> -x) right bone.
# tests/core/test_pose.py recomputes them from the bundled files.
_CMU_REST_BONES_CM = {
    "thorax": (0.0, 23.248676, -1.130752),
    "neck": (0.0, 8.845465, 0.844860),
    "head": (0.0, 17.983257, -0.861963),
    "l_shoulder": (19.868642, 4.697025, -1.410547),
    "l_elbow": (27.916350, 0.0, 0.0),
    "l_wrist": (18.964910, 0.0, 0.0),
    "l_hand": (7.093684, 0.0, 0.0),
    "l_hip": (9.221442, -10.175917, 3.526452),
    "l_knee": (14.653599, -40.260496, 0.0),
    "l_ankle": (13.998674, -38.461075, 0.0),
    "l_toe": (1.205879, -3.313120, 18.366091),
}


# The same canonical rest-pose bones, averaged over the five bundled CMU ASF subjects
# (recogpose_core/data/mocap/cmu_asfamc/{02,05,07,09,127}.asf, all angles zero), then made
# left/right symmetric. Unlike the DMGNN BVH conversion above, the thorax bone (base of the
# neck 35.2 cm above the root, not 23.2 cm) and the forearm (lradius + lwrist, 27.7 cm, not
# 19.0 cm) keep their length. tests/core/test_pose.py recomputes them from the ASF files.
_CMU_ASF_MEAN_REST_BONES_CM = {
    "thorax": (0.0, 35.222186, -1.160469),
    "neck": (0.0, 9.366362, 0.791381),
    "head": (0.0, 18.742064, -2.152529),
    "l_shoulder": (18.684708, 5.835764, -0.666377),
    "l_elbow": (29.822185, 0.0, 0.0),
    "l_wrist": (27.722847, 0.0, 0.0),
    "l_hand": (6.959417, 0.0, 0.0),
    "l_hip": (9.027591, -10.108809, 4.224264),
    "l_knee": (13.984540, -38.422240, 0.0),
    "l_ankle": (14.620285, -40.168936, 0.0),
    "l_toe": (1.143258, -3.141077, 18.271180),
}


def _rest_bones_cm(table) -> np.ndarray:
    b = np.zeros((_NJ, 3))
    for name, vec in table.items():
        b[_IDX[name]] = vec
        if name.startswith("l_"):
            b[_IDX["r_" + name[2:]]] = (-vec[0], vec[1], vec[2])
    return b


def _chain_positions(bones: np.ndarray) -> np.ndarray:
    pos = np.zeros_like(bones)
    for j, p in enumerate(CANONICAL_PARENTS):
        if p >= 0:
            pos[..., j, :] = pos[..., p, :] + bones[..., j, :]
    return pos


_REST_BONES_CM = _rest_bones_cm(_CMU_REST_BONES_CM)
_REST_LEN_CM = np.linalg.norm(_REST_BONES_CM, axis=1)

CM_PER_UNIT: float = float(_REST_LEN_CM[_IDX["thorax"]] / TORSO_UNITS)
"""Centimetres per unit of the bundled CMU skeleton (its torso, 23.28 cm, is 40 units).

This defines the unit for every standard skeleton (:data:`STANDARD_SKELETONS`), so a
distance in units (d_L, d_N, the local radius) means the same centimetres whichever
skeleton a library is normalized to. For other training data use :func:`cm_per_unit`,
which measures it from the clips.
"""

STANDARD_BONE_LENGTHS: np.ndarray = _REST_LEN_CM / CM_PER_UNIT
"""Standard bone lengths in units, shape (20,), float64, read-only.

``STANDARD_BONE_LENGTHS[j]`` is the length of the bone ``CANONICAL_PARENTS[j] -> j``
(0 for the pelvis). The torso pelvis -> thorax is 40 units; the other bones keep the
proportions of the bundled CMU skeleton (left/right averaged). These are the bones of the
``"cmu_bvh"`` standard skeleton (the paper's preset); see :data:`STANDARD_SKELETONS`.
"""
STANDARD_BONE_LENGTHS.flags.writeable = False

STANDARD_REST_POSE: np.ndarray = _chain_positions(_REST_BONES_CM / CM_PER_UNIT)
"""The standard skeleton in the CMU T-pose, body frame, units, shape (20, 3), read-only."""
STANDARD_REST_POSE.flags.writeable = False

_HEIGHT_CHAIN = (("head", "neck"), ("neck", "thorax"), ("thorax", "pelvis"))
_LEG_CHAIN = (("pelvis", "{s}_hip"), ("{s}_hip", "{s}_knee"), ("{s}_knee", "{s}_ankle"))


def _check_poses(name: str, poses, *, n_joints: int | None = _NJ, min_ndim: int = 2) -> np.ndarray:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim < min_ndim or p.shape[-1] != 3 or (n_joints is not None and p.shape[-2] != n_joints):
        want = f"(..., {n_joints if n_joints else 'J'}, 3)"
        raise ValueError(f"{name} must have shape {want}, got {p.shape}")
    return p


def skeletal_height(canonical) -> np.ndarray:
    """Skeletal standing height of canonical poses (any length unit).

    Measured along the skeleton, so it does not depend on the posture: the path length
    head -> neck -> thorax -> pelvis, plus pelvis -> hip -> knee -> ankle averaged over
    the two legs. It exceeds stature by the pelvis -> hip offset and misses the ankle
    height, but it is measured the same way in centimetres and in units, so the ratio of
    the two is the scale of a body with the standard proportions.

    Parameters
    ----------
    canonical : ndarray of shape (..., 20, 3)

    Returns
    -------
    ndarray of shape (...), float64
    """
    p = _check_poses("canonical", canonical)

    def seg(a, b):
        return np.linalg.norm(p[..., _IDX[a], :] - p[..., _IDX[b], :], axis=-1)

    h = sum(seg(a, b) for a, b in _HEIGHT_CHAIN)
    legs = [sum(seg(a.format(s=s), b.format(s=s)) for a, b in _LEG_CHAIN) for s in "lr"]
    return h + 0.5 * (legs[0] + legs[1])


STANDARD_HEIGHT_UNITS: float = float(skeletal_height(STANDARD_REST_POSE))
""":func:`skeletal_height` of the standard skeleton, in units."""


@dataclass(frozen=True)
class StandardSkeleton:
    """A standard skeleton library poses are normalized to (section 2.2's standardized limbs).

    Attributes
    ----------
    name : str
        ``"cmu_bvh"`` (the bundled DMGNN BVH skeleton, the paper preset's) or ``"cmu_asf"``
        (the mean of the bundled CMU ASF subjects, the default preset's).
    bone_lengths : ndarray of shape (20,), float64
        Length of each bone ``CANONICAL_PARENTS[j] -> j`` in units (:data:`CM_PER_UNIT` cm).
    rest_pose : ndarray of shape (20, 3), float64
        The skeleton in the CMU T-pose, body frame, units.
    height_units : float
        :func:`skeletal_height` of the rest pose, units.
    """

    name: str
    bone_lengths: np.ndarray
    rest_pose: np.ndarray
    height_units: float

    @property
    def rest_directions(self) -> np.ndarray:
        """Unit rest direction of each bone (20, 3); zero-length bones take them."""
        bones = self.rest_pose - self.rest_pose[np.maximum(np.array(CANONICAL_PARENTS), 0)]
        n = np.linalg.norm(bones, axis=1)
        return bones / np.maximum(n, 1e-12)[:, None]


def _make_skeleton(name: str, table) -> StandardSkeleton:
    bones = _rest_bones_cm(table) / CM_PER_UNIT
    rest = _chain_positions(bones)
    for a in (bones, rest):
        a.flags.writeable = False
    lengths = np.linalg.norm(bones, axis=1)
    lengths.flags.writeable = False
    return StandardSkeleton(name, lengths, rest, float(skeletal_height(rest)))


STANDARD_SKELETONS: Mapping[str, StandardSkeleton] = MappingProxyType({
    "cmu_bvh": StandardSkeleton("cmu_bvh", STANDARD_BONE_LENGTHS, STANDARD_REST_POSE, STANDARD_HEIGHT_UNITS),
    "cmu_asf": _make_skeleton("cmu_asf", _CMU_ASF_MEAN_REST_BONES_CM),
})
"""The standard skeletons by name (``[library] skeleton``), all in the same unit."""

DEFAULT_SKELETON = "cmu_bvh"
"""Standard skeleton of a library whose config does not name one (the paper preset's)."""


def standard_skeleton(skeleton: "str | StandardSkeleton | None" = None) -> StandardSkeleton:
    """The :class:`StandardSkeleton` called ``skeleton`` (default :data:`DEFAULT_SKELETON`)."""
    if isinstance(skeleton, StandardSkeleton):
        return skeleton
    name = DEFAULT_SKELETON if skeleton is None else skeleton
    try:
        return STANDARD_SKELETONS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown standard skeleton {name!r}; known: {', '.join(STANDARD_SKELETONS)}") from None


def set_bone_lengths(poses, lengths, parents, *, rest_directions=None) -> np.ndarray:
    """Give every bone of ``poses`` its length in ``lengths``, keeping its direction.

    Walks the tree from the root (which keeps its position): ``out[j] = out[parent] +
    lengths[j] * unit(poses[j] - poses[parent])``.

    Parameters
    ----------
    poses : ndarray of shape (..., J, 3)
    lengths : array_like of shape (J,) or (..., J)
        Bone length of each joint's bone (ignored for roots).
    parents : sequence of int, length J
        Parent of each joint (-1 for a root); every parent comes before its children.
    rest_directions : ndarray of shape (J, 3), optional
        Direction of a bone of zero length in ``poses`` (default: straight up).

    Returns
    -------
    ndarray of shape (..., J, 3), float64
    """
    p = np.asarray(poses, dtype=np.float64)
    nj = len(parents)
    if p.ndim < 2 or p.shape[-2:] != (nj, 3):
        raise ValueError(f"poses must have shape (..., {nj}, 3), got {p.shape}")
    ln = np.broadcast_to(np.asarray(lengths, dtype=np.float64), p.shape[:-2] + (nj,))
    if rest_directions is None:
        rest_directions = np.tile([0.0, 1.0, 0.0], (nj, 1))
    out = p.copy()
    for j, par in enumerate(parents):
        if par < 0:
            continue
        if par >= j:
            raise ValueError("parents must come before their children")
        v = p[..., j, :] - p[..., par, :]
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        d = np.where(n > 1e-9, v / np.where(n > 1e-9, n, 1.0), rest_directions[j])
        out[..., j, :] = out[..., par, :] + ln[..., j, None] * d
    return out


def cm_per_unit(clips, *, skeleton=None) -> float:
    """Centimetres per unit of training data: median skeletal height in cm / same in units.

    Parameters
    ----------
    clips : sequence of MotionClip or of ndarray (F, 20, 3)
        Canonical joints in centimetres; every frame of every clip counts.
    skeleton : str or StandardSkeleton, keyword-only, optional
        The standard skeleton the poses are normalized to (default :data:`DEFAULT_SKELETON`).

    Returns
    -------
    float
        ``median(skeletal_height(frames)) / skeleton.height_units``.
    """
    sk = standard_skeleton(skeleton)
    heights = []
    for c in clips:
        arr = c.canonical if isinstance(c, MotionClip) else c
        heights.append(np.ravel(skeletal_height(arr)))
    if not heights or sum(h.size for h in heights) == 0:
        raise ValueError("cm_per_unit needs at least one clip with frames")
    return float(np.median(np.concatenate(heights)) / sk.height_units)


def _facing_from_hips(p: np.ndarray) -> np.ndarray:
    """Facing angle (deg) of poses (..., 20, 3): horizontal normal of the hip axis."""
    h = p[..., _IDX["l_hip"], :] - p[..., _IDX["r_hip"], :]
    # forward = hip_axis x up  (left x up = forward in the right-handed body frame)
    fx, fz = -h[..., 2], h[..., 0]
    degenerate = np.hypot(fx, fz) < 1e-9
    return np.where(degenerate, 0.0, np.degrees(np.arctan2(fx, fz)))


def _rotate_y(p: np.ndarray, angle_deg) -> np.ndarray:
    """Rotate points (..., J, 3) by rotation_y(angle) (angle of shape (...))."""
    r = rotation_y(np.asarray(angle_deg, dtype=np.float64))
    return np.einsum("...ab,...jb->...ja", r, p)


def normalize_pose(canonical_world, *, skeleton=None):
    """Body pose and facing angle of canonical joints in world coordinates (section 2.2).

    Each bone ``CANONICAL_PARENTS[j] -> j`` is scaled to ``skeleton.bone_lengths[j]``
    keeping its direction (walking the tree from the pelvis), the pelvis is moved to the
    origin and the pelvis yaw is removed, so the hip axis ``l_hip - r_hip`` points along +x
    and the facing direction (horizontal, perpendicular to the hip axis, forward) along +z.
    Lean, pitch and roll are kept. A bone of zero length takes its rest-pose direction;
    hips exactly above each other give facing 0.

    Parameters
    ----------
    canonical_world : ndarray of shape (..., 20, 3)
        Canonical joints, world frame (y up), any length unit.
    skeleton : str or StandardSkeleton, keyword-only, optional
        Standard skeleton (:data:`STANDARD_SKELETONS`; default :data:`DEFAULT_SKELETON`,
        whose bones are :data:`STANDARD_BONE_LENGTHS`).

    Returns
    -------
    body : ndarray of shape (..., 20, 3), float64
        Body-frame pose in units.
    facing_deg : ndarray of shape (...), float64
        Pelvis facing: the world facing direction is ``rotation_y(facing_deg) @ (0, 0, 1)``.
        ``denormalize_pose(body, facing_deg)`` puts the body back in world orientation.
    """
    p = _check_poses("canonical_world", canonical_world)
    p = p - p[..., :1, :]
    facing = _facing_from_hips(p)
    sk = standard_skeleton(skeleton)
    p = _rotate_y(p, -facing)
    out = set_bone_lengths(p, sk.bone_lengths, CANONICAL_PARENTS, rest_directions=sk.rest_directions)
    # the standard (symmetric) lengths can turn the hip axis a little: remove that yaw too
    extra = _facing_from_hips(out)
    out = _rotate_y(out, -extra)
    return out, wrap_degrees(facing + extra)


def denormalize_pose(body, facing_deg, *, pelvis=None):
    """Inverse of the rotation and translation of :func:`normalize_pose`.

    Parameters
    ----------
    body : ndarray of shape (..., 20, 3)
        Body-frame poses.
    facing_deg : float or ndarray of shape (...)
    pelvis : array_like of shape (..., 3), optional
        World position of the pelvis (default the origin).

    Returns
    -------
    ndarray of shape (..., 20, 3), float64
        ``rotation_y(facing) @ body + pelvis`` (same units as ``body``).
    """
    b = _check_poses("body", body)
    out = _rotate_y(b, np.broadcast_to(np.asarray(facing_deg, dtype=np.float64), b.shape[:-2]))
    if pelvis is not None:
        out = out + np.asarray(pelvis, dtype=np.float64)[..., None, :]
    return out


def pose_distance(a, b):
    """Pose distance D_psi (eq 7): the largest displacement of any joint.

    ``D_psi(psi, psi') = max_i || J_i(psi) - J_i(psi') ||``

    Parameters
    ----------
    a, b : ndarray of shape (..., J, 3)
        Poses in the same frame (body frame, units); leading dimensions broadcast.

    Returns
    -------
    ndarray of shape (broadcast of the leading dims), float64
    """
    a = _check_poses("a", a, n_joints=None)
    b = _check_poses("b", b, n_joints=None)
    if a.shape[-2] != b.shape[-2]:
        raise ValueError(f"a and b must have the same joint count, got {a.shape} and {b.shape}")
    return np.sqrt(np.square(a - b).sum(axis=-1).max(axis=-1))


def _sqdist_joint(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances (N, M) between point sets a (N, 3) and b (M, 3), exact (no Gram)."""
    d = np.subtract.outer(a[:, 0], b[:, 0])
    d *= d
    for k in (1, 2):
        e = np.subtract.outer(a[:, k], b[:, k])
        e *= e
        d += e
    return d


def pairwise_pose_distance(poses_a, poses_b=None, *, max_bytes: int = 64 << 20):
    """D_psi (eq 7) between every pose of one set and every pose of another.

    Parameters
    ----------
    poses_a : ndarray of shape (N, J, 3)
    poses_b : ndarray of shape (M, J, 3), optional
        Default: ``poses_a``.
    max_bytes : int
        Memory for one temporary block; rows are processed in chunks that fit.

    Returns
    -------
    ndarray of shape (N, M), float64
    """
    a = _check_poses("poses_a", poses_a, n_joints=None, min_ndim=3)
    b = a if poses_b is None else _check_poses("poses_b", poses_b, n_joints=None, min_ndim=3)
    if a.ndim != 3 or b.ndim != 3 or a.shape[1] != b.shape[1]:
        raise ValueError(f"poses must have shapes (N, J, 3) and (M, J, 3), got {a.shape} and {b.shape}")
    n, m, nj = a.shape[0], b.shape[0], a.shape[1]
    out = np.zeros((n, m))
    step = max(1, int(max_bytes) // max(1, 16 * m))
    for r0 in range(0, n, step):
        blk = out[r0:r0 + step]
        for j in range(nj):
            np.maximum(blk, _sqdist_joint(a[r0:r0 + step, j], b[:, j]), out=blk)
    np.sqrt(out, out=out)
    return out


def select_library_poses(body_poses, *, d_l: float = 4.0) -> np.ndarray:
    """Greedy library selection of section 2.2.

    Walks the poses in order and keeps a pose if its D_psi (eq 7) to *every* pose kept so
    far exceeds ``d_l`` (the first pose is always kept).

    Parameters
    ----------
    body_poses : ndarray of shape (F, J, 3)
        Normalized poses of one clip, in frame order (units).
    d_l : float
        Selection threshold d_L in units (paper: 4 units, about 5.5 cm on its data).

    Returns
    -------
    ndarray of shape (K,), int64
        Indices of the kept frames, increasing.
    """
    p = _check_poses("body_poses", body_poses, n_joints=None, min_ndim=3)
    if p.ndim != 3:
        raise ValueError(f"body_poses must have shape (F, J, 3), got {p.shape}")
    if not d_l >= 0:
        raise ValueError(f"d_l must be >= 0, got {d_l}")
    f = p.shape[0]
    kept = np.empty_like(p)
    idx = np.empty(f, dtype=np.int64)
    k = 0
    r2 = float(d_l) ** 2
    recent = 32  # a near duplicate is most likely among the last kept poses: test them first
    for i in range(f):
        if k:
            lo = max(0, k - recent)
            if np.square(kept[lo:k] - p[i]).sum(axis=-1).max(axis=-1).min() <= r2:
                continue
            if lo and np.square(kept[:lo] - p[i]).sum(axis=-1).max(axis=-1).min() <= r2:
                continue
        kept[k] = p[i]
        idx[k] = i
        k += 1
    return idx[:k].copy()


class NeighbourLists(NamedTuple):
    """Neighbour lists in CSR form (a tuple ``(indptr, indices, distances)``).

    Attributes
    ----------
    indptr : ndarray of shape (P + 1,), int64
        Neighbours of pose ``i`` are ``indices[indptr[i]:indptr[i + 1]]``.
    indices : ndarray of shape (nnz,), int64
        Neighbour pose indices, each row sorted by increasing distance (ties by index).
    distances : ndarray of shape (nnz,), float64
        D_psi (eq 7) of each neighbour.
    """

    indptr: np.ndarray
    indices: np.ndarray
    distances: np.ndarray


def neighbour_lists(body_poses, *, d_n: float = 12.0, max_bytes: int = 64 << 20) -> NeighbourLists:
    """All pairs of poses with D_psi (eq 7) below ``d_n``, for local search (section 2.3).

    Exact: candidate pairs are first found on the joint that varies most (dense, chunked),
    then pruned joint by joint on the survivors only.

    Parameters
    ----------
    body_poses : ndarray of shape (P, J, 3)
        Library poses (units).
    d_n : float
        Radius d_N in units (default 12); pairs with ``D_psi < d_n`` are listed, a pose is
        not its own neighbour.
    max_bytes : int
        Memory for one dense block of the first pass.

    Returns
    -------
    NeighbourLists
    """
    p = _check_poses("body_poses", body_poses, n_joints=None, min_ndim=3)
    if p.ndim != 3:
        raise ValueError(f"body_poses must have shape (P, J, 3), got {p.shape}")
    if not d_n > 0:
        raise ValueError(f"d_n must be > 0, got {d_n}")
    n, nj = p.shape[:2]
    if n == 0 or nj == 0:
        return NeighbourLists(np.zeros(n + 1, np.int64), np.zeros(0, np.int64), np.zeros(0))
    r2 = float(d_n) ** 2
    order = np.argsort(-p.var(axis=0).sum(axis=-1), kind="stable")
    rows, cols, dist = [], [], []
    step = max(1, int(max_bytes) // max(1, 16 * n))
    for r0 in range(0, n, step):
        r1 = min(n, r0 + step)
        d2 = _sqdist_joint(p[r0:r1, order[0]], p[:, order[0]])
        d2[np.arange(r1 - r0), np.arange(r0, r1)] = np.inf
        ii, jj = np.nonzero(d2 < r2)
        dm = d2[ii, jj]
        ii += r0
        for j in order[1:]:
            e = np.square(p[ii, j] - p[jj, j]).sum(axis=-1)
            np.maximum(dm, e, out=dm)
            keep = dm < r2
            ii, jj, dm = ii[keep], jj[keep], dm[keep]
        rows.append(ii)
        cols.append(jj)
        dist.append(dm)
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    dist = np.sqrt(np.concatenate(dist)) if dist else np.zeros(0)
    srt = np.lexsort((cols, dist, rows))
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return NeighbourLists(indptr, cols[srt].astype(np.int64), dist[srt])


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4) with weights w (..., 1)."""
    dot = (q0 * q1).sum(axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot).clip(0.0, 1.0)
    theta = np.arccos(dot)
    s = np.sin(theta)
    small = s < 1e-8
    safe = np.where(small, 1.0, s)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    b = np.where(small, w, np.sin(w * theta) / safe)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resampled_length(n_frames: int, clip_fps: float, fps: float) -> int:
    """Frames of a clip of ``n_frames`` at ``clip_fps`` after :func:`resample_clip` to ``fps``.

    Parameters
    ----------
    n_frames : int
    clip_fps, fps : float
        The clip's rate and the target rate (> 0).

    Returns
    -------
    int
        ``floor((n_frames - 1) * fps / clip_fps) + 1`` (``n_frames`` when the rates agree).
    """
    if abs(fps - clip_fps) <= 1e-9 * fps:
        return int(n_frames)
    return int(np.floor((n_frames - 1) * fps / clip_fps + 1e-6)) + 1


def resample_clip(clip: MotionClip, fps: float = 60.0) -> MotionClip:
    """Resample a clip to another frame rate (the library uses 60 Hz).

    Output frame ``k`` is at time ``k / fps``; frames run to the last time inside the clip.
    Positions and canonical joints are interpolated linearly, local rotations by slerp.

    Parameters
    ----------
    clip : MotionClip
    fps : float
        Target frame rate (> 0).

    Returns
    -------
    MotionClip
        Same joints, ``floor((F - 1) * fps / clip.fps) + 1`` frames, ``fps`` = the target.
        The clip itself when the rates already agree.
    """
    from scipy.spatial.transform import Rotation

    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if abs(fps - clip.fps) <= 1e-9 * fps:
        return clip
    f = len(clip)
    n_out = resampled_length(f, clip.fps, fps)
    s = np.arange(n_out) * (clip.fps / fps)
    i0 = np.minimum(np.floor(s + 1e-9).astype(np.int64), max(f - 2, 0))
    i1 = np.minimum(i0 + 1, f - 1)
    w = np.clip(s - i0, 0.0, 1.0)

    def lerp(x):
        wb = w.reshape((-1,) + (1,) * (x.ndim - 1))
        return (1.0 - wb) * x[i0] + wb * x[i1]

    j = len(clip.joint_names)
    quat = Rotation.from_matrix(clip.rotations.reshape(-1, 3, 3)).as_quat().reshape(f, j, 4)
    q = _slerp(quat[i0], quat[i1], w[:, None, None])
    rots = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(n_out, j, 3, 3)
    return MotionClip(
        name=clip.name,
        fps=float(fps),
        joint_names=clip.joint_names,
        parents=clip.parents,
        positions=lerp(clip.positions),
        rotations=rots,
        canonical=lerp(clip.canonical),
        source=clip.source,
    )


def mirror_body(body):
    """Sagittal mirror of body poses: swap left and right and negate x.

    Parameters
    ----------
    body : ndarray of shape (..., 20, 3)

    Returns
    -------
    ndarray of shape (..., 20, 3), float64
        Still a body pose (facing +z, hip axis along +x).
    """
    b = _check_poses("body", body)
    out = b[..., list(LEFT_RIGHT_SWAP), :].copy()
    out[..., 0] *= -1.0
    return out


def mirror_los_view(body, azimuth_deg):
    """Mirror line-of-sight inverse of a library view (section 2.3), in the body frame.

    The mirror LOS-inverse of ``(body, azimuth a)`` is ``(mirror_body(body), 180 - a)``:
    ``to_camera(mirror_body(body), 180 - a) == mirror_los(to_camera(body, a))``, so it has
    the same orthographic silhouette.

    Parameters
    ----------
    body : ndarray of shape (..., 20, 3)
    azimuth_deg : float or ndarray

    Returns
    -------
    body_mirrored : ndarray of shape (..., 20, 3), float64
    azimuth_mirrored_deg : float or ndarray, in [-180, 180)
    """
    return mirror_body(body), wrap_degrees(180.0 - np.asarray(azimuth_deg, dtype=np.float64))
