"""The exact speed-ups of the segmenter give the same bits as the plain computations."""

import cv2
import numpy as np
import pytest

from recogpose_plugins.segmentation import fit_background_model, hsv_codes
from recogpose_plugins.segmentation._shadow import ShadowTest


def _scene(seed, h=37, w=53, n=12):
    """Textured background frames and a frame with darkened (shadow-like) patches and noise."""
    rng = np.random.default_rng(seed)
    bg = np.clip(rng.normal(1.0, 0.15, (h, w, 1)), 0.5, 1.5) * rng.uniform(40, 200, 3)
    bg = cv2.GaussianBlur(bg.astype(np.float32), (3, 3), 0)
    frames = [np.clip(bg + rng.normal(0, 2.0, bg.shape), 0, 255).astype(np.uint8) for _ in range(n)]
    img = bg + rng.normal(0, 2.0, bg.shape)
    dark = rng.random((h, w)) < 0.5
    img[dark] *= rng.uniform(0.3, 1.0, (dark.sum(), 1))
    img[rng.random((h, w)) < 0.1] = rng.uniform(0, 255, 3)
    return frames, np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("drop", [None, 0.3])
def test_shadow_test_on_candidates_equals_the_full_frame_test(seed, drop):
    frames, img = _scene(seed)
    model = fit_background_model(np.stack([hsv_codes(f) for f in frames]))
    test = ShadowTest.make(model, value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1,
                           max_saturation_drop=drop, min_correlation=0.2, min_texture=0.005)
    codes = hsv_codes(img)
    ref = test.apply_reference(codes)
    assert ref.any() and not ref.all()  # the comparison means something
    np.testing.assert_array_equal(test.apply(codes), ref)
    # every code of every pixel: the per-pixel code intervals are the tests themselves
    for c in range(0, 256, 5):
        probe = codes.copy()
        probe[..., 1 + seed % 2] = c
        np.testing.assert_array_equal(test.apply(probe), test.apply_reference(probe))


def _near_grey_frames(n=30, h=40, w=56, seed=0, person_from=None):
    """A greyscale scene as a codec decodes it: every channel the grey value +- 1 (chroma
    noise), dark areas included; a bright square from frame ``person_from`` on."""
    from recogpose_core import Frame

    rng = np.random.default_rng(seed)
    grey = cv2.GaussianBlur(rng.integers(5, 200, (h, w)).astype(np.float32), (5, 5), 0)
    grey[:, : w // 3] = rng.uniform(2, 30, (h, w // 3))  # a dark band: HSV saturation is noise there
    frames, truth = [], []
    for i in range(n):
        g = grey + rng.normal(0, 1.0, grey.shape)
        m = np.zeros((h, w), bool)
        if person_from is not None and i >= person_from:
            m[12:28, 8 + i % 20 : 20 + i % 20] = True
            g[m] = 240
        img = np.clip(g[..., None] + rng.integers(-1, 2, (h, w, 3)), 0, 255).astype(np.uint8)
        frames.append(Frame(index=i, image=img))
        truth.append(m)
    return frames, truth


def test_greyscale_video_with_chroma_noise_does_not_depend_on_hue():
    from recogpose_plugins.segmentation import HoweGraphCut

    frames, _ = _near_grey_frames()
    for kw in ({}, {"dark_value": 0.0}, {"z_h": 0.0, "w_h": 4.0}):  # hue and saturation weigh nothing here
        seg = HoweGraphCut(n_model_frames=20, refine_rounds=1, shadow_value_ratio=(0.4, 0.95), **kw)
        masks = [m.mask for m in seg.segment(iter(frames))]
        assert sum(m.sum() for m in masks) == 0, kw  # an empty scene: chroma noise is not a person
    seg = HoweGraphCut(n_model_frames=20, refine_rounds=1, shadow_value_ratio=(0.4, 0.95))
    fitted = seg.fit_video([f.image for f in frames[:20]])
    assert fitted.grey and not fitted.model.mean[1].any() and np.all(fitted.model.mean[0] == 0.5)  # hue: the centre
    colour = frames[0].image.copy()
    colour[0, 0] = (0, 0, 255)
    assert not seg.fit([colour] + [f.image for f in frames[1:20]]).grey
    frames, truth = _near_grey_frames(person_from=10, seed=1)
    masks = [m.mask for m in seg.segment(iter(frames))]
    ious = [(m & t).sum() / max(1, (m | t).sum()) for m, t in zip(masks[10:], truth[10:])]
    assert np.mean(ious) > 0.8


def test_refine_stride_refits_on_every_kth_model_frame_and_keeps_ten():
    from recogpose_core import ConfigError
    from recogpose_plugins.segmentation import HoweGraphCut

    frames, truth = _near_grey_frames(n=24, person_from=0, seed=2)
    images = [f.image for f in frames]
    assert HoweGraphCut(refine_rounds=1).fit_video(images).model.n_frames == 24
    assert HoweGraphCut(refine_rounds=1, refine_stride=2).fit_video(images).model.n_frames == 12
    # stride 3 would leave 8 frames: the stride drops to 2 so that 10 or more remain
    assert HoweGraphCut(refine_rounds=1, refine_stride=3).fit_video(images).model.n_frames == 12
    assert HoweGraphCut(refine_rounds=0, refine_stride=3).fit_video(images).model.n_frames == 24
    with pytest.raises(ConfigError, match="refine_stride"):
        HoweGraphCut(refine_stride=0)
