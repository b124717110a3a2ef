"""Turning-angle (eq 8) and half-chamfer (eq 9) features on small rasterized shapes."""

import cv2
import numpy as np
import pytest

from recogpose_core import ConfigError, InputError, Mask, Observation, extract_boundary
from recogpose_plugins.features import HalfChamfer, TurningAngle
from recogpose_plugins.features._turning import turning_function

# a stick-figure outline in units, y up (head, arms, legs)
FIGURE = np.array(
    [[0, 90], [10, 80], [8, 60], [30, 40], [28, 34], [8, 50], [10, 0], [20, -80], [12, -80], [0, -10],
     [-12, -80], [-20, -80], [-10, 0], [-8, 50], [-28, 34], [-30, 40], [-8, 60], [-10, 80]],
    float,
)


def observe(poly_units, *, scale=2.0, tx=160.0, ty=220.0, shape=(440, 320), index=0):
    """Rasterize a polygon (units, y up) at ``u = tx + s x, v = ty - s y`` into an Observation."""
    px = np.stack([tx + scale * poly_units[:, 0], ty - scale * poly_units[:, 1]], -1)
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.rint(px).astype(np.int32)], 1)
    mask = m.astype(bool)
    return Observation(index=index, mask=Mask(index, mask), boundary=extract_boundary(mask, n_points=100))


def arms_up(poly):
    p = poly.copy()
    p[3:5, 1] += 45  # right hand raised
    p[14:16, 1] += 45
    return p


def test_turning_function_exactly_invariant_to_scale_and_translation():
    pts = np.random.default_rng(0).normal(size=(40, 2)).cumsum(0)
    a = turning_function(pts)
    b = turning_function(3.5 * pts + np.array([100.0, -7.0]))
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_turning_function_of_clockwise_circle_turns_minus_two_pi():
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    pts = np.stack([np.sin(t), -np.cos(t)], -1)  # top first, clockwise on screen (y down)
    th = turning_function(pts)
    assert abs(th[0]) < 1e-6  # heading right at the top
    assert np.all(np.diff(th) < 0)
    assert th[-1] == pytest.approx(-2 * np.pi * 63 / 64, abs=1e-4)


def test_d_theta_zero_for_identical_and_invariant_to_scale_translation():
    f = TurningAngle()
    base = f.describe(observe(FIGURE))
    assert base.shape == (64,) and base.dtype == np.float32
    moved = f.describe(observe(FIGURE, scale=3.1, tx=150.0, ty=300.0, shape=(600, 320)))
    other = f.describe(observe(arms_up(FIGURE)))
    d = f.distances(base, np.stack([base, moved, other]))
    assert d.shape == (3,) and d.dtype == np.float64
    assert d[0] == 0.0
    assert d[1] < 0.05  # rasterization only
    assert d[2] > 4 * d[1]


def test_d_theta_score_rows_matches_distances():
    f = TurningAngle(n_points=32)
    lib = np.random.default_rng(1).normal(size=(50, 32)).astype(np.float32)
    q = lib[3] + 0.1
    full = f.distances(q, lib)
    np.testing.assert_allclose(full, np.abs(lib - q).mean(1), rtol=1e-5)
    rows = np.array([5, 0, 49])
    np.testing.assert_allclose(f.score(q, f.prepare(lib), rows), full[rows], rtol=1e-6)


def test_d_chi_zero_for_itself_and_grows_with_shift():
    f = HalfChamfer()
    q = f.describe(observe(FIGURE))
    assert q.shape == (64, 2)
    np.testing.assert_allclose(q.mean(0), 0, atol=1e-6)  # centroid normalized
    shifts = [0.0, 0.02, 0.05, 0.1, 0.2]
    lib = np.stack([q + np.array([s, 0.0], np.float32) for s in shifts])
    d = f.distances(q, lib)
    assert d[0] == 0.0
    assert np.all(np.diff(d) > 0)


def test_d_chi_matches_brute_force_eq9_and_is_scale_translation_invariant():
    f = HalfChamfer()
    q = f.describe(observe(FIGURE))
    lib = np.stack([
        f.describe(observe(FIGURE, scale=3.0, tx=150.0, ty=300.0, shape=(600, 320))),
        f.describe(observe(arms_up(FIGURE))),
    ])
    d = f.distances(q, lib)
    brute = np.linalg.norm(lib[:, :, None, :] - q[None, None, :, :], axis=-1).min(2).mean(1)
    np.testing.assert_allclose(d, brute, atol=1.5 / f.params.grid_resolution)
    assert d[0] < 0.02 and d[1] > 2 * d[0]


def test_d_chi_points_outside_grid_are_clamped_upper_bound():
    f = HalfChamfer(grid_extent=1.0)
    q = np.zeros((64, 2), np.float32)
    far = np.full((1, 64, 2), 0.0, np.float32)
    far[0, :, 0] = 3.0
    assert f.distances(q, far)[0] == pytest.approx(3.0, abs=0.02)


def test_bad_inputs_are_readable_errors():
    f = TurningAngle()
    empty = Observation(index=4, mask=Mask(4, np.zeros((5, 5), bool)), boundary=None)
    with pytest.raises(InputError, match="frame 4 has no silhouette boundary"):
        f.describe(empty)
    with pytest.raises(ValueError, match="rebuild the library"):
        f.distances(np.zeros(64, np.float32), np.zeros((3, 32), np.float32))
    with pytest.raises(ConfigError, match="n_points"):
        HalfChamfer(n_points=2)


def test_hook_registers_features():
    from recogpose_plugins import features

    names = {c.name for c in features.register_stage_classes()}
    assert {"turning_angle", "half_chamfer"} <= names


def test_d_chi_scores_libraries_beyond_one_opencv_lookup():
    """More than 32767 entries (cv2.remap's row limit) and a row subset both match eq 9."""
    f = HalfChamfer(n_points=8)
    rng = np.random.default_rng(3)
    lib = rng.uniform(-0.5, 0.5, size=(40001, 8, 2)).astype(np.float32)
    q = lib[17]
    d = f.distances(q, lib)
    assert d.shape == (40001,) and d[17] == 0.0
    pick = np.array([0, 17, 40000, 33333])
    brute = np.linalg.norm(lib[pick][:, :, None] - q[None, None], axis=-1).min(2).mean(1)
    np.testing.assert_allclose(d[pick], brute, atol=1.5 / f.params.grid_resolution)
    np.testing.assert_array_equal(f.score(q, f.prepare(lib), pick), d[pick].astype(np.float32))


@pytest.mark.parametrize("block", [1, 7, 64])
def test_blocked_prepare_and_score_equal_one_block(monkeypatch, block):
    """Libraries are prepared and scored in row blocks (bounded memory for millions of
    entries, memory-mapped); any block size gives bit-identical distances."""
    from recogpose_plugins.features import _blocks

    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.6, 0.6, size=(50, 16, 2)).astype(np.float32)
    turns = rng.normal(size=(50, 16)).astype(np.float32)
    rows = np.array([49, 0, 3, 3, 17])
    ch, ta = HalfChamfer(n_points=16), TurningAngle(n_points=16)
    ref = (ch.score(pts[4], ch.prepare(pts)), ch.score(pts[4], ch.prepare(pts), rows),
           ta.score(turns[2], ta.prepare(turns)), ta.score(turns[2], ta.prepare(turns), rows))
    monkeypatch.setattr(_blocks, "BLOCK_ROWS", block)
    prep = ch.prepare(pts)
    monkeypatch.setattr(_blocks, "BLOCK_ROWS", 1 << 18)
    one = ch.prepare(pts)
    monkeypatch.setattr(_blocks, "BLOCK_ROWS", block)
    for k in ("map_x", "map_y", "excess"):
        np.testing.assert_array_equal(getattr(prep, k), getattr(one, k))
    got = (ch.score(pts[4], prep), ch.score(pts[4], prep, rows),
           ta.score(turns[2], ta.prepare(turns)), ta.score(turns[2], ta.prepare(turns), rows))
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)
    assert ch.score(pts[4], prep, np.zeros(0, int)).shape == (0,)


def test_turning_prepare_keeps_a_float32_memmap_unloaded(tmp_path):
    arr = np.lib.format.open_memmap(tmp_path / "t.npy", mode="w+", dtype=np.float32, shape=(10, 8))
    arr[:] = np.arange(80, dtype=np.float32).reshape(10, 8)
    arr.flush()
    lib = np.load(tmp_path / "t.npy", mmap_mode="r")
    assert isinstance(TurningAngle(n_points=8).prepare(lib), np.memmap)


def test_d_chi_prepared_rows_and_the_reused_field_give_the_same_distances():
    f = HalfChamfer()
    q = f.describe(observe(FIGURE))
    other = f.describe(observe(arms_up(FIGURE)))
    lib = np.stack([q + np.array([s, -0.5 * s], np.float32) for s in np.linspace(0.0, 1.6, 9)] + [other])
    prep = f.prepare(lib)
    rows = np.array([9, 2, 7, 0])
    part = prep.take_rows(rows)
    fresh = f.prepare(lib[rows])
    for a in ("map_x", "map_y", "excess"):
        np.testing.assert_array_equal(getattr(part, a), getattr(fresh, a))
    d = f.score(q, prep)
    np.testing.assert_array_equal(f.score(q, part), d[rows])  # the query's field reused
    d_other = f.score(other, prep)  # a new query: a new field, not the last one
    np.testing.assert_array_equal(d_other, HalfChamfer().score(other, prep))
    assert d_other[9] == 0.0 and d[9] > 0.0


def test_d_chi_field_over_the_library_rows_is_the_whole_fields_band():
    from dataclasses import replace

    f = HalfChamfer(n_points=32)
    q = f.describe(observe(FIGURE))
    lib = np.stack([q * np.float32(k) for k in (0.5, 0.8, 1.0)] + [f.describe(observe(arms_up(FIGURE)))])
    prep = f.prepare(lib)
    lo, hi = prep.grid_rows
    assert 0 < lo < hi < f.grid_size - 1  # a band, not the whole grid
    full = f.distance_field(q)
    band = f.distance_field(q, grid_rows=prep.grid_rows)
    top = int(np.rint(f._to_cells(q)[:, 1]).min())
    start = min(lo, top)
    np.testing.assert_array_equal(band[start : hi + 1], full[start : hi + 1])
    assert np.isinf(band[:start]).all() and np.isinf(band[hi + 1 :]).all()
    d = f.score(q, prep)
    np.testing.assert_array_equal(d, HalfChamfer(n_points=32).score(q, replace(prep, grid_rows=None)))
    assert f.score(q, prep.take_rows([3, 1])).tolist() == d[[3, 1]].tolist()
