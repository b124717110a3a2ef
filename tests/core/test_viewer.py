"""The viewer page's data (recogpose_core._viewer): bounded size, strides, alignment, skeleton plot."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from recogpose_core import PoseTrack
from recogpose_core._overlay import plot_skeleton_3d
from recogpose_core._viewer import IMAGE_BYTES_CAP, MAX_SAMPLES, FrameStrip, FrameTable, viewer_html


def _track(n: int, *, fps: float = 60.0, seed: int = 0) -> PoseTrack:
    rng = np.random.default_rng(seed)
    j3 = rng.normal(0, 30, (n, 15, 3))
    j3[:, 0] = 0.0
    valid = rng.random(n) > 0.1
    j3[~valid] = np.nan
    return PoseTrack(fps=fps, frame_index=np.arange(n, dtype=np.int64), valid=valid, joints_3d=j3,
                     joints_2d=rng.uniform(0, 100, (n, 15, 2)), facing_deg=rng.uniform(-180, 180, n))


def _data(page: str) -> dict:
    return json.loads(re.search(r'id="recogpose-data">(.*?)</script>', page, re.S).group(1))


def test_strip_keeps_a_stride_and_thins_when_over_a_cap():
    img = np.random.default_rng(1).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    strip = FrameStrip(100, max_width=80, max_images=10)
    assert strip.stride == 10 and strip.wants(30) and not strip.wants(31)
    for i in range(100):
        strip.add(i, img)
    assert sorted(strip.images) == list(range(0, 100, 10)) and strip.size == (80, 60)
    unknown = FrameStrip(0, max_images=4)  # length unknown: stride 1, doubled as frames come
    for i in range(20):
        unknown.add(i, img)
    assert len(unknown.images) <= 4 and unknown.stride == 8 and sorted(unknown.images) == [0, 8, 16]
    tight = FrameStrip(10, max_bytes=3 * 1000, max_images=100)  # noise: a few kB an image
    for i in range(10):
        tight.add(i, img)
    assert sum(map(len, tight.images.values())) <= 3000 or len(tight.images) == 1
    with pytest.raises(ValueError, match="max_width"):
        FrameStrip(10, max_width=4)


def test_a_20_minute_video_gives_a_bounded_page():
    """72,000 frames (20 min at 60 frames/s), 14 series, worst-case (noise) images: < 30 MB."""
    n = 72_000
    track = _track(n)
    img = np.random.default_rng(2).integers(0, 256, (490, 656, 3), dtype=np.uint8)
    strip = FrameStrip(n)
    for i in range(n):
        if strip.wants(i):
            strip.add(i, img)
    names = ["valid", "mask_area", "pool_size", "n_scored", "approach", "lateral", "mirrored", "q_flow",
             "q_frame", "q_mom", "q_travel"]
    diag = FrameTable(np.arange(n), {k: np.random.default_rng(3).random(n) for k in names})
    errors = FrameTable(np.arange(n), {k: np.random.default_rng(4).random(n) for k in
                                       ("error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg")})
    page = viewer_html(track, frames=strip, diagnostics=diag, errors=errors)
    assert len(page) < 30_000_000
    data = _data(page)
    assert sum(map(len, data["images"]["data"])) <= IMAGE_BYTES_CAP
    assert data["images"]["width"] == 480 and data["images"]["stride"] >= n // 500
    assert len(data["frames"]) <= MAX_SAMPLES and data["sample_stride"] == 2 and data["n_frames"] == n


def test_series_are_aligned_to_the_track_frames():
    track = _track(6)
    diag = FrameTable(np.array([5, 1, 2]), {"pool_size": np.array([50.0, 10.0, 20.0])})
    data = _data(viewer_html(track, diagnostics=diag))
    pool = next(s for s in data["series"] if s["name"] == "pool_size")
    v = np.frombuffer(base64.b64decode(pool["values"]), "<f4")
    assert np.isnan(v[[0, 3, 4]]).all() and list(v[[1, 2, 5]]) == [10.0, 20.0, 50.0]
    assert data["images"] is None and "</script" not in json.dumps(data)
    with pytest.raises(ValueError, match="no frame"):
        viewer_html(_track(0))


def test_skeleton_plot_with_truth(tmp_path):
    track = _track(40, fps=15.0)
    truth = _track(40, fps=15.0, seed=5)
    path = plot_skeleton_3d(track, tmp_path / "s.png", truth=truth, n_views=8)
    import cv2

    img = cv2.imread(str(path))
    assert img.shape[1] >= 1100 and img.std() > 5
    with pytest.raises(ValueError, match="unknown joint"):
        plot_skeleton_3d(track, tmp_path / "t.png", key_joints=("nose",))
