"""Error measures of section 3.1 on a tiny synthetic clip."""

import numpy as np
import pytest

from recogpose_core import InputError, PoseTrack, rotation_y
from recogpose_core._data import bundled_clip_path
from recogpose_core._metrics import (
    evaluate,
    evaluation_rotation_deg,
    plot_evaluation,
    procrustes_errors,
    write_evaluation_csv,
)
from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_clip
from recogpose_plugins.motion import BvhSource


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    clip = BvhSource().read(bundled_clip_path("walk_02"))
    out = tmp_path_factory.mktemp("metrics_gt")
    # camera yaw and heading chosen so the subject is well off the image centre
    synthesize_clip(clip, out, spec=SynthSpec(seed=11, duration_s=0.1, image_size=(160, 120), camera_yaw_deg=70.0,
                                              heading_deg=90.0, turn_radius_m=None, pan_deg=12.0))
    return load_ground_truth(out)


def _ideal_track(gt, rot_deg):
    """The ground truth as a track would report it: root-relative, in camera-aligned axes."""
    rel = gt.joints_3d - gt.joints_3d[:, :1]
    j3 = np.einsum("fji,fkj->fki", rotation_y(rot_deg), rel)   # rotation_y(rot)^T applied
    facing = gt.facing_deg - rot_deg
    n = len(gt)
    return PoseTrack(fps=gt.fps, frame_index=np.arange(n), valid=np.ones(n, bool), joints_3d=j3,
                     joints_2d=gt.joints_2d.copy(), facing_deg=facing)


def test_perfect_track_scores_zero(gt):
    track = _ideal_track(gt, evaluation_rotation_deg(gt))
    r = evaluate(track, gt)
    assert r.n_valid == len(gt)
    assert np.nanmax(r.error_2d_px) < 1e-9
    assert np.nanmax(r.error_3d_cm) < 1e-9
    assert np.nanmax(r.pa_mpjpe_cm) < 1e-6
    assert np.nanmax(r.facing_error_deg) < 1e-9
    s = r.summary()
    assert s["coverage"] == 1.0 and s["error_3d_cm_mean"] < 1e-9


def test_rotation_correction_is_needed(gt):
    """A track in camera axes scores 0 only with the Figure 3 correction applied."""
    rot = evaluation_rotation_deg(gt)
    alpha = evaluation_rotation_deg(gt, correction="camera_yaw") - rot
    assert np.all(np.abs(alpha) > 1.0)            # the subject is off-centre: correction matters
    track = _ideal_track(gt, rot)
    assert np.nanmax(evaluate(track, gt, correction="figure3").error_3d_cm) < 1e-9
    yaw_only = evaluate(track, gt, correction="camera_yaw").error_3d_cm
    none = evaluate(track, gt, correction="none").error_3d_cm
    assert np.all(yaw_only > 0.5) and np.all(none > 5.0)
    # PA-MPJPE does not care about the rotation at all
    assert np.nanmax(evaluate(track, gt, correction="none").pa_mpjpe_cm) < 1e-6


def test_known_offsets_give_known_errors(gt):
    rot = evaluation_rotation_deg(gt)
    t = _ideal_track(gt, rot)
    j2 = t.joints_2d + np.array([3.0, 4.0])                  # 5 px on every joint
    j3 = t.joints_3d.copy()
    j3[:, 5] += np.array([0.0, 15.0, 0.0])                   # one joint 15 cm off (vertical: rotation-free)
    off = PoseTrack(fps=t.fps, frame_index=t.frame_index, valid=t.valid, joints_3d=j3, joints_2d=j2,
                    facing_deg=t.facing_deg + 20.0)
    r = evaluate(off, gt)
    assert np.allclose(r.error_2d_px, 5.0)
    assert np.allclose(r.error_3d_cm, 15.0 / 15)
    assert np.allclose(r.per_joint_3d_cm[5], 15.0) and np.allclose(np.delete(r.per_joint_3d_cm, 5), 0.0)
    assert np.allclose(r.facing_error_deg, 20.0)
    # a root offset does not count (root-relative)
    shifted = PoseTrack(fps=t.fps, frame_index=t.frame_index, valid=t.valid, joints_3d=t.joints_3d + 50.0,
                        joints_2d=t.joints_2d, facing_deg=t.facing_deg)
    assert np.nanmax(evaluate(shifted, gt).error_3d_cm) < 1e-9


def test_invalid_and_missing_frames(gt, tmp_path):
    t = _ideal_track(gt, evaluation_rotation_deg(gt))
    keep = np.arange(1, len(gt))
    valid = np.ones(keep.size, bool)
    valid[0] = False
    j3 = t.joints_3d[keep].copy()
    j3[0] = np.nan
    part = PoseTrack(fps=t.fps, frame_index=keep, valid=valid, joints_3d=j3, joints_2d=t.joints_2d[keep],
                     facing_deg=t.facing_deg[keep])
    r = evaluate(part, gt)
    assert r.n_frames == len(gt) and r.n_valid == len(gt) - 2
    assert np.isnan(r.error_3d_cm[:2]).all() and np.isnan(r.pa_mpjpe_cm[:2]).all() and np.isnan(r.error_2d_px[:2]).all()
    assert np.nanmax(r.error_3d_cm) < 1e-9
    assert f"{len(gt) - 2}/{len(gt)} frames" in r.table()
    write_evaluation_csv(r, tmp_path / "e.csv")
    lines = (tmp_path / "e.csv").read_text().splitlines()
    assert lines[0].startswith("frame,valid,error_2d_px") and len(lines) == len(gt) + 1
    assert lines[1].startswith("0,0,,")
    plot_evaluation(r, tmp_path / "e.png", fps=gt.fps)
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    bad = PoseTrack(fps=t.fps, frame_index=np.arange(len(gt) + 3), valid=np.ones(len(gt) + 3, bool),
                    joints_3d=np.zeros((len(gt) + 3, 15, 3)), joints_2d=np.zeros((len(gt) + 3, 15, 2)),
                    facing_deg=np.zeros(len(gt) + 3))
    with pytest.raises(InputError, match="clip it was computed on"):
        evaluate(bad, gt)


def test_procrustes_invariances():
    rng = np.random.default_rng(1)
    y = rng.normal(0, 30, size=(4, 15, 3))
    R = rotation_y(rng.uniform(-180, 180, 4)) @ np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    x = 1.7 * np.einsum("fij,fkj->fki", R, y) + rng.normal(0, 100, size=(4, 1, 3))
    assert np.abs(procrustes_errors(x, y)).max() < 1e-9
    # a mirror image is not a rotation: it keeps a residual error
    assert procrustes_errors(y * np.array([-1, 1, 1]), y).mean() > 1.0
    # non-rigid noise is only partly removed
    noisy = y + rng.normal(0, 2.0, size=y.shape)
    e = procrustes_errors(noisy, y).mean()
    assert 0.5 < e < np.linalg.norm(noisy - y, axis=-1).mean()
    nan = x.copy()
    nan[2, 3] = np.nan
    assert np.isnan(procrustes_errors(nan, y)[2]).all() and np.isfinite(procrustes_errors(nan, y)[[0, 1, 3]]).all()


def test_cli_evaluate(gt, tmp_path, capsys):
    import json

    from recogpose_core import write_track
    from recogpose_registry.cli import main

    write_track(tmp_path / "track.json", _ideal_track(gt, evaluation_rotation_deg(gt)))
    assert main(["evaluate", str(tmp_path / "track.json"), str(gt.directory), "--out", str(tmp_path / "ev")]) == 0
    out = capsys.readouterr().out
    assert "3D relative error (cm)" in out and "PA-MPJPE" in out
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert summary["error_3d_cm_mean"] < 1e-6 and summary["coverage"] == 1.0
    assert (tmp_path / "ev" / "errors.png").is_file() and (tmp_path / "ev" / "errors.csv").is_file()
    # without the rotation correction the same track is wrong
    assert main(["evaluate", str(tmp_path / "track.json"), str(gt.directory), "--out", str(tmp_path / "ev2"),
                 "--correction", "none"]) == 0
    assert json.loads((tmp_path / "ev2" / "summary.json").read_text())["error_3d_cm_mean"] > 5.0
    # bad inputs: one line, no traceback
    assert main(["evaluate", str(tmp_path / "missing.json"), str(gt.directory)]) == 3
    assert main(["evaluate", str(tmp_path / "track.json"), str(tmp_path)]) == 3
    err = capsys.readouterr().err
    assert "does not exist" in err and "no synthetic ground truth" in err and "Traceback" not in err


def test_representation_track_floor(gt):
    from recogpose_core import cm_per_unit
    from recogpose_core._metrics import representation_track

    # with the subject's own height scale the representation loses only the bone-length differences
    own = cm_per_unit([gt.canonical_3d])
    r = evaluate(representation_track(gt, cm_per_unit=own), gt)
    assert np.nanmax(r.error_3d_cm) < 3.0 and np.nanmax(r.facing_error_deg) < 1e-6
    # a wrong height scale shows up in the 3D error but not in PA-MPJPE
    r2 = evaluate(representation_track(gt, cm_per_unit=own * 1.1), gt)
    assert r2.summary()["error_3d_cm_mean"] > r.summary()["error_3d_cm_mean"] + 1.0
    assert abs(r2.summary()["pa_mpjpe_cm_mean"] - r.summary()["pa_mpjpe_cm_mean"]) < 0.5


def test_pooled_summary_and_cli_suite_mode(gt, tmp_path, capsys):
    import json

    from recogpose_core import write_track
    from recogpose_core._metrics import pooled_summary
    from recogpose_registry.cli import main

    rot = evaluation_rotation_deg(gt)
    t = _ideal_track(gt, rot)
    off = PoseTrack(fps=t.fps, frame_index=t.frame_index, valid=t.valid, joints_3d=t.joints_3d,
                    joints_2d=t.joints_2d + np.array([6.0, 8.0]), facing_deg=t.facing_deg)
    a, b = evaluate(t, gt), evaluate(off, gt)
    p = pooled_summary([a, b])
    assert p["n_frames"] == 2 * len(gt) and np.isclose(p["error_2d_px_mean"], 5.0)
    assert np.isclose(p["error_2d_px_median"], 5.0) and p == pooled_summary([b, a])
    # suite mode: a suite.json naming the clip, tracks in <tracks>/<name>/track.json
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "suite.json").write_text(json.dumps({"entries": [
        {"name": "clipA", "directory": str(gt.directory)}, {"name": "clipB", "directory": str(gt.directory)}]}))
    (tmp_path / "tracks" / "clipA").mkdir(parents=True)
    write_track(tmp_path / "tracks" / "clipA" / "track.json", off)
    assert main(["evaluate", str(tmp_path / "tracks"), str(suite), "--out", str(tmp_path / "ev")]) == 0
    out = capsys.readouterr().out
    assert "clipB" in out and "skipped" in out and "all (pooled)" in out
    doc = json.loads((tmp_path / "ev" / "suite_summary.json").read_text())
    assert set(doc["clips"]) == {"clipA"} and np.isclose(doc["pooled"]["error_2d_px_mean"], 10.0)
    assert (tmp_path / "ev" / "clipA" / "errors.png").is_file()
    assert main(["evaluate", str(tmp_path / "tracks" / "clipA" / "track.json"), str(suite)]) == 3
