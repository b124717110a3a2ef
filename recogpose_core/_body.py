"""The rendered body model of the pose library (section 2.2) and its mass properties (eq 14).

Each body part is a rigid solid attached to one bone of the canonical skeleton (two
canonical joints, :attr:`BodyModel.part_joints`). Its shape is the **convex hull of two
ellipsoidal end caps** of possibly different sizes (section 2.2: "ellipsoidal endpoints,
possibly of different dimensions, and a smoothly interpolated center section"): the hull's
middle is the smooth surface of common tangent planes of the two caps, a truncated elliptic
cone blended tangentially into them (a capsule when the caps are equal spheres). This choice
makes the orthographic outline of a part exactly the convex hull of its two projected cap
ellipses, which is what lets the ``raster`` renderer draw the very same shapes as the
``pyrender`` mesh renderer.

Part frame (rigid transform part -> pose frame, :meth:`BodyModel.part_frames`): origin at the
proximal joint, local **+y along the bone** (towards the distal joint), local **x** the
part's *width* axis and **z** its *depth* axis. The torso parts take x from the hip axis
(abdomen) or the shoulder axis (chest), pointing to the subject's left, so z points forward.
Every other part takes its parent's frame, turns it to a fixed rest direction (down for
limbs hanging from the torso, along the parent bone for distal limb parts, forward for the
feet) and then applies the *minimal* rotation from that rest direction to the bone. The
frames are therefore continuous over time (no flips from cross products of nearly parallel
vectors) and have a twist that follows the parent part.

Dimensions are in body units (torso pelvis -> thorax = 40 units, the units of
``recogpose_core.normalize_pose``); masses are volumes (units^3) times ``density``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import pydantic

from ._errors import ConfigError, InputError
from ._skeleton import CANONICAL_JOINTS, joint_index
from ._stages import format_validation_error
from ._merge import deep_merge

__all__ = [
    "EndCap",
    "PartShape",
    "BodyModelParams",
    "BodyModel",
    "MassProperties",
    "PART_NAMES",
    "PART_JOINTS",
    "mesh_mass_properties",
    "neutral_pose",
]


class EndCap(pydantic.BaseModel):
    """One ellipsoidal end cap of a part (units, in the part frame).

    The cap is the ellipsoid centred on the bone at ``at * L`` (``L`` the bone length) with
    semi-axes ``width`` (part x), ``length`` (part y, along the bone) and ``depth`` (part z).
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    width: float = pydantic.Field(gt=0, le=200, description="semi-axis along the part's width axis (x), units")
    depth: float = pydantic.Field(gt=0, le=200, description="semi-axis along the part's depth axis (z), units")
    length: float = pydantic.Field(gt=0, le=200, description="semi-axis along the bone (y), units")
    at: float = pydantic.Field(
        ge=-1.0, le=2.0,
        description="centre on the bone as a fraction of the bone length (0 proximal joint, 1 distal joint)",
    )


class PartShape(pydantic.BaseModel):
    """Shape of one body part: the convex hull of a proximal and a distal end cap."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)

    proximal: EndCap
    distal: EndCap


def _cap(width, depth, length, at):
    return {"width": width, "depth": depth, "length": length, "at": at}


# A realistic average adult in body units. The units are those of the pose normalization
# (recogpose_core._pose: torso pelvis->thorax = 40 units; for the bundled CMU skeleton
# CM_PER_UNIT ~ 0.58 cm, the thorax joint at mid-chest, the hips 17.5 units below the pelvis
# joint, the head joint at the top of the head). Sizes were set from adult anthropometry in
# cm at ~0.58 cm per unit. Left and right parts share one shape.
_DEFAULT_SHAPES: dict[str, dict[str, dict[str, float]]] = {
    "head": {"proximal": _cap(9.5, 11.0, 7.8, 0.15), "distal": _cap(14.0, 16.5, 14.0, 0.55)},
    "neck": {"proximal": _cap(10.5, 10.5, 6.0, 0.0), "distal": _cap(9.5, 10.0, 6.0, 1.0)},
    "chest": {"proximal": _cap(24.0, 17.0, 10.0, 0.50), "distal": _cap(28.5, 19.0, 14.6, 0.95)},
    "abdomen": {"proximal": _cap(29.3, 19.0, 15.5, -0.30), "distal": _cap(24.0, 17.0, 10.0, 0.45)},
    "upper_arm": {"proximal": _cap(8.6, 8.6, 8.6, 0.0), "distal": _cap(6.2, 6.2, 6.2, 1.0)},
    "forearm": {"proximal": _cap(6.8, 6.8, 6.8, 0.0), "distal": _cap(4.8, 3.6, 3.8, 1.0)},
    "hand": {"proximal": _cap(5.5, 2.8, 3.5, 0.0), "distal": _cap(6.5, 2.4, 14.0, 1.0)},
    "thigh": {"proximal": _cap(14.6, 14.6, 14.6, 0.0), "distal": _cap(8.6, 8.6, 8.6, 1.0)},
    "shin": {"proximal": _cap(8.6, 9.3, 8.6, 0.0), "distal": _cap(5.7, 5.7, 5.7, 1.0)},
    "foot": {"proximal": _cap(5.5, 8.0, 7.5, -0.15), "distal": _cap(6.2, 3.2, 5.5, 1.0)},
}

PART_NAMES: tuple[str, ...] = (
    "head", "neck", "chest", "abdomen",
    "l_upper_arm", "l_forearm", "l_hand",
    "r_upper_arm", "r_forearm", "r_hand",
    "l_thigh", "l_shin", "l_foot",
    "r_thigh", "r_shin", "r_foot",
)
"""Body part names, in part-index order (the values of ``RenderedView.part_id``)."""

_PART_BONES = {
    "head": ("neck", "head"), "neck": ("thorax", "neck"),
    "chest": ("pelvis", "thorax"), "abdomen": ("pelvis", "thorax"),
    "l_upper_arm": ("l_shoulder", "l_elbow"), "l_forearm": ("l_elbow", "l_wrist"),
    "l_hand": ("l_wrist", "l_hand"),
    "r_upper_arm": ("r_shoulder", "r_elbow"), "r_forearm": ("r_elbow", "r_wrist"),
    "r_hand": ("r_wrist", "r_hand"),
    "l_thigh": ("l_hip", "l_knee"), "l_shin": ("l_knee", "l_ankle"), "l_foot": ("l_ankle", "l_toe"),
    "r_thigh": ("r_hip", "r_knee"), "r_shin": ("r_knee", "r_ankle"), "r_foot": ("r_ankle", "r_toe"),
}

PART_JOINTS: tuple[tuple[int, int], ...] = tuple(
    (joint_index(_PART_BONES[p][0]), joint_index(_PART_BONES[p][1])) for p in PART_NAMES
)
"""(proximal, distal) canonical joint index of each part's bone."""


def _shape_key(part: str) -> str:
    return part[2:] if part[:2] in ("l_", "r_") else part


# How each part's frame is derived (see the module docstring): parent part (or None for the
# torso parts, which use a lateral joint axis) and the rest rotation A (columns = rest local
# axes expressed in the parent frame).
_ROT_Z180 = np.diag([-1.0, -1.0, 1.0])          # hang down from the torso, keep z forward
# feet: local x = parent x (lateral), local y = parent z (forward), local z = -parent y (up the shin)
_FOOT_REST = np.array([[1.0, 0.0, 0.0],
                       [0.0, 0.0, -1.0],
                       [0.0, 1.0, 0.0]])
_FRAME_RULES: dict[str, tuple[str | None, Any]] = {
    "abdomen": (None, ("l_hip", "r_hip")),
    "chest": (None, ("l_shoulder", "r_shoulder")),
    "neck": ("chest", np.eye(3)),
    "head": ("neck", np.eye(3)),
    "l_upper_arm": ("chest", _ROT_Z180), "r_upper_arm": ("chest", _ROT_Z180),
    "l_forearm": ("l_upper_arm", np.eye(3)), "r_forearm": ("r_upper_arm", np.eye(3)),
    "l_hand": ("l_forearm", np.eye(3)), "r_hand": ("r_forearm", np.eye(3)),
    "l_thigh": ("abdomen", _ROT_Z180), "r_thigh": ("abdomen", _ROT_Z180),
    "l_shin": ("l_thigh", np.eye(3)), "r_shin": ("r_thigh", np.eye(3)),
    "l_foot": ("l_shin", _FOOT_REST), "r_foot": ("r_shin", _FOOT_REST),
}
_FRAME_ORDER = (
    "abdomen", "chest", "neck", "head",
    "l_upper_arm", "l_forearm", "l_hand", "r_upper_arm", "r_forearm", "r_hand",
    "l_thigh", "l_shin", "l_foot", "r_thigh", "r_shin", "r_foot",
)


class BodyModelParams(pydantic.BaseModel):
    """Dimensions of the body model (units of ``normalize_pose``; torso pelvis -> thorax = 40).

    Each shape field may be given partially (``{"thigh": {"proximal": {"width": 7.0}}}``);
    the rest keeps the default average-adult value. Left and right parts share a shape.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    head: PartShape = pydantic.Field(description="neck -> top of head; jaw and cranium caps")
    neck: PartShape = pydantic.Field(description="thorax -> neck")
    chest: PartShape = pydantic.Field(description="upper half of the torso bone (pelvis -> thorax)")
    abdomen: PartShape = pydantic.Field(description="lower half of the torso bone, hips")
    upper_arm: PartShape = pydantic.Field(description="shoulder -> elbow")
    forearm: PartShape = pydantic.Field(description="elbow -> wrist")
    hand: PartShape = pydantic.Field(description="wrist -> hand")
    thigh: PartShape = pydantic.Field(description="hip -> knee")
    shin: PartShape = pydantic.Field(description="knee -> ankle")
    foot: PartShape = pydantic.Field(description="ankle -> toe; the proximal cap is the heel")
    density: float = pydantic.Field(1.0, gt=0, le=1e6, description="uniform density; mass = density * volume (units^3)")
    mesh_segments: int = pydantic.Field(
        24, ge=8, le=256, description="cap tessellation: points around each cap ellipse (meshes, pyrender)"
    )

    @pydantic.model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for key, default in _DEFAULT_SHAPES.items():
            given = data.get(key)
            if given is None:
                data[key] = default
            elif isinstance(given, dict):  # partial override; a PartShape passes as is
                data[key] = deep_merge(default, given)
        return data


@dataclass(frozen=True)
class MassProperties:
    """Mass properties of the body parts at uniform density (eq 14).

    Attributes
    ----------
    masses : ndarray of shape (n_parts,), float64
        ``density * volume`` (units^3).
    centres : ndarray of shape (n_parts, 3), float64
        Centre of mass of each part in its part frame (units).
    inertias : ndarray of shape (n_parts, 3, 3), float64
        Inertia tensor about the centre of mass, in the part frame (mass * units^2).
    """

    masses: np.ndarray
    centres: np.ndarray
    inertias: np.ndarray


def mesh_mass_properties(vertices, faces, *, density=1.0):
    """Mass, centre of mass and inertia tensor of a closed, outward-oriented triangle mesh.

    Exact for the polyhedron (divergence theorem, as a sum of signed tetrahedra from the
    origin).

    Parameters
    ----------
    vertices : ndarray of shape (V, 3)
    faces : ndarray of shape (T, 3), int
        Counter-clockwise seen from outside.
    density : float

    Returns
    -------
    mass : float
    centre : ndarray of shape (3,)
    inertia : ndarray of shape (3, 3)
        About ``centre``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3) and faces (T, 3), got {v.shape} and {f.shape}")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed tetra volume
    vol = det.sum() / 6.0
    if not vol > 0:
        raise ValueError("mesh has non-positive volume; faces must be closed and outward oriented")
    s = a + b + c
    centre = (det[:, None] * s).sum(0) / (24.0 * vol)
    # second moment  int x x^T dV over each tetra (0, a, b, c)
    outer = (np.einsum("ti,tj->tij", a, a) + np.einsum("ti,tj->tij", b, b)
             + np.einsum("ti,tj->tij", c, c) + np.einsum("ti,tj->tij", s, s))
    second = (det[:, None, None] * outer).sum(0) / 120.0
    mass = density * vol
    second = density * second - mass * np.outer(centre, centre)
    inertia = np.trace(second) * np.eye(3) - second
    return float(mass), centre, inertia


def _unit_sphere(n_around: int) -> np.ndarray:
    """Points on the unit sphere: ``n_around`` longitudes x ``n_around // 2 - 1`` latitudes + poles."""
    n_lat = max(n_around // 2, 3)
    lat = np.pi * np.arange(1, n_lat) / n_lat
    lon = 2.0 * np.pi * np.arange(n_around) / n_around
    st, ct = np.sin(lat)[:, None], np.cos(lat)[:, None]
    # y is the polar axis (the bone), so the caps' rings lie across the bone
    pts = np.stack([st * np.cos(lon), np.broadcast_to(ct, (lat.size, lon.size)), st * np.sin(lon)], -1)
    return np.concatenate([pts.reshape(-1, 3), [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]])


def _hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed, outward-oriented triangulated convex hull of ``points``."""
    from scipy.spatial import ConvexHull  # imported here: scipy.spatial is slow to import

    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    remap = np.full(points.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    verts = points[used]
    faces = remap[hull.simplices]
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces.astype(np.int32)


def _cross(a, b):
    """Cross product over the last axis (cheaper than np.cross for small arrays)."""
    return np.stack([
        a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
        a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
        a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
    ], -1)


def _normalize(v, fallback):
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    ok = n > 1e-9
    return np.where(ok, v / np.where(ok, n, 1.0), fallback)


def _min_rotation(a, b, perp):
    """Minimal rotation taking unit ``a`` to unit ``b``; ``perp`` is a unit vector
    perpendicular to ``a`` used for the half turn when ``b = -a``. Shapes (..., 3).

    Rodrigues' formula in the form ``R = c I + [v]_x + v v^T / (1 + c)`` with
    ``v = a x b``, ``c = a . b``.
    """
    v = _cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    ok = 1.0 + c > 1e-9
    inv = 1.0 / np.where(ok, 1.0 + c, 1.0)
    r = v[..., :, None] * v[..., None, :] * inv[..., None, None]
    r = r + c[..., None, None] * np.eye(3)
    r[..., 0, 1] -= v[..., 2]
    r[..., 0, 2] += v[..., 1]
    r[..., 1, 0] += v[..., 2]
    r[..., 1, 2] -= v[..., 0]
    r[..., 2, 0] -= v[..., 1]
    r[..., 2, 1] += v[..., 0]
    half = 2.0 * perp[..., :, None] * perp[..., None, :] - np.eye(3)
    return np.where(ok[..., None, None], r, half)


def _frame_levels():
    """Parts grouped by depth in the frame tree, so each level is computed at once."""
    levels, done = [], set()
    while len(done) < len(_FRAME_RULES):
        level = [n for n in _FRAME_ORDER if n not in done and (_FRAME_RULES[n][0] is None or _FRAME_RULES[n][0] in done)]
        if not level:  # pragma: no cover - a cycle in _FRAME_RULES
            raise RuntimeError("cyclic part frame rules")
        levels.append(level)
        done.update(level)
    out = []
    for level in levels:
        k = np.array([PART_NAMES.index(n) for n in level])
        if _FRAME_RULES[level[0]][0] is None:
            lat = np.array([[joint_index(_FRAME_RULES[n][1][0]), joint_index(_FRAME_RULES[n][1][1])] for n in level])
            out.append((k, None, lat))
        else:
            parent = np.array([PART_NAMES.index(_FRAME_RULES[n][0]) for n in level])
            rest = np.stack([_FRAME_RULES[n][1] for n in level])
            out.append((k, parent, rest))
    return tuple(out)


_LEVELS = _frame_levels()


class BodyModel:
    """The articulated body model: part shapes, frames, meshes and mass properties.

    Parameters
    ----------
    params : BodyModelParams or mapping, optional
        Dimensions (units). Defaults to the average adult.
    reference_pose : ndarray of shape (20, 3), optional
        Pose whose bone lengths define :attr:`masses`, :attr:`inertias` and
        :attr:`centres_of_mass` (parts scale with their bone). Defaults to a neutral
        standing pose with the model's reference bone lengths; pass a normalized library pose
        to use the library's standard lengths.

    Attributes
    ----------
    part_names : tuple of str
        :data:`PART_NAMES` (16 parts).
    part_joints : tuple of (int, int)
        (proximal, distal) canonical joint indices of each part's bone.
    cap_semi_axes : ndarray of shape (n_parts, 2, 3), float64, read-only
        Semi-axes (width x, length y, depth z) of the proximal and distal cap of each part.
    cap_at : ndarray of shape (n_parts, 2), float64, read-only
        Cap centres on the bone, as fractions of the bone length.
    """

    part_names: tuple[str, ...] = PART_NAMES
    part_joints: tuple[tuple[int, int], ...] = PART_JOINTS

    def __init__(self, params: BodyModelParams | dict | None = None, *, reference_pose=None):
        if params is None:
            params = BodyModelParams()
        elif not isinstance(params, BodyModelParams):
            try:
                params = BodyModelParams(**dict(params))
            except pydantic.ValidationError as exc:
                raise ConfigError(format_validation_error("body model", exc, BodyModelParams)) from None
        self.params = params
        shapes = [getattr(params, _shape_key(p)) for p in PART_NAMES]
        # (n_parts, 2 caps, 3): semi-axes (x width, y length, z depth) and position fraction
        self.cap_semi_axes = np.array(
            [[[s.proximal.width, s.proximal.length, s.proximal.depth],
              [s.distal.width, s.distal.length, s.distal.depth]] for s in shapes], dtype=np.float64)
        self.cap_at = np.array([[s.proximal.at, s.distal.at] for s in shapes], dtype=np.float64)
        self.cap_semi_axes.flags.writeable = False
        self.cap_at.flags.writeable = False
        self._proximal = np.array([j[0] for j in PART_JOINTS])
        self._distal = np.array([j[1] for j in PART_JOINTS])
        self._reference_pose = None if reference_pose is None else self._check_poses(reference_pose, single=True)
        self._local_mesh = functools.lru_cache(maxsize=512)(self._local_mesh_uncached)

    # ------------------------------------------------------------------ geometry
    @property
    def n_parts(self) -> int:
        return len(PART_NAMES)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_local_mesh", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._local_mesh = functools.lru_cache(maxsize=512)(self._local_mesh_uncached)

    @staticmethod
    def _check_poses(poses, *, single=False) -> np.ndarray:
        p = np.asarray(poses, dtype=np.float64)
        n = len(CANONICAL_JOINTS)
        if p.shape[-2:] != (n, 3) or (single and p.ndim != 2):
            want = f"({n}, 3)" if single else f"(..., {n}, 3)"
            raise InputError(f"pose must have shape {want} (canonical joints, units), got {p.shape}")
        if not np.isfinite(p).all():
            raise InputError("pose contains NaN or infinite coordinates; fill or drop those frames first")
        return p

    def bone_lengths(self, poses) -> np.ndarray:
        """Length of each part's bone.

        Parameters
        ----------
        poses : ndarray of shape (..., 20, 3)

        Returns
        -------
        ndarray of shape (..., n_parts), float64
        """
        p = self._check_poses(poses)
        return np.linalg.norm(p[..., self._distal, :] - p[..., self._proximal, :], axis=-1)

    def part_frames(self, poses) -> np.ndarray:
        """Rigid transform of each part: part frame -> the poses' frame.

        Parameters
        ----------
        poses : ndarray of shape (..., 20, 3)
            Canonical joints (units), in any right-handed y-up frame (body or camera).

        Returns
        -------
        ndarray of shape (..., n_parts, 4, 4), float64
            ``T[..., k] @ (x, y, z, 1)`` maps part-local coordinates to the pose frame.
            Origin at the proximal joint, y along the bone, x width, z depth (module
            docstring); continuous over smooth motion.
        """
        p = self._check_poses(poses)
        lead = p.shape[:-2]
        n = len(PART_NAMES)
        rot = np.zeros(lead + (n, 3, 3))
        for k, parent, rule in _LEVELS:
            bone = p[..., self._distal[k], :] - p[..., self._proximal[k], :]
            if parent is None:  # torso parts: y along the bone, x from a lateral joint axis
                ey = np.broadcast_to(np.array([0.0, 1.0, 0.0]), bone.shape)
                ex = np.broadcast_to(np.array([1.0, 0.0, 0.0]), bone.shape)
                y = _normalize(bone, ey)
                lat = p[..., rule[:, 0], :] - p[..., rule[:, 1], :]
                lat = lat - np.einsum("...i,...i->...", lat, y)[..., None] * y
                x = _normalize(lat, _normalize(ex - y[..., :1] * y, ey))
                rot[..., k, :, :] = np.stack([x, y, _cross(x, y)], -1)
            else:  # parent frame turned to the rest direction, then minimally to the bone
                q = rot[..., parent, :, :] @ rule
                rest = q[..., :, 1]
                d = _normalize(bone, rest)
                rot[..., k, :, :] = _min_rotation(rest, d, q[..., :, 0]) @ q
        out = np.zeros(lead + (n, 4, 4))
        out[..., :3, :3] = rot
        out[..., :3, 3] = p[..., self._proximal, :]
        out[..., 3, 3] = 1.0
        return out

    def caps_from_frames(self, frames, lengths):
        """End-cap ellipsoids of every part, from part frames and bone lengths.

        Parameters
        ----------
        frames : ndarray of shape (..., n_parts, 4, 4)
            Part frames in any frame (e.g. the camera frame of a view; :meth:`part_frames`).
        lengths : ndarray of shape (..., n_parts)
            :meth:`bone_lengths` of the poses.

        Returns
        -------
        centres : ndarray of shape (..., n_parts, 2, 3)
            Cap centres (proximal, distal).
        axes : ndarray of shape (..., n_parts, 2, 3, 3)
            Semi-axis matrix ``R diag(width, length, depth)``: the cap is
            ``{c + axes @ u : |u| <= 1}``.
        """
        frames = np.asarray(frames, dtype=np.float64)
        lengths = np.asarray(lengths, dtype=np.float64)
        rot = frames[..., :3, :3]
        centres = frames[..., None, :3, 3] + (self.cap_at * lengths[..., None])[..., None] * rot[..., None, :, 1]
        axes = rot[..., None, :, :] * self.cap_semi_axes[..., None, :]
        return centres, axes

    def _local_mesh_uncached(self, part: int, length_key: float, segments: int):
        sphere = _unit_sphere(segments)
        pts = []
        for cap in range(2):
            centre = np.array([0.0, self.cap_at[part, cap] * length_key, 0.0])
            pts.append(sphere * self.cap_semi_axes[part, cap] + centre)
        verts, faces = _hull_mesh(np.concatenate(pts))
        verts.flags.writeable = False
        faces.flags.writeable = False
        return verts, faces

    def local_mesh(self, part: int, length: float, *, segments: int | None = None):
        """Watertight mesh of one part in its own part frame.

        Parameters
        ----------
        part : int
            Part index.
        length : float
            Bone length (units).
        segments : int, optional
            Tessellation (default ``params.mesh_segments``).

        Returns
        -------
        vertices : ndarray of shape (V, 3), float64 (read-only, cached)
        faces : ndarray of shape (T, 3), int32, outward (counter-clockwise) orientation
        """
        seg = self.params.mesh_segments if segments is None else int(segments)
        return self._local_mesh(int(part), round(float(length), 6), seg)

    def meshes(self, pose) -> list[tuple[np.ndarray, np.ndarray]]:
        """Watertight triangle mesh of every part, placed in the pose's frame.

        Parameters
        ----------
        pose : ndarray of shape (20, 3)

        Returns
        -------
        list of (vertices (V, 3) float64, faces (T, 3) int32), one per part
        """
        p = self._check_poses(pose, single=True)
        frames = self.part_frames(p)
        lengths = self.bone_lengths(p)
        out = []
        for k in range(self.n_parts):
            v, f = self.local_mesh(k, lengths[k])
            out.append((v @ frames[k, :3, :3].T + frames[k, :3, 3], f.copy()))
        return out

    # ------------------------------------------------------------------ mass properties
    def mass_properties(self, pose=None, *, segments: int = 96) -> MassProperties:
        """Mass, centre of mass and inertia of each part at uniform density (eq 14).

        Computed exactly on a fine mesh of the part (``segments`` points around each cap;
        the default 96 keeps the discretization error below 0.1%).

        Parameters
        ----------
        pose : ndarray of shape (20, 3), optional
            Pose giving the bone lengths; default the reference pose.
        segments : int

        Returns
        -------
        MassProperties
        """
        if pose is None:
            lengths = self._reference_lengths()
        else:
            lengths = self.bone_lengths(self._check_poses(pose, single=True))
        return self._mass_properties(tuple(np.round(lengths, 6)), int(segments))

    @functools.lru_cache(maxsize=8)
    def _mass_properties(self, lengths: tuple, segments: int) -> MassProperties:
        n = self.n_parts
        masses, centres, inertias = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
        for k in range(n):
            v, f = self._local_mesh_uncached(k, lengths[k], segments)
            masses[k], centres[k], inertias[k] = mesh_mass_properties(v, f, density=self.params.density)
        for a in (masses, centres, inertias):
            a.flags.writeable = False
        return MassProperties(masses=masses, centres=centres, inertias=inertias)

    def _reference_lengths(self) -> np.ndarray:
        pose = self._reference_pose if self._reference_pose is not None else neutral_pose()
        return self.bone_lengths(pose)

    @property
    def masses(self) -> np.ndarray:
        """(n_parts,) float64: part masses at the reference pose's bone lengths."""
        return self.mass_properties().masses

    @property
    def inertias(self) -> np.ndarray:
        """(n_parts, 3, 3) float64: inertia about each part's centre of mass, part frame."""
        return self.mass_properties().inertias

    @property
    def centres_of_mass(self) -> np.ndarray:
        """(n_parts, 3) float64: centre of mass of each part in its part frame."""
        return self.mass_properties().centres

    def __repr__(self) -> str:
        return f"BodyModel({self.n_parts} parts)"


def neutral_pose() -> np.ndarray:
    """A neutral standing pose at the standard bone lengths, in the body frame (units).

    The standard skeleton (``recogpose_core._pose.STANDARD_REST_POSE``, a T-pose) with the
    arms hanging down beside the body, the legs straight down and the feet forward. Its bone lengths define the default mass properties.

    Returns
    -------
    ndarray of shape (20, 3), float64
    """
    from ._pose import STANDARD_BONE_LENGTHS, STANDARD_REST_POSE

    pose = np.array(STANDARD_REST_POSE, dtype=np.float64)
    chains = (
        (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand")),
        (("hip", "knee"), ("knee", "ankle")),
    )
    for side, sign in (("l_", 1.0), ("r_", -1.0)):
        for chain, lean in zip(chains, (0.08, 0.02)):
            down = np.array([lean * sign, -1.0, 0.0]) / np.hypot(lean, 1.0)
            for parent, joint in chain:
                j = joint_index(side + joint)
                pose[j] = pose[joint_index(side + parent)] + STANDARD_BONE_LENGTHS[j] * down
        toe, ankle = joint_index(side + "toe"), joint_index(side + "ankle")
        forward = np.array([0.0, -0.18, 1.0]) / np.hypot(0.18, 1.0)
        pose[toe] = pose[ankle] + STANDARD_BONE_LENGTHS[toe] * forward
    return pose
