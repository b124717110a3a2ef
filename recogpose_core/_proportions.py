"""Subject proportions at output: a track's joints on one skeleton, constant over the track.

The chained poses come from the library, so a track has the library's standard proportions
(``[library] skeleton``) at its median training height, and the smoother lets the bone
lengths drift a little. :class:`OutputProportions` (``[output]`` of the pipeline config,
docs/formats.md) writes ``joints_3d`` on one :class:`BodySkeleton` with every bone at one
length for the whole track:

* the library's skeleton (its standard bones times its ``cm_per_unit``), by default;
* the skeleton of a known rig (``recogpose track --skeleton FILE.asf|FILE.bvh``,
  :func:`skeleton_from_joints` of the file's joints);
* either one scaled to a given standing height (``--subject-height CM``).

Each bone keeps its direction (walking the tree from the pelvis, which stays at the
origin), so the pose is the chained one on other proportions. ``joints_2d`` moves with the
bones, at each frame's own image scale, with the skeleton's height and the joints' centroid
kept (the silhouette fixed the person's size and place in the image, not in cm).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ._pose import STANDARD_SKELETONS, set_bone_lengths, standard_skeleton
from ._skeleton import CANONICAL_JOINTS, HUMANEVA_INDEX, HUMANEVA_JOINTS, HUMANEVA_PARENTS
from ._types import PoseTrack

__all__ = [
    "ANKLE_HEIGHT_FRACTION",
    "BodySkeleton",
    "skeleton_from_joints",
    "library_skeleton",
    "apply_skeleton",
    "OutputProportions",
]

_NJ = len(HUMANEVA_JOINTS)
_IDX = {n: i for i, n in enumerate(HUMANEVA_JOINTS)}

ANKLE_HEIGHT_FRACTION = 0.039
"""Height of the ankle joint above the floor as a fraction of standing height (Drillis and
Contini's segment proportions); the skeleton ends at the ankle, so stature adds it."""

# vertical share of the pelvis -> hip bone in the standing rest pose (the same in both standard
# skeletons to 1 %, 0.71): the hips sit below the pelvis joint
_HIP_DROP = float(np.mean([
    abs(s.rest_pose[CANONICAL_JOINTS.index("l_hip"), 1]) / s.bone_lengths[CANONICAL_JOINTS.index("l_hip")]
    for s in STANDARD_SKELETONS.values()
]))


@dataclass(frozen=True)
class BodySkeleton:
    """Bone lengths of the 15-joint track skeleton.

    Attributes
    ----------
    bone_lengths_cm : ndarray of shape (15,), float64
        Length of the bone ``HUMANEVA_PARENTS[j] -> j`` of each :data:`HUMANEVA_JOINTS` joint
        (0 for the pelvis), cm.
    source : str
        Where the lengths come from (``"library:cmu_asf"``, ``"file:07.asf"``, ...).
    """

    bone_lengths_cm: np.ndarray
    source: str

    def __post_init__(self):
        b = np.array(self.bone_lengths_cm, dtype=np.float64)
        if b.shape != (_NJ,) or not np.all(np.isfinite(b)) or np.any(b[1:] <= 0):
            raise ValueError(f"bone_lengths_cm must be {_NJ} finite lengths, positive but the pelvis's; got {b}")
        b[0] = 0.0
        b.flags.writeable = False
        object.__setattr__(self, "bone_lengths_cm", b)

    def _leg(self) -> float:
        b = self.bone_lengths_cm
        return float(np.mean([b[_IDX[f"{s}_knee"]] + b[_IDX[f"{s}_ankle"]] + _HIP_DROP * b[_IDX[f"{s}_hip"]]
                              for s in "lr"]))

    @property
    def stature_cm(self) -> float:
        """Standing height: head top above the floor, standing straight.

        ``(thorax -> head + pelvis -> thorax + hip drop + thigh + shin) / (1 - ANKLE_HEIGHT_FRACTION)``
        (legs averaged over the sides; the hip drop is the pelvis -> hip bone's vertical share
        in the standard rest pose).
        """
        b = self.bone_lengths_cm
        return float((b[_IDX["head"]] + b[_IDX["thorax"]] + self._leg()) / (1.0 - ANKLE_HEIGHT_FRACTION))

    def scaled_to(self, stature_cm: float) -> "BodySkeleton":
        """The same proportions at another standing height (cm, > 0)."""
        if not stature_cm > 0:
            raise ValueError(f"stature_cm must be positive, got {stature_cm}")
        return BodySkeleton(self.bone_lengths_cm * (stature_cm / self.stature_cm),
                            f"{self.source}, scaled to {stature_cm:g} cm")

    def to_json(self) -> dict[str, Any]:
        """The record stored in the track file (docs/formats.md)."""
        return {"source": self.source, "stature_cm": round(self.stature_cm, 2),
                "bone_lengths_cm": {n: round(float(v), 3) for n, v in
                                    zip(HUMANEVA_JOINTS[1:], self.bone_lengths_cm[1:])}}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> "BodySkeleton":
        """Inverse of :meth:`to_json` (ValueError on a malformed record)."""
        try:
            lengths = [0.0] + [float(doc["bone_lengths_cm"][n]) for n in HUMANEVA_JOINTS[1:]]
            return cls(np.array(lengths), str(doc["source"]))
        except (KeyError, TypeError) as e:
            raise ValueError(f"malformed skeleton record: {e}") from None


def skeleton_from_joints(joints, *, source: str) -> BodySkeleton:
    """The skeleton of joint positions: each bone's median length over the frames.

    Parameters
    ----------
    joints : ndarray of shape (F, 20, 3) or (F, 15, 3)
        Canonical (:data:`CANONICAL_JOINTS`) or track (:data:`HUMANEVA_JOINTS`) joints, cm;
        frames with NaN are skipped (e.g. a MotionClip's ``canonical``, a rig's rest pose).
    source : str, keyword-only

    Returns
    -------
    BodySkeleton
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim == 2:
        j = j[None]
    if j.ndim != 3 or j.shape[-1] != 3 or j.shape[1] not in (len(CANONICAL_JOINTS), _NJ):
        raise ValueError(f"joints must have shape (F, 20 or 15, 3), got {j.shape}")
    if j.shape[1] == len(CANONICAL_JOINTS):
        j = j[:, list(HUMANEVA_INDEX)]
    j = j[np.all(np.isfinite(j), axis=(1, 2))]
    if j.shape[0] == 0:
        raise ValueError("skeleton_from_joints needs at least one frame without NaN")
    par = np.maximum(np.array(HUMANEVA_PARENTS), 0)
    lengths = np.median(np.linalg.norm(j - j[:, par], axis=-1), axis=0)
    return BodySkeleton(lengths, source)


def library_skeleton(library) -> BodySkeleton:
    """The skeleton of a library's poses: its standard skeleton at its ``cm_per_unit``."""
    sk = standard_skeleton(getattr(library, "skeleton", None))
    rest = sk.rest_pose[list(HUMANEVA_INDEX)] * float(library.cm_per_unit)
    return skeleton_from_joints(rest, source=f"library:{sk.name}")


def _image_scale(j3: np.ndarray, j2: np.ndarray) -> np.ndarray:
    """Per-frame px per cm of the track's orthographic registration (u = s x + a, v = -s y + b)."""
    x = j3[..., 0] - j3[..., 0].mean(axis=-1, keepdims=True)
    y = j3[..., 1] - j3[..., 1].mean(axis=-1, keepdims=True)
    u = j2[..., 0] - j2[..., 0].mean(axis=-1, keepdims=True)
    v = j2[..., 1] - j2[..., 1].mean(axis=-1, keepdims=True)
    den = (x * x + y * y).sum(axis=-1)
    return np.where(den > 1e-12, (u * x - v * y).sum(axis=-1) / np.where(den > 1e-12, den, 1.0), 0.0)


def apply_skeleton(track: PoseTrack, skeleton: BodySkeleton, *, reference: BodySkeleton | None = None) -> PoseTrack:
    """``track`` with its joints on ``skeleton``: every bone at its length, in its direction.

    Parameters
    ----------
    track : PoseTrack
    skeleton : BodySkeleton
        The output skeleton (recorded as ``track.skeleton``).
    reference : BodySkeleton, optional
        The skeleton the track's poses were registered with (default: the track's own median
        bones). ``joints_2d`` keep the image height of ``reference``: each bone's 2D end moves
        by the 3D change scaled by ``reference.stature_cm / skeleton.stature_cm`` at the
        frame's own px-per-cm.

    Returns
    -------
    PoseTrack
        Same frames, validity, facing and diagnostics; bone lengths constant over the track.
    """
    ok = track.valid & np.all(np.isfinite(track.joints_3d), axis=(1, 2)) & np.all(np.isfinite(track.joints_2d), axis=(1, 2))
    j3 = np.array(track.joints_3d)
    j2 = np.array(track.joints_2d)
    if ok.any():
        ref = skeleton_from_joints(j3[ok], source="track") if reference is None else reference
        new = set_bone_lengths(j3[ok] - j3[ok, :1], skeleton.bone_lengths_cm, HUMANEVA_PARENTS) + j3[ok, :1]
        s = _image_scale(j3[ok], j2[ok])
        k = ref.stature_cm / skeleton.stature_cm
        d = (new - j3[ok, :1]) * k - (j3[ok] - j3[ok, :1])
        d -= d.mean(axis=1, keepdims=True)  # the registration fitted the whole body: keep its joints' centroid
        j2[ok, :, 0] += s[:, None] * d[..., 0]
        j2[ok, :, 1] -= s[:, None] * d[..., 1]
        j3[ok] = new
    return dataclasses.replace(track, joints_3d=j3, joints_2d=j2, skeleton=skeleton.to_json())


@dataclass(frozen=True)
class OutputProportions:
    """The ``[output]`` step: a smoothed track on one skeleton (called by the pipeline).

    Attributes
    ----------
    skeleton : BodySkeleton, optional
        A known rig's skeleton (``--skeleton``); default the library's.
    subject_height_cm : float, optional
        Standing height of the subject (``--subject-height``); the skeleton is scaled to it.
    """

    skeleton: BodySkeleton | None = None
    subject_height_cm: float | None = None

    def __post_init__(self):
        h = self.subject_height_cm
        if h is not None and not 50.0 <= h <= 272.0:
            raise ValueError(f"subject_height_cm must be in [50, 272] cm, got {h}")

    def target(self, library) -> BodySkeleton:
        """The output skeleton for a track made with ``library``."""
        sk = library_skeleton(library) if self.skeleton is None else self.skeleton
        return sk if self.subject_height_cm is None else sk.scaled_to(self.subject_height_cm)

    def __call__(self, track: PoseTrack, library) -> PoseTrack:
        return apply_skeleton(track, self.target(library), reference=library_skeleton(library))
