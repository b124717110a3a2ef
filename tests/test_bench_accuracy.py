"""The accuracy benchmarks' helpers: second-set clips of an older actor revision are rendered
again (benchmarks/bench_additions.py), and bench_accuracy's variants are valid stage params."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_accuracy as bacc  # noqa: E402
import bench_additions as ba  # noqa: E402


def _fake_gt(revision, video):
    return lambda directory: SimpleNamespace(meta={"actor_revision": revision}, video_path=video)


def test_clip_is_current_reads_the_actor_revision(tmp_path, monkeypatch):
    video = tmp_path / "video.mp4"
    video.write_bytes(b"x")
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION, video))
    assert ba.clip_is_current(tmp_path)
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION - 1, video))
    assert not ba.clip_is_current(tmp_path)
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION, tmp_path / "missing.mp4"))
    assert not ba.clip_is_current(tmp_path)


def test_clip_is_current_is_false_without_a_clip(tmp_path):
    assert not ba.clip_is_current(tmp_path / "nothing_here")


def test_synth_valid_clip_renders_older_clips_again(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(ba.subprocess, "run", lambda cmd, **kw: calls.append(cmd))
    d = tmp_path / "walk_01_s7000"
    d.mkdir()
    monkeypatch.setattr(ba, "clip_is_current", lambda directory: False)
    ba.synth_valid_clip(d, "walk_01", 7000, quiet=True)
    assert len(calls) == 1 and "--overwrite" in calls[0]
    assert calls[0][calls[0].index("--seed") + 1] == "7000" and calls[0][calls[0].index("--duration") + 1] == "2"
    ba.synth_valid_clip(tmp_path / "run_01_s7005", "run_01", 7005, quiet=True)
    assert "--overwrite" not in calls[1] and calls[1][calls[1].index("--duration") + 1] == "0"
    monkeypatch.setattr(ba, "clip_is_current", lambda directory: True)
    ba.synth_valid_clip(d, "walk_01", 7000, quiet=True)
    assert len(calls) == 2


@pytest.mark.parametrize("variant", list(bacc.VARIANTS))
def test_accuracy_variants_are_valid_params_of_the_preset(variant):
    from recogpose_registry import load_catalog, resolve_config
    from recogpose_registry._config import load_preset

    catalog = load_catalog()
    cfg = resolve_config(load_preset("recogpose"), catalog)
    for table, over in bacc.VARIANTS[variant].items():
        stage = getattr(cfg, table)
        cls = catalog.get(table, stage.plugin)
        params = cls.Params(**{**stage.params, **over})
        assert {k: getattr(params, k) for k in over} == over
    assert set(bacc.PAIR) <= set(bacc.VARIANTS)


def _ideal_joints(directory, *, seed, yaw):
    """A tiny synthesized clip's truth and its ideal track's joints: ``(gt, rotation_deg, joints_3d)``,
    the joints root-relative in the track's camera-aligned axes (F, 15, 3)."""
    import numpy as np

    from recogpose_core import rotation_y
    from recogpose_core._data import bundled_clip_path
    from recogpose_core._metrics import evaluation_rotation_deg
    from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_clip
    from recogpose_plugins.motion import BvhSource

    clip = BvhSource().read(bundled_clip_path("walk_02"))
    synthesize_clip(clip, directory, spec=SynthSpec(seed=seed, duration_s=0.1, image_size=(160, 120), camera_yaw_deg=yaw,
                                                    heading_deg=90.0, turn_radius_m=None))
    gt = load_ground_truth(directory)
    rot = evaluation_rotation_deg(gt)
    return gt, rot, np.einsum("fji,fkj->fki", rotation_y(rot), gt.joints_3d - gt.joints_3d[:, :1])


def test_truth_sides_puts_back_the_exchanged_frames(tmp_path):
    """The ideal track of a tiny clip with the limbs of three frames exchanged: chosen by the truth per
    frame, those three frames are exchanged back (errors ~0 again) and no other; per half-cycle the
    choice is per unit, never worse than as named."""
    import numpy as np

    from recogpose_core import PoseTrack
    from recogpose_core._metrics import evaluate
    from recogpose_plugins.chaining._side_cue import exchange_sides

    gt, rot, j3 = _ideal_joints(tmp_path, seed=11, yaw=70.0)
    n = len(gt)
    wrong = np.zeros(n, bool)
    wrong[2:5] = True
    j2 = gt.joints_2d.copy()
    j3[wrong], j2[wrong] = exchange_sides(j3[wrong], j2[wrong])
    track = PoseTrack(fps=gt.fps, frame_index=np.arange(n), valid=np.ones(n, bool), joints_3d=j3, joints_2d=j2,
                      facing_deg=gt.facing_deg - rot)
    assert evaluate(track, gt).error_3d_cm[wrong].min() > 1.0
    fixed = bacc.truth_sides(track, gt, per="frame")
    np.testing.assert_array_equal(fixed.diagnostics["side_exchanged"], wrong.astype(float))
    assert np.nanmax(evaluate(fixed, gt).error_3d_cm) < 1e-6
    unit = evaluate(bacc.truth_sides(track, gt, per="half-cycle"), gt).error_3d_cm
    assert np.nanmean(unit) <= np.nanmean(evaluate(track, gt).error_3d_cm) + 1e-9
    with pytest.raises(ValueError, match="per"):
        bacc.truth_sides(track, gt, per="run")


def test_joint_decomposition_splits_the_error_and_its_oracles_undo_what_they_know(tmp_path):
    """On a tiny clip's ideal track: every part 0; with the limbs of some frames exchanged, the sides
    oracle puts them back; with every bone 10 % longer, the bone-length oracle does; the split into
    image and depth components adds up to the error, which is evaluate's."""
    import numpy as np

    from recogpose_core import PoseTrack
    from recogpose_core._metrics import evaluate
    from recogpose_plugins.chaining._side_cue import exchange_sides

    gt, rot, j3 = _ideal_joints(tmp_path, seed=12, yaw=40.0)
    n = len(gt)

    def track_of(joints_3d, joints_2d):
        return PoseTrack(fps=gt.fps, frame_index=np.arange(n), valid=np.ones(n, bool), joints_3d=joints_3d,
                         joints_2d=joints_2d, facing_deg=gt.facing_deg - rot)

    ideal = bacc.joint_decomposition(track_of(j3, gt.joints_2d.copy()), gt)
    for key in ("error", "in_image", "depth", "px", "sides", "bones", "directions"):
        assert ideal[key].shape == (n, 15) and np.abs(ideal[key]).max() < 1e-6, key
    wrong = np.zeros(n, bool)
    wrong[1:3] = True
    x3, x2 = j3.copy(), gt.joints_2d.copy()
    x3[wrong], x2[wrong] = exchange_sides(x3[wrong], x2[wrong])
    swapped = bacc.joint_decomposition(track_of(x3, x2), gt)
    assert swapped["error"][wrong].max() > 1.0 and swapped["sides"].max() < 1e-6
    np.testing.assert_allclose(swapped["error"].mean(axis=0), evaluate(track_of(x3, x2), gt).per_joint_3d_cm, atol=1e-9)
    np.testing.assert_allclose(swapped["in_image"] ** 2 + swapped["depth"] ** 2, swapped["error"] ** 2, atol=1e-9)
    longer = bacc.joint_decomposition(track_of(1.1 * j3, gt.joints_2d.copy()), gt)
    assert longer["error"].max() > 1.0 and longer["bones"].max() < 1e-6
