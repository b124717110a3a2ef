"""Exact second-order Viterbi (min-sum) over candidate pools (eq 12).

The chain objective of eq 12 has unary terms (Q_frame), pair terms (anything that depends
on two successive frames: the flow match of eq 15 and the facing rule) and triple terms
(the momentum term of eq 14, which needs three frames). With one state per *pair* of
consecutive candidates, the dynamic programme is exact:

    V_1[i, j]  = U_0[i] + U_1[j] + P_1[i, j]
    V_f[j, k]  = min_i V_{f-1}[i, j] + T_f[i, j, k] + P_f[j, k] + U_f[k]

Time O(sum_f K_{f-2} K_{f-1} K_f), memory O(sum_f K_{f-1} K_f) for the back-pointers (one
byte each while pools hold at most 255 candidates). :func:`viterbi2` also trims decided
frames: once every surviving pair state traces back to the same candidate at some frame,
that frame and all before it are final, so only the undecided tail is kept (in practice a
few dozen frames), bounding memory on long videos without changing the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

__all__ = ["ChainSolution", "viterbi2", "FORBIDDEN"]

FORBIDDEN = 1e12
"""Cost standing in for infinity (eq 12's forbidden transitions) so a path always exists."""


@dataclass(frozen=True)
class ChainSolution:
    """Result of :func:`viterbi2`.

    Attributes
    ----------
    path : ndarray of shape (F,), int64
        Chosen candidate index per frame.
    cost : float
        Total objective of the path.
    max_tail : int
        Largest number of undecided frames held in memory at once.
    """

    path: np.ndarray
    cost: float
    max_tail: int


def viterbi2(
    unary: Sequence[np.ndarray],
    pair: Callable[[int], np.ndarray | None],
    triple: Callable[[int], np.ndarray | None],
    *,
    trim_every: int = 16,
) -> ChainSolution:
    """Minimize a chain objective with unary, pair and triple terms exactly.

    Parameters
    ----------
    unary : sequence of F arrays, each of shape (K_f,)
        Per-candidate costs.
    pair : callable
        ``pair(f)`` for ``f >= 1`` returns shape (K_{f-1}, K_f) or None (no pair term).
    triple : callable
        ``triple(f)`` for ``f >= 2`` returns shape (K_{f-2}, K_{f-1}, K_f) or None.
    trim_every : int, keyword-only
        How often (frames) to look for decided frames to release.

    Returns
    -------
    ChainSolution
    """
    n = len(unary)
    if n == 0:
        return ChainSolution(np.zeros(0, np.int64), 0.0, 0)
    u = [np.asarray(x, dtype=np.float64) for x in unary]
    for f, x in enumerate(u):
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"unary[{f}] must be a non-empty 1-D array, got shape {x.shape}")
    if n == 1:
        k = int(np.argmin(u[0]))
        return ChainSolution(np.array([k], np.int64), float(u[0][k]), 1)

    v = u[0][:, None] + u[1][None, :]
    p = pair(1)
    if p is not None:
        v = v + _checked(p, (u[0].size, u[1].size), "pair", 1)
    decided: list[int] = []          # final choices for frames 0 .. len(decided)-1
    back: list[np.ndarray] = []      # back[t] maps (s_{f-1}, s_f) -> s_{f-2} for f = base + t
    base = 2                         # frame of back[0]
    max_tail = 2
    for f in range(2, n):
        c = v[:, :, None] + u[f][None, None, :]
        t = triple(f)
        if t is not None:
            c = c + _checked(t, (u[f - 2].size, u[f - 1].size, u[f].size), "triple", f)
        p = pair(f)
        if p is not None:
            c = c + _checked(p, (u[f - 1].size, u[f].size), "pair", f)[None, :, :]
        idx = np.argmin(c, axis=0)
        v = np.take_along_axis(c, idx[None], axis=0)[0]
        back.append(idx.astype(np.uint8 if u[f - 2].size <= 255 else np.int32))
        max_tail = max(max_tail, len(back) + 2)
        if trim_every and len(back) % trim_every == 0:
            base, back = _trim(decided, back, base)
    j, k = np.unravel_index(int(np.argmin(v)), v.shape)
    cost = float(v[j, k])
    tail = [int(j), int(k)]          # frames n-2, n-1
    for t in range(len(back) - 1, -1, -1):
        tail.insert(0, int(back[t][tail[0], tail[1]]))
    # tail now covers frames base-2 .. n-1
    path = np.array(decided[: base - 2] + tail, dtype=np.int64)
    if path.shape[0] != n:  # pragma: no cover - internal consistency
        raise AssertionError(f"viterbi2 produced {path.shape[0]} states for {n} frames")
    return ChainSolution(path, cost, max_tail)


def _checked(a, shape, what, f):
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{what}({f}) must have shape {shape}, got {a.shape}")
    return a


def _trim(decided: list[int], back: list[np.ndarray], base: int):
    """Release frames on which every surviving state agrees (exactness preserved)."""
    last = back[-1]
    kj, kk = last.shape
    # trace every final pair state back; states are pairs (s_{f-1}, s_f)
    prev = np.repeat(np.arange(kj), kk)
    cur = np.tile(np.arange(kk), kj)
    agree_upto = None
    for t in range(len(back) - 1, -1, -1):
        s = back[t][prev, cur].astype(np.int64)
        cur, prev = prev, s
        # ``prev`` now holds s_{f-2} for f = base + t, i.e. frame base + t - 2
        if np.all(prev == prev[0]) and np.all(cur == cur[0]):
            agree_upto = t
            break
    if agree_upto is None:
        return base, back
    # frames base+agree_upto-2 and base+agree_upto-1 are decided (unique prev, cur)
    t = agree_upto
    fixed_prev, fixed_cur = int(prev[0]), int(cur[0])
    chain = [fixed_prev, fixed_cur]
    for tt in range(t - 1, -1, -1):
        chain.insert(0, int(back[tt][chain[0], chain[1]]))
    # chain covers frames base-2 .. base+t-1. The last two stay as the anchor of the
    # remaining back-pointers (back[t] re-derives them); frames before are final.
    decided.extend(chain[:-2])
    new_base = base + t
    return new_base, back[t:]
