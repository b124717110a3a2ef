"""Retriever ``local`` (section 3.5): search only the neighbourhood of the last pool.

After the first frame, the library is searched only inside the stored neighbourhoods
(D_psi < ``d_n`` = 12 units, eq 7) of the poses of the previous frame's pool: every view of
those poses is scored, nothing else. Inside that subset the pool is drawn exactly as by
:class:`~recogpose_plugins.retrieval.RankFusion`, with the subset taking the place of the
whole library: ``n_local`` from poses within ``local_radius`` of the previous candidates and
``n_global`` from the whole ``d_n`` neighbourhood. ``n_scored`` is the size of that subset
(the paper: about 4,000 entries per frame instead of over 60,000).

The first frame, and any frame after a lost one (``previous`` None), is searched globally.
The paper mentions, without using it, monitoring Q_frame to recover from drift with a full
search: ``recover_ratio`` does that (off by default, as in the paper).
"""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from recogpose_core import CandidatePool, StageParams

from ._rank_fusion import RankFusion, RankFusionParams, _union

__all__ = ["LocalRetriever", "LocalParams"]


class LocalParams(RankFusionParams):
    """Params of :class:`LocalRetriever`."""

    d_n: float = Field(12.0, gt=0.0, le=500.0, description="Search radius d_N (units, eq 7) around the last pool's poses; at most the library's d_n.")
    recover_ratio: float | None = Field(
        None,
        gt=1.0,
        le=1e6,
        description="Redo the frame with a full search when its best Q_frame exceeds this multiple of the "
        "previous frame's best (None: never, as in the paper).",
    )

    @model_validator(mode="after")
    def _check_radii(self):
        if self.global_stride != 1:
            raise ValueError("global_stride is a rank_fusion param; the local retriever searches only the d_n neighbourhood after the first frame")
        if self.local_radius > self.d_n:
            raise ValueError(f"local_radius ({self.local_radius}) must not exceed d_n ({self.d_n})")
        return self


class LocalRetriever(RankFusion):
    """Section 3.5 local retrieval: after the first frame only the d_N = 12 neighbourhood of the last pool is searched."""

    name: ClassVar[str] = "local"
    Params: ClassVar[type[StageParams]] = LocalParams

    def _radii(self) -> dict[str, float]:
        return {"d_n": float(self.params.d_n), **super()._radii()}

    def _select(self, queries, state, previous, *, index):
        if previous is None or len(previous) == 0:
            return super()._select(queries, state, None, index=index)
        p = self.params
        lib = state.library
        region = self._local_entries(lib, previous, p.d_n)
        near = self._local_entries(lib, previous, p.local_radius)
        scores = self._score(queries, state, region)
        picks = self._pick(scores, p.n_local, within=near)
        picks += self._pick(scores, p.n_global)
        return _union(picks), int(region.shape[0])

    def retrieve(self, observation, library, *, features, previous=None):
        pool = super().retrieve(observation, library, features=features, previous=previous)
        ratio = self.params.recover_ratio
        if (
            ratio is not None
            and previous is not None
            and len(previous)
            and len(pool)
            and pool.q_frame.min() > ratio * float(np.min(previous.q_frame))
        ):
            t0 = time.perf_counter()
            spent = dict(self._timings)
            full = super().retrieve(observation, library, features=features, previous=None)
            self._timings["total"] += spent["total"]
            self._timings["recovered"] = time.perf_counter() - t0
            return CandidatePool(
                index=full.index,
                entries=full.entries,
                mirrored=full.mirrored,
                registration=full.registration,
                q_frame=full.q_frame,
                n_scored=full.n_scored + pool.n_scored,
            )
        return pool
