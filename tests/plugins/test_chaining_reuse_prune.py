"""The chain's third speed pass: momentum features reused from the previous frame's pairs (the same
bits as computing them), the restricted triple term, and the second-order Viterbi's predecessor
pruning (``prune_predecessors``: exact when the pools are no larger, the programme it defines
otherwise)."""

import numpy as np
import pytest

from recogpose_core import CandidatePool
from recogpose_core.chain import OnlineViterbi2, momentum_cost, momentum_cost_rows, viterbi2
from recogpose_plugins.chaining import FlowSamples, MomentumViterbi
from recogpose_plugins.chaining._momentum_viterbi import _ChainModel, _reused_pairs

from test_chaining import _clip, library  # noqa: F401  (the tiny library fixture)


def _paired_pool(index, entries, rng):
    """Every entry with its mirror LOS-inverse (same registration), in a shuffled order."""
    e = np.repeat(np.asarray(entries, np.int64), 2)
    m = np.tile([False, True], len(entries))
    reg = np.repeat(np.c_[1.8 + 0.1 * rng.random(len(entries)), 95.0 + 10 * rng.random(len(entries)),
                          98.0 + 4 * rng.random(len(entries))], 2, axis=0)
    order = rng.permutation(e.shape[0])
    return CandidatePool(index=index, entries=e[order], mirrored=m[order], registration=reg[order],
                         q_frame=rng.random(e.shape[0]), n_scored=e.shape[0])


@pytest.mark.parametrize("paired", [True, False])
def test_pair_features_reused_from_the_previous_pairs_equal_fresh_ones(library, paired):
    """Pools sharing part of their candidates frame to frame: the features of each frame's pairs, made
    with the previous pairs' features copied where both candidates were there, equal the features made
    afresh, bit for bit."""
    model = _ChainModel(library, MomentumViterbi().params)
    rng = np.random.default_rng(11)
    pools, entries = [], rng.choice(library.n_entries, size=14, replace=False)
    for f in range(5):
        if f:
            keep = rng.choice(entries, size=9, replace=False)
            new = rng.choice(np.setdiff1d(np.arange(library.n_entries), entries), size=5, replace=False)
            entries = np.r_[keep, new]
        if paired:
            pools.append(_paired_pool(f, entries, rng))
        else:
            mirrored = rng.random(entries.shape[0]) < 0.5
            pools.append(CandidatePool(index=f, entries=entries.astype(np.int64), mirrored=mirrored,
                                       registration=np.tile((2.0, 100.0, 100.0), (entries.shape[0], 1)),
                                       q_frame=rng.random(entries.shape[0]), n_scored=entries.shape[0]))
    smp = [FlowSamples(f, np.zeros((0, 2)), None, 100.0) for f in range(5)]
    geo = [model.geometry(p, s, points=False) for p, s in zip(pools, smp)]
    prev = model.pair_features(geo[0], geo[1], pools[0], pools[1])
    for f in range(2, 5):
        before = (pools[f - 2], pools[f - 1], prev)
        reuse = _reused_pairs(model, pools[f - 1], pools[f], before)
        assert (reuse is not None) == (paired or model.mirror_signs is None)
        got = model.pair_features(geo[f - 1], geo[f], pools[f - 1], pools[f], before=before)
        fresh = model.pair_features(geo[f - 1], geo[f], pools[f - 1], pools[f])
        assert got.dtype == np.float32 and got.shape == fresh.shape
        np.testing.assert_array_equal(got, fresh)
        prev = got


def test_momentum_cost_rows_equal_the_gathered_full_cost():
    """The triples of the kept first candidates are those of the full (K_i, K_j, K_k) cost."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(9, 7, 12)).astype(np.float32)
    b = rng.normal(size=(7, 8, 12)).astype(np.float32)
    rows = np.sort(np.argsort(rng.random((9, 7)), axis=0)[:4], axis=0)
    full = momentum_cost(a, b, factors=(0.125, 0.01))
    got = momentum_cost_rows(a, b, rows, factors=(0.125, 0.01))
    assert got.shape == (4, 7, 8)
    np.testing.assert_allclose(got, np.take_along_axis(full, rows[:, :, None], axis=0), rtol=1e-6, atol=0)
    with pytest.raises(ValueError):
        momentum_cost_rows(a, b, rows[:, :3])


def _pruned_reference(unary, pairs, triples, m):
    """The pruned programme spelled out state by state: each (j, k) takes the best of the m lowest
    (i, j) (ties: the lower i first) for its j; the path traced back from the best final state."""
    v = unary[0][:, None] + unary[1][None, :] + pairs[1]
    back = []
    for f in range(2, len(unary)):
        k2, k1 = v.shape
        nv, bp = np.empty((k1, unary[f].size)), np.empty((k1, unary[f].size), np.int64)
        for j in range(k1):
            kept = sorted(np.argsort(v[:, j], kind="stable")[:m]) if k2 > m else range(k2)
            for k in range(unary[f].size):
                cost = [v[i, j] + unary[f][k] + triples[f][i, j, k] + pairs[f][j, k] for i in kept]
                best = int(np.argmin(cost))
                nv[j, k], bp[j, k] = cost[best], list(kept)[best]
        v = nv
        back.append(bp)
    j, k = np.unravel_index(int(np.argmin(v)), v.shape)
    path = [int(j), int(k)]
    for bp in back[::-1]:
        path.insert(0, int(bp[path[0], path[1]]))
    return path, float(v.min())


@pytest.mark.parametrize("m", [1, 3, 5, 50])
def test_viterbi_with_kept_predecessors_is_the_pruned_programme(m):
    """With ``predecessors`` and a triple given as a function of the kept rows, the path is that of the
    pruned programme; with at least as many as the pools hold, or the triple as an array, the exact path."""
    rng = np.random.default_rng(m)
    sizes = [6, 7, 5, 8, 6, 7, 6]
    n = len(sizes)
    unary = [rng.random(s) for s in sizes]
    pairs = {f: rng.random((sizes[f - 1], sizes[f])) for f in range(1, n)}
    triples = {f: rng.random((sizes[f - 2], sizes[f - 1], sizes[f])) * 3 for f in range(2, n)}

    def restricted(f):
        t = triples[f]
        return lambda rows: t if rows is None else np.take_along_axis(t, rows[:, :, None], axis=0)

    exact = viterbi2(unary, pairs.get, triples.get)
    got = viterbi2(unary, pairs.get, restricted, predecessors=m, trim_every=2)
    want_path, want_cost = _pruned_reference(unary, pairs, triples, m)
    assert got.path.tolist() == want_path
    assert got.cost == pytest.approx(want_cost, rel=1e-12)
    assert got.cost >= exact.cost - 1e-12
    if m >= max(sizes):
        assert got.path.tolist() == exact.path.tolist() and got.cost == exact.cost
    arrays = viterbi2(unary, pairs.get, triples.get, predecessors=m)  # arrays: nothing to restrict
    assert arrays.path.tolist() == exact.path.tolist()
    with pytest.raises(ValueError):
        OnlineViterbi2(predecessors=0)


def test_prune_predecessors_at_the_pool_size_leaves_the_chain_unchanged(library):
    """Pools no larger than ``prune_predecessors`` are chained exactly (offline and streamed, blended or
    not); a smaller number gives a track whose streamed chain is still its offline chain."""
    pools, samples = _clip(library, 12, k=6, seed=7)
    for extra in ({}, {"blend_temperature": 50.0, "blend_chain_pairs": True}):
        exact = MomentumViterbi(**extra).chain(pools, samples, library, fps=30.0)
        same = MomentumViterbi(prune_predecessors=6, **extra).chain(pools, samples, library, fps=30.0)
        np.testing.assert_array_equal(exact.joints_3d, same.joints_3d)
        np.testing.assert_array_equal(exact.diagnostics["entry"], same.diagnostics["entry"])
        chainer = MomentumViterbi(prune_predecessors=2, **extra)
        pruned = chainer.chain(pools, samples, library, fps=30.0)
        st = chainer.stream(library, fps=30.0)
        rows = []
        for i, (p, s) in enumerate(zip(pools, samples)):
            rows += st.push(p, s, index=i)
        rows += st.close()
        np.testing.assert_array_equal(np.concatenate([r.joints_3d for r in rows]), pruned.joints_3d)
    with pytest.raises(ValueError):
        MomentumViterbi(prune_predecessors=-1)
