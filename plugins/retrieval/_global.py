"""Retriever ``global``: every frame searches the whole library (no local part).

The pool is drawn as by :class:`~recogpose_plugins.retrieval.RankFusion` on its first
frame, from the whole library only; the default pool sizes are Table 2's "all global"
variant G, ``N_G = (35, 15, 15)`` (the same 65 nominal candidates as ``N_L + N_G``).
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from recogpose_core import StageParams

from ._rank_fusion import PoolSize, RankFusion, RetrievalParams, _union

__all__ = ["GlobalRetriever", "GlobalParams"]


class GlobalParams(RetrievalParams):
    """Params of :class:`GlobalRetriever`."""

    n_global: tuple[PoolSize, PoolSize, PoolSize] = Field(
        (35, 15, 15), description="Candidates from the whole library per category (composite, flow, silhouette); Table 2 G."
    )


class GlobalRetriever(RankFusion):
    """Full-library retrieval every frame: rank-sum composites, chamfer registration, mirrors, pruning."""

    name: ClassVar[str] = "global"
    Params: ClassVar[type[StageParams]] = GlobalParams

    def _radii(self) -> dict[str, float]:
        return {}  # no local search: any library d_n serves

    def _select(self, queries, state, previous, *, index):
        scores = self._score(queries, state, None)
        return _union(self._pick(scores, self.params.n_global)), state.n_entries
