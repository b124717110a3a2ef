"""Chamfer registration (scale + translation) and the rank-fusion helpers."""

import cv2
import numpy as np
import pytest

from recogpose_core import extract_boundary
from recogpose_core._ranking import competition_ranks, rank_sum_scores, rank_sum_top, top_k
from recogpose_core._registration import boundary_field, register_chamfer, symmetric_chamfer

FIGURE = np.array(
    [[0, 90], [10, 80], [8, 60], [30, 40], [28, 34], [8, 50], [10, 0], [20, -80], [12, -80], [0, -10],
     [-12, -80], [-20, -80], [-10, 0], [-8, 50], [-28, 34], [-30, 40], [-8, 60], [-10, 80]],
    float,
)


def raster_boundary(poly, s, tx, ty, shape):
    px = np.stack([tx + s * poly[:, 0], ty - s * poly[:, 1]], -1)
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.rint(px).astype(np.int32)], 1)
    return extract_boundary(m.astype(bool), n_points=100)


def library_points(poly, n=100):
    """Boundary samples in units (y up), as the library stores them (rendered at 3 px/unit)."""
    b = raster_boundary(poly, 3.0, 400.0, 400.0, (800, 800))
    p = b.points.astype(np.float64)
    idx = np.linspace(0, p.shape[0], n, endpoint=False).astype(int)
    return np.stack([(p[idx, 0] - 400.0) / 3.0, -(p[idx, 1] - 400.0) / 3.0], -1)


def test_registration_recovers_known_scale_and_translation():
    lib = library_points(FIGURE)
    s, tx, ty = 1.7, 300.0, 240.0
    obs = raster_boundary(FIGURE, s, tx, ty, (490, 656))
    # candidates: the true shape, the same shape sampled from another start, a wrong shape
    wrong = FIGURE.copy()
    wrong[3:5, 1] += 45
    cands = np.stack([lib, np.roll(lib, 7, axis=0), library_points(wrong)])
    r = register_chamfer(cands, obs, iterations=3)
    assert r.registration.shape == (3, 3) and r.q_frame.shape == (3,)
    assert r.registration[0, 0] == pytest.approx(s, abs=0.02)
    np.testing.assert_allclose(r.registration[0, 1:], [tx, ty], atol=1.0)
    assert r.q_frame[0] < 1.0  # pixels
    np.testing.assert_allclose(r.registration[1], r.registration[0], atol=0.05)
    assert r.q_frame[2] > 3 * r.q_frame[0]
    np.testing.assert_allclose(r.q_frame, 0.5 * (r.forward + r.backward))


def test_refinement_fixes_a_bad_start():
    """Extra mass (a raised arm) shifts the bounding box and centroid; ICP pulls back."""
    lib = library_points(FIGURE)
    obs_poly = FIGURE.copy()
    obs_poly[[0, 1, 17], 1] += 25  # taller head on the observation: bbox start is off in scale
    obs = raster_boundary(obs_poly, 2.0, 320.0, 250.0, (490, 656))
    r0 = register_chamfer(lib[None], obs, iterations=0)
    r5 = register_chamfer(lib[None], obs, iterations=5)
    assert r5.q_frame[0] < r0.q_frame[0]


def test_symmetric_chamfer_of_exact_overlay_is_small_and_grows_with_shift():
    lib = library_points(FIGURE)
    obs = raster_boundary(FIGURE, 2.0, 300.0, 240.0, (490, 656))
    field = boundary_field(obs)
    px = np.stack([300.0 + 2.0 * lib[:, 0], 240.0 - 2.0 * lib[:, 1]], -1)
    shifted = np.stack([px + [dx, 0.0] for dx in (0.0, 3.0, 10.0)])
    fwd, bwd = symmetric_chamfer(shifted, field)
    q = 0.5 * (fwd + bwd)
    assert q[0] < 1.0 and np.all(np.diff(q) > 0)


def test_registration_rejects_bad_shapes():
    obs = raster_boundary(FIGURE, 2.0, 300.0, 240.0, (490, 656))
    with pytest.raises(ValueError, match="points_units"):
        register_chamfer(np.zeros((3, 10)), obs)
    assert len(register_chamfer(np.zeros((0, 10, 2)), obs)) == 0


def test_competition_ranks_and_top_k_ties():
    d = np.array([3.0, 1.0, 1.0, 2.0, 0.5])
    np.testing.assert_array_equal(competition_ranks(d), [4, 1, 1, 3, 0])
    np.testing.assert_array_equal(top_k(d, 3), [4, 1, 2])
    np.testing.assert_array_equal(top_k(d, 10), [4, 1, 2, 3, 0])


def test_rank_fusion_of_known_rankings():
    # feature A ranks entries 0,1,2,3; feature B ranks 3,1,0,2 -> sums 2,2,5,3 (0-based)
    a = np.array([0.1, 0.2, 0.3, 0.4])
    b = np.array([0.3, 0.2, 0.9, 0.1])
    np.testing.assert_array_equal(rank_sum_scores([a, b]), [2, 2, 5, 3])
    np.testing.assert_array_equal(rank_sum_top([a, b], 4), [0, 1, 3, 2])  # tie 0/1 by index
    # weighting B three times favours B's order
    np.testing.assert_array_equal(rank_sum_top([a, b], 2, weights=[1, 3]), [3, 1])  # 6,4,11,3
    np.testing.assert_array_equal(rank_sum_top([a, b], 2, weights=[0, 1]), [3, 1])


@pytest.mark.parametrize("noise", [0.05, 1.0, 20.0])
@pytest.mark.parametrize("ties", [False, True])
def test_threshold_rank_fusion_equals_full_ranking(noise, ties):
    rng = np.random.default_rng(7)
    n = 20000
    base = rng.random(n)
    ds = [base + noise * rng.random(n) for _ in range(3)]
    if ties:
        ds = [np.round(d * 40) for d in ds]
    for k in (1, 10, 35):
        for w in (None, [1.0, 0.5, 2.0]):
            full = np.lexsort((np.arange(n), rank_sum_scores(ds, weights=w)))[:k]
            np.testing.assert_array_equal(rank_sum_top(ds, k, weights=w), full)


def test_rank_fusion_input_errors():
    with pytest.raises(ValueError, match="shape"):
        rank_sum_top([np.zeros(3), np.zeros(4)], 2)
    with pytest.raises(ValueError, match="NaN"):
        rank_sum_top([np.array([0.0, np.nan])], 1)
    with pytest.raises(ValueError, match="positive"):
        rank_sum_top([np.zeros(3)], 1, weights=[0.0])
