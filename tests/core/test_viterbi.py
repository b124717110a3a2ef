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
