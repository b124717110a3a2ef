"""Forward-travel prior (recogpose_core._travel): rates from silhouette height and centroid."""

import numpy as np
import pytest

from recogpose_core._travel import travel_cost, travel_rates


def test_rates_recover_approach_and_lateral_speed_through_gait_oscillation():
    fps, t = 60.0, np.arange(120) / 60.0
    gait = 1.0 + 0.03 * np.sin(2 * np.pi * 2.0 * t)  # 2 Hz step, +-3 % height
    h = 150.0 * np.exp(0.3 * t) * gait  # approaching: d log h / dt = 0.3 / s
    x = 300.0 - 0.5 * 150.0 * t  # moving left at 0.5 (initial) heights per second
    a, u = travel_rates(h, x, fps=fps, half_window_s=0.5)
    mid = slice(30, 90)  # full windows
    np.testing.assert_allclose(a[mid], 0.3, atol=0.03)
    np.testing.assert_allclose(u[mid], -0.5 * 150.0 / h[mid], rtol=0.05)
    assert (a > 0).all() and (u < 0).all()  # the edge windows keep the signs


def test_standing_still_gives_zero_rates_and_no_cost():
    a, u = travel_rates(np.full(50, 120.0), np.full(50, 40.0), fps=30.0)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)
    assert np.allclose(travel_cost([0.0, 90.0, 180.0, -90.0], 0.0, 0.0), 0.0)


def test_cost_is_zero_for_agreeing_facings_and_grows_against_travel():
    # approaching (a > 0) and moving right (u > 0): facing between 0 (camera) and 90 (right) agrees
    c = travel_cost([0.0, 45.0, 90.0, 180.0, -90.0, -135.0], 0.3, 0.6)
    assert c[:3] == pytest.approx([0.0, 0.0, 0.0])
    assert c[3] == pytest.approx(0.3)  # facing away while approaching
    assert c[4] == pytest.approx(0.6)  # facing left while moving right
    assert c[5] == pytest.approx(0.3 * np.cos(np.radians(45)) + 0.6 * np.sin(np.radians(45)))


def test_short_runs_and_bad_inputs():
    a, u = travel_rates([100.0, 101.0], [0.0, 1.0], fps=60.0)
    assert a.tolist() == [0.0, 0.0] and u.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="same shape"):
        travel_rates([1.0, 2.0, 3.0], [1.0, 2.0], fps=60.0)
    with pytest.raises(ValueError, match="positive"):
        travel_rates([1.0, 0.0, 3.0], [1.0, 2.0, 3.0], fps=60.0)
    with pytest.raises(ValueError, match="fps and half_window_s"):
        travel_rates([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], fps=0.0)
