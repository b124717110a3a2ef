"""``recogpose segment`` end to end on a tiny real video file written here."""

import csv

import cv2
import numpy as np
import pytest

from recogpose_core import read_video
from recogpose_registry.cli import main


def _tiny_video(path, n=16, h=48, w=64):
    rng = np.random.default_rng(0)
    bg = cv2.GaussianBlur(rng.integers(40, 200, (h, w, 3)).astype(np.uint8), (5, 5), 0)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    truth = []
    for i in range(n):
        img = bg.copy()
        m = np.zeros((h, w), bool)
        if i < n - 3:  # the last three frames are empty
            m[14:34, 4 + 3 * i : 14 + 3 * i] = True
            img[m] = (40, 40, 230)
        vw.write(img)
        truth.append(m)
    vw.release()
    return truth


def test_segment_cli_end_to_end(tmp_path, capsys):
    video = tmp_path / "tiny.avi"
    truth = _tiny_video(video)
    out = tmp_path / "out"
    assert main(["segment", str(video), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "segmented 16 frames of 64x48 with howe_graphcut" in printed
    masks = sorted((out / "masks").glob("*.png"))
    assert [p.name for p in masks[:2]] == ["000000.png", "000001.png"] and len(masks) == 16
    ious = []
    for p, t in zip(masks, truth):
        m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127
        if t.any():
            ious.append((m & t).sum() / (m | t).sum())
        else:
            assert not m.any()  # empty frame -> empty mask
    assert np.mean(ious) > 0.8
    rows = list(csv.DictReader(open(out / "foreground.csv")))
    assert len(rows) == 16 and rows[0].keys() >= {"index", "fraction", "area_px", "components", "boundary_px"}
    assert float(rows[5]["fraction"]) == pytest.approx(200 / (48 * 64), rel=0.3)
    assert float(rows[5]["boundary_px"]) > 40 and float(rows[-1]["boundary_px"]) == 0
    overlay = list(read_video(out / "overlay.mp4"))
    assert len(overlay) == 16 and overlay[0].shape == (48, 64)
    config = (out / "config.toml").read_text()
    assert 'plugin = "howe_graphcut"' in config and "delta_fg = 1.2" in config


def test_segment_cli_other_plugin_params_and_errors(tmp_path, capsys):
    video = tmp_path / "tiny.avi"
    _tiny_video(video)
    out = tmp_path / "o2"
    assert main(["segment", str(video), "--out", str(out), "--quiet", "--plugin", "threshold",
                 "--param", "delta_fg=2.0", "--no-overlay"]) == 0
    assert not (out / "overlay.mp4").exists()
    assert 'plugin = "threshold"' in (out / "config.toml").read_text()
    assert "delta_fg = 2.0" in (out / "config.toml").read_text()
    capsys.readouterr()
    # a used --out is replaced only with --overwrite
    assert main(["segment", str(video), "--out", str(out), "--quiet", "--no-overlay"]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert main(["segment", str(video), "--out", str(out), "--quiet", "--no-overlay", "--overwrite"]) == 0
    assert 'plugin = "threshold"' not in (out / "config.toml").read_text()
    capsys.readouterr()
    fresh = tmp_path / "o3"
    assert main(["segment", str(tmp_path / "missing.avi"), "--out", str(fresh), "--quiet"]) == 3
    assert "does not exist" in capsys.readouterr().err
    assert main(["segment", str(video), "--out", str(fresh), "--quiet", "--param", "nu=fast"]) == 2
    assert "nu" in capsys.readouterr().err
    assert main(["segment", str(video), "--out", str(fresh), "--quiet", "--plugin", "nope"]) == 2
    err = capsys.readouterr().err
    assert "howe_graphcut" in err  # lists the available segmenters
    # a too-short video: one readable line naming the minimum
    short = tmp_path / "short.avi"
    _tiny_video(short, n=5)
    assert main(["segment", str(short), "--out", str(fresh), "--quiet"]) == 3
    assert "at least 10 frames" in capsys.readouterr().err
    assert not fresh.exists()  # failed runs publish nothing


def test_segment_cli_background_video(tmp_path, capsys):
    video = tmp_path / "tiny.avi"
    truth = _tiny_video(video)
    empty = tmp_path / "empty.avi"
    rng = np.random.default_rng(0)
    bg = cv2.GaussianBlur(rng.integers(40, 200, (48, 64, 3)).astype(np.uint8), (5, 5), 0)
    vw = cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for _ in range(12):
        vw.write(bg)
    vw.release()
    out = tmp_path / "bg"
    assert main(["segment", str(video), "--out", str(out), "--quiet", "--no-overlay", "--background", str(empty)]) == 0
    m = cv2.imread(str(out / "masks" / "000004.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert (m & truth[4]).sum() / (m | truth[4]).sum() > 0.8
    assert main(["segment", str(video), "--out", str(tmp_path / "bg2"), "--quiet", "--background",
                 str(tmp_path / "none.avi")]) == 3
