"""Hostile configs, params, libraries and input paths (docs/reliability.md, config cases).

Every case runs the real CLI on tiny inputs made here and checks the exit code, exactly one
``recogpose: error:`` line without a traceback, and that no input or unrelated file changed
(:func:`tree_state` of the case's ``tmp_path`` and of the shared workspace ``rel_ws``).
Cases that could block (a named pipe) run the console script as a separate process with a
timeout, so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import numpy as np
import pytest
from rel_catalogue import assert_one_error_line, run_cli, run_main, tree_state


_NEAR_SMALL = '[library]\nclips = ["bundled:walk_01"]\nd_l = 10.0\nn_views = 4\n'


def _write(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _expect_error(capfd, args, *needles, exit_code, roots=()):
    """Run ``recogpose ARGS`` in-process; one error line with ``needles``; ``roots`` unchanged."""
    before = [tree_state(r) for r in roots]
    code, _out, err = run_main(capfd, *args)
    line = assert_one_error_line(code, err, *needles, exit_code=exit_code)
    assert [tree_state(r) for r in roots] == before
    return line


def _expect_error_cli(args, *needles, exit_code, roots=()):
    """As :func:`_expect_error` in a separate process that must end within 60 s (never blocks)."""
    before = [tree_state(r) for r in roots]
    proc = run_cli(*args, timeout=60)
    line = assert_one_error_line(proc.returncode, proc.stderr, *needles, exit_code=exit_code)
    assert [tree_state(r) for r in roots] == before
    return line


def _copy_library(rel_ws, tmp_path):
    lib = tmp_path / "lib"
    shutil.copytree(rel_ws["lib"], lib)
    return lib


def _rewrite_array(lib, name, array):
    """Replace ``<name>.npy`` of a library and its checksum in the manifest (a consistent lie)."""
    path = lib / f"{name}.npy"
    np.save(path, array)
    manifest = json.loads((lib / "manifest.json").read_text())
    manifest["arrays"][path.name]["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (lib / "manifest.json").write_text(json.dumps(manifest))


def _edit_manifest(lib, edit):
    manifest = json.loads((lib / "manifest.json").read_text())
    edit(manifest)
    (lib / "manifest.json").write_text(json.dumps(manifest))


def _track(tmp_path, rel_ws, video, *extra, library=None):
    return ["track", video, "--library", library or rel_ws["lib"], "--out", tmp_path / "out", "--quiet", *extra]


# ------------------------------------------------------------------ catalogue defects

def test_10_empty_config_is_the_default_preset(capfd, tmp_path):
    """An empty config file, and a file without ``extends``, start from the default preset
    ``recogpose`` (not the paper's ``howe2008``): `config show` of an empty file prints the
    same resolved values as `config show recogpose`."""
    empty = _write(tmp_path, "")
    before = tree_state(tmp_path)
    code, shown, _ = run_main(capfd, "config", "show", empty)
    assert code == 0
    code, preset, _ = run_main(capfd, "config", "show", "recogpose")
    assert code == 0
    assert shown.splitlines()[1:] == preset.splitlines()[1:]  # all but the header naming the source
    assert "travel_weight = 60.0" in shown and "refine_rounds = 2" in shown
    code, shown, _ = run_main(capfd, "config", "show", _write(tmp_path, "[chainer]\nlambda_1 = 0.1\n", "one.toml"))
    assert code == 0 and "lambda_1 = 0.1" in shown and "travel_weight = 60.0" in shown
    assert tree_state(tmp_path) == {**before, "one.toml": tree_state(tmp_path)["one.toml"]}


@pytest.mark.parametrize("case, body, needles", [
    ("13", '[library]\nfps = 1e9\n', ["[library] fps", "less than or equal to 1000"]),
    ("14", '[retriever]\nn_global = [1e8, 5, 5]\n', ["[retriever] n_global[0]", "rank_fusion", "less than or equal to 10000"]),
    ("15", '[library]\nn_views = 1000000000000\n', ["[library] n_views", "less than or equal to 360"]),
    ("15-float", '[library]\nn_views = 1e12\n', ["[library] n_views", "valid integer"]),
    ("16", '[library]\nd_n = 1e300\n', ["[library] d_n", "less than or equal to 500"]),
])
def test_13_to_16_absurd_sizes_are_refused_by_validate(capfd, tmp_path, case, body, needles):
    """fps = 1e9, a pool of 1e8 candidates, 1e12 views, d_n = 1e300: `config validate` refuses
    each with one line naming the table, the key and the bound (exit 2) instead of passing
    (the build then ran out of memory, overflowed or died with a MemoryError)."""
    path = _write(tmp_path, body)
    _expect_error(capfd, ["config", "validate", path], *needles, exit_code=2, roots=[tmp_path])


def test_13_library_build_with_absurd_fps_stops_before_any_work(capfd, tmp_path):
    """`library build` with fps = 1e9: the same one line (exit 2) and no output directory."""
    path = _write(tmp_path, _NEAR_SMALL + "fps = 1e9\n")
    _expect_error(capfd, ["library", "build", "--config", path, "--out", tmp_path / "lib", "--quiet"],
                  "[library] fps", "1000", exit_code=2, roots=[tmp_path])
    assert not (tmp_path / "lib").exists()


@pytest.mark.parametrize("preset, key", [("howe2008-cm", "local_radius = 14.2"), ("howe2008-local-cm", "d_n = 28.4")])
@pytest.mark.parametrize("batch", [False, True], ids=["one-video", "batch"])
def test_17_preset_needing_a_larger_d_n_than_the_library(capfd, tmp_path, rel_ws, preset, key, batch):
    """Tracking with a preset whose search radius exceeds the library's d_n = 12 (the cm
    presets): one line naming the library, the radius and the fix (rebuild with a larger d_n),
    exit 4, before tracking starts (no output directory), for one video and for a batch."""
    videos = [rel_ws["video"], rel_ws["video"]] if batch else [rel_ws["video"]]
    args = ["track", *videos, "--library", rel_ws["lib"], "--out", tmp_path / "out", "--quiet", "--preset", preset]
    _expect_error(capfd, args, f"pose library {rel_ws['lib']}", "d_n = 12", key, "rebuild the library",
                  exit_code=4, roots=[tmp_path, rel_ws["root"]])
    assert not (tmp_path / "out").exists()


def test_18_segment_param_plugin(capfd, tmp_path, rel_ws):
    """`segment --param plugin=mog2` (the plugin given as a param): one line pointing to
    ``--plugin mog2`` (exit 2) instead of a TypeError traceback; nothing written."""
    args = ["segment", rel_ws["video"], "--out", tmp_path / "seg", "--param", "plugin=mog2"]
    _expect_error(capfd, args, "--param 'plugin=mog2'", "--plugin mog2", exit_code=2, roots=[tmp_path, rel_ws["root"]])
    assert not (tmp_path / "seg").exists()


@pytest.mark.parametrize("text", [
    "a = " + "[" * 5000 + "]" * 5000 + "\n",
    "a = " + "{b = " * 5000 + "1" + "}" * 5000 + "\n",
    "[" + ".".join(["library"] + ["a"] * 5000) + "]\n",
], ids=["arrays", "inline-tables", "dotted-tables"])
def test_19_config_nested_5000_levels(capfd, tmp_path, text):
    """A TOML file nested 5,000 levels deep (arrays, inline tables, dotted table names): one
    line (exit 2) instead of a RecursionError traceback."""
    path = _write(tmp_path, text)
    _expect_error(capfd, ["config", "validate", path], "c.toml", exit_code=2, roots=[tmp_path])


def test_23_named_pipe_as_config_does_not_block(tmp_path):
    """A named pipe (FIFO) given as the config: refused at once in one line (exit 2), never
    waiting for a writer."""
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)
    _expect_error_cli(["config", "validate", fifo], "named pipe", "not a config file", exit_code=2, roots=[tmp_path])


@pytest.mark.parametrize("special, needle", [
    ("/dev/zero", "character device"),
    ("/dev/null", "character device"),
    ("DIR", "a directory"),
    ("LINK_TO_ZERO", "character device"),
])
def test_23_device_or_directory_as_config(tmp_path, special, needle):
    """/dev/zero (endless), /dev/null, a directory, or a symlink to /dev/zero as the config:
    one line naming what the path is (exit 2); /dev/zero is never read (a separate process,
    so a regression that reads it fails by the timeout)."""
    if special == "DIR":
        special = tmp_path
    elif special == "LINK_TO_ZERO":
        special = tmp_path / "c.toml"
        special.symlink_to("/dev/zero")
    _expect_error_cli(["config", "validate", special], needle, exit_code=2, roots=[tmp_path])


def test_26_named_pipe_as_video_does_not_block(tmp_path, rel_ws):
    """A named pipe given as the video: one line "a named pipe (FIFO), not a regular file"
    (exit 3), not "an empty file (0 bytes)", and OpenCV never opens (blocks on) it."""
    fifo = tmp_path / "walk.avi"
    os.mkfifo(fifo)
    line = _expect_error_cli(_track(tmp_path, rel_ws, fifo), "named pipe", "not a regular file",
                             exit_code=3, roots=[tmp_path, rel_ws["root"]])
    assert "0 bytes" not in line


def test_26_dev_zero_as_video(tmp_path, rel_ws):
    """/dev/zero given as the video: one line "a character device, not a regular file"
    (exit 3), not "an empty file (0 bytes)", and never read."""
    line = _expect_error_cli(_track(tmp_path, rel_ws, "/dev/zero"), "character device", "not a regular file",
                             exit_code=3, roots=[tmp_path, rel_ws["root"]])
    assert "0 bytes" not in line


def test_27_library_with_nan_poses_blames_the_library(capfd, tmp_path, rel_ws):
    """A library whose poses are NaN (checksums made to match): one line naming the library
    and poses.npy (LibraryError, exit 4), not a message about filling frames of the video."""
    lib = _copy_library(rel_ws, tmp_path)
    poses = np.load(lib / "poses.npy")
    poses[0, 3] = np.nan
    _rewrite_array(lib, "poses", poses)
    line = _expect_error(capfd, _track(tmp_path, rel_ws, rel_ws["video"], library=lib),
                         f"pose library {lib}", "poses.npy", "nan", "rebuild",
                         exit_code=4, roots=[lib, rel_ws["root"]])
    assert "frames" not in line
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ own cases

def test_config_with_a_utf8_bom_is_read(capfd, tmp_path):
    """A config saved with a UTF-8 byte-order mark (Windows editors): read as the same TOML
    (was: "not valid TOML: Invalid statement (at line 1, column 1)")."""
    path = tmp_path / "c.toml"
    path.write_bytes(b"\xef\xbb\xbf[chainer]\nlambda_1 = 0.1\n")
    code, out, err = run_main(capfd, "config", "show", path)
    assert code == 0 and err == "" and "lambda_1 = 0.1" in out


@pytest.mark.parametrize("data, needles", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", ["not UTF-8 text", "UTF-8 TOML file"]),
    (b"[chainer]\nlambda_1 = 0.1 # caf\xe9\n", ["not UTF-8 text"]),
])
def test_binary_or_latin1_config(capfd, tmp_path, data, needles):
    """A binary file (PNG bytes) or Latin-1 text as the config: one line (exit 2)."""
    path = tmp_path / "c.toml"
    path.write_bytes(data)
    _expect_error(capfd, ["config", "validate", path], *needles, exit_code=2, roots=[tmp_path])


def test_huge_config_is_refused_unread(capfd, tmp_path):
    """A 9 MiB config (sparse, all zero bytes): refused by its size in one line (exit 2)
    before it is read or parsed."""
    path = tmp_path / "c.toml"
    with open(path, "wb") as fh:
        fh.truncate(9 << 20)
    _expect_error(capfd, ["config", "validate", path], "too large", "more than 8388608", exit_code=2, roots=[tmp_path])


def test_symlink_loop_as_config(capfd, tmp_path):
    """A config path that is a symlink loop: one line with the system's reason (exit 2)."""
    (tmp_path / "a.toml").symlink_to(tmp_path / "b.toml")
    (tmp_path / "b.toml").symlink_to(tmp_path / "a.toml")
    _expect_error(capfd, ["config", "validate", tmp_path / "a.toml"], "symbolic links", exit_code=2, roots=[tmp_path])


@pytest.mark.parametrize("files, needles", [
    ({"c.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "c.toml"\n'}, ["circular extends"]),
    ({"c.toml": 'extends = "howe2009"\n'}, ["no preset named 'howe2009'", "did you mean 'howe2008'"]),
    ({"c.toml": 'extends = "fifo.toml"\n'}, ["named pipe"]),
    ({"c.toml": "extends = 5\n"}, ["extends must be a preset name or a .toml path"]),
])
def test_bad_extends(capfd, tmp_path, files, needles):
    """``extends`` in a cycle, naming an unknown preset, pointing at a named pipe, or not a
    string: one line (exit 2); the pipe is not waited on."""
    for name, text in files.items():
        _write(tmp_path, text, name)
    os.mkfifo(tmp_path / "fifo.toml")
    args = ["config", "validate", tmp_path / "c.toml"]
    if "fifo.toml" in files["c.toml"]:  # in a separate process: a regression must not hang the suite
        _expect_error_cli(args, *needles, exit_code=2, roots=[tmp_path])
    else:
        _expect_error(capfd, args, *needles, exit_code=2, roots=[tmp_path])


@pytest.mark.parametrize("body, needles", [
    ("[library]\nd_l = nan\n", ["[library] d_l", "finite number"]),
    ("[chainer]\nlambda_1 = inf\n", ["[chainer] lambda_1", "finite number"]),
    ("[segmenter]\nnu = -1.0\n", ["[segmenter] nu", "greater than or equal to 0"]),
    ("[retriever]\nn_local = [-1, 10, 10]\n", ["[retriever] n_local[0]", "greater than or equal to 0"]),
    ("[retriever]\nn_local = [0, 0, 0]\nn_global = [0, 0, 0]\n", ["every pool size is 0", "at least one size > 0"]),
    ("[library]\nfps = 0.0\n", ["[library] fps", "greater than or equal to 1"]),
    ("[flow]\nroi_margin = 100000\n", ["[flow] roi_margin", "less than or equal to 1024"]),
    ("[library.renderer]\nsize = 100000\n", ["[library.renderer] size", "less than or equal to 4096"]),
    ("[segmentr]\nplugin = 'mog2'\n", ["unknown table [segmentr]", "did you mean 'segmenter'"]),
    ("".join(f"[features.f{i}]\nplugin = 'turning_angle'\n" for i in range(70)), ["[features]", "at most 64 items"]),
])
def test_nan_inf_negative_and_zero_params(capfd, tmp_path, body, needles):
    """NaN, infinite, negative, zero and oversized params, an unknown table, 70 feature
    tables: one line (exit 2) naming table, key and bound. NaN/inf were accepted where only a lower bound was
    set (lambda_1 = inf), and all-zero pools failed while tracking as an empty library."""
    path = _write(tmp_path, body)
    _expect_error(capfd, ["config", "validate", path], *needles, exit_code=2, roots=[tmp_path])


def test_segment_param_nested_too_deeply(capfd, tmp_path, rel_ws):
    """`segment --param delta_fg=[[[...]]]` 5,000 levels deep: one line (exit 2)."""
    args = ["segment", rel_ws["video"], "--out", tmp_path / "seg", "--param", "delta_fg=" + "[" * 5000 + "]" * 5000]
    _expect_error(capfd, args, "delta_fg", exit_code=2, roots=[tmp_path, rel_ws["root"]])
    assert not (tmp_path / "seg").exists()


@pytest.mark.parametrize("limit, extra, needles", [
    ("MAX_LIBRARY_ENTRIES", "", ["entries, more than 10", "raise [library] d_l, lower n_views"]),
    ("MAX_CLIP_FRAMES", "fps = 240.0\n", ["walk_01", "at [library] fps = 240", "lower [library] fps"]),
])
def test_library_too_large_from_combined_values(capfd, tmp_path, monkeypatch, limit, extra, needles):
    """The library size follows from clips x fps (frames) and poses x n_views (entries):
    past the limit (lowered here to 10 entries / 100 frames) `library build` stops with one
    line naming the numbers and the fix (exit 2), before writing anything."""
    import recogpose_core._library_build as build

    monkeypatch.setattr(build, limit, 10 if limit == "MAX_LIBRARY_ENTRIES" else 100)
    path = _write(tmp_path, _NEAR_SMALL + extra)
    _expect_error(capfd, ["library", "build", "--config", path, "--out", tmp_path / "lib", "--quiet"],
                  *needles, exit_code=2, roots=[tmp_path])
    assert not (tmp_path / "lib").exists() and not (tmp_path / "lib.partial").exists()


@pytest.mark.parametrize("edit, needles", [
    (lambda m: m["params"].pop("d_n"), ["manifest.json: lacks params.d_n"]),
    (lambda m: m["params"].update(d_n="12"), ["params.d_n = '12' is not valid"]),
    (lambda m: m.update(cm_per_unit=-1.0), ["cm_per_unit = -1.0 is not valid (Input should be greater than 0)"]),
])
def test_library_manifest_with_bad_scalars(capfd, tmp_path, rel_ws, edit, needles):
    """A library manifest without d_n, or with a d_n or cm_per_unit that is no positive
    number: one line naming the manifest (exit 4) when the library opens (was a KeyError
    traceback in the middle of tracking)."""
    lib = _copy_library(rel_ws, tmp_path)
    _edit_manifest(lib, edit)
    _expect_error(capfd, _track(tmp_path, rel_ws, rel_ws["video"], library=lib), *needles, "corrupt",
                  exit_code=4, roots=[lib, rel_ws["root"]])


def test_library_with_a_zero_length_array(capfd, tmp_path, rel_ws):
    """A library whose view_scale.npy is empty (checksum made to match): one line naming
    the library and the array (exit 4)."""
    lib = _copy_library(rel_ws, tmp_path)
    _rewrite_array(lib, "view_scale", np.zeros(0, np.float32))
    _expect_error(capfd, _track(tmp_path, rel_ws, rel_ws["video"], library=lib), f"pose library {lib}",
                  "view_scale.npy", exit_code=4, roots=[lib, rel_ws["root"]])


def test_video_with_1x1_frames(capfd, tmp_path, rel_ws):
    """A video of 1x1 pixel frames: one line "too small to show a person" (exit 3) before
    tracking (was: tracked, then OpenCV warnings and a message about the overlay's codec)."""
    import cv2

    video = tmp_path / "tiny.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (1, 1))
    for i in range(15):
        vw.write(np.full((1, 1, 3), 10 * i, np.uint8))
    vw.release()
    _expect_error(capfd, _track(tmp_path, rel_ws, video), "1x1 frames", "at least 16x16",
                  exit_code=3, roots=[tmp_path, rel_ws["root"]])
    assert not (tmp_path / "out").exists()


def test_video_path_that_is_a_directory(capfd, tmp_path, rel_ws):
    """A directory given as the video: one line suggesting an image pattern (exit 3)."""
    (tmp_path / "frames").mkdir()
    _expect_error(capfd, _track(tmp_path, rel_ws, tmp_path / "frames"), "is a directory", "%04d.png",
                  exit_code=3, roots=[tmp_path, rel_ws["root"]])


def test_background_model_too_large_for_the_video(capfd, tmp_path, rel_ws, monkeypatch):
    """n_model_frames x frame size decides the background model's memory: past the limit
    (lowered here to 1 MB; 300 frames of 160x120 are 17 MB) `segment` stops at the first frame
    with one line naming both and the fix (exit 2), and writes no mask."""
    import recogpose_plugins.segmentation._common as common

    monkeypatch.setattr(common, "MAX_MODEL_BYTES", 1 << 20)
    args = ["segment", rel_ws["video"], "--out", tmp_path / "seg", "--quiet"]
    _expect_error(capfd, args, "n_model_frames = 300 frames of 160x120", "lower [segmenter] n_model_frames",
                  exit_code=2, roots=[rel_ws["root"]])
    assert not list((tmp_path / "seg").glob("masks/*.png"))


@pytest.mark.parametrize("kind, needle", [("fifo", "named pipe"), ("dir", "a directory")])
def test_library_clip_that_is_a_pipe_or_a_directory(capfd, tmp_path, kind, needle):
    """A ``[library] clips`` entry that is a named pipe or a directory: one line saying what
    it is (exit 2; was "does not exist"), the pipe never opened, no library written."""
    clip = tmp_path / "clip.bvh"
    os.mkfifo(clip) if kind == "fifo" else clip.mkdir()
    path = _write(tmp_path, 'extends = "demo"\n[library]\nclips = ["clip.bvh"]\nn_views = 4\n')
    _expect_error(capfd, ["library", "build", "--config", path, "--out", tmp_path / "lib", "--quiet"],
                  "clip.bvh", needle, "not a motion-capture file", exit_code=2, roots=[tmp_path])
    assert not (tmp_path / "lib").exists()
