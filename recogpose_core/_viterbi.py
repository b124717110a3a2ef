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

:class:`OnlineViterbi2` is the same programme fed one frame at a time (``viterbi2`` runs it over
a whole chain): a frame's choice is *final* as soon as every surviving path agrees on it (an
exact early decision, the same as the offline path), and :meth:`OnlineViterbi2.best` gives the
fixed-lag decision for a frame not yet final (the best path to the newest frame, traced back).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

__all__ = ["ChainSolution", "OnlineViterbi2", "viterbi2", "FORBIDDEN"]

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
    horizon : int
        Decision horizon: the most frames that arrived after a frame before its choice was
        final (every surviving path agreed on it, or the chain ended; checked every
        ``trim_every`` frames). A fixed-lag decision with at least this lag is the exact path.
    """

    path: np.ndarray
    cost: float
    max_tail: int
    horizon: int = 0




class OnlineViterbi2:
    """The programme of :func:`viterbi2`, fed frame by frame (streaming decisions).

    Parameters
    ----------
    check_every : int, keyword-only
        How often (frames pushed) to look for frames every surviving path agrees on; those are
        final (:attr:`n_final`, :meth:`pop_final`) and released from memory. 1 = every frame
        (earliest exact decisions).
    predecessors : int, optional, keyword-only
        An approximation (None = exact): each state ``(s_{f-1}, s_f)`` takes its predecessor
        among the ``predecessors`` states ``(s_{f-2}, s_{f-1})`` of lowest value for its
        ``s_{f-1}`` only, when the triple term is given as a function of those rows (:meth:`push`);
        the triple term is then evaluated for ``predecessors * K_{f-1} * K_f`` triples instead of
        ``K_{f-2} K_{f-1} K_f``. A path whose every step is among them is still found.

    Notes
    -----
    Memory is the undecided tail: one (K_{f-1}, K_f) array of back-pointers per frame that
    is not yet final, plus the (K_{n-2}, K_{n-1}) value table. The pushed terms are the
    same sums in the same order as :func:`viterbi2`, so the final choices are its path.
    """

    def __init__(self, *, check_every: int = 1, predecessors: int | None = None):
        if check_every < 0:
            raise ValueError(f"check_every must be >= 0, got {check_every}")
        if predecessors is not None and predecessors < 1:
            raise ValueError(f"predecessors must be >= 1 or None, got {predecessors}")
        self.check_every = int(check_every)
        self.predecessors = None if predecessors is None else int(predecessors)
        self.n = 0                       # frames pushed
        self.n_final = 0                 # frames 0 .. n_final-1 are final
        self.max_tail = 0
        self.horizon = 0
        self._u0: np.ndarray | None = None
        self._v: np.ndarray | None = None          # (K_{n-2}, K_{n-1})
        self._sizes: list[int] = []                # K of the last two frames
        self._back: list[np.ndarray] = []          # back[t]: frame base + t, (s_{f-1}, s_f) -> s_{f-2}
        self._base = 2
        self._final: list[int] = []                # final choices not yet popped
        self._popped = 0                           # frames already popped
        self._cost = 0.0
        self._reach: dict[int, np.ndarray] = {}    # see _trim

    # ---------------------------------------------------------------- feeding
    def push(self, unary, pair=None, triple=None) -> None:
        """Add the next frame ``f = n``.

        Parameters
        ----------
        unary : array_like of shape (K_f,)
        pair : array_like of shape (K_{f-1}, K_f), optional
            Pair term with the previous frame (ignored for the first frame).
        triple : array_like of shape (K_{f-2}, K_{f-1}, K_f), or callable, optional
            Triple term (used from the third frame on). A callable ``triple(rows)`` returns it for
            ``rows=None``, and for ``rows`` of shape (M, K_{f-1}) the (M, K_{f-1}, K_f) array of
            ``T[rows[m, j], j, k]`` (what ``predecessors`` evaluates).
        """
        f = self.n
        u = np.asarray(unary, dtype=np.float64)
        if u.ndim != 1 or u.size == 0:
            raise ValueError(f"unary[{f}] must be a non-empty 1-D array, got shape {u.shape}")
        if f == 0:
            self._u0 = u
        elif f == 1:
            v = self._u0[:, None] + u[None, :]
            if pair is not None:
                v = v + _checked(pair, (self._u0.size, u.size), "pair", 1)
            self._v, self._u0 = v, None
        else:
            k2, k1 = self._v.shape
            m = self.__dict__.get("predecessors")  # (a solver pickled before it had them: exact)
            rows = None
            if callable(triple) and m is not None and k2 > m:  # the m lowest states (s_{f-2}, s_{f-1}) per s_{f-1}
                rows = np.sort(np.argpartition(self._v, m - 1, axis=0)[:m], axis=0)
                c = np.take_along_axis(self._v, rows, axis=0)[:, :, None] + u[None, None, :]
                c += _checked(triple(rows), (m, k1, u.size), "triple", f)
            else:
                c = self._v[:, :, None] + u[None, None, :]
                if triple is not None:  # in place: the same sums in the same order, no temporaries
                    c += _checked(triple(None) if callable(triple) else triple, (k2, k1, u.size), "triple", f)
            if pair is not None:
                c += _checked(pair, (k1, u.size), "pair", f)[None, :, :]
            idx = np.argmin(c, axis=0)
            self._v = np.take_along_axis(c, idx[None], axis=0)[0]  # the minima: the values at idx
            if rows is not None:  # back to the candidates of frame f-2
                idx = rows[idx, np.arange(k1)[:, None]]
            self._back.append(idx.astype(np.uint8 if k2 <= 255 else np.int32))
        self.n = f + 1
        self.max_tail = max(self.max_tail, min(self.n, len(self._back) + 2))
        if f >= 2 and self.check_every and len(self._back) % self.check_every == 0:
            self._trim()

    def finish(self) -> float:
        """End of the chain: every frame becomes final (the offline path). Returns its cost."""
        if self.n == 0 or self.n_final == self.n:
            return self._cost
        if self.n == 1:
            k = int(np.argmin(self._u0))
            self._cost = float(self._u0[k])
            self._extend([k], first=0)
            return self._cost
        j, k = np.unravel_index(int(np.argmin(self._v)), self._v.shape)
        self._cost = float(self._v[j, k])
        tail = [int(j), int(k)]          # frames n-2, n-1
        for t in range(len(self._back) - 1, -1, -1):
            tail.insert(0, int(self._back[t][tail[0], tail[1]]))
        self._extend(tail, first=self._base - 2)
        self._back = []
        self._reach = {}
        return self._cost

    # ---------------------------------------------------------------- decisions
    def pop_final(self) -> list[int]:
        """Choices of the frames that became final since the last call, in frame order."""
        out, self._final = self._final, []
        self._popped += len(out)
        return out

    def best(self, frame: int) -> int:
        """Fixed-lag decision for ``frame``: its state on the best path to the newest frame.

        Equals the final choice when the frame is final (or becomes the same whenever
        every surviving path already agrees on it).
        """
        if not 0 <= frame < self.n:
            raise ValueError(f"frame {frame} is not among the {self.n} frames pushed")
        if frame < self.n_final:
            k = frame - self._popped
            if k < 0:
                raise ValueError(f"frame {frame} is final and was already popped")
            return self._final[k]
        if self.n == 1:
            return int(np.argmin(self._u0))
        j, k = np.unravel_index(int(np.argmin(self._v)), self._v.shape)
        a, b, fa = int(j), int(k), self.n - 2   # states of frames fa, fa + 1
        if frame == self.n - 1:
            return b
        while fa > frame:
            a, b = int(self._back[fa + 1 - self._base][a, b]), a
            fa -= 1
        return a

    def release(self, frame: int) -> None:
        """Frames before ``frame`` will not be asked for (a stream handed them out already).

        Their back-pointers are dropped, so memory stays bounded by the lag on a chain whose
        surviving paths never agree. They count as final with choice -1 in :meth:`pop_final`;
        every later decision (exact or :meth:`best`) is unchanged.
        """
        frame = min(int(frame), self.n - 2)
        if frame <= self.n_final or self.n < 3:
            return
        drop = frame + 2 - self._base  # back[t] is frame base + t; tracing to `frame` needs frames >= frame + 2
        if drop > 0:
            self._back = self._back[drop:]
            self._base += drop
            self._forget_reach()
        self._final.extend([-1] * (frame - self.n_final))
        self.n_final = frame

    # ---------------------------------------------------------------- internals
    def _extend(self, chain: list[int], *, first: int) -> None:
        """``chain`` holds frames ``first ..``; append the ones not final yet."""
        new = chain[self.n_final - first:]
        if new:
            self.horizon = max(self.horizon, self.n - 1 - self.n_final)
        self._final.extend(int(c) for c in new)
        self.n_final += len(new)

    def _trim(self) -> None:
        """Make final the frames every surviving state agrees on; release their pointers.

        The surviving states are traced back as their distinct ``(s_{f-2}, s_{f-1})`` pairs (paths
        merge within a few frames, so the sets shrink fast); all agree at a frame when one pair is
        left. Each frame's set is kept: newer states trace back through older ones, so a frame's set
        only shrinks from one trim to the next, and once it is the one kept, the older frames' sets
        are the kept ones too (none of which is a single pair), and the trace stops there.
        """
        back, base = self._back, self._base
        reach = self.__dict__.setdefault("_reach", {})  # frame of s_{f-1} -> codes of its pairs (int32, sorted)
        kj, kk = back[-1].shape
        prev = np.repeat(np.arange(kj), kk)
        cur = np.tile(np.arange(kk), kj)
        for t in range(len(back) - 1, -1, -1):
            s = back[t][prev, cur].astype(np.int64)
            # the distinct pairs (s_{f-2}, s_{f-1}) of frame f = base + t, coded s_{f-2} * K_{f-1} + s_{f-1}
            k_cur = back[t].shape[0]
            seen = np.zeros((int(s.max()) + 1) * k_cur, bool)
            seen[s * k_cur + prev] = True
            code = np.flatnonzero(seen)
            prev, cur = code // k_cur, code % k_cur  # prev: frame base + t - 2, cur: frame base + t - 1
            if code.shape[0] == 1:
                chain = [int(prev[0]), int(cur[0])]
                for tt in range(t - 1, -1, -1):
                    chain.insert(0, int(back[tt][chain[0], chain[1]]))
                # chain covers frames base-2 .. base+t-1, all final; the last two stay the
                # anchor of the remaining pointers (back[t] re-derives them)
                self._extend(chain, first=base - 2)
                self._base = base + t
                self._back = back[t:]
                self._forget_reach()
                return
            key = base + t - 1
            kept = reach.get(key)
            if kept is not None and np.array_equal(kept, code):
                return
            reach[key] = code.astype(np.int32)

    def _forget_reach(self) -> None:
        """Drop the kept pair sets of frames before the anchor (``_trim``)."""
        reach = self.__dict__.setdefault("_reach", {})
        for key in [k for k in reach if k < self._base - 1]:
            del reach[key]


def viterbi2(
    unary: Sequence[np.ndarray],
    pair: Callable[[int], np.ndarray | None],
    triple: Callable[[int], np.ndarray | None],
    *,
    trim_every: int = 16,
    predecessors: int | None = None,
) -> ChainSolution:
    """Minimize a chain objective with unary, pair and triple terms exactly.

    Parameters
    ----------
    unary : sequence of F arrays, each of shape (K_f,)
        Per-candidate costs.
    pair : callable
        ``pair(f)`` for ``f >= 1`` returns shape (K_{f-1}, K_f) or None (no pair term).
    triple : callable
        ``triple(f)`` for ``f >= 2`` returns shape (K_{f-2}, K_{f-1}, K_f) or None (or a callable of the
        rows, :meth:`OnlineViterbi2.push`).
    trim_every : int, keyword-only
        How often (frames) to look for decided frames to release.
    predecessors : int, optional, keyword-only
        :class:`OnlineViterbi2`'s approximation (None = exact; ``triple(f)`` may then return a callable).

    Returns
    -------
    ChainSolution
    """
    solver = OnlineViterbi2(check_every=trim_every, predecessors=predecessors)
    for f, u in enumerate(unary):
        solver.push(u, pair(f) if f >= 1 else None, triple(f) if f >= 2 else None)
    cost = solver.finish()
    path = np.array(solver.pop_final(), dtype=np.int64)
    if path.shape[0] != len(unary):  # pragma: no cover - internal consistency
        raise AssertionError(f"viterbi2 produced {path.shape[0]} states for {len(unary)} frames")
    return ChainSolution(path, cost, solver.max_tail, solver.horizon)


def _checked(a, shape, what, f):
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{what}({f}) must have shape {shape}, got {a.shape}")
    return a
