"""The fast paths of retrieval equal their references on tiny synthetic libraries: the
rank fusion's shared per-frame work, and the cache-sized blocks of the distance kernels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recogpose_core._ranking import rank_sum_scores, rank_sum_top, top_k
from recogpose_plugins.features import HalfChamfer, TurningAngle, _blocks
from recogpose_plugins.features._chamfer import _lookup_sums
from recogpose_plugins.retrieval._rank_fusion import RankFusion, _all_equal, _Scores


def _reference_top(ds, k, weights=None):
    """Sort the full composite scores: (score, index)."""
    score = rank_sum_scores(ds, weights=weights)
    return np.lexsort((np.arange(score.shape[0]), score))[:k]


def _distances(rng, n, *, ties: bool):
    """Three correlated distance arrays of n entries (float32, float32, float64), ties optional."""
    base = rng.random(n)
    ds = [base + 0.3 * rng.random(n), base + 0.5 * rng.random(n), base + 0.8 * rng.random(n)]
    if ties:
        ds = [np.round(d * 40) / 40 for d in ds]  # many equal values
    return [ds[0].astype(np.float32), ds[1].astype(np.float32), ds[2]]


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("n", [300, 6000])
def test_rank_sum_top_with_a_shared_cache_equals_the_full_sort(n, ties):
    """The categories of one frame share one cache (composite, then the silhouette pair, then
    the composite again with other weights): each pick equals sorting the full scores."""
    rng = np.random.default_rng(n + ties)
    ds = _distances(rng, n, ties=ties)
    cache: dict = {}
    for feats, k, w in ((ds, 10, None), (ds[:2], 5, None), (ds, 20, [1.0, 2.0, 0.5]), (ds[:2], 40, [0.0, 1.0])):
        got = rank_sum_top(feats, k, weights=w, cache=cache)
        np.testing.assert_array_equal(got, _reference_top(feats, k, w))
        np.testing.assert_array_equal(got, rank_sum_top(feats, k, weights=w))  # without a cache
    if n > 4096:
        assert cache  # the threshold path filled it


def test_rank_fusion_picks_with_the_frame_memo_equal_fresh_picks():
    """_pick over one frame's scores twice (the memo then holds every feature's work), and
    inside a local subset, against picks with a fresh memo."""
    rng = np.random.default_rng(3)
    n = 5000
    ds = _distances(rng, n, ties=True)
    keys = ("turning_angle", "half_chamfer", "flow_moments")
    r = RankFusion()
    r._timings = {"rank": 0.0, "rank_cpu": 0.0}
    scores = _Scores(None, dict(zip(keys, ds)))
    within = np.sort(rng.choice(n, 1500, replace=False))
    first = r._pick(scores, (10, 5, 5))
    again = r._pick(scores, (10, 5, 5))
    fresh = r._pick(_Scores(None, dict(zip(keys, ds))), (10, 5, 5))
    local = r._pick(scores, (20, 10, 10), within=within)
    for a, b in zip(first + again, fresh + fresh):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(first[0], _reference_top(ds, 10))
    np.testing.assert_array_equal(first[1], top_k(ds[2], 5))
    np.testing.assert_array_equal(first[2], _reference_top(ds[:2], 5))
    np.testing.assert_array_equal(local[0], within[_reference_top([d[within] for d in ds], 20)])
    np.testing.assert_array_equal(local[2], within[_reference_top([d[within] for d in ds[:2]], 10)])


def test_all_equal_matches_min_equals_max():
    for d in (np.zeros(0), np.ones(5), np.r_[np.ones(3000), 2.0], np.r_[2.0, np.ones(3000)],
              np.r_[np.ones(2000), np.nan], np.r_[np.nan, np.ones(5)], np.full(4000, 0.25, np.float32)):
        assert _all_equal(d) == bool(d.shape[0] and d.min() == d.max())


@pytest.mark.parametrize("block", [1, 7, 32, 100, 2048])
def test_turning_blocks_equal_one_subtract_abs_reduce(monkeypatch, block):
    """Any cache block gives the bits of the whole-array |a - b| and one row reduce."""
    rng = np.random.default_rng(block)
    lib = rng.normal(size=(301, 16)).astype(np.float32)
    q = rng.normal(size=16).astype(np.float32)
    ta = TurningAngle(n_points=16)
    want = cv2.reduce(np.abs(lib - q[None]), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel() * np.float32(1 / 16)
    monkeypatch.setattr(_blocks, "CACHE_ROWS", block)
    rows = np.array([300, 0, 5, 5, 17])
    np.testing.assert_array_equal(ta.score(q, ta.prepare(lib)), want)
    np.testing.assert_array_equal(ta.score(q, ta.prepare(lib), rows), want[rows])
    np.testing.assert_allclose(ta.score(q, ta.prepare(lib)), np.abs(lib - q).mean(1), rtol=1e-5)
    assert ta.score(q, ta.prepare(lib), np.zeros(0, int)).shape == (0,)


@pytest.mark.parametrize("block", [1, 31, 64, 100, 4096])
def test_chamfer_lookup_blocks_equal_one_remap(monkeypatch, block):
    """Row sums of the table lookups in cache blocks = one remap of the whole maps."""
    rng = np.random.default_rng(block)
    dt = rng.random((60, 60)).astype(np.float32)
    rows, n = 333, 40  # 32 rows per remap row: 10 full map rows and a padded rest
    mx = rng.integers(0, 60, (rows, n)).astype(np.float32)
    my = rng.integers(0, 60, (rows, n)).astype(np.float32)
    ref = _lookup_sums(dt, mx, my)
    monkeypatch.setattr(_blocks, "CACHE_ROWS", block)
    np.testing.assert_array_equal(_lookup_sums(dt, mx, my), ref)
    np.testing.assert_allclose(ref, dt[my.astype(int), mx.astype(int)].sum(1), rtol=1e-5)
    hc = HalfChamfer(n_points=16)
    pts = rng.uniform(-0.6, 0.6, size=(90, 16, 2)).astype(np.float32)
    prep = hc.prepare(pts)
    got = hc.score(pts[3], prep)
    monkeypatch.setattr(_blocks, "CACHE_ROWS", 1 << 20)
    np.testing.assert_array_equal(got, hc.score(pts[3], prep))
    assert got[3] == 0.0


@pytest.mark.parametrize("rows", [1, 7, 8, 9, 40])
def test_flow_moment_row_distances_equal_flow_distance(rows, monkeypatch):
    """The blocked differences against the tiled query = ``flow_distance`` bit for bit, for
    any number of rows around the block size (8 here), and through the feature's score."""
    from recogpose_core import flow_distance
    from recogpose_plugins.features import FlowMoments
    from recogpose_plugins.features._flow_moments import _row_distances

    monkeypatch.setattr(_blocks, "CACHE_ROWS", 8)
    rng = np.random.default_rng(rows)
    lib = rng.normal(size=(rows, 10)) * rng.uniform(1e-3, 1e2, (rows, 1))
    q = rng.normal(size=10).astype(np.float32)
    want = flow_distance(q, lib)
    np.testing.assert_array_equal(_row_distances(q, lib), want)
    f = FlowMoments()
    prepared = f.prepare(lib.astype(np.float32))
    np.testing.assert_array_equal(f.score(q, prepared), flow_distance(q, prepared))
    sub = np.sort(rng.choice(rows, max(1, rows // 2), replace=False))
    np.testing.assert_array_equal(f.score(q, prepared, sub), flow_distance(q, prepared[sub]))


def test_rank_sum_top_with_a_cache_still_rejects_nan():
    """The memoized NaN test: an array with a NaN raises on every call, with or without a
    cache; a clean array passes again from the cache with the same answer."""
    rng = np.random.default_rng(5)
    ds = _distances(rng, 5000, ties=False)
    bad = ds[1].copy()
    bad[77] = np.nan
    cache: dict = {}
    for _ in range(2):
        with pytest.raises(ValueError, match="NaN"):
            rank_sum_top([ds[0], bad], 10, cache=cache)
    first = rank_sum_top(ds, 10, cache=cache)
    np.testing.assert_array_equal(rank_sum_top(ds, 10, cache=cache), first)
    np.testing.assert_array_equal(first, _reference_top(ds, 10))
