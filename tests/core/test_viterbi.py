import itertools

import numpy as np
import pytest

from recogpose_core._viterbi import viterbi2


def _brute(unary, pairs, triples):
    best, arg = np.inf, None
    for path in itertools.product(*[range(len(u)) for u in unary]):
        c = sum(unary[f][s] for f, s in enumerate(path))
        c += sum(pairs[f][path[f - 1], path[f]] for f in range(1, len(path)))
        c += sum(triples[f][path[f - 2], path[f - 1], path[f]] for f in range(2, len(path)))
        if c < best:
            best, arg = c, path
    return best, np.array(arg)


@pytest.mark.parametrize("seed", range(12))
def test_viterbi2_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    sizes = rng.integers(1, 5, size=n)
    unary = [rng.random(k) for k in sizes]
    pairs = {f: rng.random((sizes[f - 1], sizes[f])) for f in range(1, n)}
    triples = {f: rng.random((sizes[f - 2], sizes[f - 1], sizes[f])) * 2 for f in range(2, n)}
    sol = viterbi2(unary, lambda f: pairs[f], lambda f: triples[f], trim_every=2)
    best, _ = _brute(unary, pairs, triples)
    assert sol.cost == pytest.approx(best)
    path = sol.path
    c = sum(unary[f][s] for f, s in enumerate(path))
    c += sum(pairs[f][path[f - 1], path[f]] for f in range(1, n))
    c += sum(triples[f][path[f - 2], path[f - 1], path[f]] for f in range(2, n))
    assert c == pytest.approx(best)


def test_trimming_keeps_result_and_bounds_memory():
    rng = np.random.default_rng(1)
    n, k = 400, 6
    unary = [rng.random(k) for _ in range(n)]
    # strong pair terms make paths converge quickly
    pairs = {f: 5 * rng.random((k, k)) for f in range(1, n)}
    triples = {f: rng.random((k, k, k)) for f in range(2, n)}
    a = viterbi2(unary, pairs.get, triples.get, trim_every=0)
    b = viterbi2(unary, pairs.get, triples.get, trim_every=8)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.cost == pytest.approx(b.cost)
    assert a.max_tail == n
    assert b.max_tail < n // 4


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="pair"):
        viterbi2([np.zeros(2), np.zeros(3)], lambda f: np.zeros((3, 3)), lambda f: None)
    with pytest.raises(ValueError, match="unary"):
        viterbi2([np.zeros(0)], lambda f: None, lambda f: None)


# ---------------------------------------------------------------- OnlineViterbi2 (streamed decisions)
def _random_chain(rng, n, kmax=6):
    ks = rng.integers(1, kmax + 1, size=n)
    u = [rng.random(k) * 3 for k in ks]
    p = {f: rng.random((ks[f - 1], ks[f])) for f in range(1, n)}
    t = {f: rng.random((ks[f - 2], ks[f - 1], ks[f])) * 0.3 for f in range(2, n)}
    return u, p, t


def _online(u, p, t, lag, *, release=False):
    """Streamed decisions: final ones as they come, the fixed-lag one when ``lag`` frames passed
    (``release``: tell the solver what was handed out, as a stream does)."""
    from recogpose_core._viterbi import OnlineViterbi2

    s = OnlineViterbi2(check_every=1)
    final, out = {}, []
    for f in range(len(u)):
        s.push(u[f], p.get(f), t.get(f))
        for c in s.pop_final():
            final[len(final)] = c
        g = f - lag
        if g >= 0:
            out.append(final[g] if g in final else s.best(g))
            if release:
                s.release(g + 1)
                assert len(s._back) <= lag + 2  # bounded by the lag, whatever the agreement
    s.finish()
    for c in s.pop_final():
        final[len(final)] = c
    return out + [final[g] for g in range(len(out), len(u))], s


def test_online_final_choices_are_the_offline_path_and_lag_at_the_horizon_is_exact():
    rng = np.random.default_rng(5)
    n_short = 0
    for _ in range(60):
        n = int(rng.integers(1, 50))
        u, p, t = _random_chain(rng, n)
        ref = viterbi2(u, lambda f: p[f], lambda f: t[f], trim_every=1)
        exact, s = _online(u, p, t, lag=n)  # every decision final
        assert exact == ref.path.tolist()
        assert s.horizon == ref.horizon and s.n_final == n
        lagged, _ = _online(u, p, t, lag=ref.horizon)
        assert lagged == ref.path.tolist()
        assert _online(u, p, t, lag=ref.horizon, release=True)[0] == ref.path.tolist()
        short, _ = _online(u, p, t, lag=0)
        assert _online(u, p, t, lag=0, release=True)[0] == short  # releasing changes no decision
        n_short += short != ref.path.tolist()
    assert n_short > 0  # a lag below the horizon is an approximation (on these random chains)


def test_online_rejects_bad_input():
    from recogpose_core._viterbi import OnlineViterbi2

    s = OnlineViterbi2()
    with pytest.raises(ValueError, match="non-empty"):
        s.push(np.zeros(0))
    s.push(np.zeros(2))
    with pytest.raises(ValueError, match="pair"):
        s.push(np.zeros(3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not among"):
        s.best(5)


def _trim_every_state(solver):
    """The trim traced over every surviving state (no merging of equal pairs): the reference."""
    back, base = solver._back, solver._base
    kj, kk = back[-1].shape
    prev, cur = np.repeat(np.arange(kj), kk), np.tile(np.arange(kk), kj)
    for t in range(len(back) - 1, -1, -1):
        s = back[t][prev, cur].astype(np.int64)
        cur, prev = prev, s
        if np.all(prev == prev[0]) and np.all(cur == cur[0]):
            chain = [int(prev[0]), int(cur[0])]
            for tt in range(t - 1, -1, -1):
                chain.insert(0, int(back[tt][chain[0], chain[1]]))
            solver._extend(chain, first=base - 2)
            solver._base, solver._back = base + t, back[t:]
            return


@pytest.mark.parametrize("seed, lag", [(0, None), (1, None), (2, None), (3, None), (0, 3), (2, 5)])
def test_trim_over_distinct_state_pairs_equals_the_trace_of_every_state(seed, lag):
    """The online trim follows the distinct (s_{f-2}, s_{f-1}) pairs only, and stops where a frame's set is the
    one of the last trim: after every frame the same frames are final, with the same choices and the same kept
    pointers, as when every state is traced (also when a fixed lag releases old frames)."""
    from recogpose_core._viterbi import OnlineViterbi2

    rng = np.random.default_rng(seed)
    n = 60
    sizes = rng.integers(2, 9, size=n)
    fast, ref = OnlineViterbi2(check_every=1), OnlineViterbi2(check_every=1)
    ref._trim = lambda: _trim_every_state(ref)
    scale = [0.2, 1.0, 5.0][seed % 3]  # weak to strong pair terms: short and long decision horizons
    for f in range(n):
        u = rng.random(sizes[f])
        p = scale * rng.random((sizes[f - 1], sizes[f])) if f else None
        t = rng.random((sizes[f - 2], sizes[f - 1], sizes[f])) if f >= 2 else None
        fast.push(u, p, t)
        ref.push(u, p, t)
        if lag is not None and f >= lag:
            if f - lag >= fast.n_final:  # not final yet: the fixed-lag decision
                assert fast.best(f - lag) == ref.best(f - lag)
            fast.release(f - lag + 1)
            ref.release(f - lag + 1)
        assert fast.n_final == ref.n_final and fast._base == ref._base
        assert fast.pop_final() == ref.pop_final()
        assert len(fast._back) == len(ref._back)
    fast.finish()
    ref.finish()
    assert fast.pop_final() == ref.pop_final()
    assert fast.horizon == ref.horizon and (lag is not None or fast.horizon > 0)
    assert all(k >= fast._base - 1 for k in fast._reach)
