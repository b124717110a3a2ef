"""The shadow test only where it can change the mask: on a window, at some pixels, and the
graph cut with the test applied that way gives the same bits as with the whole-frame test."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recogpose_plugins.segmentation import HoweGraphCut, fit_background_model, hsv_codes
from recogpose_plugins.segmentation._graphcut import graph_cut, neighbour_weights
from recogpose_plugins.segmentation._shadow import ShadowTest


def _textured(rng, h, w):
    """A textured BGR background plate (float32)."""
    bg = np.clip(rng.normal(1.0, 0.15, (h, w, 1)), 0.5, 1.5) * rng.uniform(40, 200, 3)
    return cv2.GaussianBlur(bg.astype(np.float32), (3, 3), 0)


def _scene(seed, h=48, w=64, n=14):
    """Model frames of a textured plate, and a frame with a bright person-like block, a cast
    shadow (the plate darkened, texture kept) next to it, darkened patches and noise."""
    rng = np.random.default_rng(seed)
    bg = _textured(rng, h, w)
    frames = [np.clip(bg + rng.normal(0, 2.0, bg.shape), 0, 255).astype(np.uint8) for _ in range(n)]
    img = bg + rng.normal(0, 2.0, bg.shape)
    y, x = rng.integers(4, h // 2), rng.integers(4, w // 2)
    img[y : y + 16, x + 12 : x + 24] *= 0.6  # the shadow beside the person
    img[y : y + 18, x : x + 10] = rng.uniform(0, 255, 3)  # the person
    patches = rng.random((h, w)) < 0.25
    img[patches] *= rng.uniform(0.3, 1.0, (patches.sum(), 1))
    img[rng.random((h, w)) < 0.05] = rng.uniform(0, 255, 3)
    return frames, np.clip(img, 0, 255).astype(np.uint8)


def _test(frames):
    model = fit_background_model(np.stack([hsv_codes(f) for f in frames]))
    return ShadowTest.make(model, value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1,
                           max_saturation_drop=0.3, min_correlation=0.2, min_texture=0.005)


def _tested(seed):
    """The shadow test of a scene, the frame's codes and the whole-frame result."""
    frames, img = _scene(seed)
    test = _test(frames)
    codes = hsv_codes(img)
    ref = test.apply(codes)
    assert ref.any() and not ref.all()  # the comparisons mean something
    return test, codes, ref


@pytest.mark.parametrize("seed", range(4))
def test_shadow_test_on_a_window_equals_the_whole_frame_test(seed):
    test, codes, ref = _tested(seed)
    np.testing.assert_array_equal(ref, test.apply_reference(codes))
    h, w = ref.shape
    rng = np.random.default_rng(seed)
    boxes = [(0, h, 0, w), (0, 1, 0, 1), (h - 1, h, w - 1, w), (0, 5, 3, w), (2, h - 2, 0, 4), (1, 9, w - 8, w)]
    for _ in range(20):
        y0, x0 = rng.integers(0, h - 1), rng.integers(0, w - 1)
        boxes.append((y0, rng.integers(y0 + 1, h + 1), x0, rng.integers(x0 + 1, w + 1)))
    for y0, y1, x0, x1 in boxes:
        np.testing.assert_array_equal(test.apply(codes, box=(y0, y1, x0, x1)), ref[y0:y1, x0:x1])
    with pytest.raises(ValueError, match="box"):
        test.apply(codes, box=(3, 3, 0, w))


@pytest.mark.parametrize("seed", range(4))
def test_shadow_test_at_some_pixels_equals_the_whole_frame_test(seed):
    test, codes, ref = _tested(seed)
    rng = np.random.default_rng(100 + seed)
    edge = np.zeros(ref.shape, bool)
    edge[:4], edge[-4:], edge[:, :4], edge[:, -4:] = True, True, True, True  # reflected windows
    for where in (rng.random(ref.shape) < 0.3, np.ones(ref.shape, bool), np.zeros(ref.shape, bool), edge):
        np.testing.assert_array_equal(test.apply(codes, where=where), ref & where)
    assert (ref & edge).any()
    with pytest.raises(ValueError, match="where"):
        test.apply(codes, where=np.ones((3, 3), bool))


def test_shadow_test_at_some_pixels_of_a_frame_smaller_than_its_window():
    frames, img = _scene(5)
    small = [f[:3, :20].copy() for f in frames]
    model = fit_background_model(np.stack([hsv_codes(f) for f in small]))
    test = ShadowTest.make(model, value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1, window=9,
                           min_correlation=-1.0, min_texture=0.0)
    codes = hsv_codes(np.ascontiguousarray(img[:3, :20]))
    where = np.random.default_rng(0).random(codes.shape[:2]) < 0.5
    np.testing.assert_array_equal(test.apply(codes, where=where), test.apply(codes) & where)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("roi_margin", [8, 2, None])
def test_mask_with_the_shadow_test_where_it_matters_equals_the_whole_frame_test(seed, roi_margin):
    frames, img = _scene(seed)
    seg = HoweGraphCut(n_model_frames=len(frames), shadow_value_ratio=(0.4, 0.95), shadow_max_saturation_drop=0.3,
                       shadow_min_correlation=0.2, shadow_min_texture=0.005, roi_margin=roi_margin)
    fitted = seg.fit(frames)
    codes = seg.codes(img)
    delta = seg._deviation_codes(fitted, codes)
    ref = seg.cut(fitted, delta, codes)
    assert ref.any()
    assert (fitted.terms.apply(codes) != delta).any()  # the shadow test changed Delta
    np.testing.assert_array_equal(seg._mask_codes(fitted, codes), ref)
    np.testing.assert_array_equal(seg.mask_image(fitted, img), ref)


@pytest.mark.parametrize("seed", range(4))
def test_graph_cut_reads_delta_below_delta_fg_only_through_its_windows(seed):
    rng = np.random.default_rng(seed)
    h, w = 40, 56
    delta = rng.gamma(1.0, 0.5, (h, w)).astype(np.float32)
    delta[10:24, 12:22] += 3.0
    delta[30:33, 40:50] += 2.0
    value = rng.random((h, w)).astype(np.float32)
    mu = rng.random((h, w)).astype(np.float32)

    def weights(y0, y1, x0, x1):
        return neighbour_weights(value[y0:y1, x0:x1], mu[y0:y1, x0:x1], tau=0.1, edge_c=0.25)

    kw = dict(delta_fg=1.2, nu=3.0, diagonal_c=0.3204, min_c=0.25)
    below = delta <= np.float32(1.2)
    seeds = np.where(below, np.float32(1.19), delta)  # other values below Delta_FG: another cut
    for margin in (8, 1, None):
        ref = graph_cut(delta, weights, roi_margin=margin, **kw)
        assert ref.any() and not np.array_equal(ref, graph_cut(seeds, weights, roi_margin=margin, **kw))
        got = graph_cut(seeds, weights, roi_margin=margin, window_delta=lambda y0, y1, x0, x1: delta[y0:y1, x0:x1], **kw)
        np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("seed", range(5))
def test_regions_of_noise_that_cannot_hold_foreground_are_not_cut(seed, monkeypatch):
    """Regions whose whole excess is below the least cut of any set come out empty without a
    max-flow; the mask is still the full-frame cut, and both kinds of region occur."""
    import recogpose_plugins.segmentation._graphcut as gc

    rng = np.random.default_rng(seed)
    h, w = 60, 90
    delta = (0.8 * rng.random((h, w))).astype(np.float32)
    delta[20:34, 30:40] = 3.0 + rng.random((14, 10)).astype(np.float32)  # a person
    for y, x in ((5, 5), (45, 70), (0, 60), (50, 0)):  # small bright clusters: seeds, not people
        delta[y : y + 3, x : x + 2] = 2.5
    value = rng.random((h, w)).astype(np.float32)
    mu = value.copy()
    mu[25:30, 50:80] += 0.3  # a few edges that lower C (c_min = edge_c in those windows)

    def weights(y0, y1, x0, x1):
        return neighbour_weights(value[y0:y1, x0:x1], mu[y0:y1, x0:x1], tau=0.1, edge_c=0.25)

    cut, empty = [], []
    real_cut, real_empty = gc._cut_region, gc._surely_empty

    def counting_cut(*a, **k):
        cut.append(1)
        return real_cut(*a, **k)

    def counting_empty(*a, **k):
        r = real_empty(*a, **k)
        empty.append(r)
        return r

    monkeypatch.setattr(gc, "_cut_region", counting_cut)
    monkeypatch.setattr(gc, "_surely_empty", counting_empty)
    kw = dict(delta_fg=1.2, nu=3.0, diagonal_c=0.3204, min_c=0.25, seed_window=7)
    got = graph_cut(delta, weights, roi_margin=8, **kw)
    assert any(empty) and len(cut) >= 1  # some regions skipped, the person cut
    np.testing.assert_array_equal(got, graph_cut(delta, weights, roi_margin=None, **kw))
    assert got[20:34, 30:40].mean() > 0.9


def test_surely_empty_bound_at_and_away_from_the_image_edge():
    from recogpose_plugins.segmentation._graphcut import _surely_empty

    ones = np.ones((6, 6), np.float32)
    inside = np.zeros((6, 6), bool)
    inside[1:5, 1:5] = True
    excess = np.zeros((6, 6), np.float32)
    excess[2, 2] = 3.0 * (4 + 4 * 0.3204) * 0.99  # just below nu (4 C + 4 c_diag)
    kw = dict(nu=3.0, diagonal_c=0.3204)
    assert _surely_empty(excess, inside, ones, ones, at_edge=False, **kw)
    assert not _surely_empty(excess, inside, ones, ones * 0.25, at_edge=False, **kw)  # a weaker edge: no bound
    assert not _surely_empty(excess, inside, ones, ones, at_edge=True, **kw)  # a corner cuts two 4-edges, one diagonal
    excess[2, 2] = 3.0 * (2 + 0.3204) * 0.99
    assert _surely_empty(excess, inside, ones, ones, at_edge=True, **kw)


@pytest.mark.parametrize("dark_value", [0.0, 0.02, 0.1, 0.5, 0.999])
def test_dark_saturation_damping_on_every_code(dark_value):
    """hsv_codes' damping of dark pixels equals the formula on every (S, V) pair below v0."""
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    img[: 32] //= 8  # many dark pixels
    plain = cv2.cvtColor(img, cv2.COLOR_BGR2HSV_FULL)
    v0 = int(round(dark_value * 255))
    want = plain.copy()
    if v0 > 0:
        s, v = plain[..., 1].astype(np.int64), plain[..., 2].astype(np.int64)
        dark = v < v0
        want[..., 1] = np.where(dark, (s * v + v0 // 2) // v0, s).astype(np.uint8)
        assert dark.any() and (want != plain).any()
    np.testing.assert_array_equal(hsv_codes(img, dark_value=dark_value), want)
    out = np.zeros_like(img)
    np.testing.assert_array_equal(hsv_codes(img, dark_value=dark_value, out=out), want)
    np.testing.assert_array_equal(out, want)


def test_shadow_test_at_some_pixels_when_float64_sums_might_round():
    """A mean value code far below one (more than 320 model frames can give it) makes the
    window sums inexact in float64: the test at some pixels then falls back to the box filters."""
    from recogpose_plugins.segmentation._background import HSVBackgroundModel

    frames, img = _scene(6)
    model = fit_background_model(np.stack([hsv_codes(f) for f in frames]))
    mean = model.mean.copy()
    mean[2, 5, 5] = 1e-6
    tiny = HSVBackgroundModel(hue_offset=model.hue_offset, mean=mean, sigma=model.sigma, n_frames=model.n_frames)
    kw = dict(value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1, min_correlation=0.2, min_texture=0.005)
    assert _test(frames)._sums_exact() and not ShadowTest.make(tiny, **kw)._sums_exact()
    test = ShadowTest.make(tiny, **kw)
    codes = hsv_codes(img)
    where = np.random.default_rng(1).random(codes.shape[:2]) < 0.5
    ref = test.apply(codes)
    assert (ref & where).any()
    np.testing.assert_array_equal(test.apply(codes, where=where), ref & where)
    np.testing.assert_array_equal(test.apply(codes, box=(2, 30, 3, 40)), ref[2:30, 3:40])
