"""Rank fusion of several retrieval measures (section 2.3, after Belkin et al. [4]).

A composite score of library entry ``e`` over features ``f`` is ``sum_f w_f * rank_f(e)``.

Rank convention (stated): ``rank_f(e)`` is the number of entries whose distance under ``f``
is *strictly* smaller than ``e``'s (0-based "competition" ranking: tied entries share the
smallest rank). Composite ties are broken by the smaller entry index, and so are ties of a
single measure in :func:`top_k`.

Speed: a sum of ranks seems to need every entry's full rank in every feature (one argsort
per feature per frame, ~3 ms each for 60,000 entries). :func:`rank_sum_top` instead runs an
exact threshold algorithm: with ``v_f`` a threshold leaving about ``M`` entries of feature
``f`` below it (the matching quantile of a strided 4096-entry sample), every entry outside all the sets ``{d_f <= v_f}`` has
``rank_f >= |{d_f <= v_f}|`` in *every* feature, so its composite score is at least
``B = sum_f w_f |{d_f <= v_f}|``. Candidates inside some set get exact ranks in the features
whose set holds them (by binary search in that small sorted set) and the lower bound
elsewhere. When the ``k``-th best fully ranked candidate scores strictly below ``B`` and
below every partially ranked candidate's lower bound, those ``k`` are exactly the top ``k``
of the full computation (same scores, same tie-breaking); otherwise ``M`` grows and the test
repeats, ending at the full computation in the worst case.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["competition_ranks", "top_k", "rank_sum_scores", "rank_sum_top"]

_FULL_BELOW = 4096  # entries; below this the full ranking is as fast as the threshold test


def _check(distances: Sequence[np.ndarray], weights, cache: dict | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Validated distance arrays and weights (the positive-weight ones); an array's NaN test is
    memoized in ``cache`` by ``id`` (one frame's categories pass the same arrays)."""
    ds = [np.asarray(d) for d in distances]
    if not ds:
        raise ValueError("rank fusion needs at least one distance array")
    e = ds[0].shape
    for i, d in enumerate(ds):
        if d.ndim != 1 or d.shape != e:
            raise ValueError(f"distance array {i} must have shape {e} like the first, got {d.shape}")
        key = (id(d), "no_nan")
        if cache is not None and key in cache:
            continue
        if np.isnan(d).any():
            raise ValueError(f"distance array {i} contains NaN")
        if cache is not None:
            cache[key] = (d,)  # the array itself keeps its id unique while cached
    if weights is None:
        w = np.ones(len(ds))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (len(ds),):
            raise ValueError(f"weights must have shape ({len(ds)},), got {w.shape}")
        if (w < 0).any() or not np.isfinite(w).all():
            raise ValueError(f"weights must be finite and non-negative, got {w.tolist()}")
    keep = w > 0
    if not keep.any():
        raise ValueError("at least one weight must be positive")
    return [d for d, k in zip(ds, keep) if k], w[keep]


def competition_ranks(d) -> np.ndarray:
    """0-based competition ranks: the number of entries strictly smaller than each.

    Parameters
    ----------
    d : ndarray of shape (E,)

    Returns
    -------
    ndarray of shape (E,), int64
    """
    d = np.asarray(d)
    if d.ndim != 1:
        raise ValueError(f"d must have shape (E,), got {d.shape}")
    n = d.shape[0]
    order = np.argsort(d)
    sd = d[order]
    start = np.empty(n, np.int64)
    if n:
        new_run = np.empty(n, bool)
        new_run[0] = True
        np.not_equal(sd[1:], sd[:-1], out=new_run[1:])
        np.maximum.accumulate(np.where(new_run, np.arange(n), 0), out=start)
    ranks = np.empty(n, np.int64)
    ranks[order] = start
    return ranks


def top_k(d, k: int) -> np.ndarray:
    """Indices of the ``k`` smallest values, ordered by (value, index); exact under ties.

    Parameters
    ----------
    d : ndarray of shape (E,)
    k : int

    Returns
    -------
    ndarray of shape (min(k, E),), int64
    """
    d = np.asarray(d)
    if d.ndim != 1:
        raise ValueError(f"d must have shape (E,), got {d.shape}")
    k = min(int(k), d.shape[0])
    if k <= 0:
        return np.zeros(0, np.int64)
    if k < d.shape[0]:
        v = np.partition(d, k - 1)[k - 1]
        idx = np.flatnonzero(d <= v)
    else:
        idx = np.arange(d.shape[0])
    order = np.lexsort((idx, d[idx]))[:k]
    return idx[order].astype(np.int64)


def rank_sum_scores(distances: Sequence[np.ndarray], *, weights=None) -> np.ndarray:
    """Composite score ``sum_f w_f rank_f`` of every entry (the full computation).

    Parameters
    ----------
    distances : sequence of F ndarrays of shape (E,)
    weights : array_like of shape (F,), optional
        Non-negative; default all ones.

    Returns
    -------
    ndarray of shape (E,), float64
    """
    ds, w = _check(distances, weights)
    score = np.zeros(ds[0].shape[0])
    for d, wf in zip(ds, w):
        score += wf * competition_ranks(d)
    return score


def _quantile_value(d: np.ndarray, m: int) -> float:
    """A value with about ``m`` entries of ``d`` below it, from a strided sample.

    Any threshold keeps :func:`rank_sum_top` exact (its bound uses the true count below the
    threshold); the sample only makes finding one cheap (4096 values instead of E).
    """
    step = max(1, d.shape[0] // 4096)
    sample = d[::step]
    j = min(sample.shape[0] - 1, max(0, int(np.ceil(m * sample.shape[0] / d.shape[0]))))
    return np.partition(sample, j)[j]


def _inside(d: np.ndarray, m: int, cache: dict | None):
    """For a threshold ``v`` with about ``m`` entries of ``d`` at or below it: the mask of those
    entries, their number, and every entry's rank bound (exact rank inside, the number inside
    outside); memoized in ``cache`` by ``(id(d), m)`` (one frame's categories share features
    and ``m``)."""
    key = (id(d), m)
    if cache is not None and key in cache:
        return cache[key][1:]
    ins = d <= _quantile_value(d, m)
    idx = np.flatnonzero(ins)
    # every entry strictly below an inside entry is inside: ranks within are global
    r = np.full(d.shape[0], idx.shape[0], np.int64)
    r[idx] = competition_ranks(d[idx])
    out = (ins, idx.shape[0], r)
    if cache is not None:
        cache[key] = (d,) + out  # the array itself keeps its id unique while cached
    return out


def rank_sum_top(distances: Sequence[np.ndarray], k: int, *, weights=None, cache: dict | None = None) -> np.ndarray:
    """The ``k`` entries of smallest composite rank-sum score (section 2.3), exactly.

    Parameters
    ----------
    distances : sequence of F ndarrays of shape (E,)
        Distances of every entry under each feature (smaller = more similar).
    k : int
        How many entries to return.
    weights : array_like of shape (F,), optional
        Per-feature weights ``w_f >= 0`` of the rank sum (default 1); features of weight 0
        are ignored.
    cache : dict, optional, keyword-only
        Per-feature work (thresholds, the entries under them, full ranks) shared by calls on
        the same distance arrays, e.g. the categories of one frame; the caller drops it when
        the arrays change. Never changes the result.

    Returns
    -------
    ndarray of shape (min(k, E),), int64
        Entry indices ordered by (composite score, index). Identical to sorting
        :func:`rank_sum_scores`, computed with the threshold test of the module docstring.
    """
    ds, w = _check(distances, weights, cache)
    n = ds[0].shape[0]
    k = min(int(k), n)
    if k <= 0:
        return np.zeros(0, np.int64)
    if len(ds) == 1:
        return top_k(ds[0], k)
    m = max(32 * k, 2048)
    while m < n - 1 and n > _FULL_BELOW:
        sets = [_inside(d, m, cache) for d in ds]
        counts = np.array([c for _, c, _ in sets], np.float64)
        any_in = sets[0][0].copy()
        for ins, _, _ in sets[1:]:
            any_in |= ins
        cand = np.flatnonzero(any_in)
        score = np.zeros(cand.shape[0])
        complete = np.ones(cand.shape[0], bool)
        for (ins, _, r), wf in zip(sets, w):
            score += wf * r[cand]
            complete &= ins[cand]
        bound = float(np.dot(w, counts))
        if (~complete).any():
            bound = min(bound, float(score[~complete].min()))
        full_idx, full_score = cand[complete], score[complete]
        if full_idx.shape[0] >= k:
            sel = top_k(full_score, k)  # ties by position = by entry index (cand is sorted)
            if full_score[sel[-1]] < bound:
                return full_idx[sel].astype(np.int64)
            # grow to the size the bound must reach (B ~ m * sum(w)), at least doubling
            m = max(2 * m, int(1.2 * full_score[sel[-1]] / w.sum()) + 1)
        else:
            m *= 4
    score = np.zeros(n)
    for d, wf in zip(ds, w):
        score += wf * _full_ranks(d, cache)
    return top_k(score, k)  # ordered by (score, index), like sorting all n


def _full_ranks(d: np.ndarray, cache: dict | None) -> np.ndarray:
    """:func:`competition_ranks` of ``d``, memoized in ``cache`` by ``id(d)``."""
    key = (id(d), "full")
    if cache is not None and key in cache:
        return cache[key][1]
    r = competition_ranks(d)
    if cache is not None:
        cache[key] = (d, r)
    return r
