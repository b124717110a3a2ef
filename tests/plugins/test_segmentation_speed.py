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
