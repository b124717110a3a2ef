"""Bad input through the real CLI: one line ``recogpose: error: ...``, no traceback, non-zero exit.

The bar: unknown plugin names, bad params, corrupt or empty video, frames
with no person, a library of the wrong version, ... each gets one readable message naming
the problem and the fix, never a traceback from deep inside numpy, and nothing is lost.

Most cases call :func:`recogpose_registry.cli.main` in this process (the function the
console script runs; ``capfd`` captures the process's real file descriptors, so C-level
output such as FFmpeg's log lines would show), which keeps the file fast; the cases where
process-wide state matters (FFmpeg logging, the console-script wrapper) run the installed
``recogpose`` script. Fixtures are tiny and built once per module.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from recogpose_registry.cli import main
from test_track_cli import W, H, console_script, make_walk_video, write_tiny_config


_FFMPEG_LOG = re.compile(r"^\[[\w,]+ @ 0x[0-9a-f]+\] ")


def run_main(capfd, *args):
    """``recogpose ARGS`` in-process -> (exit code, stdout, stderr). Other exceptions propagate."""
    capfd.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    out, err = capfd.readouterr()
    # FFmpeg's own log lines: main() silences them, but only if this process had not opened a
    # video before (OpenCV reads the log level once); test_console_script_... checks that.
    err = "".join(ln for ln in err.splitlines(keepends=True) if not _FFMPEG_LOG.match(ln))
    return code, out, err


def assert_one_error_line(code, err, *needles, exit_code=None):
    """Non-zero exit, stderr is exactly one ``recogpose: error:`` line containing every needle."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one error line, got:\n{err}"
    line = lines[0]
    assert line.startswith("recogpose: error: "), line
    for n in needles:
        assert n.lower() in line.lower(), f"{n!r} not in {line!r}"
    assert code != 0
    if exit_code is not None:
        assert code == exit_code, (code, line)
    return line


# ------------------------------------------------------------------ fixtures (module scope)

@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    """Workspace: a tiny library, its config, a few videos, a good track file."""
    root = tmp_path_factory.mktemp("cli_errors")
    cfg = write_tiny_config(root / "tiny.toml")
    lib = root / "lib"
    assert main(["library", "build", "--config", str(cfg), "--out", str(lib), "--quiet"]) == 0

    # a good short video (the background model needs >= 10 frames): 10 empty, then 3 with the person
    good = root / "good.avi"
    make_walk_video(good, n_empty=10, n_person=3)
    make_walk_video(root / "too_short.avi", n_empty=5, n_person=0)
    # a video of the empty scene only (no frame shows a person)
    empty_scene = root / "empty_scene.avi"
    make_walk_video(empty_scene, n_empty=12, n_person=0, seed=1)
    # a video with zero frames: a valid AVI header, no frame
    vw = cv2.VideoWriter(str(root / "zero_frames.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (W, H))
    vw.release()
    # a 0-byte file named .mp4, and random bytes named .mp4
    (root / "empty.mp4").write_bytes(b"")
    (root / "random.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    # an image-sequence video whose frames change size after frame 2
    seq = root / "seq"
    seq.mkdir()
    rng = np.random.default_rng(2)
    for i in range(5):
        h, w = (H, W) if i < 3 else (H - 20, W - 20)
        cv2.imwrite(str(seq / f"{i:04d}.png"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))

    # libraries: wrong format_version; one array with flipped bytes
    wrong_version = root / "lib_v99"
    shutil.copytree(lib, wrong_version)
    m = json.loads((wrong_version / "manifest.json").read_text())
    m["format_version"] = 99
    (wrong_version / "manifest.json").write_text(json.dumps(m))
    corrupt = root / "lib_corrupt"
    shutil.copytree(lib, corrupt)
    data = bytearray((corrupt / "poses.npy").read_bytes())
    for i in range(200, 260):
        data[i] ^= 0xFF
    (corrupt / "poses.npy").write_bytes(bytes(data))

    # a good track file to corrupt (the short video tracked)
    out = root / "good_out"
    assert main(["track", str(good), "--library", str(lib), "--out", str(out), "--config", str(cfg),
                 "--quiet", "--no-overlay"]) == 0
    return {"root": root, "cfg": cfg, "lib": lib, "good": good, "empty_scene": empty_scene, "seq": seq,
            "wrong_version": wrong_version, "corrupt": corrupt, "track": out / "track.json"}


def _config(ws, name, body):
    path = ws["root"] / name
    path.write_text('extends = "howe2008"\n' + body)
    return path


def _track(capfd, ws, video, *, config=None, library=None, out="out_bad"):
    out_dir = ws["root"] / out
    args = ["track", video, "--library", library or ws["lib"], "--out", out_dir, "--quiet"]
    if config is not None:
        args += ["--config", config]
    return (*run_main(capfd, *args), out_dir)


# ------------------------------------------------------------------ configs

@pytest.mark.parametrize(
    "name, body, needles",
    [
        ("unknown_plugin", '[segmenter]\nplugin = "howe_grapcut"\n',
         ["[segmenter]", "'howe_grapcut'", "did you mean 'howe_graphcut'", "available:"]),
        ("misspelled_key", "[segmenter]\ndelta_fgg = 1.0\n", ["[segmenter]", "'delta_fgg'", "did you mean 'delta_fg'"]),
        ("wrong_type", '[segmenter]\ndelta_fg = "big"\n', ["[segmenter]", "delta_fg", "valid number", "'big'"]),
        ("out_of_range", "[chainer]\nlambda_2 = -1.0\n", ["[chainer]", "lambda_2", "greater than or equal to 0"]),
        ("misspelled_table", '[segmentr]\nplugin = "mog2"\n', ["[segmentr]", "did you mean 'segmenter'"]),
        ("unknown_feature_plugin", '[features.mine]\nplugin = "hu_moments"\n', ["features.mine", "'hu_moments'"]),
        ("bad_extends", "", ["'nope2008'", "presets:"]),
        ("not_toml", "[segmenter\n", ["not valid TOML", "line 2"]),
    ],
)
def test_bad_config_for_track_is_one_line_and_writes_nothing(capfd, ws, name, body, needles):
    cfg = _config(ws, f"{name}.toml", body)
    if name == "bad_extends":
        cfg.write_text('extends = "nope2008"\n')
    code, out, err, out_dir = _track(capfd, ws, ws["good"], config=cfg, out=f"out_{name}")
    assert_one_error_line(code, err, str(cfg), *needles, exit_code=2)
    assert not out_dir.exists()  # the config is checked before anything is written


def test_config_validate_and_unknown_preset(capfd, ws):
    cfg = _config(ws, "typo.toml", "[library]\nn_view = 24\n")
    code, out, err = run_main(capfd, "config", "validate", cfg)
    assert_one_error_line(code, err, "'n_view'", "did you mean 'n_views'", exit_code=2)
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o",
                              "--preset", "howe2009")
    assert_one_error_line(code, err, "'howe2009'", "howe2008", exit_code=2)


def test_config_validate_with_a_library_checks_the_retrievers_features(capfd, ws):
    """`config validate --library DIR`: a retriever using a feature the library was built
    without, or with other params, fails there (exit 4), not on the first tracked frame."""
    code, out, err = run_main(capfd, "config", "validate", ws["cfg"], "--library", ws["lib"])
    assert code == 0 and "the retriever's features match" in out, err
    other = ws["root"] / "other_feature.toml"
    other.write_text(ws["cfg"].read_text() + '\n[features.turning_angle]\nplugin = "turning_angle"\nn_points = 32\n')
    code, out, err = run_main(capfd, "config", "validate", other, "--library", ws["lib"])
    assert_one_error_line(code, err, "turning_angle", "built with", exit_code=4)


# ------------------------------------------------------------------ videos

@pytest.mark.parametrize(
    "video, needles",
    [
        ("missing.mp4", ["missing.mp4", "does not exist", "check the path"]),
        ("empty.mp4", ["empty.mp4", "empty file (0 bytes)", "re-export"]),
        ("zero_frames.avi", ["zero_frames.avi", "no decodable frame", "re-encode"]),
        ("too_short.avi", ["howe_graphcut", "at least 10 frames, got 5", "longer video"]),
        ("seq", ["is a directory", "%04d.png"]),
    ],
)
def test_bad_video_is_one_line(capfd, ws, video, needles):
    code, out, err, _ = _track(capfd, ws, ws["root"] / video)
    assert_one_error_line(code, err, *needles, exit_code=3)


def test_video_whose_frames_change_size(capfd, ws):
    code, out, err, _ = _track(capfd, ws, ws["seq"] / "%04d.png")
    assert_one_error_line(code, err, "frame 3", "frame size changed from 160x120 to 140x100", "rescale",
                          exit_code=3)


def _corrupt_avi_frame(src, dst, frame: int) -> None:
    """Copy an MJPG AVI with the JPEG data of one frame overwritten by random bytes."""
    data = bytearray(src.read_bytes())
    movi = data.index(b"movi")
    chunks, at = [], movi
    while (at := data.find(b"00dc", at + 1)) >= 0 and data.find(b"idx1", movi) > at:
        chunks.append(at)
    start = chunks[frame] + 8  # after the chunk id and size
    data[start:start + 2000] = np.random.default_rng(3).integers(0, 256, 2000, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(data))


def test_video_corrupt_in_the_middle_says_which_frame(capfd, ws):
    bad = ws["root"] / "corrupt_middle.avi"
    _corrupt_avi_frame(ws["good"], bad, 11)  # 13 frames; frames 11 and 12 become unreadable
    code, out, err, out_dir = _track(capfd, ws, bad, config=ws["cfg"], out="out_corrupt_middle")
    # before the fix the unreadable frame silently ended the video: exit 0, a track of 11 frames
    assert_one_error_line(code, err, "frame 11 could not be decoded", "corrupt", "--max-frames 11", exit_code=3)
    assert not (out_dir / "track.json").exists()


def test_video_truncated_at_the_end_is_used_with_one_warning(capfd, ws):
    data = ws["good"].read_bytes()
    movi = data.index(b"movi")
    chunks = [i for i in range(movi, data.index(b"idx1", movi)) if data[i:i + 4] == b"00dc"]
    bad = ws["root"] / "truncated.avi"
    bad.write_bytes(data[:chunks[11]])  # the header still lists 13 frames; 11 decode
    code, out, err, out_dir = _track(capfd, ws, bad, config=ws["cfg"], out="out_truncated")
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("recogpose: warning: "), err  # once, though read twice
    assert "frames 11-12 of the 13" in lines[0] and "using the first 11 frames" in lines[0]
    assert len(json.loads((out_dir / "track.json").read_text())["frames"]) == 11


def test_failed_run_keeps_earlier_results(capfd, ws):
    """Nothing is lost: a run that fails leaves the outputs of an earlier run untouched."""
    out_dir = ws["root"] / "kept"
    shutil.copytree(ws["track"].parent, out_dir)  # an earlier run's complete output
    before = {p.name: p.read_bytes() for p in out_dir.iterdir()}
    code, out, err = run_main(capfd, "track", ws["root"] / "zero_frames.avi", "--library", ws["lib"], "--out", out_dir,
                              "--quiet", "--overwrite")
    assert_one_error_line(code, err, "no decodable frame", exit_code=3)
    assert {p.name: p.read_bytes() for p in out_dir.iterdir()} == before
    assert not [p for p in ws["root"].iterdir() if ".staging-" in p.name]


def test_video_with_no_person_finishes_and_says_so(capfd, ws):
    """Decision: an empty scene is valid input, not an error. The run finishes (exit 0), writes a
    track whose every frame is ``valid: false`` (a result other tools can read), and the summary
    says that nothing was tracked and which frames. No BVH is written (there is no pose)."""
    code, out, err, out_dir = _track(capfd, ws, ws["empty_scene"], config=ws["cfg"], out="out_empty")
    assert code == 0, err
    assert "Traceback" not in err
    doc = json.loads((out_dir / "track.json").read_text())
    assert len(doc["frames"]) == 12 and not any(f["valid"] for f in doc["frames"])
    assert all(f["joints_3d"] is None for f in doc["frames"])
    assert "tracked 0 of 12 frames" in out
    assert "not tracked (no person or lost): frames 0-11" in out
    assert (out_dir / "diagnostics.csv").read_text().count("no_person") == 12
    assert not (out_dir / "track.bvh").exists()


def test_background_video_of_another_size(capfd, ws, tmp_path):
    small = tmp_path / "small.avi"
    vw = cv2.VideoWriter(str(small), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (W // 2, H // 2))
    for _ in range(12):
        vw.write(np.full((H // 2, W // 2, 3), 100, np.uint8))
    vw.release()
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", tmp_path / "o",
                              "--config", ws["cfg"], "--background", small)
    assert_one_error_line(code, err, "background video", "is 80x60 but", "is 160x120", "same size", exit_code=3)


def test_bad_track_options(capfd, ws):
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o_mf",
                              "--max-frames", "-1")
    assert_one_error_line(code, err, "--max-frames must be >= 1, got -1", exit_code=2)
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o_cam",
                              "--camera-tilt-deg", "95")
    assert_one_error_line(code, err, "--camera-tilt-deg", "must be a number in [-89.0, 89.0], got 95.0", exit_code=2)
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o_cam",
                              "--camera-height-cm", "-3")
    assert_one_error_line(code, err, "--camera-height-cm", "must be a number > 0", exit_code=2)
    assert not (ws["root"] / "o_cam").exists()
    a_file = ws["root"] / "a_file"
    a_file.write_text("keep me")
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", a_file)
    assert_one_error_line(code, err, "is a file, not a folder", "choose another --out", exit_code=2)
    assert a_file.read_text() == "keep me"
    code, out, err = run_main(capfd, "track", "--library", ws["lib"], "--out", ws["root"] / "o_none")
    assert_one_error_line(code, err, "no video to track", "--batch", exit_code=3)


def test_bad_subject_options(capfd, ws):
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o_h",
                              "--subject-height", "17")
    assert_one_error_line(code, err, "--subject-height", "between 50 and 272", "got 17", exit_code=2)
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", ws["root"] / "o_s",
                              "--skeleton", ws["root"] / "nope.asf")
    assert_one_error_line(code, err, "--skeleton", "existing .asf or .bvh file", exit_code=2)
    cfg = _config(ws, "height_as_chained.toml", "[output]\nsubject_height_cm = 170.0\n")
    code, out, err = run_main(capfd, "config", "validate", cfg)
    assert_one_error_line(code, err, "[output]", 'bone_lengths = "constant"', exit_code=2)
    assert not (ws["root"] / "o_h").exists() and not (ws["root"] / "o_s").exists()


def test_track_on_a_given_skeleton_has_its_bones(capfd, ws):
    import recogpose_core as rc
    from recogpose_core._proportions import skeleton_from_joints
    from recogpose_core._trackio import read_track
    from recogpose_plugins.motion._asf_amc import read_asf_amc

    out_dir = ws["root"] / "o_rig"
    code, out, err = run_main(capfd, "track", ws["good"], "--library", ws["lib"], "--out", out_dir,
                              "--config", ws["cfg"], "--quiet", "--no-overlay", "--no-viewer",
                              "--skeleton", rc.ASF_AMC_DIR / "07.asf", "--subject-height", "180")
    assert code == 0, err
    track = read_track(out_dir / "track.json")
    assert track.skeleton["source"].startswith("file:07.asf") and track.skeleton["stature_cm"] == 180.0
    rig = skeleton_from_joints(read_asf_amc(rc.ASF_AMC_DIR / "07.asf").canonical, source="07").scaled_to(180.0)
    got = skeleton_from_joints(track.joints_3d[track.valid], source="track")
    np.testing.assert_allclose(got.bone_lengths_cm, rig.bone_lengths_cm, rtol=1e-6)
    assert "subject_height_cm = 180.0" in (out_dir / "config.toml").read_text()


# ------------------------------------------------------------------ libraries

def test_nonexistent_library(capfd, ws):
    code, out, err, out_dir = _track(capfd, ws, ws["good"], library=ws["root"] / "no_lib", out="out_nolib")
    assert_one_error_line(code, err, "no_lib", "does not exist", "recogpose library build", exit_code=4)


def test_library_of_the_wrong_format_version(capfd, ws):
    code, out, err, _ = _track(capfd, ws, ws["good"], library=ws["wrong_version"])
    assert_one_error_line(code, err, "lib_v99", "format version 99", "reads format version 1", "rebuild",
                          exit_code=4)
    code, out, err = run_main(capfd, "library", "info", ws["wrong_version"])
    assert_one_error_line(code, err, "format version 99", exit_code=4)


def test_library_with_a_corrupt_array(capfd, ws):
    code, out, err, _ = _track(capfd, ws, ws["good"], library=ws["corrupt"])
    assert_one_error_line(code, err, "lib_corrupt", "corrupt", "poses.npy", "rebuild", exit_code=4)


def test_library_with_a_missing_array_or_bad_manifest(capfd, ws, tmp_path):
    lib = tmp_path / "lib_missing"
    shutil.copytree(ws["lib"], lib)
    (lib / "nbr_dist.npy").unlink()
    code, out, err, _ = _track(capfd, ws, ws["good"], library=lib)
    assert_one_error_line(code, err, "incomplete", "nbr_dist.npy", exit_code=4)
    (lib / "manifest.json").write_text('{"format": ')
    code, out, err, _ = _track(capfd, ws, ws["good"], library=lib)
    assert_one_error_line(code, err, "manifest.json", "not valid JSON", "rebuild", exit_code=4)


def test_library_build_with_a_bad_clip(capfd, ws, tmp_path):
    cfg = _config(ws, "no_clip.toml", '[library]\nclips = ["/no/such/clip.bvh"]\n[library.renderer]\nplugin = "raster"\n')
    out = tmp_path / "lib_out"
    code, _, err = run_main(capfd, "library", "build", "--config", cfg, "--out", out, "--quiet")
    assert_one_error_line(code, err, "/no/such/clip.bvh", "does not exist", "bundled:<name>", exit_code=2)
    assert not out.exists() and not out.with_name(out.name + ".partial").exists()

    cfg.write_text('extends = "howe2008"\n[library]\nclips = ["bundled:walk_99"]\n')
    code, _, err = run_main(capfd, "library", "build", "--config", cfg, "--out", out, "--quiet")
    assert_one_error_line(code, err, "'walk_99'", "available:", "walk_01")

    bvh = tmp_path / "bad.bvh"
    bvh.write_text("garbage\n")
    cfg.write_text(f'extends = "howe2008"\n[library]\nclips = ["{bvh}"]\n')
    code, _, err = run_main(capfd, "library", "build", "--config", cfg, "--out", out, "--quiet")
    assert_one_error_line(code, err, "bad.bvh:1", "HIERARCHY")
    assert not out.exists()


# ------------------------------------------------------------------ evaluate, synth

def _bad_tracks(doc):
    rows = json.loads(json.dumps(doc))
    valid = next(i for i, f in enumerate(rows["frames"]) if f["valid"])
    rows["frames"][valid]["joints_3d"] = rows["frames"][valid]["joints_3d"][:3]
    names = dict(doc, joint_names=doc["joint_names"][::-1])
    return {
        "truncated": (None, ["not valid JSON"]),
        "format": (dict(doc, format="something-else"), ["not a recogpose track file", "recogpose-track"]),
        "version": (dict(doc, version=7), ["version 7", "reads version 1"]),
        "rows": (rows, [f"frames[{valid}].joints_3d", "15x3"]),
        "names": (names, ["joint_names", "15 HumanEva joints"]),
        "fps": (dict(doc, fps=-1), ['"fps"', "positive"]),
    }


@pytest.mark.parametrize("case", ["truncated", "format", "version", "rows", "names", "fps"])
def test_evaluate_with_a_malformed_track(capfd, ws, tmp_path, case):
    text = ws["track"].read_text()
    doc, needles = _bad_tracks(json.loads(text))[case]
    bad = tmp_path / f"{case}.json"
    bad.write_text(text[: len(text) // 2] if doc is None else json.dumps(doc))
    gt = tmp_path / "gt"  # the track is read first: the error must name the track, not the ground truth
    gt.mkdir()
    code, out, err = run_main(capfd, "evaluate", bad, gt, "--out", tmp_path / "ev")
    assert_one_error_line(code, err, f"{case}.json", *needles, exit_code=3)
    assert not (tmp_path / "ev").exists()


def test_evaluate_without_ground_truth(capfd, ws, tmp_path):
    code, out, err = run_main(capfd, "evaluate", ws["track"], tmp_path, "--out", tmp_path / "ev")
    assert_one_error_line(code, err, "no synthetic ground truth", "recogpose synth", exit_code=3)
    code, out, err = run_main(capfd, "evaluate", tmp_path / "nope.json", tmp_path)
    assert_one_error_line(code, err, "nope.json", "does not exist", exit_code=3)


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--size", "100"], ["--size", "656x490", "'100'"]),
        (["--size", "10x10"], ["image_size", "at least 32x32"]),
        (["--distance", "50"], ["distance_m", "less than or equal to 6"]),
        (["--duration", "-1"], ["duration_s", "greater than 0"]),
        (["--start", "1000"], ["start_s=1000", "smaller start_s"]),
        (["--fps", "0.5"], ["--fps", "between 1 and 240"]),
    ],
)
def test_synth_with_a_bad_option(capfd, tmp_path, args, needles):
    out = tmp_path / "clip"
    code, _, err = run_main(capfd, "synth", "bundled:walk_01", "--out", out, "--quiet", *args)
    assert_one_error_line(code, err, *needles)
    assert not out.exists() or not any(out.iterdir())


def test_synth_fps_reaches_the_spec_of_one_clip_and_of_the_suite(tmp_path, monkeypatch):
    """``--fps`` sets the clip's frame rate; with ``--suite`` every entry keeps its motion, camera
    and seed and only changes rate (the renderer is replaced: nothing is drawn)."""
    import argparse

    from recogpose_registry import _cmd_synth

    ap = argparse.ArgumentParser()
    _cmd_synth.register(ap.add_subparsers())
    args = ap.parse_args(["synth", "bundled:walk_01", "--out", str(tmp_path / "c"), "--fps", "25"])
    assert _cmd_synth._spec_from_args(args).fps == 25.0
    seen = []

    class Stop(Exception):
        pass

    def fake(clip, out, *, spec, name, progress):
        seen.append((name, spec))
        raise Stop

    monkeypatch.setattr(_cmd_synth, "synthesize_clip", fake)
    with pytest.raises(Stop):
        _cmd_synth._run_suite(tmp_path / "s", ["run_01_h150"], quiet=True, fps=30.0)
    from recogpose_core.synth._suite import suite_entry

    name, spec = seen[0]
    assert name == "run_01_h150" and spec.fps == 30.0
    assert spec.model_copy(update={"fps": 60.0}) == suite_entry("run_01_h150").spec


def test_synth_option_rejected_by_argparse_names_it(capfd, tmp_path):
    code, _, err = run_main(capfd, "synth", "bundled:walk_01", "--out", tmp_path / "c", "--codec", "XVID")
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        "recogpose synth: error: argument --codec: invalid choice: 'XVID' (choose from 'mp4v', 'MJPG')")


# ------------------------------------------------------------------ the installed console script

def test_console_script_prints_one_line_for_each_kind_of_error(ws):
    """Through the real ``recogpose`` script, in fresh processes (run concurrently): a corrupt
    video (random bytes) and one with a frame that does not decode (FFmpeg's own log lines must
    not precede the error), a bad config, a corrupt library; ``--debug`` shows the traceback instead."""
    bad_cfg = _config(ws, "script_bad.toml", "[segmenter]\ndelta_fgg = 1.0\n")
    middle = ws["root"] / "script_corrupt_middle.avi"
    _corrupt_avi_frame(ws["good"], middle, 11)
    common = ["--out", str(ws["root"] / "out_script"), "--quiet"]
    cases = {
        "random": (["track", str(ws["root"] / "random.mp4"), "--library", str(ws["lib"]), *common],
                   3, ["random.mp4", "could not be opened", "ffmpeg -i"]),
        "middle": (["track", str(middle), "--library", str(ws["lib"]), "--config", str(ws["cfg"]), *common],
                   3, ["frame 11 could not be decoded"]),
        "config": (["track", str(ws["good"]), "--library", str(ws["lib"]), "--config", str(bad_cfg), *common],
                   2, ["'delta_fgg'"]),
        "library": (["track", str(ws["good"]), "--library", str(ws["corrupt"]), *common],
                    4, ["checksum mismatch in poses.npy"]),
        "debug": (["--debug", "track", str(ws["good"]), "--library", str(ws["corrupt"]), *common], 4, None),
    }
    procs = {k: subprocess.Popen([console_script(), *a], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k, (a, _, _) in cases.items()}
    for key, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        _, code, needles = cases[key]
        if needles is None:
            assert proc.returncode == code and "Traceback" in err and "LibraryError" in err
            assert err.strip().splitlines()[-1].startswith("recogpose: error: ")
        else:
            assert_one_error_line(proc.returncode, err, *needles, exit_code=code)


def test_os_error_is_one_line(capfd, monkeypatch):
    """An operating-system error (disk full, permission denied) is one line, no traceback."""
    from recogpose_registry import cli

    def full_disk(args):
        raise OSError(28, "No space left on device", "/data/out/track.json")

    monkeypatch.setattr(cli, "_cmd_plugins", full_disk)
    code = cli.main(["plugins"])
    err = capfd.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert err.strip().splitlines() == [
        "recogpose: error: No space left on device (/data/out/track.json); "
        "check the path, its permissions and free disk space"
    ]
