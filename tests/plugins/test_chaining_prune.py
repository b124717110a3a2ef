"""The chain's third speed pass: the restricted triple term and the second-order Viterbi's predecessor
pruning (``prune_predecessors``: exact when the pools are no larger, the programme it defines otherwise)."""

import numpy as np
import pytest

from recogpose_core.chain import OnlineViterbi2, momentum_cost, momentum_cost_rows, viterbi2
from recogpose_plugins.chaining import MomentumViterbi

from test_chaining import _clip, library  # noqa: F401  (the tiny library fixture)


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
