"""The speed benchmark's helpers (benchmarks/bench_speed.py): parsing, frame looping, stage meter."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_speed as bs  # noqa: E402


def test_parse_case_and_length():
    assert bs.parse_case("656x490@100") == bs.Case(656, 490, 100)
    assert bs.parse_case("1920X1080") == bs.Case(1920, 1080, 200)
    assert bs.parse_case("656x490@300").name == "656x490_p300"
    assert [bs.parse_length(x) for x in ("10s", "2min", "20min", "4")] == [10.0, 120.0, 1200.0, 4.0]


def test_loop_frames_reindexes_the_repeated_clip(tmp_path):
    path = tmp_path / "v.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (32, 32))
    for i in range(3):
        wr.write(np.full((32, 32, 3), 60 * i, np.uint8))
    wr.release()
    frames = list(bs.loop_frames(path, 7))
    assert [f.index for f in frames] == list(range(7))
    assert frames[5].time == pytest.approx(0.5)
    means = [int(round(f.image.mean())) for f in frames]
    assert means[3:6] == means[:3] and means[6] == means[0] and means[0] != means[1]


def test_stage_meter_counts_nested_calls_in_the_outermost_stage():
    class Seg:
        def mask_image(self, x):
            return x + 1

        def fit_video(self, xs):
            return [self.mask_image(x) for x in xs]

    seg, meter = Seg(), bs.StageMeter()
    meter.wrap(seg, "fit_video", "startup_fit")
    meter.wrap(seg, "mask_image", "segment")
    assert seg.fit_video([1, 2, 3]) == [2, 3, 4]
    assert seg.mask_image(5) == 6
    assert meter.calls == {"startup_fit": 1, "segment": 1}
    assert set(meter.cpu) == set(meter.wall) == {"startup_fit", "segment"}


def test_busy_means_load_beyond_the_runs_own_cores():
    rec = {"load_mean": 3.0, "own_cores": 1.0}
    assert bs.is_busy(rec, 1.5)
    assert not bs.is_busy(rec, 2.5)
