"""Refiner ``silhouette_fit``: the chained pose's limbs fitted to the observed silhouette.

Not in the paper. The chain picks a library pose per frame; its limbs are the library's, so
the observed silhouette often has a foot, hand or head a few pixels beyond (or short of)
where the chosen pose puts it. This refiner moves the limb joints (elbows, wrists, knees,
ankles, head) in the image plane, a few Gauss-Newton steps of a small least-squares problem
around the chosen pose:

    E(D) = 1/(N_b s_b^2) sum_i w_i r_i(D)^2          boundary points on the body outline
         + 1/(N_a s_b^2) sum_k a_k(D)^2              limb axes inside the silhouette
         + |D|^2 / s_p^2                             stay near the library pose
         + |D - D_prev|^2 / s_t^2                    temporally smooth corrections

over ``D``, the 2D displacements of the nine limb joints, in units of the silhouette height
``h`` (so every term is independent of image scale). The body outline is the library's body
model (:mod:`recogpose_core._body`) as tapered capsules, one per part, drawn through the
pose's joints under the row's own 2D registration (``joints_2d = (u0, v0) + k (x, -y)``):

* ``r_i``: signed distance of observed boundary point i to the nearest capsule surface (a
  boundary point inside the model pulls the outline in, one outside pushes it out: the
  symmetric chamfer of Q_frame, eq 12, seen from the observation); ``w_i`` a Huber weight
  (``huber``, fraction of ``h``) so a shadow or a segmentation error does not drag a limb;
* ``a_k``: the observed silhouette's signed distance (positive outside) at samples of each
  limb's bone, where positive (a bone out of the silhouette is pulled into it);
* ``D_prev``: the previous frame's correction (when it was refined and is the preceding
  frame), the prior of a correction that changes smoothly, as momentum does for the chain;
  ``s_t`` is per library frame and grows with the library-to-video frame spacing.

With ``turn_sigma_deg`` a fifth term holds each limb bone's image direction (upper arms, forearms,
thighs, shins; ``turn_bones``): ``sum_b (n_b . (D_child - D_parent) h / |b|)^2 / s_r^2``, the bone's
turn away from the chosen pose's (linearized; ``n_b`` its normal, ``|b|`` its image length), so a
short forearm does not swing as far as the displacement prior alone lets it (``s_p`` is the same
for every joint, a turn of about 27 degrees at unit cost for a forearm).

Hands and toes move with their wrists and ankles. ``joints_2d`` are the fitted image
positions. In 3D (``lift``), by default each moved bone turns in the image plane to its
fitted 2D direction, keeping its image-plane length and its depth step (``"direction"``: the
library's proportions; the fitted 2D lengths also carry the clothing and the registration's
scale, which are not the skeleton's); or a joint moves by ``D / k`` in ``x, y`` with its depth
kept (``"shift"``) or set so the bone keeps its 3D length (``"bone_length"``). The pelvis,
thorax, shoulders and hips are not moved: the chain's registration fits the trunk already,
but not its lean where the library has none like the person's (a runner's forward lean). With
``trunk`` the thorax is a variable too, constrained to turn about the pelvis (one direction,
across the pelvis -> thorax bone, with its own prior ``trunk_sigma``); the neck and shoulders
move with it in the fit and turn with its bone in 3D.

Per frame the refiner keeps the silhouette as a bit-packed mask at about ``grid_rows`` rows
(a few hundred bytes) and the boundary points (``n_points`` of the library), so the offline
pipeline's memory stays bounded on long videos; the refinement runs row by row in frame
order, so the streamed (``--jsonl``/``--lag``) and offline tracks are the same.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import CANONICAL_JOINTS, HUMANEVA_INDEX, CANONICAL_PARENTS, Observation, PoseTrack, Refiner, StageParams
from recogpose_core.body import PART_JOINTS, PART_NAMES, BodyModelParams
from recogpose_plugins.chaining import leg_swap

__all__ = ["SilhouetteFit", "SilhouetteFitParams", "SilhouetteSample", "SilhouetteFitState", "LimbFit", "fit_limbs", "sample_silhouette"]

#: the joints moved (canonical names); hands and toes follow their wrists and ankles
MOVED = ("head", "l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "r_knee", "r_ankle")
_FOLLOW = {"l_hand": "l_wrist", "r_hand": "r_wrist", "l_toe": "l_ankle", "r_toe": "r_ankle"}
#: with ``trunk``: the thorax moves too, and the neck and shoulders turn with its bone
TRUNK_MOVED = MOVED + ("thorax",)
_TRUNK_FOLLOW = {**_FOLLOW, "neck": "thorax", "l_shoulder": "thorax", "r_shoulder": "thorax"}
_AXIS_T = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
_PA = np.array([a for a, _ in PART_JOINTS], np.int64)
_PB = np.array([b for _, b in PART_JOINTS], np.int64)


@dataclass(frozen=True)
class _Tables:
    """Which joints the fit moves and how every body part's ends move with its variables."""

    moved: tuple          # canonical names of the moved joints, the variables' order
    follow: dict          # follower joint -> the moved joint it is carried by
    var: np.ndarray       # (20,) variable moving each joint, -1: fixed
    n_var: int            # V + 1: the moved joints and the translation of the whole pose
    ends: np.ndarray      # (P, 2, V + 1) one-hot of the variable moving each part's proximal / distal end
    limb: np.ndarray      # (P,) bool, parts the variables move
    limb_parts: np.ndarray  # indices of those parts
    axis_coef: np.ndarray   # (L * T, V + 1) how each axis sample (part, position along its bone) moves
    order: tuple          # the moved and carried joints, proximal first


def _make_tables(moved: tuple, follow: dict) -> _Tables:
    var = np.full(len(CANONICAL_JOINTS), -1, np.int64)
    for i, n in enumerate(moved):
        var[CANONICAL_JOINTS.index(n)] = i
    for n, p in follow.items():
        var[CANONICAL_JOINTS.index(n)] = var[CANONICAL_JOINTS.index(p)]
    limb = (var[_PA] >= 0) | (var[_PB] >= 0)
    nv = len(moved) + 1
    ends = np.zeros((len(PART_JOINTS), 2, nv))
    ends[:, :, -1] = 1.0
    for p, (a, b) in enumerate(PART_JOINTS):
        for e, j in enumerate((a, b)):
            if var[j] >= 0:
                ends[p, e, var[j]] = 1.0
    parts = np.flatnonzero(limb)
    coef = ((1.0 - _AXIS_T)[None, :, None] * ends[parts, 0][:, None, :]
            + _AXIS_T[None, :, None] * ends[parts, 1][:, None, :]).reshape(-1, nv)
    order = tuple(sorted(np.flatnonzero(var >= 0), key=lambda j: _depth_order(j)))
    return _Tables(moved, dict(follow), var, nv, ends, limb, parts, coef, order)


def _depth_order(j: int) -> int:
    n = 0
    while CANONICAL_PARENTS[j] >= 0:
        j = CANONICAL_PARENTS[j]
        n += 1
    return n


_LIMBS = _make_tables(MOVED, _FOLLOW)
_TRUNK = _make_tables(TRUNK_MOVED, _TRUNK_FOLLOW)


def _tables(params) -> _Tables:
    return _TRUNK if params.trunk else _LIMBS


class SilhouetteFitParams(StageParams):
    iterations: int = Field(4, ge=1, le=50, description="Gauss-Newton steps per frame")
    boundary_sigma: float = Field(
        0.005, gt=0, le=1, description="s_b: residual scale of the outline and axis terms, fraction of the silhouette height")
    prior_sigma: float = Field(
        0.08, gt=0, le=1, description="s_p: how far (fraction of the silhouette height) a joint may move from the library pose at unit cost")
    temporal_sigma: float = Field(
        0.015, gt=0, le=1,
        description="s_t: change of a joint's correction between successive frames at unit cost, fraction of the "
        "silhouette height per library frame (scaled by library fps / video fps)")
    huber: float = Field(
        0.03, gt=0, le=1, description="Huber threshold of the outline residuals, fraction of the silhouette height")
    translate: bool = Field(
        False, description="also fit one 2D translation of the whole pose (the chain's registration offset; "
        "root-relative 3D is unchanged by it)")
    max_shift: float = Field(
        0.12, gt=0, le=1, description="largest displacement of a joint, fraction of the silhouette height")
    grid_rows: int = Field(
        96, ge=16, le=1024, description="rows of the coarse silhouette kept per frame (the axis term's distance field)")
    trunk: bool = Field(
        False, description="also fit the trunk's lean in the image plane: the thorax turns about the pelvis, the neck "
        "and shoulders turn with it, the arms and the head keep their own fits")
    trunk_sigma: float = Field(
        0.02, gt=0, le=1, description="with trunk: s_p of the thorax's displacement (its turn about the pelvis), fraction "
        "of the silhouette height")
    turn_sigma_deg: float | None = Field(
        None, gt=0, le=180, description="s_r: turn of a moved bone's image direction away from the chosen pose's at unit "
        "cost, degrees (a prior per bone, so a short forearm or shin does not swing as far as a joint's displacement "
        "prior alone lets it); None: no turn prior")
    turn_bones: Literal["limbs", "arms"] = Field(
        "limbs", description="with turn_sigma_deg: the bones it holds, the upper arms, forearms, thighs and shins "
        "('limbs') or the arms' only ('arms'); the head's bone is never held (its top is fitted freely)")
    lift: Literal["direction", "shift", "bone_length"] = Field(
        "direction", description="how the fitted 2D joints move the 3D pose: each moved bone turned to its fitted "
        "image direction, keeping its image-plane length and depth step ('direction'); the joints shifted by the 2D "
        "displacement over the image scale, depth kept ('shift') or set to keep the bone's 3D length ('bone_length')")


@dataclass(frozen=True)
class SilhouetteSample:
    """What the refiner keeps of one frame.

    Attributes
    ----------
    index : int
    packed : ndarray of shape (ceil(R * C / 8),), uint8
        The coarse silhouette (``np.packbits``), R x C cells.
    shape : tuple of int
        (R, C).
    origin : ndarray of shape (2,), float64
        Image pixel ``(x, y)`` of cell (0, 0)'s centre.
    step : int
        Image pixels per cell.
    height : float
        Silhouette height in pixels.
    boundary : ndarray of shape (n, 2), float64
        Observed boundary points (image pixels).
    """

    index: int
    packed: np.ndarray
    shape: tuple
    origin: np.ndarray
    step: int
    height: float
    boundary: np.ndarray

    def mask(self) -> np.ndarray:
        """The coarse silhouette, (R, C) bool."""
        r, c = self.shape
        return np.unpackbits(self.packed, count=r * c).reshape(r, c).astype(bool)


def sample_silhouette(observation: Observation, *, grid_rows: int) -> SilhouetteSample | None:
    """Reduce an observation to a :class:`SilhouetteSample` (None without a person).

    The mask's bounding box, with a margin of a quarter of its height, is averaged over
    ``step x step`` blocks (``step = ceil(box height / grid_rows)``) and thresholded at half.
    """
    if observation.missing:
        return None
    m = observation.mask.mask
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    if rows.size == 0:
        return None
    h = float(rows[-1] - rows[0] + 1)
    pad = int(math.ceil(0.25 * h))
    step = max(1, int(math.ceil((h + 2 * pad) / grid_rows)))
    y0, x0 = rows[0] - pad, cols[0] - pad
    ny = int(math.ceil((rows[-1] + pad + 1 - y0) / step))
    nx = int(math.ceil((cols[-1] + pad + 1 - x0) / step))
    box = np.zeros((ny * step, nx * step), np.float32)
    ys, xs = max(0, y0), max(0, x0)
    ye, xe = min(m.shape[0], y0 + ny * step), min(m.shape[1], x0 + nx * step)
    box[ys - y0:ye - y0, xs - x0:xe - x0] = m[ys:ye, xs:xe]
    coarse = box.reshape(ny, step, nx, step).mean(axis=(1, 3)) >= 0.5
    origin = np.array([x0 + (step - 1) / 2.0, y0 + (step - 1) / 2.0])
    return SilhouetteSample(observation.index, np.packbits(coarse.ravel()), (ny, nx), origin, step, h,
                            np.asarray(observation.boundary.points, np.float64))


def _signed_distance(sample: SilhouetteSample) -> np.ndarray:
    """Signed distance (cells; negative inside) of the coarse silhouette, with a 1-cell empty border."""
    m = np.pad(sample.mask(), 1).astype(np.uint8)
    out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    inn = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(m > 0, 0.5 - inn, out - 0.5).astype(np.float64)


def _bilinear(grid: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``grid`` (R, C[, ...]) at fractional ``(x, y)`` cells ``pts`` (N, 2), clamped to the grid."""
    r, c = grid.shape[:2]
    x = np.clip(pts[:, 0], 0, c - 1.000001)
    y = np.clip(pts[:, 1], 0, r - 1.000001)
    i, j = y.astype(np.int64), x.astype(np.int64)
    fy, fx = y - i, x - j
    if grid.ndim == 3:
        fy, fx = fy[:, None], fx[:, None]
    return ((1 - fy) * ((1 - fx) * grid[i, j] + fx * grid[i, j + 1])
            + fy * ((1 - fx) * grid[i + 1, j] + fx * grid[i + 1, j + 1]))


@dataclass(frozen=True)
class _Caps:
    """Per part: cap-centre offsets along the bone (units) and cross radii (units)."""

    at: np.ndarray       # (P, 2) fraction of the bone of the proximal / distal cap centre
    reach: np.ndarray    # (P, 2) units the capsule ends extend beyond the cap centres
    radius: np.ndarray   # (P, 2) units, proximal / distal


def _caps(body_model: dict | None) -> _Caps:
    params = BodyModelParams.model_validate(body_model or {})
    at, reach, rad = [], [], []
    for name in PART_NAMES:
        shape = getattr(params, name[2:] if name[:2] in ("l_", "r_") else name)
        caps = (shape.proximal, shape.distal)
        r = [(c.width + c.depth) / 2.0 for c in caps]
        at.append([c.at for c in caps])
        reach.append([max(0.0, c.length - ri) for c, ri in zip(caps, r)])
        rad.append(r)
    return _Caps(np.array(at), np.array(reach), np.array(rad))


@dataclass(frozen=True)
class LimbFit:
    """Result of :func:`fit_limbs` on one frame.

    Attributes
    ----------
    points : ndarray of shape (20, 2)
        Refined canonical joints in the image (pixels).
    shift : ndarray of shape (10, 2)
        Displacements of :data:`MOVED` (:data:`TRUNK_MOVED` with ``trunk``; (11, 2)) relative to the
        pose, then the translation of the whole pose; fractions of the silhouette height.
    """

    points: np.ndarray
    shift: np.ndarray

    @property
    def offset(self) -> np.ndarray:
        """The translation of the whole pose, (2,) fractions of the silhouette height."""
        return self.shift[-1]


def fit_limbs(points: np.ndarray, lengths_units: np.ndarray, px_per_unit: float, sample: SilhouetteSample,
              caps: _Caps, params: SilhouetteFitParams, *, previous: np.ndarray | None = None,
              temporal_sigma: float | None = None) -> LimbFit:
    """Gauss-Newton fit of the limb joints' image positions (module docstring's ``E``).

    Parameters
    ----------
    points : ndarray of shape (20, 2)
        The chosen pose's canonical joints in the image (pixels).
    lengths_units : ndarray of shape (16,)
        3D bone length of each part (units): places the cap centres along the bone.
    px_per_unit : float
        Image scale of the pose (the row's registration).
    sample : SilhouetteSample
    caps : _Caps
    params : SilhouetteFitParams
    previous : ndarray of shape (10, 2), optional
        The preceding frame's ``shift`` (the temporal term).
    temporal_sigma : float, optional
        ``s_t`` at this video's frame spacing (default ``params.temporal_sigma``).

    Returns
    -------
    LimbFit
    """
    h = float(sample.height)
    tab = _tables(params)
    nv = tab.n_var
    free = np.arange(2 * nv) if params.translate else np.arange(2 * nv - 2)
    eye = np.eye(free.size)
    sigma = np.full((nv, 2), params.prior_sigma)
    if params.trunk:
        sigma[tab.moved.index("thorax")] = params.trunk_sigma
    s2 = sigma.ravel()[free] ** 2
    base = np.asarray(points, np.float64)
    lean = None  # with trunk: the thorax moves along one direction, a turn of the trunk about the pelvis
    if params.trunk:
        up = base[CANONICAL_JOINTS.index("thorax")] - base[CANONICAL_JOINTS.index("pelvis")]
        if np.hypot(up[0], up[1]) > 1e-9:
            i = 2 * tab.moved.index("thorax")
            lean = np.delete(np.eye(free.size), i + 1, axis=1)
            lean[i:i + 2, i] = np.array([-up[1], up[0]]) / np.hypot(up[0], up[1])
    turn = None if params.turn_sigma_deg is None else _turn_rows(base, tab, free, h, params.turn_bones) / math.radians(params.turn_sigma_deg)
    turn_tt = None if turn is None else turn.T @ turn  # constant in the loop, like prior and temporal
    sdf = _signed_distance(sample)
    gy, gx = np.gradient(sdf)
    grad = np.stack([gx, gy], axis=-1)          # per cell (d/dx, d/dy), cells per cell
    origin = sample.origin - sample.step        # the 1-cell border of _signed_distance
    b = sample.boundary
    lengths = np.maximum(np.asarray(lengths_units, np.float64), 1e-6)
    alpha0 = caps.at[:, 0] - caps.reach[:, 0] / lengths
    alpha1 = caps.at[:, 1] + caps.reach[:, 1] / lengths
    r0, r1 = caps.radius[:, 0] * px_per_unit, caps.radius[:, 1] * px_per_unit
    sb2 = params.boundary_sigma ** 2
    st = params.temporal_sigma if temporal_sigma is None else temporal_sigma
    limb = tab.limb_parts
    prior = np.diag(1.0 / s2)  # the loop's constant terms, made once
    temporal = eye / st ** 2
    x = np.zeros((nv, 2))
    has = tab.var >= 0
    for _ in range(params.iterations):
        p = base + h * x[-1]
        p[has] += h * x[tab.var[has]]
        pa, pb = p[_PA], p[_PB]
        d = pb - pa
        e0 = pa + alpha0[:, None] * d
        e1 = pa + alpha1[:, None] * d
        seg = e1 - e0
        ss = np.maximum(np.einsum("pa,pa->p", seg, seg), 1e-9)
        # outline term: boundary points to the nearest capsule surface
        t = np.clip(np.einsum("npa,pa->np", b[:, None] - e0, seg) / ss, 0.0, 1.0)
        v = b[:, None] - (e0 + t[..., None] * seg)
        dist = np.sqrt(np.einsum("npa,npa->np", v, v))
        sd = dist - (r0 + t * (r1 - r0))
        k = np.argmin(sd, axis=1)
        n = np.arange(b.shape[0])
        res = sd[n, k] / h
        nvec = v[n, k] / np.maximum(dist[n, k], 1e-9)[:, None]
        beta = alpha0[k] + t[n, k] * (alpha1[k] - alpha0[k])
        w = np.minimum(1.0, params.huber / np.maximum(np.abs(res), 1e-12)) / (b.shape[0] * sb2)
        on = tab.limb[k] | params.translate            # without the translation, the fixed parts move nothing
        coef = (1.0 - beta[on, None]) * tab.ends[k[on], 0] + beta[on, None] * tab.ends[k[on], 1]   # (N', V)
        jb = -(coef[:, :, None] * nvec[on, None, :]).reshape(-1, 2 * nv)
        jw = jb.T * w[on]
        hess = jw @ jb
        g = jw @ res[on]
        # axis term: limb bones inside the silhouette
        q = pa[limb, None] + _AXIS_T[None, :, None] * d[limb, None]   # (L, T, 2)
        qc = (q.reshape(-1, 2) - origin) / sample.step
        a = _bilinear(sdf, qc) * sample.step / h
        act = a > 0
        if act.any():
            ga = _bilinear(grad, qc[act])                              # (M, 2)
            coef = tab.axis_coef[act]                                   # (M, V)
            ja = (coef[:, :, None] * ga[:, None, :]).reshape(-1, 2 * nv)
            na = qc.shape[0]
            hess += ja.T @ ja / (na * sb2)
            g += ja.T @ a[act] / (na * sb2)
        xf = x.ravel()
        hess, g = hess[np.ix_(free, free)] + prior, g[free] + xf[free] / s2
        if turn is not None:
            hess += turn_tt
            g += turn.T @ (turn @ xf[free])
        if previous is not None:
            hess += temporal
            g += (xf[free] - np.asarray(previous, np.float64).ravel()[free]) / st ** 2
        xf = xf.copy()
        if lean is None:
            xf[free] -= np.linalg.solve(hess, g)
        else:
            xf[free] -= lean @ np.linalg.solve(lean.T @ hess @ lean, lean.T @ g)
        x = xf.reshape(nv, 2)
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        x *= np.minimum(1.0, params.max_shift / np.maximum(norm, 1e-12))
    p = base + h * x[-1]
    p[has] += h * x[tab.var[has]]
    return LimbFit(p, x)


_TURN_BONES = {"limbs": ("l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "r_knee", "r_ankle"),
               "arms": ("l_elbow", "l_wrist", "r_elbow", "r_wrist")}


def _turn_rows(base: np.ndarray, tables: _Tables, free: np.ndarray, h: float, bones: str = "limbs") -> np.ndarray:
    """Rows of the turn prior: per held limb joint's bone (parent -> joint; ``bones``: a key of
    :data:`_TURN_BONES`), the image-plane turn
    (radians, linearized about the chosen pose) that displacements ``x`` (fractions of ``h``, the
    ``free`` entries of the flattened variables) give it: ``turn = A @ x``. Bones shorter than a
    pixel get no row. Returns ``A``, (bones, free.size)."""
    rows = []
    for name in _TURN_BONES[bones]:
        j = CANONICAL_JOINTS.index(name)
        p = CANONICAL_PARENTS[j]
        d = base[j] - base[p]
        n2 = float(d @ d)
        if n2 < 1.0:
            continue
        normal = np.array([-d[1], d[0]]) * (h / n2)     # turn per unit displacement of the bone's end
        a = np.zeros(2 * tables.n_var)
        a[2 * tables.var[j]:2 * tables.var[j] + 2] += normal
        if tables.var[p] >= 0:
            a[2 * tables.var[p]:2 * tables.var[p] + 2] -= normal
        rows.append(a[free])
    return np.array(rows).reshape(-1, free.size)


class SilhouetteFitState:
    """One video's refinement (:meth:`SilhouetteFit.start`): rows in, refined rows out."""

    def __init__(self, refiner: "SilhouetteFit", library, *, fps: float):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.params = refiner.params
        self.library = library
        self.cm = float(library.cm_per_unit)
        self.caps = _caps(library.info.body_model)
        self.temporal_sigma = self.params.temporal_sigma * max(1.0, float(library.fps) / float(fps))
        self.previous: tuple[int, np.ndarray] | None = None

    def __getstate__(self):  # a checkpoint: the library is attached again on resume
        state = dict(self.__dict__)
        state["library"] = None
        return state

    def attach(self, library) -> None:
        """Attach the library after unpickling a checkpoint."""
        self.library = library

    def push(self, row: PoseTrack, sample: SilhouetteSample | None) -> PoseTrack:
        """Refine one one-frame row (adds the diagnostic ``refine_px``: mean joint shift, pixels)."""
        diag = dict(row.diagnostics)
        diag["refine_px"] = np.full(1, np.nan)
        ok = (bool(row.valid[0]) and sample is not None and "entry" in diag and "mirrored" in diag
              and np.isfinite(row.joints_3d).all() and np.isfinite(row.joints_2d).all())
        if not ok:
            self.previous = None
            return replace(row, diagnostics=diag)
        index = int(row.frame_index[0])
        j3, j2 = row.joints_3d[0], row.joints_2d[0]
        joints = self._canonical(row)                    # (20, 3) cm, pelvis-relative
        # the row's registration: j2 = (u0, v0) + k (x, -y)
        xy = np.stack([j3[:, 0], -j3[:, 1]], axis=1)
        c3, c2 = xy - xy.mean(0), j2 - j2.mean(0)
        k = float(np.sum(c3 * c2) / max(np.sum(c3 * c3), 1e-12))
        off = j2.mean(0) - k * xy.mean(0)
        if not k > 0:
            self.previous = None
            return replace(row, diagnostics=diag)
        pts = off + k * np.stack([joints[:, 0], -joints[:, 1]], axis=1)
        lengths = np.linalg.norm(joints[_PB] - joints[_PA], axis=1) / self.cm
        prev = self.previous[1] if self.previous is not None and self.previous[0] == index - 1 else None
        fit = fit_limbs(pts, lengths, k * self.cm, sample, self.caps, self.params, previous=prev,
                        temporal_sigma=self.temporal_sigma)
        self.previous = (index, fit.shift)
        if self.params.lift == "direction":
            moved = _turn_bones(joints, fit.points, _tables(self.params))
        else:
            moved = joints.copy()
            shift = (fit.points - pts - sample.height * fit.offset) / k   # root-relative: without the translation
            moved[:, 0] += shift[:, 0]
            moved[:, 1] -= shift[:, 1]
            if self.params.lift == "bone_length":
                moved = _keep_lengths(joints, moved, _tables(self.params))
        idx = list(HUMANEVA_INDEX)
        out3 = moved[idx][None]
        out2 = fit.points[idx][None]
        diag["refine_px"] = np.array([float(np.linalg.norm(out2[0] - j2, axis=1).mean())])
        return replace(row, joints_3d=out3, joints_2d=out2, diagnostics=diag)

    def _canonical(self, row: PoseTrack) -> np.ndarray:
        """The row's pose on all 20 canonical joints (cm): its 15 joints, and the neck, hands and
        toes of its library entry carried along with their parents."""
        entry = int(row.diagnostics["entry"][0])
        mirrored = bool(row.diagnostics["mirrored"][0] > 0.5)
        lib = self.library.joints_camera(np.array([entry]), np.array([mirrored]))[0]
        if "leg_swap" in row.diagnostics and row.diagnostics["leg_swap"][0] > 0.5:
            lib = leg_swap(lib)
        lib = (lib - lib[0]) * self.cm
        out = lib.copy()
        out[list(HUMANEVA_INDEX)] = row.joints_3d[0]
        for j, name in enumerate(CANONICAL_JOINTS):
            if j not in HUMANEVA_INDEX:
                p = CANONICAL_PARENTS[j]
                out[j] = lib[j] - lib[p] + out[p]
        return out


def _turn_bones(joints: np.ndarray, points: np.ndarray, tables: _Tables = _LIMBS) -> np.ndarray:
    """``joints`` (20, 3) cm with each moved joint's bone turned in the image plane to the direction
    of ``points`` (20, 2) px (y down), keeping the bone's image-plane length and depth step;
    proximal joints first, so a child follows its parent; hands and toes carried rigidly, the neck
    and shoulders (``trunk``) turned in the image plane with the thorax's bone."""
    out = joints.copy()
    turn = {}
    for j in tables.order:
        p = CANONICAL_PARENTS[j]
        step = joints[j] - joints[p]
        name = CANONICAL_JOINTS[j]
        if name in tables.follow:
            if name not in _FOLLOW and p in turn:  # a trunk follower: the parent bone's image-plane turn
                c, s_ = turn[p]
                step = np.array([c * step[0] - s_ * step[1], s_ * step[0] + c * step[1], step[2]])
            out[j] = out[p] + step
            continue
        d = points[j] - points[p]
        n = math.hypot(d[0], d[1])
        planar = math.hypot(step[0], step[1])
        if n > 1e-9:
            new = np.array([planar * d[0] / n, -planar * d[1] / n, step[2]])
            if planar > 1e-9:
                turn[j] = ((step[0] * new[0] + step[1] * new[1]) / planar ** 2,
                           (step[0] * new[1] - step[1] * new[0]) / planar ** 2)
            step = new
        out[j] = out[p] + step
    return out


def _keep_lengths(before: np.ndarray, after: np.ndarray, tables: _Tables = _LIMBS) -> np.ndarray:
    """``after`` with each moved joint's depth set so its bone keeps its length in ``before``
    (sign of the depth step kept; where the image-plane length already exceeds the bone, no
    depth step), proximal joints first."""
    out = after.copy()
    for j in tables.order:
        p = CANONICAL_PARENTS[j]
        bone = np.linalg.norm(before[j] - before[p])
        planar = np.linalg.norm(out[j, :2] - out[p, :2])
        dz = math.sqrt(max(0.0, bone * bone - planar * planar))
        out[j, 2] = out[p, 2] + math.copysign(dz, before[j, 2] - before[p, 2])
    return out


class SilhouetteFit(Refiner):
    """Limb joints fitted to the observed silhouette outline and mask around the chosen pose (not in the paper)."""

    name = "silhouette_fit"
    Params = SilhouetteFitParams

    def observe(self, observation: Observation) -> SilhouetteSample | None:
        """The coarse silhouette and the boundary points (:func:`sample_silhouette`)."""
        return sample_silhouette(observation, grid_rows=self.params.grid_rows)

    def start(self, library, *, fps: float) -> SilhouetteFitState:
        return SilhouetteFitState(self, library, fps=fps)
