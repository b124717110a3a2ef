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
