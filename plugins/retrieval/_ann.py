"""Retriever ``ann``: rank-fusion retrieval over an approximate-nearest-neighbour shortlist.

For libraries too large for a linear scan (section 3.5's unrestricted motion needs millions of
entries; the paper's ~60,000 are scanned exactly, and :class:`RankFusion` stays the default).

Per library (once, cached): every entry gets a compact *per-view descriptor* made from its
stored features: the turning function (eq 8) and the half-chamfer boundary points (eq 9)
subsampled to ``descriptor_points`` evenly spaced samples, and the flow moments (eq 10),
each block divided by ``sqrt(samples)`` (so squared L2 is a mean per sample), divided by
its RMS spread over the library (so no block dominates) and multiplied by the retriever's
``weights``. One FAISS inverted-file index (``IndexIVFFlat``, exact L2 inside the probed
lists) is built per candidate category's feature set (composite, flow alone, silhouette), from
the memory-mapped descriptor arrays in blocks: the library is never loaded whole. The index
is written atomically next to the library (``<library>.ann/<key>.faiss``, the key hashing the
sha256 of the library's descriptor files and the descriptor params) and reused by every
later run; when that directory cannot be written it is kept in memory.

Per frame: each category's index returns the ``shortlist`` nearest entries to the frame's
compact descriptor (``nprobe`` lists probed); their union, plus the local set of section 2.3,
is then scored *exactly* by the features and goes through the same rank fusion (ranks are
taken within the shortlist), chamfer registration, mirrors and pruning as
:class:`RankFusion`. Only the rows scored are read from the memory-mapped arrays. A feature
that abstains in a frame (no flow observed: zero moments) is left out of the index query
as it is left out of the ranking: the composite then uses the silhouette index.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar, Mapping

import numpy as np
from pydantic import Field, model_validator

from recogpose_core import ConfigError, LibraryError, StageParams

from ._rank_fusion import RankFusion, RankFusionParams, _Prepared, _Scores, _union

__all__ = ["AnnRetriever", "AnnParams", "compact_descriptors"]

_FAISS_HINT = "install it with: pip install 'recogpose[ann]' (faiss-cpu)"
_BLOCK = 131072  # entries per block when reading the library's descriptor arrays


class AnnParams(RankFusionParams):
    """Params of :class:`AnnRetriever` (the pool sizes and scoring are :class:`RankFusion`'s)."""

    shortlist: int = Field(4000, ge=1, le=10_000_000, description="Entries each category's ANN index returns per frame (then scored exactly).")
    nprobe: int = Field(32, ge=1, le=1 << 20, description="Inverted lists probed per query (more: better recall, slower).")
    n_lists: int | None = Field(
        None, ge=1, le=1 << 20, description="Inverted lists of the index (None: 2 sqrt(E), at most 4096 and E / 39)."
    )
    descriptor_points: int = Field(
        32, ge=4, le=1024, description="Samples of the turning function and of the half-chamfer points in the compact descriptor."
    )
    cache: bool = Field(True, description="Write the index next to the library (<library>.ann/) and reuse it.")
    seed: int = Field(0, description="Seed of the k-means training sample of the index.")

    @model_validator(mode="after")
    def _check_global_stride(self):
        if self.global_stride != 1:
            raise ValueError("global_stride is a rank_fusion param; the ann retriever searches its shortlist every frame")
        return self


@dataclass(frozen=True)
class _Index:
    keys: tuple[str, ...]
    index: Any  # faiss.Index
    scale: Mapping[str, float]  # RMS spread of each feature block over the library


def _faiss():
    try:
        import faiss
    except ImportError:
        raise ConfigError(f"retriever 'ann' needs FAISS, which is not installed; {_FAISS_HINT}") from None
    return faiss


def compact_descriptors(desc: Mapping[str, np.ndarray], *, kinds: Mapping[str, str], points: int) -> dict[str, np.ndarray]:
    """Compact per-view descriptor blocks of a batch of entries (or of one query, B = 1).

    Parameters
    ----------
    desc : mapping of str to ndarray
        Feature key -> ``(B, ...)`` descriptors (``Feature.describe`` outputs): turning
        function ``(B, n)``, half-chamfer points ``(B, n, 2)``, flow moments ``(B, m)``.
    kinds : mapping of str to str
        Feature key -> ``"samples"`` (subsample along axis 1) or ``"vector"`` (as is).
    points : int, keyword-only
        Samples kept of a ``"samples"`` descriptor (evenly spaced indices).

    Returns
    -------
    dict of str to ndarray of shape (B, d_k), float32
        Each block flattened and divided by the square root of its number of samples.
    """
    out = {}
    for k, d in desc.items():
        a = np.asarray(d, dtype=np.float32)
        if kinds[k] == "samples" and a.shape[1] > points:
            a = a[:, np.rint(np.linspace(0, a.shape[1] - 1, points)).astype(np.int64)]
        n = a.shape[1] if a.ndim > 1 else 1
        out[k] = np.ascontiguousarray(a.reshape(a.shape[0], -1) / np.float32(np.sqrt(n)))
    return out


class AnnRetriever(RankFusion):
    """Rank-fusion retrieval scoring only an ANN (FAISS IVF) shortlist of the library, for very large libraries."""

    name: ClassVar[str] = "ann"
    Params: ClassVar[type[StageParams]] = AnnParams

    _memory: ClassVar[dict[str, _Index]] = {}  # process-wide: key -> index
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._indexes: dict[tuple[str, ...], _Index] = {}  # this library's indexes, by feature keys

    # ------------------------------------------------------------------ per library
    def _prepare(self, library, features) -> _Prepared:
        st = self._cached(library, features)
        if st is not None:
            return st
        # RankFusion's checks (descriptors present, features configured and built with the same
        # params) on a one-row view: nothing is prepared over the whole library
        have = getattr(library, "descriptors", None)
        if have is None:
            raise LibraryError(f"retriever {self.name!r} needs a PoseLibrary, got {type(library).__name__}")
        head = SimpleNamespace(descriptors={k: v[:1] for k, v in have.items()},
                               feature_configs=getattr(library, "feature_configs", {}), n_entries=1)
        checked = super()._prepare(head, features)
        self._state = _Prepared(library, checked.features, {}, int(library.n_entries))
        self._indexes = {}
        return self._state

    def _kinds(self) -> dict[str, str]:
        p = self.params
        return {k: ("vector" if k == p.flow_moments else "samples") for k in self.feature_keys}

    def _index_for(self, keys: tuple[str, ...], state: _Prepared) -> _Index:
        idx = self._indexes.get(keys)
        if idx is None:
            idx = self._indexes[keys] = self._load_or_build(keys, state.library)
        return idx

    def _key(self, keys, library) -> str:
        p = self.params
        arrays = (getattr(library, "manifest", None) or {}).get("arrays", {})
        sums = {k: arrays.get(f"desc_{k}.npy", {}).get("sha256") for k in keys}
        if not all(sums.values()):  # no checksums: identity of this object only (memory cache)
            sums = {"object": f"{id(library)}"}
        spec = {"keys": list(keys), "sha256": sums, "points": p.descriptor_points, "n_lists": p.n_lists,
                "weights": {k: float(p.weights.get(k, 1.0)) for k in keys}, "kinds": self._kinds(), "seed": p.seed,
                "n_entries": int(library.n_entries), "v": 2}
        return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:24]

    def _load_or_build(self, keys, library) -> _Index:
        faiss = _faiss()
        key = self._key(keys, library)
        with self._lock:
            hit = self._memory.get(key)
            path = getattr(library, "path", None)
            cache_dir = Path(str(path) + ".ann") if (self.params.cache and path is not None) else None
            f_index = cache_dir / f"{key}.faiss" if cache_dir else None
            f_meta = cache_dir / f"{key}.json" if cache_dir else None
            on_disk = f_index is not None and f_index.is_file() and f_meta.is_file()
            if hit is None and on_disk:
                try:
                    meta = json.loads(f_meta.read_text())
                    index = faiss.read_index(str(f_index), faiss.IO_FLAG_MMAP | faiss.IO_FLAG_READ_ONLY)
                    hit = _Index(tuple(keys), index, meta["scale"])
                except (OSError, RuntimeError, KeyError, json.JSONDecodeError):
                    hit, on_disk = None, False  # unreadable cache: rebuild it
            if hit is None:
                hit = self._build(keys, library, faiss)
            if f_index is not None and not on_disk:
                try:  # atomically: temporary names, then rename (index last: it marks completion)
                    cache_dir.mkdir(parents=True, exist_ok=True)
                    tag = f".tmp-{uuid.uuid4().hex[:8]}"
                    faiss.write_index(hit.index, str(f_index) + tag)
                    Path(str(f_meta) + tag).write_text(json.dumps({"keys": list(keys), "scale": dict(hit.scale)}))
                    os.replace(str(f_meta) + tag, f_meta)
                    os.replace(str(f_index) + tag, f_index)
                except (OSError, RuntimeError):
                    pass  # read-only library location: the index stays in memory
            self._memory[key] = hit
            return hit

    def _blocks(self, library, keys, rows=None):
        """Compact descriptors (unscaled) of ``rows`` (or all entries, block by block)."""
        desc, kinds, pts = library.descriptors, self._kinds(), self.params.descriptor_points
        if rows is not None:
            yield compact_descriptors({k: desc[k][rows] for k in keys}, kinds=kinds, points=pts)
            return
        n = int(library.n_entries)
        for e0 in range(0, n, _BLOCK):
            yield compact_descriptors({k: desc[k][e0:e0 + _BLOCK] for k in keys}, kinds=kinds, points=pts)

    def _stack(self, blocks: Mapping[str, np.ndarray], keys, scale) -> np.ndarray:
        w = self.params.weights
        return np.ascontiguousarray(np.concatenate(
            [blocks[k] * np.float32(float(w.get(k, 1.0)) / scale[k]) for k in keys], axis=1), dtype=np.float32)

    def _build(self, keys, library, faiss) -> _Index:
        n = int(library.n_entries)
        p = self.params
        n_lists = p.n_lists or int(max(1, min(4096, 2.0 * np.sqrt(n), n // 39)))
        n_lists = max(1, min(n_lists, n))
        n_train = int(min(n, max(40 * n_lists, 20000)))  # FAISS wants >= 39 points per list
        rng = np.random.default_rng(p.seed)
        train_rows = np.sort(rng.choice(n, size=n_train, replace=False))
        sample = next(self._blocks(library, keys, train_rows))
        scale = {}
        for k in keys:
            spread = float(np.sqrt(np.mean(np.sum((sample[k] - sample[k].mean(axis=0)) ** 2, axis=1))))
            scale[k] = spread if spread > 0 and np.isfinite(spread) else 1.0
        x = self._stack(sample, keys, scale)
        quantizer = faiss.IndexFlatL2(x.shape[1])
        index = faiss.IndexIVFFlat(quantizer, x.shape[1], n_lists, faiss.METRIC_L2)
        index.cp.seed = int(p.seed)
        index.cp.niter = 10  # k-means rounds: the lists only partition the search, exact L2 inside
        index.train(x)
        for block in self._blocks(library, keys):
            index.add(self._stack(block, keys, scale))
        return _Index(tuple(keys), index, scale)

    # ------------------------------------------------------------------ per frame
    def shortlist(self, queries: Mapping[str, np.ndarray | None], state: _Prepared) -> np.ndarray:
        """Sorted unique entries returned by the ANN indexes of the categories (``shortlist`` each).

        Parameters
        ----------
        queries : mapping of str to ndarray or None
            The frame's descriptors by feature key (None: not available).
        state : the prepared library.

        Returns
        -------
        ndarray of shape (S,), int64
        """
        p = self.params
        active = {k for k, q in queries.items() if q is not None and np.any(q)}  # zero flow moments abstain
        found = []
        for cat in self._category_keys():
            keys = tuple(k for k in cat if k in active and float(p.weights.get(k, 1.0)) > 0)
            if not keys:
                continue
            idx = self._index_for(keys, state)
            q = self._stack(compact_descriptors({k: np.asarray(queries[k])[None] for k in keys}, kinds=self._kinds(),
                                                points=p.descriptor_points), keys, idx.scale)
            _, ids = idx.index.search(q, min(int(p.shortlist), state.n_entries),
                                      params=_faiss().SearchParametersIVF(nprobe=int(p.nprobe)))
            found.append(ids[0][ids[0] >= 0])
        if not found:
            return np.zeros(0, np.int64)
        return np.unique(np.concatenate(found).astype(np.int64))

    def _score(self, queries, state: _Prepared, rows) -> _Scores:
        """Exact feature distances over ``rows`` only, prepared from those rows of the memory-mapped arrays."""
        if rows is None:  # never the whole library here
            raise AssertionError("the ann retriever scores shortlists only")
        rows = np.asarray(rows, dtype=np.int64)
        desc = state.library.descriptors
        sub = _Prepared(state.library, state.features,
                        {k: f.prepare(desc[k][rows]) for k, f in state.features.items()}, int(rows.shape[0]))
        got = super()._score(queries, sub, None)
        return _Scores(rows, got.dist)

    def _select(self, queries, state: _Prepared, previous, *, index):
        p = self.params
        n_l, n_g = np.asarray(p.n_local), np.asarray(p.n_global)
        short = self.shortlist(queries, state)
        if previous is None or len(previous) == 0:
            if short.shape[0] == 0:
                return short, 0
            scores = self._score(queries, state, short)
            return _union(self._pick(scores, n_l + n_g)), int(short.shape[0])
        local = self._local_entries(state.library, previous, p.local_radius)
        rows = np.union1d(short, local)
        scores = self._score(queries, state, rows)
        picks = self._pick(scores, n_l, within=local)
        if n_g.any() and short.shape[0]:
            picks += self._pick(scores, n_g, within=short)
        return _union(picks), int(rows.shape[0])
