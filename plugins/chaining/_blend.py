"""Candidate blending after the chain (not in the paper).

The chain (eq 12) picks one library candidate per frame, so its pose is quantized to the
library: the nearest library pose is often several cm from the truth. Blending replaces each
chained frame's pose by a weighted mean of the candidates of its pool that are *consistent*
with the chosen one (same mirror branch, same sides of the legs and of the arms, within a
pose-distance radius), weighted by the chain's own local cost of putting them in the chosen
path's place:

    C_f(k) = U_f(k) + P_f(c_{f-1}, k) + P_{f+1}(k, c_{f+1})
             + T_f(c_{f-2}, c_{f-1}, k) + T_{f+1}(c_{f-1}, k, c_{f+1}) + T_{f+2}(k, c_{f+1}, c_{f+2})
    w_k ∝ exp(-(C_f(k) - min C_f) / temperature)

with the terms of docs/chaining.md (Q_frame and the travel prior, the facing rule and lambda_2
Q_flow, lambda_1 Q_mom) and the neighbours ``c`` the chain's choices. That is the conditional
distribution of frame f's candidate given the rest of the path at that temperature; the exact
chain's choice minimizes ``C_f``, so ``temperature -> 0`` gives the chain's pose exactly. The
3D joints (root-relative camera axes, one skeleton) and the registrations are averaged with the
same weights, so the 2D joints are the blended pose through the blended registration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from recogpose_core import CANONICAL_JOINTS, CandidatePool

__all__ = ["BlendedFrame", "blend_weights", "local_costs", "blend_frame", "BlendStream", "blend_chain", "travel_costs_of",
           "with_registration", "with_leg_swaps"]

_J = {n: i for i, n in enumerate(CANONICAL_JOINTS)}
#: (left joints, right joints) whose sides must agree with the chosen pose's: legs, arms
SIDE_GROUPS = (
    ((_J["l_knee"], _J["l_ankle"], _J["l_toe"]), (_J["r_knee"], _J["r_ankle"], _J["r_toe"])),
    ((_J["l_elbow"], _J["l_wrist"], _J["l_hand"]), (_J["r_elbow"], _J["r_wrist"], _J["r_hand"])),
)


@dataclass(frozen=True)
class BlendedFrame:
    """One frame's blended pose.

    Attributes
    ----------
    joints : ndarray of shape (20, 3), float64
        Canonical camera-frame joints (library units, pelvis at the origin).
    registration : ndarray of shape (3,), float64
        ``(scale, tx, ty)`` of the blend (the weighted mean of the candidates').
    n_effective : float
        ``1 / sum w^2``: 1 when the chosen candidate alone has weight.
    shift_cm : float
        Mean joint distance of the blended pose from the chosen candidate's, cm.
    """

    joints: np.ndarray
    registration: np.ndarray
    n_effective: float
    shift_cm: float


def blend_weights(cost: np.ndarray, joints: np.ndarray, mirrored: np.ndarray, chosen: int, *,
                  temperature: float, radius_cm: float, cm_per_unit: float) -> np.ndarray:
    """Weights of a pool's candidates in the blend around candidate ``chosen``.

    Parameters
    ----------
    cost : ndarray of shape (K,)
        Local cost of each candidate (``C_f`` of the module docstring; any additive offset).
    joints : ndarray of shape (K, 20, 3)
        Canonical camera-frame joints (units, pelvis at the origin).
    mirrored : ndarray of shape (K,), bool
    chosen : int
        The chain's candidate; it always has weight.
    temperature : float
        ``> 0``, in the units of ``cost``; 0 gives the chosen candidate alone.
    radius_cm : float
        Largest mean joint distance (cm) from the chosen pose of a blended candidate.
    cm_per_unit : float

    Returns
    -------
    ndarray of shape (K,), float64
        Non-negative, summing to 1; zero on every candidate of the other mirror branch, with
        the legs' or the arms' sides exchanged relative to the chosen pose, or farther than
        ``radius_cm``.
    """
    cost = np.asarray(cost, np.float64)
    joints = np.asarray(joints, np.float64)
    k = cost.shape[0]
    if joints.shape != (k, len(CANONICAL_JOINTS), 3) or np.shape(mirrored) != (k,):
        raise ValueError(f"blend_weights: cost ({k},), joints ({k}, 20, 3) and mirrored ({k},) expected, "
                         f"got {joints.shape} and {np.shape(mirrored)}")
    if not 0 <= chosen < k:
        raise ValueError(f"blend_weights: chosen must be in [0, {k}), got {chosen}")
    if temperature < 0 or radius_cm < 0:
        raise ValueError(f"blend_weights: temperature and radius_cm must be >= 0, got {temperature}, {radius_cm}")
    w = np.zeros(k)
    if temperature == 0:
        w[chosen] = 1.0
        return w
    ref = joints[chosen]
    ok = np.asarray(mirrored, bool) == bool(mirrored[chosen])
    ok &= np.linalg.norm(joints - ref, axis=-1).mean(axis=-1) * cm_per_unit <= radius_cm
    for left, right in SIDE_GROUPS:  # the sides of the legs and the arms as in the chosen pose
        lk, rk = joints[:, left], joints[:, right]
        straight = np.linalg.norm(lk - ref[list(left)], axis=-1).sum(-1) + np.linalg.norm(rk - ref[list(right)], axis=-1).sum(-1)
        crossed = np.linalg.norm(lk - ref[list(right)], axis=-1).sum(-1) + np.linalg.norm(rk - ref[list(left)], axis=-1).sum(-1)
        ok &= straight <= crossed
    ok[chosen] = True
    c = np.where(ok, cost, np.inf)
    finite = np.isfinite(c)
    if not finite[chosen]:  # a non-finite cost: the chosen candidate alone
        w[chosen] = 1.0
        return w
    e = np.exp(-(c[finite] - c[finite].min()) / temperature)
    w[finite] = e / e.sum()
    return w


def local_costs(model, pools: dict, samples: dict, s: int, n: int, *, q_travel: np.ndarray | None,
                fps: float, memo: dict | None = None, pair_in: np.ndarray | None = None,
                pair_out: np.ndarray | None = None) -> np.ndarray:
    """``C_f(k)`` (module docstring) of every candidate of frame ``s`` of a run of ``n`` chained frames.

    Parameters
    ----------
    model : recogpose_plugins.chaining._momentum_viterbi._ChainModel
        The chain's terms (``model.terms``), so the costs are the chain's own.
    pools : dict of int to CandidatePool
        Frame ``s``'s full pool and, for the frames ``s-2 .. s+2`` inside ``[0, n)``, the chain's
        choices as one-candidate pools (segment frame numbers).
    samples : dict of int to FlowSamples
        The chainer's kept samples of the same frames.
    q_travel : ndarray of shape (K_s,) or None
        Frame ``s``'s (unweighted) travel costs, None without the prior.
    memo : dict, optional, keyword-only
        Kept across the calls of one run (``model.terms``' memo): the neighbours' one-candidate
        geometries and momentum features are made once, not in every call that needs them.
    pair_in, pair_out : ndarray of shape (K_s,), optional, keyword-only
        The pair terms ``P_s(c_{s-1}, k)`` and ``P_{s+1}(k, c_{s+1})`` taken from the chain's own pair
        matrices (``blend_chain_pairs``): used instead of evaluating them here, so frame ``s``'s P*
        geometry is not made (eq 14 needs its candidates' part frames alone).

    Returns
    -------
    ndarray of shape (K_s,), float64
    """
    light = (s < 1 or pair_in is not None) and (s + 1 >= n or pair_out is not None)  # no pair term of s asked
    unary, pair, triple, _, _ = model.terms(pools, samples, q_travel=None if q_travel is None else {s: q_travel},
                                            fps=fps, memo=memo, motion_only=(s,) if light else ())
    cost = np.array(unary(s), np.float64)
    t = triple(s) if s >= 2 else None
    if t is not None:
        cost += t[0, 0, :]
    if s >= 1:
        cost += pair(s)[0, :] if pair_in is None else pair_in
    if s + 1 < n:
        cost += pair(s + 1)[:, 0] if pair_out is None else pair_out
        if s >= 1:
            t = triple(s + 1)
            if t is not None:
                cost += t[0, :, 0]
    if s + 2 < n:
        t = triple(s + 2)
        if t is not None:
            cost += t[:, 0, 0]
    return cost


def blend_frame(model, pool: CandidatePool, chosen: int, cost: np.ndarray, *, temperature: float,
                radius_cm: float) -> BlendedFrame:
    """The blended pose of one frame from its pool, the chain's candidate and the local costs."""
    joints = model.candidate_joints(pool)  # the library's camera joints, kept by the chain's model
    cm = float(model.library.cm_per_unit)
    w = blend_weights(cost, joints, pool.mirrored, chosen, temperature=temperature, radius_cm=radius_cm,
                      cm_per_unit=cm)
    sel = np.flatnonzero(w > 0)
    ws = w[sel]
    blended = np.einsum("k,kja->ja", ws, joints[sel])
    reg = ws @ pool.registration[sel]
    shift = float(np.linalg.norm(blended - joints[chosen], axis=-1).mean() * cm)
    return BlendedFrame(blended, reg, float(1.0 / (ws @ ws)), shift)


class BlendStream:
    """The blend of one run of chained frames, fed in frame order (offline and streamed alike).

    :meth:`push` takes a decided frame (its full pool, the chain's candidate, its kept sample and
    its travel costs) and returns the frames whose blend is now known: frame ``s`` needs the
    choices of ``s+1`` and ``s+2``, so it comes out two decided frames later (or at
    :meth:`finish`, the end of the run, with the terms that exist). With ``lookahead`` 1 or 0 (a
    stream whose lag is shorter than two frames) it comes out that many frames later and the
    local cost leaves out the terms of the frames not yet decided. The output depends only on the
    decided frames, so a stream whose chain decisions are the offline ones gives the offline blend
    bit for bit.
    """

    def __init__(self, model, *, fps: float, temperature: float, radius_cm: float, lookahead: int = 2,
                 memo: dict | None = None):
        if lookahead not in (0, 1, 2):
            raise ValueError(f"lookahead must be 0, 1 or 2 frames, got {lookahead}")
        self.model, self.fps, self.lookahead = model, float(fps), int(lookahead)
        self.temperature, self.radius = float(temperature), float(radius_cm)
        self.pools: dict[int, CandidatePool] = {}  # full pools of the frames not yet blended
        self.chosen: dict[int, int] = {}
        self.samples: dict = {}
        self.q_travel: dict[int, np.ndarray | None] = {}
        self.subs: dict[int, CandidatePool] = {}  # the chosen candidates as one-candidate pools
        self.pairs: dict[int, np.ndarray] = {}  # the chain's pair matrices given with the frames (push's pair)
        self.memo: dict = {} if memo is None else memo  # the local costs' shared terms (model.terms' memo)
        self.n_in = self.n_out = 0

    def __getstate__(self):
        state = dict(self.__dict__)
        state["model"] = None
        state["memo"] = {}  # geometries: rebuilt on demand
        return state

    def __setstate__(self, state):
        state.setdefault("subs", {})
        state.setdefault("memo", {})
        state.setdefault("pairs", {})
        self.__dict__.update(state)

    def attach(self, model) -> None:
        self.model = model

    def push(self, pool: CandidatePool, chosen: int, sample, q_travel: np.ndarray | None, *,
             pair: np.ndarray | None = None, sub: CandidatePool | None = None) -> list[BlendedFrame]:
        """Add the next decided frame; ``pair`` (keyword-only): the chain's pair matrix of this frame and
        the previous one, (K_{s-1}, K_s) (``blend_chain_pairs``; None: the pair terms are evaluated here);
        ``sub`` (keyword-only): the chosen candidate as the one-candidate pool the chain's own terms used
        (the memo's entries of that very object are found; None: made here)."""
        s = self.n_in
        self.pools[s], self.chosen[s], self.samples[s], self.q_travel[s] = pool, int(chosen), sample, q_travel
        if pair is not None:
            self.pairs[s] = pair
        if sub is not None:
            self.subs[s] = sub
        self.n_in += 1
        out = []
        while self.n_out + self.lookahead < self.n_in:
            out.append(self._blend(self.n_out, None))
        return out

    def finish(self) -> list[BlendedFrame]:
        """End of the run: the remaining frames."""
        out = []
        while self.n_out < self.n_in:
            out.append(self._blend(self.n_out, self.n_in))
        return out

    def _blend(self, s: int, n: int | None) -> BlendedFrame:
        """Frame ``s`` (``n``: the run's length when it has ended, else None: ``s + lookahead`` is
        decided, and the terms reach that far)."""
        n_eff = s + 1 + self.lookahead if n is None else n
        if self.temperature == 0:
            pool, c = self.pools[s], self.chosen[s]
            j = self.model.library.joints_camera(pool.entries[c:c + 1], pool.mirrored[c:c + 1])[0]
            res = BlendedFrame(j, pool.registration[c].copy(), 1.0, 0.0)
        else:
            lo, hi = max(0, s - 2), min(n_eff, s + 3)
            from ._momentum_viterbi import _subpool

            if hi - 1 > s:  # the look-ahead pools' candidate rows in one batch
                self.model.prefetch([self.pools[g] for g in range(s + 1, hi)])
            for g in range(lo, hi):
                if g not in self.subs:
                    self.subs[g] = _subpool(self.pools[g], self.chosen[g])
            pools = {g: (self.pools[g] if g == s else self.subs[g]) for g in range(lo, hi)}
            samples = {g: self.samples[g] for g in range(lo, hi)}
            p_in, p_out = self.pairs.get(s), self.pairs.get(s + 1) if s + 1 < n_eff else None
            cost = local_costs(self.model, pools, samples, s, n_eff,
                               q_travel=self.q_travel[s], fps=self.fps, memo=self.memo,
                               pair_in=None if p_in is None else p_in[self.chosen[s - 1]],
                               pair_out=None if p_out is None else p_out[:, self.chosen[s + 1]])
            res = blend_frame(self.model, self.pools[s], self.chosen[s], cost, temperature=self.temperature,
                              radius_cm=self.radius)
        self.n_out += 1
        from ._momentum_viterbi import forget_memo

        for g in [g for g in self.pools if g < self.n_out - 2]:
            for d in (self.pools, self.chosen, self.samples, self.q_travel):
                del d[g]
            self.subs.pop(g, None)
            self.pairs.pop(g, None)
        forget_memo(self.memo, self.n_out - 2)
        return res


def travel_costs_of(model, pool: CandidatePool, approach: float, lateral: float) -> np.ndarray | None:
    """Frame's (unweighted) travel costs of every candidate as the chain adds them (None without the
    prior; zeros where the rates are not finite, as the stream's chain does)."""
    if model.params.travel_weight <= 0:
        return None
    if not np.isfinite(approach):
        return np.zeros(len(pool))
    return model.travel_costs([pool], ([approach], [lateral]))[0]


def with_registration(pool: CandidatePool, c: int, registration: np.ndarray) -> CandidatePool:
    """A copy of ``pool`` whose candidate ``c`` has ``registration`` (the blend's), the others unchanged."""
    reg = pool.registration.copy()
    reg[c] = registration
    return dataclasses.replace(pool, registration=reg)


def blend_chain(model, pools, samples, choice: np.ndarray, diagnostics: dict, *, fps: float, temperature: float,
                radius_cm: float, blended: dict | None = None):
    """The blend of a whole chained video (every run of chained frames through a :class:`BlendStream`).

    Parameters
    ----------
    pools, samples : sequences of length F
        The chain's pools and kept samples.
    choice : ndarray of shape (F,), int64
        The chain's candidates (-1: no pose).
    diagnostics : dict
        The chain's diagnostics; ``approach`` and ``lateral`` (the travel rates) are used.
    blended : dict of int to list of BlendedFrame, optional, keyword-only
        Each run's blended frames by its first frame, made already (the chain blends while it decides
        with ``blend_chain_pairs``, :meth:`_ChainModel.solve`); else they are made here.

    Returns
    -------
    pools : list of CandidatePool
        The pools with each chosen candidate's registration replaced by the blend's.
    joints : ndarray of shape (F, 20, 3)
        Blended camera-frame joints (units; NaN where no pose).
    n_effective, shift_cm : ndarray of shape (F,)
        Per frame :class:`BlendedFrame` figures (NaN where no pose).
    """
    from recogpose_plugins.smoothing import valid_runs

    n = len(pools)
    out_pools = list(pools)
    joints = np.full((n, len(CANONICAL_JOINTS), 3), np.nan)
    n_eff, shift = np.full(n, np.nan), np.full(n, np.nan)
    approach, lateral = np.asarray(diagnostics["approach"], float), np.asarray(diagnostics["lateral"], float)
    for a, b in valid_runs(np.asarray(choice) >= 0):
        if blended is not None:
            res = blended[a]
        else:
            stream = BlendStream(model, fps=fps, temperature=temperature, radius_cm=radius_cm)
            res = []
            for f in range(a, b):
                res += stream.push(pools[f], int(choice[f]), samples[f],
                                   travel_costs_of(model, pools[f], approach[f], lateral[f]))
            res += stream.finish()
        for f, r in zip(range(a, b), res):
            out_pools[f] = with_registration(pools[f], int(choice[f]), r.registration)
            joints[f], n_eff[f], shift[f] = r.joints, r.n_effective, r.shift_cm
    return out_pools, joints, n_eff, shift


def with_leg_swaps(joints: np.ndarray, swapped: np.ndarray | None) -> np.ndarray:
    """Blended poses with the leg-side repair's decisions applied: :func:`~._swaps.leg_swap` on the
    frames where ``swapped`` is 1 (the repair decides on the chain's own poses, so the blend does not
    change its decisions).

    Parameters
    ----------
    joints : ndarray of shape (F, 20, 3)
    swapped : ndarray of shape (F,) or None
        The repair's ``leg_swap`` diagnostic (1 exchanged, 0 kept, NaN no pose); None: no repair.
    """
    from ._swaps import leg_swap

    j = np.array(joints, np.float64)
    if swapped is None:
        return j
    ex = np.asarray(swapped, float) == 1.0
    if ex.any():
        j[ex] = leg_swap(j[ex])
    return j
