"""Retriever ``ann``: FAISS shortlist + the exact rank-fusion machinery.

Uses the stick-figure library of test_retrieval.py (same directory) and, for recall, a
larger synthetic library of smooth random descriptors written in the real on-disk format.
"""

import numpy as np
import pytest

pytest.importorskip("faiss")

from recogpose_core import rank_sum_top  # noqa: E402
from recogpose_core._library import PoseLibrary, write_library  # noqa: E402
from recogpose_plugins.retrieval import AnnRetriever, RankFusion  # noqa: E402
from test_retrieval import FEATURES, build, entry, obs_frame  # noqa: E402


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return build(tmp_path_factory.mktemp("ann"))


def _same_pool(a, b):
    np.testing.assert_array_equal(a.entries, b.entries)
    np.testing.assert_array_equal(a.mirrored, b.mirrored)
    np.testing.assert_allclose(a.registration, b.registration)
    np.testing.assert_allclose(a.q_frame, b.q_frame)


def test_full_shortlist_reproduces_rank_fusion_exactly(library):
    """With a shortlist of the whole library the ANN retriever is the exact one (same code path)."""
    exact = RankFusion()
    ann = AnnRetriever(shortlist=library.n_entries, n_lists=4, nprobe=4, cache=False)
    prev_e = prev_a = None
    for i, (p, v) in enumerate([(9, 2), (10, 2), (11, 3)]):
        ob = obs_frame(p, v, index=i, flow=i > 0)
        pe = exact.retrieve(ob, library, features=FEATURES, previous=prev_e)
        pa = ann.retrieve(ob, library, features=FEATURES, previous=prev_a)
        _same_pool(pa, pe)
        prev_e, prev_a = pe, pa
    assert pa.entries[0] == entry(11, 3)


def test_small_shortlist_still_finds_the_entry_and_scores_less(library):
    ann = AnnRetriever(shortlist=20, n_lists=4, nprobe=2, cache=False)
    pool = ann.retrieve(obs_frame(9, 2), library, features=FEATURES)
    assert pool.entries[0] == entry(9, 2)
    assert pool.n_scored < library.n_entries


def test_index_is_cached_next_to_the_library_and_reused(library, monkeypatch):
    ann = AnnRetriever(n_lists=4)
    ann.retrieve(obs_frame(9, 2), library, features=FEATURES)
    cached = sorted(p.suffix for p in (library.path.parent / (library.path.name + ".ann")).iterdir())
    assert cached and set(cached) == {".faiss", ".json"} and not any("tmp" in s for s in cached)
    AnnRetriever._memory.clear()

    def no_build(*a, **k):
        raise AssertionError("the cached index should have been read, not rebuilt")

    monkeypatch.setattr(AnnRetriever, "_build", no_build)
    again = AnnRetriever(n_lists=4).retrieve(obs_frame(9, 2), library, features=FEATURES)
    assert again.entries[0] == entry(9, 2)


def test_ann_recall_on_a_synthetic_library(tmp_path, library):
    """The shortlist holds >= 90 % of the exact composite top 30 on a library made by replicating the
    stick-figure descriptors 40 times with small noise (queries: observations rendered anew)."""
    rng = np.random.default_rng(3)
    reps = 40
    P, A = library.n_poses * reps, library.n_views
    E = P * A
    desc = {}
    for k, v in library.descriptors.items():
        base = np.tile(np.asarray(v), (reps,) + (1,) * (v.ndim - 1))
        desc[k] = (base + 0.03 * np.std(v) * rng.standard_normal(base.shape)).astype(np.float32)
    arrays = {
        "poses": np.zeros((P, 20, 3), np.float32), "prev_poses": np.zeros((P, 20, 3), np.float32),
        "facing_deg": np.zeros(P), "clip_index": np.zeros(P, np.int16), "frame_index": np.arange(P, dtype=np.int32),
        "azimuths_deg": np.arange(A) * 90.0, "boundary_points": np.tile(np.asarray(library.boundary_points), (reps, 1, 1)),
        "chain_codes": np.zeros(E, np.uint8), "chain_offsets": np.arange(E + 1), "chain_start": np.zeros((E, 2)),
        "view_scale": np.ones(E), "view_center": np.zeros((E, 2)), "nbr_indptr": np.zeros(P + 1, np.int64),
        "nbr_indices": np.zeros(0, np.int32), "nbr_dist": np.zeros(0, np.float32),
        "part_lowres": np.zeros((E, 4, 4), np.int8), "depth_lowres": np.zeros((E, 4, 4), np.float16),
    }
    arrays.update({f"desc_{k}": v for k, v in desc.items()})
    manifest = {
        "features": {k: {"plugin": f.name, "params": f.params.model_dump(mode="json"), "shape": list(desc[k].shape[1:])}
                     for k, f in FEATURES.items()},
        "params": {"d_n": 12.0, "fps": 60.0}, "clips": [{"name": "random"}], "cm_per_unit": 1.0,
        "lowres": {"size": 4, "scale": 0.1, "center": [1.5, 1.5]},
    }
    lib = PoseLibrary.open(write_library(tmp_path / "rand", arrays=arrays, manifest=manifest), mmap=True)
    assert all(isinstance(v, np.memmap) for v in lib.descriptors.values())  # memory-mapped, not loaded
    ann = AnnRetriever(shortlist=300, cache=False)
    state = ann._prepare(lib, FEATURES)
    hits, total = 0, 0
    for i, (p, v) in enumerate([(3, 1), (9, 2), (15, 4), (20, 5), (12, 0)]):
        q = {k: np.asarray(f.describe(obs_frame(p, v, index=i)), np.float32) for k, f in FEATURES.items()}
        exact = rank_sum_top([FEATURES[k].distances(q[k], desc[k]) for k in FEATURES], 30)
        short = ann.shortlist(q, state)
        assert short.shape[0] <= 3 * 300
        hits += np.isin(exact, short).sum()
        total += exact.shape[0]
    assert hits / total >= 0.9, hits / total


def test_missing_faiss_names_the_extra(library, monkeypatch):
    import sys

    from recogpose_core import ConfigError

    monkeypatch.setitem(sys.modules, "faiss", None)
    monkeypatch.setattr(AnnRetriever, "_memory", {})
    with pytest.raises(ConfigError, match=r"pip install 'recogpose\[ann\]'"):
        AnnRetriever(cache=False).retrieve(obs_frame(9, 2), library, features=FEATURES)
