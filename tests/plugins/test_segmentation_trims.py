"""Exact trims of the segmenter (branch segspeed4): the same bits as the plain code.

The fit's statistics, circular mean hue and HSV codes of the model frames in threads; eq 1-5
and the seed excess with OpenCV's threshold to zero instead of ``np.maximum``; the seeds' box
by ``cv2.boundingRect``."""

import numpy as np
import pytest

from recogpose_plugins.segmentation import HoweGraphCut, fit_background_model, trimmed_stats
from recogpose_plugins.segmentation._background import DeviationTerms, HSVBackgroundModel, circular_mean_hue
from recogpose_plugins.segmentation._graphcut import graph_cut, graph_cut_full


def _bits(a):
    return np.ascontiguousarray(a).view(np.uint8)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_trimmed_stats_in_threads_has_the_bits_of_one_pass(dtype):
    rng = np.random.default_rng(3)
    values = (rng.integers(0, 256, (37, 23, 9)) if dtype is np.uint8 else rng.normal(0, 3, (37, 23, 9))).astype(dtype)
    values = values[..., ::1]
    ref_mean, ref_var = trimmed_stats(values, trim_fraction=0.2)
    for threads, block_rows in ((2, 3), (3, 1), (2, 22), (4, 64)):
        mean, var = trimmed_stats(values, trim_fraction=0.2, threads=threads, block_rows=block_rows)
        np.testing.assert_array_equal(_bits(mean), _bits(ref_mean))
        np.testing.assert_array_equal(_bits(var), _bits(ref_var))
    # a strided plane (the hue plane of codes), as the fit passes it
    codes = rng.integers(0, 256, (15, 19, 7, 3), dtype=np.uint8)
    a = trimmed_stats(codes[..., 1], threads=2, block_rows=4)
    b = trimmed_stats(np.ascontiguousarray(codes[..., 1]))
    np.testing.assert_array_equal(_bits(a[0]), _bits(b[0]))
    np.testing.assert_array_equal(_bits(a[1]), _bits(b[1]))
    with pytest.raises(ValueError, match="block_rows"):
        trimmed_stats(values, threads=2, block_rows=0)


def test_circular_mean_hue_in_threads_has_the_bits_of_one_pass():
    rng = np.random.default_rng(4)
    hue = rng.integers(0, 256, (21, 17, 11), dtype=np.uint8)
    hue[:, :5] = rng.integers(250, 262, (21, 5, 11)) % 256  # jitter across the cut
    exclude = rng.random(hue.shape) < 0.3
    for ex in (None, exclude):
        ref = circular_mean_hue(hue, exclude=ex)
        for threads in (2, 3, 5, 40):
            np.testing.assert_array_equal(circular_mean_hue(hue, exclude=ex, threads=threads), ref)


def test_fit_background_model_in_threads_has_the_bits_of_one_thread():
    rng = np.random.default_rng(5)
    codes = rng.integers(0, 256, (24, 70, 9, 3), dtype=np.uint8)  # 70 rows: more than one block
    exclude = rng.random(codes.shape[:3]) < 0.25
    for ex in (None, exclude):
        a = fit_background_model(codes, exclude=ex, threads=1)
        b = fit_background_model(codes, exclude=ex, threads=2)
        for k in ("hue_offset", "mean", "sigma"):
            np.testing.assert_array_equal(_bits(getattr(a, k)), _bits(getattr(b, k)))


def test_codes_stack_in_threads_with_prepare_equals_stacked_codes():
    rng = np.random.default_rng(6)
    images = [rng.integers(0, 256, (14, 18, 3), dtype=np.uint8) for _ in range(11)]
    seg = HoweGraphCut()

    def half(im):
        return np.ascontiguousarray(im[::2, ::2])

    ref = np.stack([seg.codes(half(im)) for im in images])
    for threads in (1, 2, 3):
        np.testing.assert_array_equal(seg._codes_stack(images, grey=False, prepare=half, threads=threads), ref)
        np.testing.assert_array_equal(seg._codes_stack(iter(images), grey=False, n=11, prepare=half, threads=threads), ref)
        with pytest.raises(ValueError, match="expected 12 images, got 11"):
            seg._codes_stack(iter(images), grey=False, n=12, threads=threads)
        with pytest.raises(ValueError, match="expected 10 images, got more"):
            seg._codes_stack(iter(images), grey=False, n=10, threads=threads)
        odd = images[:5] + [images[5][:, :16]] + images[6:]
        with pytest.raises(ValueError, match="image 5 is"):
            seg._codes_stack(odd, grey=False, threads=threads)


def test_deviation_terms_equal_the_numpy_maximum_reference():
    rng = np.random.default_rng(7)
    h, w = 13, 29
    mean = np.stack([rng.random((h, w)), rng.random((h, w)), rng.random((h, w))]).astype(np.float32)
    sigma = (0.02 + 0.2 * rng.random((3, h, w))).astype(np.float32)
    model = HSVBackgroundModel(hue_offset=rng.integers(0, 256, (h, w), dtype=np.uint8), mean=mean, sigma=sigma,
                               n_frames=10)
    terms = DeviationTerms.make(model)
    codes = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    f32 = np.float32
    # the former expressions, with np.maximum
    hh = (codes[..., 0] + terms.hue_offset).astype(f32) * f32(1 / 256)
    hh = np.abs(hh - terms.mu_h)
    s = codes[..., 1].astype(f32) * f32(1 / 255)
    hh = hh * np.minimum(s, terms.mu_s)
    hh = np.maximum(hh - f32(terms.zh_turns), f32(0)) * terms.b_h
    hh = hh + np.abs(s - terms.mu_s) * terms.a_s
    v = codes[..., 2].astype(f32) * f32(1 / 255)
    v = np.maximum(np.abs(v - terms.mu_v_shift) - f32(terms.half_zv), f32(0)) * terms.a_v
    ref = hh + v
    got = terms.apply(codes)
    np.testing.assert_array_equal(_bits(got), _bits(ref))
    assert not np.any(np.signbit(got))


@pytest.mark.parametrize("seed", range(4))
def test_graph_cut_with_seeds_at_the_image_edges_equals_the_full_cut(seed):
    rng = np.random.default_rng(seed)
    h, w = 31, 43
    delta = (rng.random((h, w)) * 0.8).astype(np.float32)
    # blobs in the corners and on the edges (the seeds' box reaches the image's edges), specks
    for y, x in ((0, 0), (h - 4, w - 5), (0, w - 6), (h // 2, 0)):
        delta[y : y + 4, x : x + 5] = 2.5 + rng.random()
    delta[rng.random((h, w)) < 0.02] = 3.0
    cr = np.where(rng.random((h, w)) < 0.2, 0.25, 1.0).astype(np.float32)
    cd = np.where(rng.random((h, w)) < 0.2, 0.25, 1.0).astype(np.float32)

    def weights(y0, y1, x0, x1):
        return cr[y0:y1, x0:x1], cd[y0:y1, x0:x1]

    kw = dict(delta_fg=1.2, nu=1.0, diagonal_c=0.3204)
    full = graph_cut_full(delta, cr, cd, **kw)
    assert full.any()
    for sw in (1, 7):
        np.testing.assert_array_equal(graph_cut(delta, weights, min_c=0.25, roi_margin=8, seed_window=sw, **kw), full)
    assert not graph_cut(np.zeros((h, w), np.float32), weights, roi_margin=8, **kw).any()


@pytest.mark.parametrize("drop", [None, 0.3])
def test_shadow_code_bounds_in_threads_equal_one_thread(drop):
    from recogpose_plugins.segmentation._shadow import ShadowTest

    rng = np.random.default_rng(8)
    codes = rng.integers(0, 256, (12, 23, 31, 3), dtype=np.uint8)
    model = fit_background_model(codes)
    kw = dict(value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1, max_saturation_drop=drop)
    a, b = ShadowTest.make(model, **kw), ShadowTest.make(model, threads=3, **kw)
    for x, y in zip(a._bounds, b._bounds):
        np.testing.assert_array_equal(x, y)
    assert a._bounds[0].any() and (a._bounds[1] < 255).any()
