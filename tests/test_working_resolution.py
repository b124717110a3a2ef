"""Big frames tracked at a working resolution: results in the original pixels."""

from __future__ import annotations

import numpy as np
import pytest

from recogpose_core import Frame
from recogpose_core.io import WorkingScale, read_video, working_shape

from test_track_cli import make_walk_video, run_cli, write_tiny_config


def test_working_shape_rule():
    assert working_shape((490, 656), 360_000) == (490, 656)  # small enough: untouched
    assert working_shape((1080, 1920), 360_000) == (450, 800)
    assert working_shape((720, 1280), 360_000) == (450, 800)
    h, w = working_shape((1000, 333), 50_000)
    assert h * w <= 50_000 and abs(h / w - 1000 / 333) < 0.01
    assert working_shape((1080, 1920), None) == (1080, 1920)
    with pytest.raises(ValueError, match="max_pixels"):
        working_shape((10, 10), 0)


def test_working_scale_maps_pixel_centres_back():
    ws = WorkingScale((240, 320), (120, 160))
    # working pixel (0, 0) covers original pixels 0..1: its centre is original 0.5
    np.testing.assert_allclose(ws.points(np.array([[0.0, 0.0], [159.0, 119.0]])), [[0.5, 0.5], [318.5, 238.5]])
    m = np.zeros((120, 160), bool)
    m[10:20, 30:40] = True
    big = ws.mask(m)
    assert big.shape == (240, 320) and big.sum() == 4 * m.sum() and big[20:40, 60:80].all()
    img = np.random.default_rng(0).integers(0, 256, (120, 160, 3)).astype(np.uint8)
    twice = Frame(index=3, image=np.repeat(np.repeat(img, 2, axis=0), 2, axis=1), time=0.2)
    small = ws.frame(twice)
    assert small.index == 3 and small.time == 0.2
    np.testing.assert_array_equal(small.image, img)  # INTER_AREA of exact 2x2 replicas


def test_tracking_a_doubled_video_at_the_working_size_is_tracking_the_video(tmp_path):
    """The same frames at twice the size, tracked with max_pixels = the small size, give the
    same track, with joints_2d and masks in the big frame's pixels."""
    from recogpose_core.library import PoseLibrary
    from recogpose_core.pipeline import track_frames
    from recogpose_registry import load_catalog
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import load_config_file, resolve_config

    cfg_path = write_tiny_config(tmp_path / "tiny.toml")
    assert run_cli("library", "build", "--config", cfg_path, "--out", tmp_path / "lib", "--quiet").returncode == 0
    video = tmp_path / "walk.avi"
    make_walk_video(video)
    frames = list(read_video(video))
    h, w = frames[0].shape
    doubled = [Frame(index=f.index, image=np.repeat(np.repeat(f.image, 2, axis=0), 2, axis=1), time=f.time)
               for f in frames]
    catalog = load_catalog()
    cfg = resolve_config(load_config_file(cfg_path), catalog)
    lib = PoseLibrary.open(tmp_path / "lib")
    masks_small, masks_big = [], []
    small = track_frames(frames, build_pipeline(cfg, catalog), lib, fps=15.0, on_mask=lambda f, m: masks_small.append(m.mask))
    seg = cfg.segmenter.model_copy(update={"max_pixels": h * w})
    cfg_big = resolve_config(cfg.model_copy(update={"segmenter": seg}), catalog)
    big = track_frames(doubled, build_pipeline(cfg_big, catalog), lib, fps=15.0, on_mask=lambda f, m: masks_big.append(m.mask))
    assert small.track.valid.sum() > 10
    np.testing.assert_array_equal(big.raw_track.joints_3d, small.raw_track.joints_3d)
    ok = small.raw_track.valid
    np.testing.assert_allclose(big.raw_track.joints_2d[ok], (small.raw_track.joints_2d[ok] + 0.5) * 2 - 0.5)
    np.testing.assert_allclose(big.track.joints_2d[ok], (small.track.joints_2d[ok] + 0.5) * 2 - 0.5, atol=1e-6)
    for a, b in zip(masks_small, masks_big):
        assert b.shape == (2 * h, 2 * w)
        np.testing.assert_array_equal(b, np.repeat(np.repeat(a, 2, axis=0), 2, axis=1))
