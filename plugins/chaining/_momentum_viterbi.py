"""Chainer ``momentum_viterbi``: exact second-order Viterbi over eq 12-15 (section 2.4)."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from pydantic import Field

from recogpose_core import (
    CANONICAL_JOINTS,
    HUMANEVA_INDEX,
    CandidatePool,
    Chainer,
    Observation,
    PoseTrack,
    StageParams,
    wrap_degrees,
)
from recogpose_core import _blas
from recogpose_core._moments import grid_points, silhouette_scale
from recogpose_core._travel import travel_cost, travel_rates
from recogpose_core._motion_terms import (
    BODY_MASS_KG,
    facing_from_joints,
    flow_match_cost,
    momentum_cost,
    momentum_features,
    motion_rate_scales,
    pair_velocities,
    part_kinematics,
)
from recogpose_core._viterbi import FORBIDDEN, viterbi2

from recogpose_plugins.smoothing import valid_runs

from ._swaps import repair_leg_swaps

__all__ = ["MomentumViterbi", "FlowSamples"]

_L_HIP = CANONICAL_JOINTS.index("l_hip")
_R_HIP = CANONICAL_JOINTS.index("r_hip")


@dataclass(frozen=True)
class FlowSamples:
    """What the chainer keeps of one frame: the observed flow at P* (eq 15).

    Attributes
    ----------
    index : int
    points : ndarray of shape (N, 2), float64
        P* grid points ``(x, y)`` inside the silhouette (pixels).
    flow : ndarray of shape (N, 2), float64 or None
        Observed flow at the points (None on the first frame).
    height : float
        Silhouette height in pixels (normalization of Q_frame and Q_flow).
    centre_x : float
        Silhouette centroid x in pixels (the travel prior; NaN when not measured).
    """

    index: int
    points: np.ndarray
    flow: np.ndarray | None
    height: float
    centre_x: float = float("nan")


class MomentumViterbiParams(StageParams):
    lambda_1: float = Field(0.01, ge=0, le=1e6, description="weight of Q_mom, conservation of momentum (eq 13)")
    lambda_2: float = Field(100.0, ge=0, le=1e6, description="weight of Q_flow, match to observed flow (eq 13)")
    facing_limit_deg: float | None = Field(
        90.0, gt=0, le=180,
        description="Q_motion is infinite when pelvis facing changes by more than this between "
        "successive frames (section 2.4); null disables the rule",
    )
    n_grid: int = Field(200, ge=1, le=10_000, description="|P*|, grid points for the flow term (eq 15)")
    frame_unit: float = Field(
        100.0, gt=0, le=1e6,
        description="Q_frame = frame_unit * chamfer / silhouette height (chamfer in percent of "
        "the body's height by default), so all terms are independent of image scale",
    )
    travel_weight: float = Field(
        0.0, ge=0, le=1e6,
        description="weight of the forward-travel prior (not in the paper; recogpose_core._travel): "
        "per frame, weight * disagreement (1/s) of the candidate's facing with the direction the "
        "silhouette travels (growing = approaching, moving sideways); rules out the mirror "
        "line-of-sight inverse of walkers and runners. 0 = the paper's objective",
    )
    travel_window_s: float = Field(
        0.5, gt=0, le=10,
        description="half-width (seconds) of the window the travel rates are fitted over (about half a gait cycle or more)",
    )
    rate_normalize: bool = Field(
        False,
        description="not in the paper: express Q_mom and Q_flow at the library's frame spacing "
        "(recogpose_core._motion_terms.motion_rate_scales), so that video at another frame rate than the "
        "library's keeps the balance of eq 12's terms; false = the paper's per-video-frame terms",
    )
    swap_repair: bool = Field(
        False,
        description="not in the paper: after the chain, exchange the legs' sides on the runs of frames where "
        "that removes more momentum change than it costs (plugins/chaining/_swaps.py); false = the paper's chain",
    )
    swap_penalty: float = Field(
        1.0, ge=0, le=1e6,
        description="cost of exchanging one frame's legs in the leg-side repair, in Q_frame units (percent of the "
        "body's height)",
    )


class MomentumViterbi(Chainer):
    """Second-order Viterbi over candidate pools minimizing eq 12 (momentum + flow, 90-degree facing rule)."""

    name = "momentum_viterbi"
    Params = MomentumViterbiParams

    # ------------------------------------------------------------------ per frame
    def observe(self, observation: Observation) -> FlowSamples | None:
        """Keep P* and the observed flow there (a few KB per frame)."""
        if observation.missing:
            return None
        mask = observation.mask.mask
        pts = grid_points(mask, target=self.params.n_grid)
        flow = None
        if observation.flow is not None:
            f = observation.flow.field
            flow = f[pts[:, 1], pts[:, 0]].astype(np.float64)
        cols = mask.sum(axis=0, dtype=np.int64)
        centre_x = float(cols @ np.arange(cols.shape[0]) / max(1, cols.sum()))
        return FlowSamples(observation.index, pts.astype(np.float64), flow, float(silhouette_scale(mask)), centre_x)

    # ------------------------------------------------------------------ whole video
    def chain(self, pools: Sequence[CandidatePool | None], observations: Sequence[Any], library, *, fps: float) -> PoseTrack:
        # one BLAS thread: the terms are many small products (recogpose_core._blas)
        with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
            return self._chain(pools, observations, library, fps=fps)

    def _chain(self, pools, observations, library, *, fps: float) -> PoseTrack:
        if len(pools) != len(observations):
            raise ValueError(f"{len(pools)} pools but {len(observations)} observations")
        samples = [o if (o is None or isinstance(o, FlowSamples)) else self.observe(o) for o in observations]
        n = len(pools)
        choice = np.full(n, -1, dtype=np.int64)
        diag = {k: np.full(n, np.nan) for k in ("q_frame", "q_mom", "q_flow", "q_travel", "approach", "lateral", "pool_size")}
        model = None  # built on the first segment (the body model's mass properties take a while)
        start = 0
        while start < n:
            if pools[start] is None or len(pools[start]) == 0 or samples[start] is None:
                start += 1
                continue
            stop = start
            while stop < n and pools[stop] is not None and len(pools[stop]) > 0 and samples[stop] is not None:
                stop += 1
            seg = range(start, stop)
            model = model or _ChainModel(library, self.params)
            path, terms = model.solve([pools[f] for f in seg], [samples[f] for f in seg], fps=fps)
            choice[start:stop] = path
            for k, v in terms.items():
                diag[k][start:stop] = v
            start = stop
        joints = None
        if model is not None and self.params.swap_repair:
            joints, diag["leg_swap"] = model.post_chain(pools, choice, fps=fps)
        return (model or _ChainModel.empty(library, self.params)).track(pools, choice, fps=fps, diagnostics=diag, frame_index=[_index(p, o, i) for i, (p, o) in enumerate(zip(pools, samples))], joints=joints)


def _index(pool, sample, i):
    if pool is not None:
        return pool.index
    if sample is not None:
        return sample.index
    return i


def _mass_properties(manifest, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Part masses (P,), inertias (P, 3, 3) and centres of mass (P, 3): stored in the library's
    manifest at build time (``mass_properties``), else computed from the body model."""
    rec = manifest.get("mass_properties")
    if rec:
        m = np.asarray(rec["masses"], np.float64)
        i = np.asarray(rec["inertias"], np.float64)
        c = np.asarray(rec["centres_of_mass"], np.float64)
        p = len(body.part_names)
        if m.shape == (p,) and i.shape == (p, 3, 3) and c.shape == (p, 3):
            return m, i, c
    return (np.asarray(body.masses, np.float64), np.asarray(body.inertias, np.float64),
            np.asarray(body.centres_of_mass, np.float64))


@functools.lru_cache(maxsize=4)
def _body_model(params_json: str):
    """The library's body model (mass properties are computed once per parameter set)."""
    from recogpose_core._body import BodyModel, BodyModelParams

    return BodyModel(BodyModelParams.model_validate(json.loads(params_json)))


class _ChainModel:
    """Geometry of the candidates of one segment and the eq 12-15 terms."""

    def __init__(self, library, params: MomentumViterbiParams):
        self.library = library
        self.params = params
        self.body = _body_model(json.dumps(library.manifest.get("body_model") or {}, sort_keys=True))
        masses, inertia, com = _mass_properties(library.manifest, self.body)
        scale = BODY_MASS_KG / masses.sum()
        self.masses = masses * scale
        self.inertia_sqrt = np.linalg.cholesky(inertia * scale + 1e-12 * np.eye(3))
        self.com_local = com
        self.part_swap = np.asarray(_part_swap(self.body.part_names), np.int64)
        self.part_maps = library.part_lowres
        self.depth_maps = library.depth_lowres
        self.map_scale = float(library.lowres_scale)
        self.map_center = np.asarray(library.lowres_center, np.float64)

    @classmethod
    def empty(cls, library, params):
        """A model without body data, enough to write an all-invalid track."""
        self = cls.__new__(cls)
        self.library, self.params = library, params
        return self

    # geometry of one frame's candidates --------------------------------------
    def geometry(self, pool: CandidatePool, sample: FlowSamples):
        joints = self.library.joints_camera(pool.entries, pool.mirrored)  # (K, 20, 3) units
        frames = self.body.part_frames(joints)
        kin = part_kinematics(frames, self.com_local)
        facing = facing_from_joints(joints, l_hip=_L_HIP, r_hip=_R_HIP)
        reg = pool.registration
        # the body point each candidate shows at every P* point, in part-local coordinates
        pts = sample.points
        s = reg[:, 0][:, None]
        qx = (pts[None, :, 0] - reg[:, 1][:, None]) / s
        qy = (reg[:, 2][:, None] - pts[None, :, 1]) / s
        size = self.part_maps.shape[-1]
        a = np.rint(self.map_center[0] + self.map_scale * qx).astype(np.int64)
        b = np.rint(self.map_center[1] - self.map_scale * qy).astype(np.int64)
        inside = (a >= 0) & (a < size) & (b >= 0) & (b < size)
        a, b = np.clip(a, 0, size - 1), np.clip(b, 0, size - 1)
        e = pool.entries[:, None]
        part = self.part_maps[e, b, a].astype(np.int64)
        z = self.depth_maps[e, b, a].astype(np.float64)
        valid = inside & (part >= 0) & np.isfinite(z)
        part = np.where(valid, part, 0)
        mir = pool.mirrored[:, None]
        part = np.where(mir, self.part_swap[part], part)
        z = np.where(valid, np.where(mir, -z, z), 0.0)
        x = np.stack([qx, qy, z], axis=-1)  # (K, N, 3) camera units
        k_idx = np.arange(len(pool))[:, None]
        r = frames[k_idx, part, :3, :3]
        t = frames[k_idx, part, :3, 3]
        local = np.einsum("knba,knb->kna", r, x - t)
        return _Geom(joints, frames, kin, facing, local, part, valid)

    def travel_rates(self, samples, *, fps: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The segment's approach and lateral rates (:func:`~recogpose_core._travel.travel_rates`),
        two (N,) arrays; None when the centroids were not measured."""
        cx = np.array([smp.centre_x for smp in samples], dtype=np.float64)
        if not np.isfinite(cx).all():
            return None
        h = np.array([max(smp.height, 1.0) for smp in samples])
        return travel_rates(h, cx, fps=fps, half_window_s=self.params.travel_window_s)

    def travel_costs(self, pools, rates) -> list[np.ndarray]:
        """Per frame, the travel prior's (unweighted) cost of every candidate, (K_f,) arrays."""
        costs = []
        for pool, a, u in zip(pools, *rates):
            joints = self.library.joints_camera(pool.entries, pool.mirrored)
            costs.append(travel_cost(facing_from_joints(joints, l_hip=_L_HIP, r_hip=_R_HIP), a, u))
        return costs

    def terms(self, pools, samples, *, q_travel=None, fps: float | None = None):
        """Lazily evaluated eq 12 terms of one segment, keeping only the last frames' data.

        Returns ``(unary, pair, triple, q_mom, q_flow)`` callables/lists as
        :func:`~recogpose_core._viterbi.viterbi2` wants them; ``q_travel`` (per-frame travel
        costs, :meth:`travel_costs`) adds ``travel_weight`` times them to the unary terms.
        Caches hold at most three frames, so memory does not grow with the video length.
        """
        p = self.params
        mom_scale, flow_scale = self.rate_scales(fps)
        unary = [p.frame_unit * pool.q_frame / max(smp.height, 1.0) for pool, smp in zip(pools, samples)]
        if q_travel is not None:
            unary = [u + p.travel_weight * c for u, c in zip(unary, q_travel)]
        geo_cache: dict[int, _Geom] = {}
        feat_cache: dict[int, np.ndarray] = {}
        flow_cache: dict[int, np.ndarray] = {}
        mom_cache: dict[int, np.ndarray] = {}

        def geom(f):
            if f not in geo_cache:
                geo_cache[f] = self.geometry(pools[f], samples[f])
                for old in [k for k in geo_cache if k < f - 2]:
                    del geo_cache[old]
            return geo_cache[f]

        def mom_features(f):  # eq 14 velocity features of the pairs (f-1, f)
            if f not in feat_cache:
                v, w = pair_velocities(geom(f - 1).kin, geom(f).kin)
                feat_cache[f] = momentum_features(v, w, masses=self.masses, inertia_sqrt=self.inertia_sqrt)
                feat_cache.pop(f - 2, None)
            return feat_cache[f]

        def q_flow(f):
            if f not in flow_cache:
                smp = samples[f]
                if smp.flow is None or smp.points.shape[0] == 0:
                    flow_cache[f] = np.zeros((len(pools[f - 1]), len(pools[f])))
                else:
                    g, gp = geom(f), geom(f - 1)
                    flow_cache[f] = flow_match_cost(
                        smp.points, smp.flow, smp.height,
                        local_cur=g.local, part_cur=g.part, valid_cur=g.valid,
                        frames_prev=gp.frames, reg_prev=pools[f - 1].registration,
                    )
                    if flow_scale != 1.0:
                        flow_cache[f] *= flow_scale
                flow_cache.pop(f - 2, None)
            return flow_cache[f]

        def q_mom(f):
            if f not in mom_cache:
                mom_cache[f] = momentum_cost(mom_features(f - 1), mom_features(f))
                if mom_scale != 1.0:
                    mom_cache[f] *= mom_scale
                mom_cache.pop(f - 2, None)
            return mom_cache[f]

        def pair(f):
            cost = np.zeros((len(pools[f - 1]), len(pools[f])))
            if p.facing_limit_deg is not None:
                d = np.abs(wrap_degrees(geom(f).facing[None, :] - geom(f - 1).facing[:, None]))
                cost = np.where(d > p.facing_limit_deg, FORBIDDEN, cost)
            if f >= 2 and p.lambda_2 > 0:  # eq 12: Q_motion enters from the third frame
                cost = cost + p.lambda_2 * q_flow(f)
            return cost

        def triple(f):
            if p.lambda_1 <= 0:
                return None
            return p.lambda_1 * q_mom(f)

        return unary, pair, triple, q_mom, q_flow

    def rate_scales(self, fps: float | None) -> tuple[float, float]:
        """Factors of Q_mom and Q_flow that put them at the library's frame spacing
        (:func:`~recogpose_core._motion_terms.motion_rate_scales`); (1, 1) when
        ``rate_normalize`` is off or ``fps`` is None."""
        if not self.params.rate_normalize or fps is None:
            return 1.0, 1.0
        lib_fps = float((self.library.manifest.get("params") or {}).get("fps") or fps)
        return motion_rate_scales(fps, lib_fps)

    def solve(self, pools, samples, *, fps: float):
        n = len(pools)
        rates = self.travel_rates(samples, fps=fps)
        prior = rates is not None and self.params.travel_weight > 0
        unary, pair, triple, _, _ = self.terms(pools, samples, q_travel=self.travel_costs(pools, rates) if prior else None,
                                               fps=fps)
        path = viterbi2(unary, pair, triple).path
        # the chosen path's terms, re-evaluated on one-candidate pools (cheap)
        chosen = [_subpool(pool, int(c)) for pool, c in zip(pools, path)]
        u1, _, _, q_mom, q_flow = self.terms(chosen, samples, fps=fps)
        nan = np.full(n, np.nan)
        terms = {
            "q_frame": np.array([u1[f][0] for f in range(n)]),
            "q_travel": np.array([c[0] for c in self.travel_costs(chosen, rates)]) if prior else nan,
            "approach": nan if rates is None else rates[0],
            "lateral": nan if rates is None else rates[1],
            "q_mom": np.array([np.nan, np.nan] + [q_mom(f)[0, 0, 0] for f in range(2, n)])[:n],
            "q_flow": np.array([np.nan, np.nan] + [q_flow(f)[0, 0] for f in range(2, n)])[:n],
            "pool_size": np.array([len(pl) for pl in pools], dtype=np.float64),
        }
        return path, terms

    def chosen_joints(self, pools, choice) -> np.ndarray:
        """Canonical camera-frame joints of the chosen candidates, (F, 20, 3) units (NaN where none)."""
        out = np.full((len(pools), len(CANONICAL_JOINTS), 3), np.nan)
        for f in np.flatnonzero(choice >= 0):
            c = choice[f]
            out[f] = self.library.joints_camera(pools[f].entries[c:c + 1], pools[f].mirrored[c:c + 1])[0]
        return out

    def post_chain(self, pools, choice, *, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """The additions that work on the chained poses: the leg-side repair (``swap_repair``,
        :func:`~recogpose_plugins.chaining._swaps.repair_leg_swaps`) over every run of chained frames.

        Returns
        -------
        joints : ndarray of shape (F, 20, 3)
            Camera-frame joints (units) to write instead of the chosen candidates' (NaN where none).
        swapped : ndarray of shape (F,), float64
            1 where the legs were exchanged, 0 where kept, NaN where no pose.
        """
        p = self.params
        joints = self.chosen_joints(pools, choice)
        swapped = np.where(choice >= 0, 0.0, np.nan)
        # the repair is not the paper's: its balance is set at the library's frame spacing whatever
        # rate_normalize says (at 25 fps the per-frame Q_mom would over-weight it 33-fold)
        lib_fps = float((self.library.manifest.get("params") or {}).get("fps") or fps)
        mom_scale = motion_rate_scales(fps, lib_fps)[0]
        for a, b in valid_runs(choice >= 0):
            rep = repair_leg_swaps(joints[a:b], part_frames=self.body.part_frames, com_local=self.com_local,
                                   masses=self.masses, inertia_sqrt=self.inertia_sqrt, lambda_1=p.lambda_1,
                                   mom_scale=mom_scale, penalty=p.swap_penalty)
            joints[a:b] = rep.joints
            swapped[a:b] = rep.swapped
        return joints, swapped

    def track(self, pools, choice, *, fps, diagnostics, frame_index, joints=None) -> PoseTrack:
        n = len(pools)
        j3 = np.full((n, len(HUMANEVA_INDEX), 3), np.nan)
        j2 = np.full((n, len(HUMANEVA_INDEX), 2), np.nan)
        facing = np.full(n, np.nan)
        valid = choice >= 0
        cm = float(self.library.cm_per_unit)
        idx = list(HUMANEVA_INDEX)
        for f in np.flatnonzero(valid):
            pool = pools[f]
            c = choice[f]
            jf = (self.library.joints_camera(pool.entries[c:c + 1], pool.mirrored[c:c + 1])[0]
                  if joints is None else joints[f])
            s, tx, ty = pool.registration[c]
            j3[f] = (jf - jf[0]) [idx] * cm
            j2[f, :, 0] = tx + s * jf[idx, 0]
            j2[f, :, 1] = ty - s * jf[idx, 1]
            facing[f] = facing_from_joints(jf, l_hip=_L_HIP, r_hip=_R_HIP)
        diagnostics = dict(diagnostics)
        diagnostics["entry"] = np.array([pools[f].entries[choice[f]] if valid[f] else -1 for f in range(n)], dtype=np.float64)
        diagnostics["mirrored"] = np.array([float(pools[f].mirrored[choice[f]]) if valid[f] else np.nan for f in range(n)])
        return PoseTrack(
            fps=float(fps),
            frame_index=np.asarray(frame_index, dtype=np.int64),
            valid=valid,
            joints_3d=j3,
            joints_2d=j2,
            facing_deg=facing,
            diagnostics=diagnostics,
        )


@dataclass(frozen=True)
class _Geom:
    joints: np.ndarray
    frames: np.ndarray
    kin: Any
    facing: np.ndarray
    local: np.ndarray
    part: np.ndarray
    valid: np.ndarray


def _subpool(pool: CandidatePool, i: int) -> CandidatePool:
    sl = slice(i, i + 1)
    return CandidatePool(
        index=pool.index, entries=pool.entries[sl], mirrored=pool.mirrored[sl],
        registration=pool.registration[sl], q_frame=pool.q_frame[sl], n_scored=pool.n_scored,
    )


def _part_swap(names: Sequence[str]) -> list[int]:
    """Permutation exchanging left and right parts (for mirror LOS-inverse candidates)."""
    out = []
    for n in names:
        for a, b in (("l_", "r_"), ("r_", "l_"), ("left_", "right_"), ("right_", "left_")):
            if n.startswith(a) and (b + n[len(a):]) in names:
                out.append(list(names).index(b + n[len(a):]))
                break
        else:
            out.append(list(names).index(n))
    return out
