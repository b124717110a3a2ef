"""The background fit's cheaper paths: codes written in place, and the refits on at most
``refine_max_frames`` model frames (exact up to that many, evenly strided beyond)."""

import numpy as np
import pytest

from recogpose_core import ConfigError
from recogpose_plugins.segmentation import HoweGraphCut, hsv_codes


def _moving_square(n, h=36, w=48, seed=0):
    """A textured colour background with a bright square walking across it (BGR uint8)."""
    rng = np.random.default_rng(seed)
    bg = rng.integers(20, 230, (h, w, 3)).astype(np.float32)
    out = []
    for i in range(n):
        img = bg + rng.normal(0, 2.0, bg.shape)
        x = 2 + (i * 3) % (w - 14)
        img[10:24, x : x + 10] = (250, 240, 30)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def _same_model(a, b):
    return (np.array_equal(a.model.mean, b.model.mean) and np.array_equal(a.model.sigma, b.model.sigma)
            and np.array_equal(a.model.hue_offset, b.model.hue_offset) and a.model.n_frames == b.model.n_frames)


def test_hsv_codes_into_a_stack_equal_the_plain_codes():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (17, 23, 3), dtype=np.uint8)
    img[:5] //= 12  # dark pixels: the saturation damping runs in place too
    stack = np.zeros((3, 17, 23, 3), np.uint8)
    got = hsv_codes(img, out=stack[1])
    assert np.shares_memory(got, stack)
    np.testing.assert_array_equal(stack[1], hsv_codes(img))
    assert not stack[0].any() and not stack[2].any()
    with pytest.raises(ValueError, match="out must be"):
        hsv_codes(img, out=np.zeros((17, 23, 3), np.float32))
    with pytest.raises(ValueError, match="out must be"):
        hsv_codes(img, out=np.zeros((17, 24, 3), np.uint8))


@pytest.mark.parametrize("grey", [False, True])
def test_codes_stack_equals_stacked_codes(grey):
    seg = HoweGraphCut()
    images = _moving_square(5)
    ref = np.stack([seg.codes(im, grey=grey) for im in images])
    np.testing.assert_array_equal(seg._codes_stack(images, grey=grey), ref)
    np.testing.assert_array_equal(seg._codes_stack(iter(images), grey=grey, n=5), ref)
    with pytest.raises(ValueError, match="expected 6 images"):
        seg._codes_stack(iter(images), grey=grey, n=6)


def test_refine_max_frames_is_exact_up_to_that_many_model_frames():
    images = _moving_square(24)
    kw = dict(refine_rounds=2, refine_margin=1, shadow_value_ratio=(0.4, 0.95))
    ref = HoweGraphCut(**kw).fit_video(images)
    for m in (24, 30):
        assert _same_model(HoweGraphCut(refine_max_frames=m, **kw).fit_video(images), ref), m
    # 23 of 24: every second frame, the same bits as refine_stride 2
    got = HoweGraphCut(refine_max_frames=23, **kw).fit_video(images)
    assert got.model.n_frames == 12
    assert _same_model(got, HoweGraphCut(refine_stride=2, **kw).fit_video(images))
    assert not _same_model(got, ref)
    # 10 of 24 would be every third frame (ceil(24 / 10)), 8 frames: the stride drops to 2 so
    # that 10 or more remain, as for refine_stride
    got = HoweGraphCut(refine_max_frames=10, **kw).fit_video(images)
    assert got.model.n_frames == 12
    assert _same_model(got, HoweGraphCut(refine_stride=3, **kw).fit_video(images))
    # 10 of 36: every fourth frame would leave 9, so every third (12 frames)
    images36 = _moving_square(36)
    got = HoweGraphCut(refine_max_frames=10, **kw).fit_video(images36)
    assert got.model.n_frames == 12
    assert _same_model(got, HoweGraphCut(refine_stride=3, **kw).fit_video(images36))
    # without refits the parameter changes nothing
    plain = HoweGraphCut(refine_rounds=0).fit_video(images)
    assert _same_model(HoweGraphCut(refine_rounds=0, refine_max_frames=10).fit_video(images), plain)
    with pytest.raises(ConfigError, match="refine_max_frames"):
        HoweGraphCut(refine_max_frames=5)


def test_presets_cap_the_refit_frames_in_recogpose_only():
    from recogpose_registry import load_catalog, load_preset, resolve_config

    catalog = load_catalog()
    ours = resolve_config(load_preset("recogpose"), catalog).segmenter.validated
    paper = resolve_config(load_preset("howe2008"), catalog).segmenter.validated
    assert ours.refine_max_frames == 150 and ours.n_model_frames == 300
    assert paper.refine_max_frames is None



@pytest.mark.parametrize("n", [0, 3])
def test_refits_refuse_too_few_model_frames_with_the_input_error(n):
    from recogpose_core import InputError

    with pytest.raises(InputError, match="at least 10"):
        HoweGraphCut(refine_rounds=2, refine_max_frames=150).fit_video(_moving_square(n) if n else [])
