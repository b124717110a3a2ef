"""unit_plane: OpenCV's scaled conversion of code planes has numpy's bits on every code."""

import numpy as np
import pytest

from recogpose_plugins.segmentation._background import DeviationTerms, HSVBackgroundModel, unit_plane


def _numpy(plane, scale):
    out = plane.astype(np.float32)
    out *= np.float32(scale)
    return out


@pytest.mark.parametrize("scale", [1 / 256, 1 / 255])
@pytest.mark.parametrize("width", [1, 2, 3, 4, 7, 16, 31, 33, 64, 129])
def test_every_code_at_every_position(scale, width):
    codes = np.arange(256, dtype=np.uint8)
    for shift in range(min(width, 40)):
        plane = np.resize(np.roll(codes, shift), (256 * 2 // width + 1) * width).reshape(-1, width)
        got = unit_plane(plane, scale)
        assert got.dtype == np.float32 and got.shape == plane.shape
        assert got.tobytes() == _numpy(plane, scale).tobytes()


@pytest.mark.parametrize("shape", [(1, 1), (2, 1), (4, 1), (5, 1), (1, 4), (3, 5)])
def test_small_planes_and_views(shape):
    rng = np.random.default_rng(1)
    plane = rng.integers(0, 256, shape, dtype=np.uint8)
    assert unit_plane(plane, 1 / 255).tobytes() == _numpy(plane, 1 / 255).tobytes()
    big = rng.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    view = big[1:5, 2:8, 1]  # strided: numpy's path
    assert unit_plane(view, 1 / 256).tobytes() == _numpy(view, 1 / 256).tobytes()


def test_refuses_other_inputs():
    with pytest.raises(ValueError, match="uint8 plane"):
        unit_plane(np.zeros((3, 3), np.float32), 1 / 255)
    with pytest.raises(ValueError, match="scale"):
        unit_plane(np.zeros((3, 3), np.uint8), 0.5)


def test_deviation_terms_unchanged():
    """eq 1-5 through unit_plane equals the numpy expressions of the formulas."""
    rng = np.random.default_rng(2)
    h, w = 9, 13
    mean = rng.random((3, h, w)).astype(np.float32)
    sigma = (0.02 + rng.random((3, h, w))).astype(np.float32)
    model = HSVBackgroundModel(hue_offset=rng.integers(0, 256, (h, w), dtype=np.uint8), mean=mean, sigma=sigma, n_frames=20)
    terms = DeviationTerms.make(model)
    codes = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    f32 = np.float32
    hh = _numpy(codes[..., 0] + model.hue_offset, 1 / 256)
    s = _numpy(codes[..., 1], 1 / 255)
    v = _numpy(codes[..., 2], 1 / 255)
    eq2 = np.maximum(np.abs(hh - terms.mu_h) * np.minimum(s, terms.mu_s) - f32(terms.zh_turns), 0) * terms.b_h
    eq3 = np.abs(s - terms.mu_s) * terms.a_s
    eq4 = np.maximum(np.abs(v - terms.mu_v_shift) - f32(terms.half_zv), 0) * terms.a_v
    assert terms.apply(codes).tobytes() == ((eq2 + eq3) + eq4).astype(np.float32).tobytes()
