"""The chain's fast paths equal their reference computations bit for bit, on a tiny library and
synthetic pools: the geometry's single gather of part frames, the mirror partners' check and
cache, and candidate blending's memo of the neighbours' terms."""

import dataclasses

import numpy as np
import pytest

from recogpose_core import CandidatePool
from recogpose_plugins.chaining import FlowSamples, MomentumViterbi
from recogpose_plugins.chaining._blend import BlendStream, local_costs
from recogpose_plugins.chaining._momentum_viterbi import _ChainModel, _mirror_partners, _subpool, forget_memo

from test_chaining import _clip, library  # noqa: F401  (the tiny library fixture)


def _mixed_pool(library, rng, index, k=6):
    entries = rng.choice(library.n_entries, size=k, replace=False).astype(np.int64)
    reg = np.c_[1.8 + 0.1 * rng.random(k), 95.0 + 10 * rng.random(k), 98.0 + 4 * rng.random(k)]
    return CandidatePool(index=index, entries=entries, mirrored=rng.random(k) < 0.5, registration=reg,
                         q_frame=rng.random(k), n_scored=k)


def _grid_sample(index, rng, flow=True):
    xs, ys = np.meshgrid(np.arange(70.0, 131.0, 5.0), np.arange(30.0, 181.0, 7.0))
    pts = np.c_[xs.ravel(), ys.ravel()]
    return FlowSamples(index, pts, rng.normal(0.0, 1.5, pts.shape) if flow else None, 140.0, 100.0 + index)


def test_geometry_local_coordinates_equal_the_fancy_indexed_reference(library):
    """Each point's part frame is gathered once from the (K * P, 16) rows; the part-local points are
    those of indexing ``frames[k, part, :3, :3]`` and ``frames[k, part, :3, 3]`` separately."""
    model = _ChainModel(library, MomentumViterbi().params)
    rng = np.random.default_rng(3)
    for i in range(3):
        pool, smp = _mixed_pool(library, rng, i), _grid_sample(i, rng)
        g = model.geometry(pool, smp)
        assert g.valid.sum() > 10 and np.unique(g.part[g.valid]).size > 3
        # the reference: the body point under each P* point (the map lookups redone here)
        reg, pts = pool.registration, smp.points
        s = reg[:, 0][:, None]
        qx = (pts[None, :, 0] - reg[:, 1][:, None]) / s
        qy = (reg[:, 2][:, None] - pts[None, :, 1]) / s
        size = model.part_maps.shape[-1]
        a = np.clip(np.rint(model.map_center[0] + model.map_scale * qx).astype(np.int64), 0, size - 1)
        b = np.clip(np.rint(model.map_center[1] - model.map_scale * qy).astype(np.int64), 0, size - 1)
        z = model.depth_maps[pool.entries[:, None], b, a].astype(np.float64)
        z = np.where(g.valid, np.where(pool.mirrored[:, None], -z, z), 0.0)
        x = np.stack([qx, qy, z], axis=-1)
        k_idx = np.arange(len(pool))[:, None]
        want = np.einsum("knba,knb->kna", g.frames[k_idx, g.part, :3, :3], x - g.frames[k_idx, g.part, :3, 3])
        np.testing.assert_array_equal(g.local, want)


def test_mirror_partners_check_and_cache_equal_the_reference():
    """The partners found by sorting keys (distinct keys: no equal neighbours once sorted) are those a
    search finds; the model's per-pool cache gives the function's answer and holds a bounded number of pools."""
    rng = np.random.default_rng(4)

    def reference(pool):  # by search: every candidate's one twin (same entry, other flag), no repeated candidate
        k = len(pool)
        partner = np.empty(k, np.int64)
        for i in range(k):
            same = np.flatnonzero((pool.entries == pool.entries[i]) & (pool.mirrored == pool.mirrored[i]))
            twin = np.flatnonzero((pool.entries == pool.entries[i]) & (pool.mirrored != pool.mirrored[i]))
            if same.size != 1 or twin.size != 1 or not np.array_equal(pool.registration[twin[0]], pool.registration[i]):
                return None
            partner[i] = twin[0]
        return partner

    pools = []
    for trial in range(60):
        n = int(rng.integers(1, 5))
        e = np.repeat(rng.choice(8, size=n, replace=trial % 3 == 0), 2)  # some with duplicated entries
        m = np.tile([False, True], n)
        if trial % 5 == 1:
            m = rng.random(2 * n) < 0.5
        reg = np.repeat(rng.random((n, 3)), 2, axis=0)
        perm = rng.permutation(2 * n)
        pools.append(CandidatePool(index=trial, entries=e[perm].astype(np.int64), mirrored=m[perm],
                                   registration=reg[perm], q_frame=np.zeros(2 * n), n_scored=2 * n))
    found = 0
    model = _ChainModel.__new__(_ChainModel)
    model._partners = {}
    for pool in pools:
        want = reference(pool)
        got = _mirror_partners(pool)
        assert (got is None) == (want is None)
        if want is not None:
            found += 1
            np.testing.assert_array_equal(got, want)
        cached = model.mirror_partners(pool)
        assert cached is got or np.array_equal(cached, got)
        assert model.mirror_partners(pool) is cached  # the second ask is the cache's
        assert len(model._partners) <= 8
    assert 5 < found < len(pools)  # both outcomes were exercised


@pytest.mark.parametrize("travel", [0.0, 30.0])
def test_local_costs_with_the_memo_equal_fresh_terms(library, travel):
    """Blending's memo (the neighbours' one-candidate geometries and momentum features kept across
    frames) gives every frame's local costs bit for bit as terms made afresh for each frame; a
    neighbour given as another pool object is not taken from the memo."""
    chainer = MomentumViterbi(travel_weight=travel, travel_window_s=0.2)
    model = _ChainModel(library, chainer.params)
    pools, samples = _clip(library, 12, k=6, seed=7)
    choice = np.random.default_rng(1).integers(0, 6, size=12)
    n = len(pools)
    q = np.random.default_rng(2).random((n, 6)) if travel else None
    memo: dict = {}
    subs = {g: _subpool(pools[g], int(choice[g])) for g in range(n)}
    for s in range(n):
        lo, hi = max(0, s - 2), min(n, s + 3)
        mine = {g: (pools[g] if g == s else subs[g]) for g in range(lo, hi)}
        smp = {g: samples[g] for g in range(lo, hi)}
        got = local_costs(model, mine, smp, s, n, q_travel=None if q is None else q[s], fps=30.0, memo=memo)
        fresh = {g: (pools[g] if g == s else _subpool(pools[g], int(choice[g]))) for g in range(lo, hi)}
        want = local_costs(_ChainModel(library, chainer.params), fresh, smp, s, n,
                           q_travel=None if q is None else q[s], fps=30.0)
        np.testing.assert_array_equal(got, want)
        # fresh objects: the memo's entries do not apply (their pools are other objects) and are replaced
        again = local_costs(model, fresh, smp, s, n, q_travel=None if q is None else q[s], fps=30.0, memo=memo)
        np.testing.assert_array_equal(again, want)
        mine_again = local_costs(model, mine, smp, s, n, q_travel=None if q is None else q[s], fps=30.0, memo=memo)
        np.testing.assert_array_equal(mine_again, want)
        forget_memo(memo, s - 1)
        assert all(key[1] >= s - 1 for key in memo)
    assert any(key[0] == "feat" for key in memo) and any(key[0] == "geom" for key in memo)


def test_blend_stream_with_its_memo_equals_the_blend_of_fresh_local_costs(library):
    """The blend stream (memo on) against each frame's blend from local costs made afresh."""
    from recogpose_plugins.chaining._blend import blend_frame

    chainer = MomentumViterbi(blend_temperature=50.0, blend_radius_cm=100.0)
    model = _ChainModel(library, chainer.params)
    pools, samples = _clip(library, 10, k=6, seed=11)
    choice = np.random.default_rng(3).integers(0, 6, size=10)
    st = BlendStream(model, fps=30.0, temperature=50.0, radius_cm=100.0)
    out = []
    for f in range(10):
        out += st.push(pools[f], int(choice[f]), samples[f], None)
    out += st.finish()
    assert len(out) == 10 and len(st.memo) <= 10
    for s, b in enumerate(out):
        lo, hi = max(0, s - 2), min(10, s + 3)
        mine = {g: (pools[g] if g == s else _subpool(pools[g], int(choice[g]))) for g in range(lo, hi)}
        cost = local_costs(_ChainModel(library, chainer.params), mine, {g: samples[g] for g in range(lo, hi)}, s, 10,
                           q_travel=None, fps=30.0)
        want = blend_frame(model, pools[s], int(choice[s]), cost, temperature=50.0, radius_cm=100.0)
        np.testing.assert_array_equal(b.joints, want.joints)
        np.testing.assert_array_equal(b.registration, want.registration)
        assert b.n_effective == want.n_effective
    assert max(b.n_effective for b in out) > 1.2  # the blend mixes candidates here


@pytest.mark.parametrize("travel", [0.0, 30.0])
def test_blend_with_the_chains_pair_matrices_equals_local_costs_with_their_rows(library, travel):
    """With ``blend_chain_pairs`` the offline chain blends each frame while it decides, with the rows and
    columns of the chain's own pair matrices in the local cost (the pool's triple terms from its part frames
    alone): the blend equals, bit for bit, that of local costs summed here from terms made afresh."""
    from recogpose_plugins.chaining._blend import blend_frame

    params = dict(travel_weight=travel, travel_window_s=0.2, blend_temperature=50.0, blend_radius_cm=100.0)
    pools, samples = _clip(library, 14, k=6, seed=5)
    n = len(pools)
    track = MomentumViterbi(**params, blend_chain_pairs=True).chain(pools, samples, library, fps=30.0)
    choice = [int(np.flatnonzero((p.entries == e) & (p.mirrored == bool(m)))[0])
              for p, e, m in zip(pools, track.diagnostics["entry"], track.diagnostics["mirrored"])]
    model = _ChainModel(library, MomentumViterbi(**params).params)
    rates = model.travel_rates(samples, fps=30.0)
    q = model.travel_costs(pools, rates) if travel else None
    _, pair, _, _, _ = model.terms(pools, samples, q_travel=q, fps=30.0)
    full = {f: pair(f) for f in range(1, n)}
    for s in range(n):
        lo, hi = max(0, s - 2), min(n, s + 3)
        mine = {g: (pools[g] if g == s else _subpool(pools[g], choice[g])) for g in range(lo, hi)}
        unary, _, triple, _, _ = _ChainModel(library, model.params).terms(
            mine, {g: samples[g] for g in range(lo, hi)}, q_travel=None if q is None else {s: q[s]}, fps=30.0)
        cost = np.array(unary(s), np.float64)
        if s >= 2:
            cost += triple(s)[0, 0, :]
        if s >= 1:
            cost += full[s][choice[s - 1], :]
        if s + 1 < n:
            cost += full[s + 1][:, choice[s + 1]]
            if s >= 1:
                cost += triple(s + 1)[0, :, 0]
        if s + 2 < n:
            cost += triple(s + 2)[:, 0, 0]
        want = blend_frame(model, pools[s], choice[s], cost, temperature=50.0, radius_cm=100.0)
        assert track.diagnostics["blend_n"][s] == want.n_effective
        assert track.diagnostics["blend_cm"][s] == want.shift_cm
    assert np.nanmax(track.diagnostics["blend_n"]) > 1.2  # the blend mixes candidates here


def test_local_costs_with_the_pair_rows_skip_the_pools_point_geometry(library):
    """Given both pair terms, the local cost makes frame s's candidate rows but not its P* geometry, and its
    triple terms are those of the full geometry."""
    model = _ChainModel(library, MomentumViterbi().params)
    pools, samples = _clip(library, 6, k=5, seed=9)
    choice = [1, 0, 3, 2, 4, 0]
    s, n = 2, 6
    mine = {g: (pools[g] if g == s else _subpool(pools[g], choice[g])) for g in range(0, 5)}
    smp = {g: samples[g] for g in range(0, 5)}
    rows_in, rows_out = np.arange(5.0), np.arange(5.0) * 2
    made = []
    geometry = model.geometry
    model.geometry = lambda pool, sample, **kw: made.append((len(pool), kw.get("points", True))) or geometry(pool, sample, **kw)
    got = local_costs(model, mine, smp, s, n, q_travel=None, fps=30.0, pair_in=rows_in, pair_out=rows_out)
    assert (5, True) not in made and (5, False) in made
    ref_model = _ChainModel(library, model.params)
    unary, _, triple, _, _ = ref_model.terms(mine, smp, fps=30.0)
    want = np.array(unary(s), np.float64)
    want += triple(s)[0, 0, :]
    want += rows_in
    want += rows_out
    want += triple(s + 1)[0, :, 0]
    want += triple(s + 2)[:, 0, 0]
    np.testing.assert_array_equal(got, want)


def test_kept_heap_leaves_the_chain_unchanged(library):
    """``heap_keep_mb`` tunes the C heap (process-wide) and nothing else: the same track bit for bit."""
    from recogpose_plugins.chaining._heap import keep_freed_heap

    with pytest.raises(ValueError):
        keep_freed_heap(0)
    assert isinstance(keep_freed_heap(64), bool)
    pools, samples = _clip(library, 10, k=5, seed=3)
    plain = MomentumViterbi(blend_temperature=50.0).chain(pools, samples, library, fps=30.0)
    kept = MomentumViterbi(blend_temperature=50.0, heap_keep_mb=64).chain(pools, samples, library, fps=30.0)
    np.testing.assert_array_equal(plain.joints_3d, kept.joints_3d)
    np.testing.assert_array_equal(plain.joints_2d, kept.joints_2d)
    with pytest.raises(ValueError):
        MomentumViterbi(heap_keep_mb=-1)


def test_candidate_rows_of_the_last_pools_are_handed_out_again_unchanged(library):
    """A pool asked for again (other array objects, the same candidates in the same order) gets the rows
    handed out before (read-only); another order, or a pool asked for before the last few, gets rows made
    again; all of them are the rows of a fresh model."""
    from recogpose_plugins.chaining._momentum_viterbi import _LAST_POOLS

    model = _ChainModel(library, MomentumViterbi().params)
    rng = np.random.default_rng(8)
    pool = _mixed_pool(library, rng, 0)
    first = model._candidate_rows(pool.entries, pool.mirrored)
    again = model._candidate_rows(np.array(pool.entries), np.array(pool.mirrored))
    assert all(a is b for a, b in zip(first, again)) and not any(a.flags.writeable for a in first)
    fresh = _ChainModel(library, MomentumViterbi().params)._candidate_rows(pool.entries, pool.mirrored)
    for a, b in zip(first, fresh):
        np.testing.assert_array_equal(a, b)
    order = np.arange(len(pool))[::-1]
    flipped = model._candidate_rows(pool.entries[order], pool.mirrored[order])
    for a, b in zip(flipped, first):
        assert a is not b
        np.testing.assert_array_equal(a, b[order])
    for i in range(_LAST_POOLS):  # other pools push the first out of the handed-out ones
        other = _mixed_pool(library, rng, i + 1)
        model._candidate_rows(other.entries, other.mirrored)
    later = model._candidate_rows(pool.entries, pool.mirrored)
    for a, b in zip(later, first):
        assert a is not b
        np.testing.assert_array_equal(a, b)


def test_blended_stream_makes_each_chosen_candidates_geometry_once(library):
    """With blending, the chain's diagnostics of the chosen path and the blend's local costs share their memo
    and the chosen one-candidate pools: each chosen candidate's P* geometry is made once, and the rows are
    the offline chain's bit for bit."""
    pools, samples = _clip(library, 14, k=5, seed=9)
    chainer = MomentumViterbi(blend_temperature=50.0)
    want = chainer.chain(pools, samples, library, fps=30.0)
    made: list[int] = []
    geometry = _ChainModel.geometry

    def counted(self, pool, sample, *, points=True):
        if points and len(pool) == 1:
            made.append(pool.index)
        return geometry(self, pool, sample, points=points)

    _ChainModel.geometry = counted
    try:
        st = chainer.stream(library, fps=30.0)
        rows = [r for i, (p, s) in enumerate(zip(pools, samples)) for r in st.push(p, s, index=i)] + st.close()
    finally:
        _ChainModel.geometry = geometry
    assert sorted(made) == sorted(set(made)) and len(made) == len(pools)
    np.testing.assert_array_equal(np.concatenate([r.joints_3d for r in rows]), want.joints_3d)
    for k in ("q_mom", "q_flow", "blend_n", "blend_cm"):
        np.testing.assert_array_equal(np.concatenate([r.diagnostics[k] for r in rows]), want.diagnostics[k])
