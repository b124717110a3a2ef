"""Retriever ``rank_fusion`` (section 2.3): rank-sum composites, local + global pools.

Per frame:

1. Each feature scores library entries against the frame's descriptor (``Feature.score``
   on arrays prepared once per library).
2. Three categories of candidates, ``(composite of all three, flow_moments alone,
   turning_angle + half_chamfer)``; a composite ranks entries by the (weighted) *sum of their
   per-feature ranks* (Belkin et al. [4]; exact, see :mod:`recogpose_core._ranking`). Category
   ``c`` takes ``n_local[c]`` entries from the *local set* and ``n_global[c]`` from the whole
   library (``N_L = (20, 10, 10)``, ``N_G = (10, 5, 5)``).
3. Local set: every view of every library pose within D_psi < ``local_radius`` (6 units) of
   a pose of the previous frame's pool, from the library's stored neighbour lists. All views,
   not only views near the previous candidates' azimuths: D_psi (eq 7) compares body-frame
   poses and says nothing about the view, and with 36 views this is what makes the paper's
   "around 4000 poses per frame". Local ranks are ranks *within the local set*. A mirrored
   previous candidate contributes the neighbourhood of its library pose (the mirrors of those
   neighbours are exactly the neighbours of the mirrored pose, and mirrors are added in 5).
4. First frame, or after a lost frame (``previous`` None or empty): fully global, each
   category taking ``n_local[c] + n_global[c]`` entries from the whole library. With
   ``global_stride = k > 1`` (not in the paper; an approximation) the other frames take their
   ``n_global`` from every view of every ``k``-th library pose only, starting at pose
   ``index mod k``: a different ``1/k`` of the library in each frame, ranked within that part
   (the local picks are unchanged: the local set is scored in full).
5. The union (in category order, duplicates removed) is registered by a full symmetric
   chamfer match (:func:`recogpose_core.register_chamfer`), supplemented by the mirror
   LOS-inverse of each candidate (same entry, ``mirrored=True``, same registration and
   score: its silhouette is identical), and pruned: candidates whose score exceeds the
   leader's by more than ``prune_ratio`` (50%) go, unless fewer than ``min_pool`` (10) would
   remain, in which case the ``min_pool`` best stay. The pool is ordered by Q_frame.

A feature whose frame descriptor is missing, or whose distances are all equal (flow moments
abstain with a zero vector when no flow was observed, e.g. on the first frame), gives no
ranking: it is left out of the composites and a category of it alone is skipped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Annotated, Any, ClassVar, Mapping

import numpy as np
from pydantic import Field, model_validator

from recogpose_core import (
    CandidatePool,
    ConfigError,
    Feature,
    InputError,
    LibraryError,
    Observation,
    Retriever,
    StageParams,
    boundary_field,
    rank_sum_top,
    register_chamfer,
    top_k,
)

__all__ = ["RankFusion", "RankFusionParams", "RetrievalParams", "CATEGORIES", "prune"]

CATEGORIES: tuple[str, ...] = ("composite", "flow", "silhouette")
"""The three candidate categories of section 2.3, in the order of ``n_local``/``n_global``."""

MAX_POOL = 10_000
"""Largest pool size per category (the paper's largest, Table 2 H, is 45; every candidate is
registered and chained, so a pool of 1e8 would never finish)."""

PoolSize = Annotated[int, Field(ge=0, le=MAX_POOL)]
"""One category's pool size in ``n_local`` / ``n_global``."""


class RetrievalParams(StageParams):
    """Params shared by the three retrievers."""

    n_global: tuple[PoolSize, PoolSize, PoolSize] = Field(
        (10, 5, 5), description="N_G: candidates from the whole library per category (composite, flow, silhouette)."
    )
    prune_ratio: float | None = Field(
        0.5, ge=0.0, le=100.0, description="Prune candidates whose chamfer score exceeds the leader's by more than this fraction (None: no pruning)."
    )
    min_pool: int = Field(10, ge=1, le=MAX_POOL, description="Pruning never leaves fewer candidates than this (mirrors included).")
    mirror: bool = Field(True, description="Supplement the pool with the mirror LOS-inverse of every candidate.")
    turning_angle: str | None = Field("turning_angle", description="Feature key of D_theta (eq 8); None leaves it out.")
    half_chamfer: str | None = Field("half_chamfer", description="Feature key of D_chi (eq 9); None leaves it out.")
    flow_moments: str | None = Field("flow_moments", description="Feature key of D_F (eq 11); None leaves it out.")
    weights: dict[str, float] = Field(
        default_factory=dict, description="Per-feature weight of the rank sum (feature key -> weight >= 0; default 1)."
    )
    iterations: int = Field(3, ge=0, le=50, description="Chamfer registration refinement rounds after the closed-form start.")
    fit_samples: int = Field(
        64, ge=3, le=10_000,
        description="The registration's refinement uses about this many of the observed boundary samples "
        "(64: every other one of 100, as before; fewer is an approximation, docs/retrieval.md); the final Q_frame uses all.",
    )

    @model_validator(mode="after")
    def _check(self):
        if not any(n for pool in self._pools() for n in pool):
            raise ValueError("every pool size is 0, so no candidate would be retrieved; give at least one size > 0")
        keys = [k for k in (self.turning_angle, self.half_chamfer, self.flow_moments) if k]
        if not keys:
            raise ValueError("at least one of turning_angle, half_chamfer, flow_moments must name a feature")
        for k, w in self.weights.items():
            if k not in keys:
                raise ValueError(f"weights names unknown feature key {k!r}; the retriever uses {keys}")
            if not (w >= 0.0 and np.isfinite(w)):
                raise ValueError(f"weights[{k!r}] must be a finite number >= 0, got {w}")
        return self

    def _pools(self) -> tuple[tuple[int, int, int], ...]:
        """The pool sizes a first frame draws from (one of them must be > 0)."""
        return (self.n_global,)


class RankFusionParams(RetrievalParams):
    """Params of :class:`RankFusion` (the paper's defaults)."""

    n_local: tuple[PoolSize, PoolSize, PoolSize] = Field(
        (20, 10, 10), description="N_L: candidates from the local set per category (composite, flow, silhouette)."
    )
    local_radius: float = Field(6.0, gt=0.0, le=500.0, description="Local set: poses within this D_psi (units, eq 7) of the last pool's poses.")
    global_stride: int = Field(
        1, ge=1, le=10_000,
        description="After the first frame, the N_G part searches every view of every k-th library pose only, "
        "starting at pose (frame index mod k): a different 1/k of the library in each frame (1: the whole library, "
        "as in the paper; an approximation above 1, docs/retrieval.md).",
    )

    def _pools(self) -> tuple[tuple[int, int, int], ...]:
        return (self.n_local, self.n_global)


@dataclass
class _Prepared:
    """Per-library state built at first use (keyed by library identity)."""

    library: Any
    features: dict[str, Feature]
    prepared: dict[str, Any]
    n_entries: int
    strided: dict = field(default_factory=dict)  # (stride, phase) -> every stride-th entry's _Prepared (global_stride)
    rows: np.ndarray | None = None  # a strided part's entry ids in the whole library


@dataclass(frozen=True)
class _Scores:
    """Distances of one frame over a set of rows (sorted entry ids; None = all entries)."""

    rows: np.ndarray | None
    dist: Mapping[str, np.ndarray]
    memo: dict = field(default_factory=dict, compare=False)  # rank_sum_top's work shared by the picks

class RankFusion(Retriever):
    """Section 2.3 retrieval: rank-sum composites, N_L local + N_G global, chamfer registration, mirrors, pruning."""

    name: ClassVar[str] = "rank_fusion"
    Params: ClassVar[type[StageParams]] = RankFusionParams

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._state: _Prepared | None = None
        self._timings: dict[str, float] = {}

    # ------------------------------------------------------------------ public
    @property
    def last_timings(self) -> Mapping[str, float]:
        """Seconds spent in the phases of the last :meth:`retrieve`: wall time ``score``,
        ``rank``, ``register``, ``total``, process CPU time of the same with a ``_cpu``
        suffix, and ``n_scored``."""
        return MappingProxyType(dict(self._timings))

    @property
    def feature_keys(self) -> tuple[str, ...]:
        p = self.params
        return tuple(k for k in (p.turning_angle, p.half_chamfer, p.flow_moments) if k)

    def retrieve(
        self,
        observation: Observation,
        library,
        *,
        features: Mapping[str, Feature],
        previous: CandidatePool | None = None,
    ) -> CandidatePool:
        """Candidate pool of one frame (section 2.3).

        Parameters
        ----------
        observation : Observation
            Must have a boundary (a non-missing frame). Query descriptors are taken from
            ``observation.descriptors[key]``, else computed with ``features[key].describe``.
        library : PoseLibrary
        features : mapping of str to Feature
            The pipeline's features, by key (the library was built with the same ones).
        previous : CandidatePool, optional
            Last frame's pool; None on the first frame and after a lost frame (global search).

        Returns
        -------
        CandidatePool
            Ordered by ``q_frame``; ``n_scored`` counts library entries scored.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        if observation.boundary is None:
            raise InputError(
                f"frame {observation.index} has no silhouette boundary; the pipeline marks such a "
                "frame missing instead of retrieving"
            )
        state = self._prepare(library, features)
        queries = self._queries(observation, state)
        self._timings = {"score": 0.0, "rank": 0.0, "score_cpu": 0.0, "rank_cpu": 0.0}
        entries, n_scored = self._select(queries, state, previous, index=int(observation.index))
        t1, c1 = time.perf_counter(), time.process_time()
        pool = self._register(observation, library, entries, n_scored)
        t2, c2 = time.perf_counter(), time.process_time()
        self._timings.update(register=t2 - t1, total=t2 - t0, register_cpu=c2 - c1, total_cpu=c2 - c0,
                             n_scored=float(n_scored))
        return pool

    # ------------------------------------------------------------------ per library
    def _cached(self, library, features: Mapping[str, Feature]) -> _Prepared | None:
        """The prepared state if it was made for this library and these feature instances."""
        st = self._state
        if st is not None and st.library is library and all(st.features.get(k) is features.get(k)
                                                             for k in self.feature_keys):
            return st
        return None

    def _radii(self) -> dict[str, float]:
        """Search radii (param name -> units) the library's neighbour lists must cover."""
        return {"local_radius": float(self.params.local_radius)}

    def check_library(self, library, *, features: Mapping[str, Feature] | None = None) -> None:
        """Refuse a library whose neighbour lists (radius d_n) are shorter than a search radius,
        or (with the pipeline's ``features``) that lacks a feature this retriever uses or was
        built with other params of it."""
        if features is not None:
            self._check_features(library, features)
        d_n = getattr(library, "d_n", None)
        for key, r in self._radii().items():
            if d_n is not None and r > d_n + 1e-9:
                raise LibraryError(
                    f"pose library {library.path} has neighbour lists up to d_n = {d_n:g} units, but "
                    f"[retriever] {key} = {r:g} searches further; rebuild the library with [library] "
                    f"d_n >= {r:g} (`recogpose library build` with this config) or lower {key}"
                )

    def _prepare(self, library, features: Mapping[str, Feature]) -> _Prepared:
        st = self._cached(library, features)
        if st is not None:
            return st
        self.check_library(library, features=features)
        have = library.descriptors
        prepared = {k: features[k].prepare(have[k]) for k in self.feature_keys}
        feats = {k: features[k] for k in self.feature_keys}
        self._state = _Prepared(library, feats, prepared, int(library.n_entries))
        return self._state

    def _check_features(self, library, features: Mapping[str, Feature]) -> None:
        have = getattr(library, "descriptors", None)
        if have is None:
            raise LibraryError(f"retriever {self.name!r} needs a PoseLibrary, got {type(library).__name__}")
        configs = getattr(library, "feature_configs", {}) or {}
        for k in self.feature_keys:
            if k not in have:
                raise LibraryError(
                    f"the library has no descriptors for feature {k!r} (it has: {', '.join(sorted(have)) or 'none'}); "
                    f"rebuild the library with [features.{k}] in the config, or set the retriever's "
                    f"parameter that names {k!r} to none"
                )
            if k not in features:
                raise ConfigError(
                    f"retriever {self.name!r} uses feature {k!r} but the pipeline has no [features.{k}] table; "
                    f"add it (the library was built with it)"
                )
            f = features[k]
            cfg = configs.get(k)
            if cfg is not None:
                built = (cfg.get("plugin"), dict(cfg.get("params", {})))
                now = (f.name, f.params.model_dump(mode="json"))
                if built != now:
                    raise LibraryError(
                        f"feature {k!r}: the library was built with {built[0]} {built[1]}, the pipeline uses "
                        f"{now[0]} {now[1]}; rebuild the library with the pipeline's [features.{k}] or use the same params"
                    )

    def _queries(self, observation: Observation, state: _Prepared) -> dict[str, np.ndarray | None]:
        out = {}
        for k, f in state.features.items():
            q = observation.descriptors.get(k)
            if q is None:
                q = f.describe(observation)
            q = np.asarray(q)
            out[k] = q if np.isfinite(q).all() else None
        return out

    # ------------------------------------------------------------------ scoring and ranking
    def _score(self, queries, state: _Prepared, rows: np.ndarray | None) -> _Scores:
        t, c = time.perf_counter(), time.process_time()
        dist = {}
        for k, q in queries.items():
            if q is None:
                continue
            d = np.asarray(state.features[k].score(q, state.prepared[k], rows))
            if _all_equal(d):
                continue  # abstains: no ranking in this frame
            dist[k] = d
        self._timings["score"] += time.perf_counter() - t
        self._timings["score_cpu"] += time.process_time() - c
        return _Scores(rows, MappingProxyType(dist))

    def _category_keys(self) -> tuple[tuple[str, ...], ...]:
        p = self.params
        sil = tuple(k for k in (p.turning_angle, p.half_chamfer) if k)
        flow = (p.flow_moments,) if p.flow_moments else ()
        return (self.feature_keys, flow, sil)

    def _pick(self, scores: _Scores, counts, within: np.ndarray | None = None) -> list[np.ndarray]:
        """Top entries of each category over ``scores`` (optionally only rows ``within``)."""
        t, c = time.perf_counter(), time.process_time()
        out = []
        sub = None
        if within is not None:
            # positions of `within` among the scored rows (both sorted)
            sub = within if scores.rows is None else np.searchsorted(scores.rows, within)
        gathered = {}  # the distances of the rows `within`, gathered once for all categories
        memo = scores.memo if sub is None else {}
        for keys, n in zip(self._category_keys(), counts):
            ks = [k for k in keys if k in scores.dist]
            if n <= 0 or not ks:
                continue
            if sub is None:
                ds = [scores.dist[k] for k in ks]
            else:
                ds = [gathered[k] if k in gathered else gathered.setdefault(k, scores.dist[k][sub]) for k in ks]
            w = [float(self.params.weights.get(k, 1.0)) for k in ks]
            if not any(x > 0 for x in w):
                continue
            pos = top_k(ds[0], n) if len(ds) == 1 else rank_sum_top(ds, n, weights=w, cache=memo)
            if sub is not None:
                pos = sub[pos]
            out.append(pos if scores.rows is None else scores.rows[pos])
        self._timings["rank"] += time.perf_counter() - t
        self._timings["rank_cpu"] += time.process_time() - c
        return out

    def _local_entries(self, library, previous: CandidatePool, radius: float) -> np.ndarray:
        poses = np.unique(np.asarray(previous.entries, dtype=np.int64) // library.n_views)
        return library.entries_of(library.neighbours(poses, radius=radius))

    def _select(self, queries, state: _Prepared, previous: CandidatePool | None, *, index: int):
        p = self.params
        lib = state.library
        n_l, n_g = np.asarray(p.n_local), np.asarray(p.n_global)
        if previous is None or len(previous) == 0:
            scores = self._score(queries, state, None)
            return _union(self._pick(scores, n_l + n_g)), state.n_entries
        local = self._local_entries(lib, previous, p.local_radius)
        if n_g.any() and p.global_stride > 1:
            # the N_G part over every view of every k-th pose, a different 1/k of the library in each frame
            sub = self._strided(state, p.global_stride, index % p.global_stride)
            picks = self._pick(self._score(queries, state, local), n_l)
            glob = self._score(queries, sub, None)
            picks += [sub.rows[e] for e in self._pick(glob, n_g)]
            return _union(picks), int(local.shape[0]) + sub.n_entries
        if n_g.any():
            scores = self._score(queries, state, None)
            n_scored = state.n_entries
        else:
            scores = self._score(queries, state, local)
            n_scored = int(local.shape[0])
        picks = self._pick(scores, n_l, within=local if scores.rows is None else None)
        if n_g.any():
            picks += self._pick(scores, n_g)
        return _union(picks), n_scored  # local categories first, then global

    def _strided(self, state: _Prepared, stride: int, phase: int) -> _Prepared:
        """Every view of poses ``phase, phase + stride, ...`` prepared as a library of its own
        (contiguous arrays, scored without gathering rows), built at first use; ``.rows`` maps back."""
        key = (stride, phase)
        if key not in state.strided:
            lib = state.library
            rows = lib.entries_of(np.arange(phase, lib.n_poses, stride))
            sub = _Prepared(lib, state.features, {k: _take_rows(v, rows) for k, v in state.prepared.items()},
                            int(rows.shape[0]), rows=rows)
            state.strided[key] = sub
        return state.strided[key]

    # ------------------------------------------------------------------ registration, mirrors, pruning
    def _register(self, observation: Observation, library, entries: np.ndarray, n_scored: int) -> CandidatePool:
        p = self.params
        if entries.shape[0] == 0:
            raise LibraryError(f"retriever {self.name!r} found no candidate in an empty library or pool")
        pts = np.asarray(library.boundary_points[entries], dtype=np.float64)
        reg = register_chamfer(pts, boundary_field(observation.boundary), iterations=p.iterations,
                               fit_samples=p.fit_samples)
        ent, regs, q = entries, reg.registration, reg.q_frame
        mirrored = np.zeros(ent.shape[0], bool)
        if p.mirror:
            k = ent.shape[0]
            ent = np.repeat(ent, 2)
            mirrored = np.tile([False, True], k)
            regs = np.repeat(regs, 2, axis=0)
            q = np.repeat(q, 2)
        keep = prune(q, prune_ratio=p.prune_ratio, min_pool=p.min_pool)
        return CandidatePool(
            index=observation.index,
            entries=ent[keep].astype(np.int64),
            mirrored=mirrored[keep],
            registration=regs[keep],
            q_frame=q[keep],
            n_scored=int(n_scored),
        )


def prune(q_frame: np.ndarray, *, prune_ratio: float | None, min_pool: int) -> np.ndarray:
    """Indices kept by the pruning rule of section 2.3, ordered by score.

    Candidates whose score exceeds the leader's (the minimum) by more than ``prune_ratio``
    (i.e. ``q > (1 + prune_ratio) * q_min``) are pruned, unless fewer than ``min_pool`` would
    remain; then the ``min_pool`` best are kept (all, if there are fewer).

    Parameters
    ----------
    q_frame : ndarray of shape (K,)
    prune_ratio : float or None
        None keeps everything.
    min_pool : int

    Returns
    -------
    ndarray of shape (K',), int64
        Kept indices ordered by (score, index).
    """
    q = np.asarray(q_frame, dtype=np.float64)
    order = np.argsort(q, kind="stable")
    if prune_ratio is None or q.shape[0] == 0:
        return order.astype(np.int64)
    n_ok = int(np.count_nonzero(q <= (1.0 + prune_ratio) * q[order[0]]))
    return order[: max(n_ok, min(min_pool, q.shape[0]))].astype(np.int64)


def _take_rows(prepared, rows: np.ndarray):
    """The ``rows`` of a feature's prepared library as a prepared library of their own, the same
    values as ``Feature.prepare`` of those rows' descriptors (``take_rows`` of the prepared object,
    else a contiguous copy of ``prepared[rows]``)."""
    take = getattr(prepared, "take_rows", None)
    return take(rows) if take is not None else np.ascontiguousarray(np.asarray(prepared)[rows])


def _all_equal(d: np.ndarray) -> bool:
    """Whether a non-empty ``d`` holds one value only (``d.min() == d.max()``; NaN: False),
    deciding on the first block of entries when they already differ."""
    if d.shape[0] == 0:
        return False
    head = d[:1024]
    if (head != head[0]).any():
        return False
    return bool(d.min() == d.max())


def _union(picks: list[np.ndarray]) -> np.ndarray:
    """Concatenate candidate lists keeping the first occurrence of each entry, in order."""
    if not picks:
        return np.zeros(0, np.int64)
    allp = np.concatenate(picks).astype(np.int64)
    _, first = np.unique(allp, return_index=True)
    return allp[np.sort(first)]
