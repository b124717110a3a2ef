"""The synthetic actor: a clothed person, deliberately *not* the library's body model.

The actor is a set of rigid parts (:data:`ACTOR_PART_NAMES`), each a closed, smoothly capped tube
built in its own part frame and carried by a rigid transform computed from the canonical
joints of the current frame (:func:`part_frames`). Because every vertex moves with exactly
that transform, the ground-truth optical flow (one rigid motion per part, eq 14 of the
paper applied to the actor) is exact for the rendered geometry.

The proportions differ from the library body model on purpose (section 3.3 of the paper
names the mismatch between the subject's and the library's body as a systematic error
source): baggy trousers that widen towards the hem, a boxy shirt torso, a larger head with
hair, chunky shoes. Every part carries vertex colours with a per-part base colour (shirt,
trousers, skin, hair, shoes), stripes or seams, and per-vertex noise.

Part frame convention: local ``+y`` runs along the segment from its first joint to its
second, local ``+x`` is the subject's left (for limbs: projected from the body's
left-right axis), ``+z = x cross y`` points forward. Lengths in centimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._skeleton import joint_index

__all__ = [
    "ACTOR_PART_NAMES",
    "Wardrobe",
    "PersonModel",
    "build_person",
    "part_frames",
]

ACTOR_PART_NAMES: tuple[str, ...] = (
    "pelvis", "torso", "head",
    "l_upper_arm", "l_forearm", "l_hand",
    "r_upper_arm", "r_forearm", "r_hand",
    "l_thigh", "l_shin", "l_foot",
    "r_thigh", "r_shin", "r_foot",
)
"""Actor parts, in part-id order (the ``part_id`` values of the ground truth)."""

# (first joint, second joint) defining each part's axis, and the joint pair defining the
# reference left-right direction of the part frame.
_AXES = {
    "pelvis": (("pelvis", "thorax"), ("r_hip", "l_hip")),
    "torso": (("pelvis", "neck"), ("r_shoulder", "l_shoulder")),
    "head": (("neck", "head"), ("r_shoulder", "l_shoulder")),
    "l_upper_arm": (("l_shoulder", "l_elbow"), ("r_shoulder", "l_shoulder")),
    "l_forearm": (("l_elbow", "l_wrist"), ("r_shoulder", "l_shoulder")),
    "l_hand": (("l_wrist", "l_hand"), ("r_shoulder", "l_shoulder")),
    "r_upper_arm": (("r_shoulder", "r_elbow"), ("r_shoulder", "l_shoulder")),
    "r_forearm": (("r_elbow", "r_wrist"), ("r_shoulder", "l_shoulder")),
    "r_hand": (("r_wrist", "r_hand"), ("r_shoulder", "l_shoulder")),
    "l_thigh": (("l_hip", "l_knee"), ("r_hip", "l_hip")),
    "l_shin": (("l_knee", "l_ankle"), ("r_hip", "l_hip")),
    "l_foot": (("l_ankle", "l_toe"), ("r_hip", "l_hip")),
    "r_thigh": (("r_hip", "r_knee"), ("r_hip", "l_hip")),
    "r_shin": (("r_knee", "r_ankle"), ("r_hip", "l_hip")),
    "r_foot": (("r_ankle", "r_toe"), ("r_hip", "l_hip")),
}

_AXIS_IDX = np.array([[joint_index(a), joint_index(b)] for (a, b), _ in (_AXES[p] for p in ACTOR_PART_NAMES)])
_REF_IDX = np.array([[joint_index(a), joint_index(b)] for _, (a, b) in (_AXES[p] for p in ACTOR_PART_NAMES)])


@dataclass(frozen=True)
class Wardrobe:
    """Colours of the actor (RGB in [0, 1]) and the shirt's stripe period (cm)."""

    shirt: tuple[float, float, float]
    stripe: tuple[float, float, float]
    trousers: tuple[float, float, float]
    skin: tuple[float, float, float]
    hair: tuple[float, float, float]
    shoes: tuple[float, float, float]
    stripe_period_cm: float = 9.0

    @staticmethod
    def random(rng: np.random.Generator) -> "Wardrobe":
        """A plausible outfit drawn from ``rng`` (saturated shirt, dark or blue trousers)."""
        shirts = [(0.75, 0.12, 0.10), (0.10, 0.45, 0.20), (0.85, 0.65, 0.10), (0.15, 0.30, 0.70),
                  (0.55, 0.15, 0.55), (0.90, 0.90, 0.88)]
        trousers = [(0.12, 0.18, 0.38), (0.20, 0.20, 0.22), (0.45, 0.38, 0.28), (0.10, 0.10, 0.12)]
        skins = [(0.87, 0.68, 0.55), (0.62, 0.45, 0.33), (0.40, 0.27, 0.19), (0.95, 0.80, 0.70)]
        i = int(rng.integers(len(shirts)))
        shirt = shirts[i]
        stripe = tuple(float(c) for c in np.clip(np.asarray(shirt) * 0.45 + 0.5 * (i % 2), 0, 1))
        return Wardrobe(
            shirt=shirt,
            stripe=stripe,
            trousers=trousers[int(rng.integers(len(trousers)))],
            skin=skins[int(rng.integers(len(skins)))],
            hair=(0.10, 0.07, 0.05) if rng.random() < 0.7 else (0.55, 0.40, 0.20),
            shoes=(0.92, 0.92, 0.90) if rng.random() < 0.5 else (0.15, 0.10, 0.08),
            stripe_period_cm=float(rng.uniform(7.0, 12.0)),
        )


@dataclass(frozen=True)
class PersonModel:
    """Rigid part meshes of the actor in their part frames.

    Attributes
    ----------
    vertices : tuple of ndarray (V_k, 3) float64
        Part-frame vertices of each part (cm).
    faces : tuple of ndarray (T_k, 3) int32
    colors : tuple of ndarray (V_k, 4) uint8
        RGBA vertex colours.
    """

    vertices: tuple[np.ndarray, ...]
    faces: tuple[np.ndarray, ...]
    colors: tuple[np.ndarray, ...]


def part_frames(canonical: np.ndarray) -> np.ndarray:
    """Rigid part-to-world transforms of the actor's parts from canonical joints.

    Parameters
    ----------
    canonical : ndarray of shape (..., 20, 3), float64
        Canonical joints (:data:`~recogpose_core.CANONICAL_JOINTS`), world cm.

    Returns
    -------
    ndarray of shape (..., 15, 4, 4), float64
        ``T[..., k]`` maps part-``k`` frame points to world points (origin at the part's first
        joint, ``+y`` along the segment, ``+x`` towards the subject's left).
    """
    j = np.asarray(canonical, dtype=np.float64)
    if j.shape[-2:] != (20, 3):
        raise ValueError(f"canonical joints must have shape (..., 20, 3), got {j.shape}")
    a, b = j[..., _AXIS_IDX[:, 0], :], j[..., _AXIS_IDX[:, 1], :]
    y = b - a
    y /= np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-9)
    ref = j[..., _REF_IDX[:, 1], :] - j[..., _REF_IDX[:, 0], :]
    x = ref - np.sum(ref * y, axis=-1, keepdims=True) * y
    nx = np.linalg.norm(x, axis=-1, keepdims=True)
    # a limb parallel to the left-right axis (arm raised sideways): fall back to world up
    up = np.broadcast_to(np.array([0.0, 1.0, 0.0]), x.shape)
    alt = np.cross(y, np.cross(up, y))
    x = np.where(nx > 1e-3 * np.linalg.norm(ref, axis=-1, keepdims=True), x, alt)
    x /= np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-9)
    z = np.cross(x, y)
    t = np.zeros(j.shape[:-2] + (len(ACTOR_PART_NAMES), 4, 4))
    t[..., :3, 0], t[..., :3, 1], t[..., :3, 2], t[..., :3, 3] = x, y, z, a
    t[..., 3, 3] = 1.0
    return t


def _tube(length, r0, r1, *, cap0, cap1, exponent=2.0, n_around=28, n_along=14, n_cap=6, y_offset=0.0):
    """Closed tube along local +y: superelliptic cross-section, linear taper, elliptic caps.

    ``r0``/``r1`` are ``(half-width x, half-depth z)`` at ``y = y_offset`` and
    ``y = y_offset + length``; caps of length ``cap0``/``cap1`` round off both ends.
    Returns vertices (V,3), faces (T,3) and the normalized along-coordinate (V,) in [0, 1].
    """
    r0, r1 = np.asarray(r0, float), np.asarray(r1, float)
    ang = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    c, s = np.cos(ang), np.sin(ang)
    e = 2.0 / exponent
    ux, uz = np.sign(c) * np.abs(c) ** e, np.sign(s) * np.abs(s) ** e
    th0 = np.linspace(-np.pi / 2, 0, n_cap, endpoint=False)[1:]
    th1 = np.linspace(0, np.pi / 2, n_cap, endpoint=False)[1:]
    ys = np.concatenate([cap0 * np.sin(th0), np.linspace(0, length, n_along), length + cap1 * np.sin(th1)])
    shrink = np.concatenate([np.cos(th0), np.ones(n_along), np.cos(th1)])
    w = np.clip(ys / max(length, 1e-9), 0, 1)[:, None]
    rad = (r0 * (1 - w) + r1 * w) * shrink[:, None]
    ring = np.stack([rad[:, :1] * ux, np.broadcast_to(ys[:, None], (ys.size, n_around)), rad[:, 1:] * uz], -1)
    verts = np.concatenate([[[0.0, -cap0, 0.0]], ring.reshape(-1, 3), [[0.0, length + cap1, 0.0]]])
    n_r = ys.size
    idx = 1 + np.arange(n_r * n_around).reshape(n_r, n_around)
    nxt = np.roll(idx, -1, axis=1)
    quads_a = np.stack([idx[:-1], idx[1:], nxt[1:]], -1).reshape(-1, 3)
    quads_b = np.stack([idx[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3)
    bottom = np.stack([np.zeros(n_around, int), idx[0], nxt[0]], -1)
    top_v = verts.shape[0] - 1
    top = np.stack([np.full(n_around, top_v), nxt[-1], idx[-1]], -1)
    # counter-clockwise seen from outside (outward normals): the angle runs from +x to +z
    faces = np.concatenate([bottom, quads_a, quads_b, top]).astype(np.int32)
    verts[:, 1] += y_offset
    along = np.clip((verts[:, 1] - y_offset) / max(length, 1e-9), 0, 1)
    return verts, faces, along


def build_person(canonical: np.ndarray, wardrobe: Wardrobe, *, rng: np.random.Generator) -> PersonModel:
    """Build the actor's part meshes for a clip.

    Parameters
    ----------
    canonical : ndarray of shape (F, 20, 3), float64
        The clip's canonical joints (world cm); segment lengths are their medians.
    wardrobe : Wardrobe
    rng : numpy.random.Generator
        Source of the vertex colour noise.

    Returns
    -------
    PersonModel
    """
    j = np.asarray(canonical, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (20, 3):
        raise ValueError(f"canonical joints must have shape (F, 20, 3), got {j.shape}")
    seg_len = np.median(np.linalg.norm(j[:, _AXIS_IDX[:, 1]] - j[:, _AXIS_IDX[:, 0]], axis=-1), axis=0)
    L = dict(zip(ACTOR_PART_NAMES, seg_len))
    sh_w = float(np.median(np.linalg.norm(j[:, joint_index("l_shoulder")] - j[:, joint_index("r_shoulder")], axis=-1)))
    hip_w = float(np.median(np.linalg.norm(j[:, joint_index("l_hip")] - j[:, joint_index("r_hip")], axis=-1)))

    # (length, r_start, r_end, cap0, cap1, exponent, y_offset, colour role)
    spec = {
        # baggy shorts-region of the trousers: wider than the hips
        "pelvis": (L["pelvis"] * 0.55, (hip_w * 0.5 + 9.0, 13.0), (hip_w * 0.5 + 7.0, 12.0), 9.0, 4.0, 2.6, -6.0, "trousers"),
        # boxy shirt torso: widest at the chest, loose at the waist
        "torso": (L["torso"] * 0.78, (hip_w * 0.5 + 8.0, 12.5), (sh_w * 0.5 + 4.0, 13.0), 3.0, 7.0, 3.0, L["torso"] * 0.12, "shirt"),
        # large head with hair (radius ~12.5 cm; the library head is smaller)
        "head": (max(L["head"] * 0.3, 4.0), (10.5, 11.5), (11.5, 12.5), 5.0, 10.0, 2.0, L["head"] * 0.3, "head"),
        "l_upper_arm": (L["l_upper_arm"], (7.5, 7.5), (5.8, 5.8), 5.5, 4.0, 2.0, 0.0, "sleeve"),
        "r_upper_arm": (L["r_upper_arm"], (7.5, 7.5), (5.8, 5.8), 5.5, 4.0, 2.0, 0.0, "sleeve"),
        "l_forearm": (L["l_forearm"], (4.6, 4.6), (3.4, 3.0), 3.5, 2.5, 2.0, 0.0, "skin"),
        "r_forearm": (L["r_forearm"], (4.6, 4.6), (3.4, 3.0), 3.5, 2.5, 2.0, 0.0, "skin"),
        "l_hand": (max(L["l_hand"], 3.0), (4.2, 1.8), (4.4, 1.6), 1.5, 3.5, 2.0, 0.0, "skin"),
        "r_hand": (max(L["r_hand"], 3.0), (4.2, 1.8), (4.4, 1.6), 1.5, 3.5, 2.0, 0.0, "skin"),
        # baggy trousers: wide thighs, widening again towards the hem
        "l_thigh": (L["l_thigh"], (10.5, 10.5), (8.8, 8.8), 6.0, 5.0, 2.0, 0.0, "trousers"),
        "r_thigh": (L["r_thigh"], (10.5, 10.5), (8.8, 8.8), 6.0, 5.0, 2.0, 0.0, "trousers"),
        "l_shin": (L["l_shin"] * 0.92, (8.6, 8.6), (9.6, 9.2), 5.0, 2.0, 2.0, 0.0, "trousers"),
        "r_shin": (L["r_shin"] * 0.92, (8.6, 8.6), (9.6, 9.2), 5.0, 2.0, 2.0, 0.0, "trousers"),
        # chunky shoes: from behind the heel to past the toes, flat-ish
        "l_foot": (L["l_foot"] + 4.0, (5.0, 6.0), (5.0, 4.0), 6.0, 4.0, 3.0, -2.0, "shoes"),
        "r_foot": (L["r_foot"] + 4.0, (5.0, 6.0), (5.0, 4.0), 6.0, 4.0, 3.0, -2.0, "shoes"),
    }
    w = wardrobe
    verts_all, faces_all, cols_all = [], [], []
    for name in ACTOR_PART_NAMES:
        length, ra, rb, c0, c1, ex, yo, role = spec[name]
        v, f, along = _tube(length, ra, rb, cap0=c0, cap1=c1, exponent=ex, y_offset=yo)
        if name.endswith("foot"):
            # for a foot pointing forward the part frame's +z (= x cross y, left x forward) points down:
            # lower the shoe so its sole sits below the ankle
            v[:, 2] += 2.0
        if role == "shirt":
            stripes = (np.sin(2 * np.pi * v[:, 1] / w.stripe_period_cm) > 0.35)[:, None]
            base = np.where(stripes, np.asarray(w.stripe), np.asarray(w.shirt))
        elif role == "sleeve":
            stripes = (np.sin(2 * np.pi * v[:, 1] / w.stripe_period_cm) > 0.35)[:, None]
            base = np.where(stripes & (along[:, None] < 0.75), np.asarray(w.stripe), np.asarray(w.shirt))
            base = np.where((along[:, None] >= 0.75) & (v[:, 1:2] > length * 0.75), np.asarray(w.skin), base)
        elif role == "trousers":
            # side seams and a slightly darker hem band
            ang = np.arctan2(v[:, 2], v[:, 0])
            seam = (np.abs(np.cos(ang)) > 0.96)[:, None]
            hem = (along > 0.93)[:, None] if name.endswith("shin") else np.zeros((v.shape[0], 1), bool)
            base = np.where(seam | hem, np.asarray(w.trousers) * 0.6, np.asarray(w.trousers))
        elif role == "head":
            # hair on top and at the back (local -z is backwards)
            hair = ((v[:, 1] > yo + length * 0.6) | ((v[:, 2] < -4.0) & (v[:, 1] > yo - 2.0)))[:, None]
            base = np.where(hair, np.asarray(w.hair), np.asarray(w.skin))
        elif role == "shoes":
            sole = (v[:, 2] > 5.5)[:, None]
            base = np.where(sole, np.asarray(w.shoes) * 0.5, np.asarray(w.shoes))
        else:
            base = np.broadcast_to(np.asarray(w.skin), v.shape)
        noise = rng.normal(0.0, 0.035, size=(v.shape[0], 1)) + rng.normal(0.0, 0.015, size=(v.shape[0], 3))
        rgb = np.clip(base + noise, 0.0, 1.0)
        rgba = np.concatenate([np.round(rgb * 255), np.full((v.shape[0], 1), 255.0)], axis=1).astype(np.uint8)
        verts_all.append(v)
        faces_all.append(f)
        cols_all.append(rgba)
    return PersonModel(tuple(verts_all), tuple(faces_all), tuple(cols_all))
