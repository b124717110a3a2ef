"""Hostile-input catalogue: output folders (docs/reliability.md, "Outputs").

Every command that writes a folder follows one policy (``recogpose_core._outdir``): checked
before any work, written into a staging folder beside ``--out`` and published whole with a
completion marker; ``--overwrite`` replaces only what recogpose wrote. Each case asserts the
exit code, one ``recogpose: error:`` line without a traceback, and that no input or unrelated
file changed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
import tomllib
from pathlib import Path

import pytest
from rel_catalogue import assert_one_error_line, run_cli, run_main, tree_state

MARKER = ".recogpose-output.json"


def _track_args(ws, out, *extra):
    return ["track", ws["video"], "--library", ws["lib"], "--out", out, "--quiet", *extra]


@pytest.fixture(scope="module")
def tracked(rel_ws, tmp_path_factory):
    """A complete ``track`` output (with overlay) made once: copy it before changing it."""
    out = tmp_path_factory.mktemp("rel_outputs") / "done"
    # the paper's preset: the fixture's person is cut by the image border in all its frames, which
    # the default preset's target selection leaves untracked (no skeleton: a smaller overlay)
    assert run_main_plain(_track_args(rel_ws, out, "--preset", "howe2008")) == 0
    return out


def run_main_plain(args) -> int:
    from recogpose_registry.cli import main

    return main([str(a) for a in args])


def _staging_left(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if ".staging-" in p.name or ".old-" in p.name]


# ------------------------------------------------------------------ the catalogue's defects

def test_library_overwrite_refuses_a_folder_that_is_not_a_library(capfd, rel_ws, tmp_path):
    """Defect 1: ``library build --out DIR --overwrite`` on a user folder: exit 2, DIR untouched."""
    user = tmp_path / "my_documents"
    user.mkdir()
    (user / "thesis.tex").write_text("years of work")
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, "library", "build", "--config", rel_ws["cfg"], "--out", user, "--overwrite",
                            "--quiet")
    assert_one_error_line(code, err, "was not written by recogpose", "thesis.tex", exit_code=2)
    assert tree_state(tmp_path) == before


def test_input_video_inside_out_named_like_an_output(capfd, rel_ws, tmp_path):
    """Defect 2: the input video is ``OUT/overlay.mp4``: refused before any work, video intact."""
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(rel_ws["video"], out / "overlay.mp4")
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, "track", out / "overlay.mp4", "--library", rel_ws["lib"], "--out", out, "--quiet")
    assert_one_error_line(code, err, "overlay.mp4", "is inside --out", exit_code=2)
    assert tree_state(tmp_path) == before


@pytest.mark.parametrize("command", ["track", "segment", "synth", "evaluate", "demo", "library"])
def test_empty_out_never_writes_into_the_current_folder(capfd, rel_ws, tmp_path, monkeypatch, command):
    """Defect 3: ``--out ""`` (an unset shell variable) is refused by every command; the current
    folder, holding a ``config.toml`` passed as ``--config`` and a ``track.json``, is untouched."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(rel_ws["cfg"], tmp_path / "config.toml")
    (tmp_path / "track.json").write_text("{}")
    before = tree_state(tmp_path)
    args = {
        "track": _track_args(rel_ws, "", "--config", "config.toml"),
        "segment": ["segment", rel_ws["video"], "--out", "", "--quiet"],
        "synth": ["synth", "bundled:walk_01", "--out", "", "--quiet"],
        "evaluate": ["evaluate", "track.json", tmp_path, "--out", ""],
        "demo": ["demo", "--out", "", "--quiet", "--config", "config.toml"],
        "library": ["library", "build", "--config", "config.toml", "--out", "", "--quiet"],
    }[command]
    code, _, err = run_main(capfd, *args)
    assert_one_error_line(code, err, "--out is empty", exit_code=2)
    assert tree_state(tmp_path) == before


def test_config_inside_out_is_not_overwritten(capfd, rel_ws, tracked, tmp_path):
    """Defect 4: ``--config OUT/config.toml --out OUT``: refused; the user's config, with its
    comments and ``extends``, is unchanged."""
    out = tmp_path / "out"
    shutil.copytree(tracked, out)
    (out / "config.toml").write_text("# my notes\n" + rel_ws["cfg"].read_text())
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, *_track_args(rel_ws, out, "--config", out / "config.toml", "--overwrite"))
    assert_one_error_line(code, err, "config.toml", "is inside --out", exit_code=2)
    assert tree_state(tmp_path) == before


def _mount_tmpfs(path: Path, size: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs (a full disk) needs root")
    path.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")


def _fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` until about ``leave`` bytes are free."""
    free = shutil.disk_usage(disk).free
    with open(disk / "filler", "wb") as fh:
        fh.write(b"\0" * max(free - leave, 0))


@pytest.mark.slow
def test_full_disk_keeps_the_earlier_overlay(rel_ws, tracked, tmp_path):
    """Defect 5: a disk that fills while the overlay is written: exit non-zero with one line,
    the earlier complete output (overlay included) is untouched, no temporary file is left."""
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "8m")
    try:
        out = disk / "out"
        shutil.copytree(tracked, out)
        first = ("track.json", "track_raw.json", "diagnostics.csv", "track.bvh", "skeleton_3d.png")  # before the overlay
        room = sum(-(-(tracked / n).stat().st_size // 4096) * 4096 for n in first)
        assert (tracked / "overlay.mp4").stat().st_size > 3 * 4096
        _fill(disk, room + 2 * 4096)  # room for the files written before the overlay, not for the overlay
        before = tree_state(out)
        res = run_cli(*_track_args(rel_ws, out, "--preset", "howe2008", "--overwrite"))
        assert res.returncode != 0
        assert_one_error_line(res.returncode, res.stderr, "overlay.mp4", "full disk", exit_code=1)
        assert tree_state(out) == before
        assert _staging_left(disk) == []
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_out_equal_to_or_inside_the_library_is_refused(capfd, rel_ws, tmp_path):
    """Defect 7: ``--out`` is the library (or a folder inside it): refused, library untouched."""
    lib = tmp_path / "lib"
    shutil.copytree(rel_ws["lib"], lib)
    before = tree_state(lib)
    for out in (lib, lib / "tracks"):
        code, _, err = run_main(capfd, "track", rel_ws["video"], "--library", lib, "--out", out, "--quiet")
        assert_one_error_line(code, err, "pose library", exit_code=2)
    assert tree_state(lib) == before


@pytest.mark.slow
def test_kill_while_writing_leaves_the_earlier_output_whole(rel_ws, tracked, tmp_path):
    """Defect 8: SIGKILL while a rerun writes its outputs: the folder still holds the earlier
    run exactly (no mix of new and old files); the next run removes the dead run's staging."""
    out = tmp_path / "out"
    shutil.copytree(tracked, out)
    before = tree_state(out)
    from test_track_cli import console_script

    proc = subprocess.Popen([console_script(), *map(str, _track_args(rel_ws, out, "--overwrite"))],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            staged = [p for p in tmp_path.iterdir() if ".staging-" in p.name]
            if staged and (staged[0] / "track.json").exists():  # writing its outputs now
                break
            time.sleep(0.005)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert tree_state(out) == before
    assert _staging_left(tmp_path)  # the killed run's staging folder, hidden beside --out
    assert run_main_plain(_track_args(rel_ws, out, "--overwrite", "--no-overlay")) == 0
    assert _staging_left(tmp_path) == []


def test_rerun_without_overlay_leaves_no_old_overlay(rel_ws, tracked, tmp_path, capfd):
    """Defect 9: rerunning into a used ``--out`` needs ``--overwrite`` and then replaces the whole
    folder: the earlier run's ``overlay.mp4`` does not survive a ``--no-overlay`` rerun."""
    out = tmp_path / "out"
    shutil.copytree(tracked, out)
    code, _, err = run_main(capfd, *_track_args(rel_ws, out, "--no-overlay"))
    assert_one_error_line(code, err, "earlier recogpose track output", "--overwrite", exit_code=2)
    assert run_main_plain(_track_args(rel_ws, out, "--no-overlay", "--overwrite")) == 0
    assert not (out / "overlay.mp4").exists()
    marker = json.loads((out / MARKER).read_text())
    assert marker["command"] == "track" and "overlay.mp4" not in marker["files"]
    assert sorted(marker["files"]) == sorted(p.name for p in out.iterdir() if p.name != MARKER)


def test_config_library_differs_from_the_library_used(capfd, rel_ws, tmp_path):
    """Defect 11: a config whose ``[library]`` differs from the library used: one warning naming
    the differing keys; the saved config.toml records the library's values, not the config's."""
    cfg = tmp_path / "other.toml"
    cfg.write_text(rel_ws["cfg"].read_text().replace("d_l = 10.0", "d_l = 6.0").replace("n_views = 4", "n_views = 9"))
    out = tmp_path / "out"
    code, _, err = run_main(capfd, *_track_args(rel_ws, out, "--config", cfg, "--no-overlay"))
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("recogpose: warning:")]
    assert len(warnings) == 1 and "d_l = 10.0 (config: 6.0)" in warnings[0] and "n_views = 4" in warnings[0]
    saved = tomllib.loads((out / "config.toml").read_text())
    assert saved["library"]["d_l"] == 10.0 and saved["library"]["n_views"] == 4
    # the config a preset brings, with no [library] of the user's, is replaced without a warning
    code, _, err = run_main(capfd, *_track_args(rel_ws, tmp_path / "out2", "--no-overlay"))
    assert code == 0 and "warning" not in err
    assert tomllib.loads((tmp_path / "out2" / "config.toml").read_text())["library"]["d_l"] == 10.0


def _read_only_dir(path: Path):
    """A folder this process cannot write into (a read-only tmpfs as root, chmod otherwise)."""
    path.mkdir()
    if os.geteuid() == 0:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(path)], capture_output=True)
        if res.returncode != 0:
            pytest.skip(f"cannot mount a read-only tmpfs: {res.stderr.decode().strip()}")
        return lambda: subprocess.run(["umount", str(path)], check=False)
    path.chmod(0o555)
    return lambda: path.chmod(0o755)


def test_unwritable_out_is_found_before_tracking(capfd, rel_ws, tmp_path):
    """Defect 24: an unwritable ``--out`` fails at once, in one line, before the video is read:
    with a corrupt video the error is still about ``--out`` (tracking would fail on the video)."""
    ro = tmp_path / "ro"
    bad = tmp_path / "corrupt.avi"
    bad.write_bytes(os.urandom(4000))
    undo = _read_only_dir(ro)
    try:
        code, out, err = run_main(capfd, "track", bad, "--library", rel_ws["lib"], "--out", ro / "out", "--quiet")
        assert_one_error_line(code, err, "cannot write into", str(ro), exit_code=3)
        code, out, err = run_main(capfd, *_track_args(rel_ws, ro / "out"))
        assert_one_error_line(code, err, "cannot write into", str(ro), exit_code=3)
    finally:
        undo()


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_outputs_follow_the_umask(rel_ws, tmp_path, umask):
    """Defect 25: every file a command writes has ``0666 & ~umask`` and every folder
    ``0777 & ~umask`` (track with overlay, segment with masks, evaluate-style outputs)."""
    old = os.umask(umask)
    try:
        assert run_main_plain(_track_args(rel_ws, tmp_path / "t")) == 0
        assert run_main_plain(["segment", rel_ws["video"], "--out", tmp_path / "s", "--quiet"]) == 0
    finally:
        os.umask(old)
    for top in (tmp_path / "t", tmp_path / "s"):
        for p in [top, *top.rglob("*")]:
            want = (0o777 if p.is_dir() else 0o666) & ~umask
            assert p.stat().st_mode & 0o777 == want, (p, oct(p.stat().st_mode & 0o777), oct(want))


# ------------------------------------------------------------------ cases of our own

def test_out_is_the_current_folder_or_a_parent(capfd, rel_ws, tmp_path, monkeypatch):
    """``--out .`` or ``--out ..``: refused (the command would replace the folder it runs in)."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    before = tree_state(tmp_path)
    for out in (".", "..", str(work)):
        code, _, err = run_main(capfd, *_track_args(rel_ws, out))
        assert_one_error_line(code, err, "current folder", exit_code=2)
    assert tree_state(tmp_path) == before


def test_out_is_a_device(capfd, rel_ws):
    """``--out /dev/null``: refused as not a folder; nothing else happens."""
    code, _, err = run_main(capfd, *_track_args(rel_ws, "/dev/null"))
    assert_one_error_line(code, err, "/dev/null", "not a folder", exit_code=2)


def test_background_video_inside_out(capfd, rel_ws, tracked, tmp_path):
    """The ``--background`` video lies inside ``--out``: refused like any input."""
    out = tmp_path / "out"
    shutil.copytree(tracked, out)
    bg = out / "empty.avi"
    shutil.copy(rel_ws["empty_video"], bg)
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, *_track_args(rel_ws, out, "--background", bg, "--overwrite"))
    assert_one_error_line(code, err, "empty.avi", "is inside --out", exit_code=2)
    assert tree_state(tmp_path) == before


def test_overwrite_refuses_a_recogpose_output_holding_a_user_file(capfd, rel_ws, tracked, tmp_path):
    """A user saved notes into an earlier output: ``--overwrite`` refuses, naming the file."""
    out = tmp_path / "out"
    shutil.copytree(tracked, out)
    (out / "notes.txt").write_text("frame 7 looks wrong")
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, *_track_args(rel_ws, out, "--overwrite"))
    assert_one_error_line(code, err, "notes.txt", "did not write", exit_code=2)
    assert tree_state(tmp_path) == before


def test_empty_existing_folder_and_symlinked_out(rel_ws, tmp_path):
    """An existing empty folder is used without ``--overwrite``; a symlink ``--out`` publishes
    into the folder it points to and stays a symlink."""
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_main_plain(_track_args(rel_ws, empty, "--no-overlay")) == 0
    assert (empty / "track.json").is_file() and (empty / MARKER).is_file()
    target = tmp_path / "target"
    link = tmp_path / "link"
    link.symlink_to(target, target_is_directory=True)
    assert run_main_plain(_track_args(rel_ws, link, "--no-overlay")) == 0
    assert link.is_symlink() and (target / "track.json").is_file()


def test_failed_run_publishes_nothing(capfd, rel_ws, tmp_path):
    """A run that fails (a corrupt video) into a new ``--out`` leaves neither ``--out`` nor a
    staging folder behind."""
    bad = tmp_path / "bad.avi"
    bad.write_bytes(os.urandom(5000))
    code, _, err = run_main(capfd, "track", bad, "--library", rel_ws["lib"], "--out", tmp_path / "out", "--quiet")
    assert_one_error_line(code, err, "bad.avi", exit_code=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.avi"]


def test_evaluation_beside_a_track_and_overwrite_of_that_track(capfd, rel_ws, tracked, tmp_path):
    """``evaluate`` writes ``eval/`` (its own published folder) into the track's folder by default;
    a later ``track --overwrite`` of that folder accepts it as recogpose's and replaces it."""
    from recogpose_core.synth import SynthSpec, synthesize_clip

    from recogpose_registry._cmd_synth import read_motion

    gt = synthesize_clip(read_motion("bundled:walk_01"), tmp_path / "gt", spec=SynthSpec(seed=1, duration_s=0.3,
                         image_size=(160, 120)), progress=False)
    out = tmp_path / "out"
    code, _, err = run_main(capfd, "track", gt.video_path, "--library", rel_ws["lib"], "--out", out, "--quiet",
                            "--no-overlay")
    assert code == 0, err
    code, _, err = run_main(capfd, "evaluate", out / "track.json", gt.directory)
    assert code == 0, err
    assert (out / "eval" / "summary.json").is_file() and (out / "eval" / MARKER).is_file()
    code, _, err = run_main(capfd, "evaluate", out / "track.json", gt.directory)  # replaces its own eval/
    assert code == 0, err
    code, _, err = run_main(capfd, "track", gt.video_path, "--library", rel_ws["lib"], "--out", out, "--quiet",
                            "--no-overlay", "--overwrite")
    assert code == 0, err
    assert not (out / "eval").exists()


def test_library_overwrite_replaces_only_a_library(capfd, rel_ws, tmp_path):
    """``library build --overwrite`` over a library replaces it; a config inside ``--out`` is an
    input and is refused."""
    lib = tmp_path / "lib"
    shutil.copytree(rel_ws["lib"], lib)
    (lib / "my.toml").write_text(rel_ws["cfg"].read_text())
    before = tree_state(tmp_path)
    code, _, err = run_main(capfd, "library", "build", "--config", lib / "my.toml", "--out", lib, "--overwrite",
                            "--quiet")
    assert_one_error_line(code, err, "my.toml", "is inside --out", exit_code=2)
    assert tree_state(tmp_path) == before
    (lib / "my.toml").unlink()
    code, _, err = run_main(capfd, "library", "build", "--config", rel_ws["cfg"], "--out", lib, "--overwrite",
                            "--quiet")
    assert code == 0, err
    assert json.loads((lib / "manifest.json").read_text())["format"] == "recogpose-library"


def test_batch_root_rules(capfd, rel_ws, tmp_path):
    """Batch tracking: ``--out`` may not be the library nor hold the videos; a rerun skips
    complete outputs and ``--overwrite`` tracks them again."""
    vids = tmp_path / "vids"
    vids.mkdir()
    shutil.copy(rel_ws["video"], vids / "a.avi")
    before = tree_state(vids)
    code, _, err = run_main(capfd, "track", "--batch", vids, "--library", rel_ws["lib"], "--out", vids, "--quiet")
    assert_one_error_line(code, err, "is inside --out", exit_code=2)
    code, _, err = run_main(capfd, "track", "--batch", vids, "--library", rel_ws["lib"], "--out", rel_ws["lib"],
                            "--quiet")
    assert_one_error_line(code, err, "pose library", exit_code=2)
    assert tree_state(vids) == before
    out = tmp_path / "tracks"
    args = ["track", "--batch", vids, "--library", rel_ws["lib"], "--out", out, "--quiet", "--no-overlay"]
    assert run_main(capfd, *args)[0] == 0
    code, printed, _ = run_main(capfd, *args)
    assert code == 0 and printed.startswith("skipped")
    code, printed, _ = run_main(capfd, *args, "--overwrite")
    assert code == 0 and printed.startswith("tracked")


@pytest.mark.slow
def test_two_runs_into_one_new_out_at_once(rel_ws, tmp_path):
    """Two ``track`` runs into the same new ``--out`` at the same time: one publishes, the other
    fails in one line at publication; the folder holds one whole output."""
    out = tmp_path / "out"
    from test_track_cli import console_script

    procs = [subprocess.Popen([console_script(), *map(str, _track_args(rel_ws, out, "--no-overlay"))],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(120), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes == [0, 2], results
    err = [e for c, e in results if c == 2][0]
    assert_one_error_line(2, err, "earlier recogpose track output")
    marker = json.loads((out / MARKER).read_text())
    assert sorted(marker["files"]) == sorted(p.name for p in out.iterdir() if p.name != MARKER)
    assert _staging_left(tmp_path) == []


def test_marker_lists_every_file_of_every_command(rel_ws, tmp_path):
    """The completion marker of track, segment and synth lists exactly the files published."""
    assert run_main_plain(_track_args(rel_ws, tmp_path / "t")) == 0
    assert run_main_plain(["segment", rel_ws["video"], "--out", tmp_path / "s", "--quiet", "--no-overlay"]) == 0
    assert run_main_plain(["synth", "bundled:walk_01", "--out", tmp_path / "y", "--quiet", "--duration", "0.2",
                           "--size", "96x72", "--background-seconds", "0.2"]) == 0
    for top, command in ((tmp_path / "t", "track"), (tmp_path / "s", "segment"), (tmp_path / "y", "synth")):
        marker = json.loads((top / MARKER).read_text())
        files = sorted(str(p.relative_to(top)) for p in top.rglob("*") if p.is_file() and p.name != MARKER)
        assert marker["command"] == command and marker["files"] == files
