"""Typed, frozen data passed between stages.

Every array is validated for shape and dtype at construction (a ``ValueError`` naming the
field, the expected and the actual shape). Arrays are made read-only so nothing downstream
mutates a stage's output in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from ._skeleton import CANONICAL_JOINTS, HUMANEVA_JOINTS

__all__ = [
    "Frame",
    "Mask",
    "Flow",
    "Boundary",
    "Observation",
    "CandidatePool",
    "PoseTrack",
    "MotionClip",
    "RenderedView",
    "check_array",
]

N_CANONICAL = len(CANONICAL_JOINTS)


def check_array(owner: str, name: str, value, shape: tuple, dtype=None, *, copy_readonly=True):
    """Validate an array's shape (``None`` = any length) and dtype kind; return it read-only.

    Parameters
    ----------
    owner, name : str
        Used in the error message (``"Mask.mask"``).
    value : array_like
    shape : tuple of (int or None or str)
        Expected shape; ``None`` matches any size, a string names a dimension that must
        agree across calls through the returned sizes (checked by the caller).
    dtype : numpy dtype or None
        Required dtype; the value is converted when it is safely castable.
    """
    arr = np.asarray(value)
    if dtype is not None and arr.dtype != np.dtype(dtype):
        if not np.can_cast(arr.dtype, dtype, casting="same_kind") and not (
            np.dtype(dtype) == np.bool_ and arr.dtype.kind in "iu"
        ):
            raise ValueError(f"{owner}.{name} must have dtype {np.dtype(dtype)}, got {arr.dtype}")
        arr = arr.astype(dtype)
    if arr.ndim != len(shape) or any(
        isinstance(s, int) and s != a for s, a in zip(shape, arr.shape)
    ):
        want = "(" + ", ".join("*" if not isinstance(s, int) else str(s) for s in shape) + ")"
        raise ValueError(f"{owner}.{name} must have shape {want}, got {arr.shape}")
    if copy_readonly and arr.flags.writeable:
        # copy so freezing never changes the caller's own array
        arr = arr.copy() if arr is value or arr.base is not None else arr
        arr.flags.writeable = False
    return arr


def _freeze(obj, name, value):
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class Frame:
    """One video frame.

    Attributes
    ----------
    index : int
        Zero-based frame number in the video.
    image : ndarray of shape (H, W, 3), uint8
        BGR image (OpenCV channel order).
    time : float
        Seconds since the start of the video.
    """

    index: int
    image: np.ndarray
    time: float = 0.0

    def __post_init__(self):
        _freeze(self, "image", check_array("Frame", "image", self.image, (None, None, 3), np.uint8))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.image.shape[:2]


@dataclass(frozen=True)
class Mask:
    """Foreground mask of one frame.

    Attributes
    ----------
    index : int
    mask : ndarray of shape (H, W), bool
        True on the person.
    """

    index: int
    mask: np.ndarray

    def __post_init__(self):
        _freeze(self, "mask", check_array("Mask", "mask", self.mask, (None, None), np.bool_))

    @property
    def empty(self) -> bool:
        """True when no pixel is foreground (no person in the frame)."""
        return not bool(self.mask.any())

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    def bbox(self) -> tuple[int, int, int, int] | None:
        """``(x0, y0, x1, y1)`` half-open bounding box of the foreground, or None if empty."""
        ys = np.flatnonzero(self.mask.any(axis=1))
        if ys.size == 0:
            return None
        xs = np.flatnonzero(self.mask.any(axis=0))
        return int(xs[0]), int(ys[0]), int(xs[-1]) + 1, int(ys[-1]) + 1


@dataclass(frozen=True)
class Flow:
    """Optical flow from frame ``index - 1`` to frame ``index``.

    Attributes
    ----------
    index : int
        Index of the later frame.
    field : ndarray of shape (H, W, 2), float32
        Defined on the pixel grid of the *later* frame: ``field[y, x] = (dx, dy)`` is the
        displacement in pixels (x right, y down) of the scene point seen at ``(x, y)`` in
        frame ``index`` since frame ``index - 1`` (it was at ``(x - dx, y - dy)``). This
        lets the flow be masked by the current silhouette. Estimators built on OpenCV's
        forward flow compute ``calcOpticalFlow(current, previous)`` and negate it.
    valid : ndarray of shape (H, W), bool, optional
        Where the flow was computed; None means everywhere.
    """

    index: int
    field: np.ndarray
    valid: np.ndarray | None = None

    def __post_init__(self):
        f = check_array("Flow", "field", self.field, (None, None, 2), np.float32)
        _freeze(self, "field", f)
        if self.valid is not None:
            v = check_array("Flow", "valid", self.valid, f.shape[:2], np.bool_)
            _freeze(self, "valid", v)


@dataclass(frozen=True)
class Boundary:
    """Outer boundary of a silhouette (section 2.1/2.3).

    Attributes
    ----------
    contour : ndarray of shape (K, 2), int32
        Boundary pixels ``(x, y)`` in order, clockwise on screen, starting at the topmost.
    chain : ndarray of shape (K,), uint8
        Freeman chain code (0 = +x, counting counter-clockwise on screen in steps of 45 deg,
        i.e. 2 = up); ``chain[i]`` is the step from ``contour[i]`` to ``contour[i+1]``.
    points : ndarray of shape (n, 2), float32
        ``n`` points evenly spaced along the boundary, the first at the topmost point,
        progressing clockwise on screen (image coordinates, pixels).
    """

    contour: np.ndarray
    chain: np.ndarray
    points: np.ndarray

    def __post_init__(self):
        c = check_array("Boundary", "contour", self.contour, (None, 2), np.int32)
        ch = check_array("Boundary", "chain", self.chain, (c.shape[0],), np.uint8)
        p = check_array("Boundary", "points", self.points, (None, 2), np.float32)
        if p.shape[0] < 3:
            raise ValueError(f"Boundary.points needs at least 3 points, got {p.shape[0]}")
        _freeze(self, "contour", c)
        _freeze(self, "chain", ch)
        _freeze(self, "points", p)


@dataclass(frozen=True)
class Observation:
    """Everything measured on one frame: the keys for retrieval.

    Attributes
    ----------
    index : int
    mask : Mask
    boundary : Boundary or None
        None when the mask is empty (frame marked missing).
    flow : Flow or None
        None on the first frame or when no flow was computed.
    descriptors : Mapping[str, ndarray]
        Feature name -> descriptor computed by that Feature plugin.
    """

    index: int
    mask: Mask
    boundary: Boundary | None = None
    flow: Flow | None = None
    descriptors: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        _freeze(self, "descriptors", MappingProxyType(dict(self.descriptors)))

    @property
    def missing(self) -> bool:
        """True when there is no person to look up in this frame."""
        return self.boundary is None


@dataclass(frozen=True)
class CandidatePool:
    """Candidate library poses of one frame, registered to the observed silhouette.

    Attributes
    ----------
    index : int
        Frame index.
    entries : ndarray of shape (K,), int64
        Library entry ids (``pose * n_views + view``).
    mirrored : ndarray of shape (K,), bool
        True for the mirror LOS-inverse of the entry's pose.
    registration : ndarray of shape (K, 3), float64
        ``(scale, tx, ty)``: library view coordinates ``q`` (units, y up) map to image pixels
        ``u = tx + scale * q_x``, ``v = ty - scale * q_y``.
    q_frame : ndarray of shape (K,), float64
        Symmetric chamfer distance of the registered candidate to the observed boundary
        (Q_frame of eq 12), in pixels.
    n_scored : int
        Library entries scored to make this pool (local vs global search cost).
    """

    index: int
    entries: np.ndarray
    mirrored: np.ndarray
    registration: np.ndarray
    q_frame: np.ndarray
    n_scored: int = 0

    def __post_init__(self):
        e = check_array("CandidatePool", "entries", self.entries, (None,), np.int64)
        k = e.shape[0]
        _freeze(self, "entries", e)
        _freeze(self, "mirrored", check_array("CandidatePool", "mirrored", self.mirrored, (k,), np.bool_))
        _freeze(self, "registration", check_array("CandidatePool", "registration", self.registration, (k, 3), np.float64))
        _freeze(self, "q_frame", check_array("CandidatePool", "q_frame", self.q_frame, (k,), np.float64))

    def __len__(self) -> int:
        return int(self.entries.shape[0])


@dataclass(frozen=True)
class PoseTrack:
    """A recovered 3D pose track (the content of the track file, docs/formats.md).

    Attributes
    ----------
    fps : float
    frame_index : ndarray of shape (F,), int64
        Video frame number of each row.
    valid : ndarray of shape (F,), bool
        False where the frame could not be tracked (no person, lost); its joints are NaN.
    joints_3d : ndarray of shape (F, 15, 3), float64
        HumanEva joints in cm, root (pelvis) relative, camera-aligned axes
        (x right, y up, z toward the camera).
    joints_2d : ndarray of shape (F, 15, 2), float64
        HumanEva joints in image pixels (the track's own 2D registration).
    facing_deg : ndarray of shape (F,), float64
        Pelvis facing relative to the camera (0 = facing the camera, 90 = facing image right).
    joint_names : tuple of str
        Always :data:`HUMANEVA_JOINTS`.
    diagnostics : Mapping[str, ndarray]
        Optional per-frame series (pool size, Q terms, ...), each of shape (F,).
    root_world : ndarray of shape (F, 3), float64, optional
        The pelvis on the ground frame (origin on the ground below the camera, x the
        camera's right, y up, z the horizontal toward the camera; cm), from
        :func:`~recogpose_core._trajectory.ground_track`; NaN where unknown.
    contacts : ndarray of shape (F, 2), bool, optional
        Left and right foot planted (:func:`~recogpose_core._contact.detect_contacts`).
    skeleton : Mapping, optional
        The skeleton ``joints_3d`` are on, when the output step set one (constant bone
        lengths; ``recogpose_core._proportions.BodySkeleton.to_json``: ``source``,
        ``stature_cm``, ``bone_lengths_cm``). None: the chained poses' own lengths.
    """

    fps: float
    frame_index: np.ndarray
    valid: np.ndarray
    joints_3d: np.ndarray
    joints_2d: np.ndarray
    facing_deg: np.ndarray
    joint_names: tuple[str, ...] = HUMANEVA_JOINTS
    diagnostics: Mapping[str, np.ndarray] = field(default_factory=dict)
    root_world: np.ndarray | None = None
    contacts: np.ndarray | None = None
    skeleton: Mapping | None = None

    def __post_init__(self):
        fi = check_array("PoseTrack", "frame_index", self.frame_index, (None,), np.int64)
        n = fi.shape[0]
        nj = len(HUMANEVA_JOINTS)
        if tuple(self.joint_names) != HUMANEVA_JOINTS:
            raise ValueError("PoseTrack.joint_names must be the 15 HumanEva joints in order")
        _freeze(self, "frame_index", fi)
        _freeze(self, "valid", check_array("PoseTrack", "valid", self.valid, (n,), np.bool_))
        _freeze(self, "joints_3d", check_array("PoseTrack", "joints_3d", self.joints_3d, (n, nj, 3), np.float64))
        _freeze(self, "joints_2d", check_array("PoseTrack", "joints_2d", self.joints_2d, (n, nj, 2), np.float64))
        _freeze(self, "facing_deg", check_array("PoseTrack", "facing_deg", self.facing_deg, (n,), np.float64))
        diags = {}
        for k, v in dict(self.diagnostics).items():
            diags[k] = check_array("PoseTrack", f"diagnostics[{k!r}]", v, (n,))
        _freeze(self, "diagnostics", MappingProxyType(diags))
        if self.root_world is not None:
            _freeze(self, "root_world", check_array("PoseTrack", "root_world", self.root_world, (n, 3), np.float64))
        if self.contacts is not None:
            _freeze(self, "contacts", check_array("PoseTrack", "contacts", self.contacts, (n, 2), np.bool_))
        if self.skeleton is not None:
            _freeze(self, "skeleton", MappingProxyType(dict(self.skeleton)))
        if self.fps <= 0:
            raise ValueError(f"PoseTrack.fps must be positive, got {self.fps}")

    def __len__(self) -> int:
        return int(self.frame_index.shape[0])


@dataclass(frozen=True)
class MotionClip:
    """Motion capture read from a file.

    Attributes
    ----------
    name : str
    fps : float
    joint_names : tuple of str
        The file's own joints (J of them).
    parents : tuple of int
        Parent index of each file joint (-1 for the root).
    positions : ndarray of shape (F, J, 3), float64
        World positions of the file's joints, centimetres, y up.
    rotations : ndarray of shape (F, J, 3, 3), float64
        Local rotation of each joint relative to its parent.
    canonical : ndarray of shape (F, 20, 3), float64
        World positions (cm, y up) of :data:`CANONICAL_JOINTS`, mapped by the reader.
    source : str
        Path or description of where it was read from.
    """

    name: str
    fps: float
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    positions: np.ndarray
    rotations: np.ndarray
    canonical: np.ndarray
    source: str = ""

    def __post_init__(self):
        j = len(self.joint_names)
        if len(self.parents) != j:
            raise ValueError(f"MotionClip.parents has {len(self.parents)} entries for {j} joints")
        p = check_array("MotionClip", "positions", self.positions, (None, j, 3), np.float64)
        f = p.shape[0]
        _freeze(self, "positions", p)
        _freeze(self, "rotations", check_array("MotionClip", "rotations", self.rotations, (f, j, 3, 3), np.float64))
        _freeze(self, "canonical", check_array("MotionClip", "canonical", self.canonical, (f, N_CANONICAL, 3), np.float64))
        if self.fps <= 0:
            raise ValueError(f"MotionClip.fps must be positive, got {self.fps}")

    def __len__(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class RenderedView:
    """One orthographic library view of a pose (section 2.2).

    Attributes
    ----------
    silhouette : ndarray of shape (S, S), bool
    part_id : ndarray of shape (S, S), int16
        Body part index per pixel (see ``BodyModel.part_names``), -1 on background.
    depth : ndarray of shape (S, S), float32
        Camera-frame z (units, toward the camera) of the visible surface; NaN on background.
    scale : float
        Pixels per unit of the projection.
    center : ndarray of shape (2,), float64
        Pixel of the pelvis (camera-frame origin).
    flow : ndarray of shape (S, S, 2), float32 or None
        Rendered flow from the previous pose to this one, pixels; 0 on background.
    """

    silhouette: np.ndarray
    part_id: np.ndarray
    depth: np.ndarray
    scale: float
    center: np.ndarray
    flow: np.ndarray | None = None

    def __post_init__(self):
        s = check_array("RenderedView", "silhouette", self.silhouette, (None, None), np.bool_)
        _freeze(self, "silhouette", s)
        _freeze(self, "part_id", check_array("RenderedView", "part_id", self.part_id, s.shape, np.int16))
        _freeze(self, "depth", check_array("RenderedView", "depth", self.depth, s.shape, np.float32))
        _freeze(self, "center", check_array("RenderedView", "center", self.center, (2,), np.float64))
        if self.flow is not None:
            _freeze(self, "flow", check_array("RenderedView", "flow", self.flow, s.shape + (2,), np.float32))
