"""The unseen-subject benchmark's helpers: its replay variants are valid stage params of the preset, and
the decomposition's per-joint errors are the section 3.1 measure (benchmarks/bench_library_coverage.py)."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_library_coverage as blc  # noqa: E402


@pytest.mark.parametrize("variant", list(blc.REPLAY_VARIANTS))
def test_replay_variants_are_valid_params_of_the_preset(variant):
    from recogpose_registry import load_catalog, resolve_config
    from recogpose_registry._config import load_preset

    catalog = load_catalog()
    cfg = resolve_config(load_preset("recogpose"), catalog)
    over = dict(blc.REPLAY_VARIANTS[variant])
    refiner = over.pop("refiner", {})
    catalog.get("chainer", cfg.chainer.plugin).Params(**{**cfg.chainer.params, **over})
    catalog.get("refiner", cfg.refiner.plugin).Params(**{**cfg.refiner.params, **refiner})


class _Truth(SimpleNamespace):
    """The parts of a GroundTruth the measures read."""

    def __len__(self):
        return int(self.joints_3d.shape[0])


def test_joint_errors_match_evaluate_per_frame_and_leave_untracked_frames_nan():
    from recogpose_core import PoseTrack
    from recogpose_core.evaluation import evaluate
    from recogpose_core.synth import look_at_camera

    rng = np.random.default_rng(5)
    n = 4
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    cam = look_at_camera(target=np.array([0.0, 90.0, 0.0]), yaw_deg=30.0, pitch_deg=5.0, distance=400.0, K=K)
    truth = rng.normal(size=(n, 15, 3)) * 30.0
    gt = _Truth(name="g", joints_3d=truth, joints_2d=rng.normal(size=(n, 15, 2)) * 20 + 300, facing_deg=np.zeros(n),
                camera=cam)
    track = PoseTrack(fps=30.0, frame_index=np.array([0, 2, 3]), valid=np.array([True, True, False]),
                      joints_3d=rng.normal(size=(3, 15, 3)) * 30.0, joints_2d=rng.normal(size=(3, 15, 2)),
                      facing_deg=np.zeros(3))
    e = blc.joint_errors(track, gt)
    assert e.shape == (n, 15)
    assert np.isnan(e[1]).all() and np.isnan(e[3]).all()
    ev = evaluate(track, gt)
    np.testing.assert_allclose(e[[0, 2]].mean(axis=1), ev.error_3d_cm[[0, 2]])
