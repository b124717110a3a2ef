"""Hostile-input catalogue: processes, signals, disks and image sequences (docs/reliability.md).

Each case runs the real CLI on tiny inputs made here and checks the exit code, the one
``recogpose: error:`` (or warning / termination) line without a traceback, and that no input
or unrelated file changed (:func:`tree_state`). Kills run the console script as a separate
process in its own session, tagged with a unique ``RECOGPOSE_TEST_TAG`` environment variable
so that every process it started (pool workers, Dask nannies and workers, the resource tracker)
can be found in ``/proc`` afterwards; whatever is left is killed in a ``finally``. Full disks are
small tmpfs mounts (root only; skipped otherwise).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import cv2
import pytest

from rel_catalogue import SMALL_CONFIG, assert_one_error_line, run_cli, run_main, tree_state
from test_track_cli import console_script

# ------------------------------------------------------------------ helpers

# a library whose rendering keeps two workers busy for a few seconds (36 views instead of 4)
BUSY_CONFIG = SMALL_CONFIG.replace("n_views = 4", "n_views = 36").replace("d_l = 10.0", "d_l = 4.0")
"""A build of 18 chunks (about 10 s on two idle cores): a signal sent once the first chunk is
written still finds it running (with 5 chunks a quiet machine finished before the signal)."""


def _arrays_sha(lib) -> dict[str, str]:
    """``{array file: sha256}`` of a library (from its manifest)."""
    arrays = json.loads((Path(lib) / "manifest.json").read_text())["arrays"]
    return {k: v["sha256"] for k, v in arrays.items()}


def _tagged(tag: str) -> list[int]:
    """Pids of every live process whose environment carries ``RECOGPOSE_TEST_TAG=tag``."""
    needle = f"RECOGPOSE_TEST_TAG={tag}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/environ", "rb") as fh:
                env = fh.read()
            with open(f"/proc/{d}/stat", "rb") as fh:
                zombie = fh.read().rsplit(b")", 1)[1].split()[0] == b"Z"
        except OSError:
            continue
        if needle in env.split(b"\0") and not zombie:
            pids.append(int(d))
    return pids


def _wait_until(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@contextlib.contextmanager
def _tagged_run(args, cwd):
    """Start ``recogpose ARGS`` in its own session with a unique tag; yield ``(proc, tag, log)``.

    stdout and stderr go to files (a pipe held open by a stray worker would block the test).
    Every tagged process still alive at the end is killed.
    """
    tag = uuid.uuid4().hex
    env = dict(os.environ, RECOGPOSE_TEST_TAG=tag, PYTHONUNBUFFERED="1")
    out, err = Path(cwd) / f"stdout-{tag}.txt", Path(cwd) / f"stderr-{tag}.txt"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen([console_script(), *map(str, args)], cwd=cwd, env=env, stdout=fo, stderr=fe,
                                start_new_session=True)
    try:
        yield proc, tag, err
    finally:
        for pid in _tagged(tag):
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=10)
        out.unlink(missing_ok=True)
        err.unlink(missing_ok=True)


def _workers_of(proc, tag, n=2, timeout=60.0) -> list[int]:
    """Wait until ``proc`` has at least ``n`` tagged descendants; return them."""
    return _wait_until(lambda: [p for p in _tagged(tag) if p != proc.pid][n - 1:] and
                       [p for p in _tagged(tag) if p != proc.pid], timeout, f"{n} worker processes")


def _assert_all_gone(tag, timeout=20.0) -> None:
    # the defect was workers that never exit; on two cores at load 20 and more a worker's own
    # shutdown after its parent died took longer than 5 s, so the bound is generous
    _wait_until(lambda: not _tagged(tag), timeout, "every worker to exit")


def _stderr_lines(path) -> list[str]:
    return [ln for ln in Path(path).read_text().splitlines() if ln.strip()]


@contextlib.contextmanager
def _tmpfs(path, size: str):
    """A tmpfs of ``size`` mounted at ``path`` (root only; the test is skipped otherwise)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("a full disk needs a small tmpfs mount, which needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _run_python(code: str, cwd) -> subprocess.CompletedProcess:
    """``python -c CODE`` (the CLI with a hook patched) as a separate process."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=300)


def _main_without_disk_check(args) -> str:
    """Code for :func:`_run_python`: ``main(args)`` with the up-front free-space check off, so that
    the disk fills while writing (what the check cannot foresee: another process filling it)."""
    return ("import sys, recogpose_core._library_build as B\n"
            "B._check_disk_space = lambda *a, **k: None\n"
            "from recogpose_registry.cli import main\n"
            f"sys.exit(main({[str(a) for a in args]!r}))\n")


@pytest.fixture(scope="module")
def partial_build(rel_ws, tmp_path_factory):
    """An interrupted build of the small library: every chunk rendered, nothing assembled.

    Made by interrupting the build (KeyboardInterrupt) where the neighbour lists are computed,
    just before the assembly. Returns the ``.partial`` directory (copy it before changing it).
    """
    import recogpose_core._pose as pose

    root = tmp_path_factory.mktemp("partial_build")

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pose, "neighbour_lists", interrupted)
        from recogpose_registry.cli import main

        assert main(["library", "build", "--config", str(rel_ws["cfg"]), "--out", str(root / "lib"), "--quiet"]) == 130
    partial = root / "lib.partial"
    assert len(list((partial / "chunks").glob("chunk_*.npz"))) == 5
    return partial


def _resume(capfd, rel_ws, tmp_path, partial_build, change=None, *extra):
    """Copy the interrupted build into ``tmp_path``, apply ``change(partial)``, rerun the build."""
    partial = tmp_path / "lib.partial"
    shutil.copytree(partial_build, partial)
    if change is not None:
        change(partial)
    return run_main(capfd, "library", "build", "--config", rel_ws["cfg"], "--out", tmp_path / "lib", *extra)


def _seq_from_video(video, folder, n=None) -> Path:
    """Write the frames of ``video`` as ``folder/0000.png, 0001.png, ...``; returns the pattern."""
    folder = Path(folder)
    folder.mkdir()
    cap = cv2.VideoCapture(str(video))
    i = 0
    while n is None or i < n:
        ok, im = cap.read()
        if not ok:
            break
        cv2.imwrite(str(folder / f"{i:04d}.png"), im)
        i += 1
    cap.release()
    return folder / "%04d.png"


def _track(capfd, rel_ws, video, out):
    return run_main(capfd, "track", video, "--library", rel_ws["lib"], "--config", rel_ws["cfg"], "--out", out,
                    "--quiet", "--no-overlay")


# ------------------------------------------------------------------ image sequences

def test_image_sequence_with_a_gap_is_an_error(capfd, rel_ws, tmp_path):
    """A PNG sequence 0000-0012 with 0011.png missing: one error naming 0011.png (exit 3) instead
    of a track silently cut at the gap; no output is written, the frames are untouched."""
    pattern = _seq_from_video(rel_ws["video"], tmp_path / "seq")
    (tmp_path / "seq" / "0011.png").unlink()
    before, ws_before = tree_state(tmp_path / "seq"), tree_state(rel_ws["root"])
    code, out, err = _track(capfd, rel_ws, pattern, tmp_path / "out")
    assert_one_error_line(code, err, "missing", "0011.png", "--max-frames 11", exit_code=3)
    assert not (tmp_path / "out").exists()
    assert tree_state(tmp_path / "seq") == before and tree_state(rel_ws["root"]) == ws_before


def test_image_sequence_gap_filled_by_another_extension(capfd, rel_ws, tmp_path):
    """Own case: 0005.png replaced by 0005.jpg in a .png sequence: the gap error names the .jpg
    that is there (it was silently cut at frame 5)."""
    pattern = _seq_from_video(rel_ws["video"], tmp_path / "seq")
    seq = tmp_path / "seq"
    cv2.imwrite(str(seq / "0005.jpg"), cv2.imread(str(seq / "0005.png")))
    (seq / "0005.png").unlink()
    before = tree_state(seq)
    code, out, err = _track(capfd, rel_ws, pattern, tmp_path / "out")
    assert_one_error_line(code, err, "0005.png (there is 0005.jpg)", exit_code=3)
    assert tree_state(seq) == before


def test_image_sequence_with_a_non_image_file(capfd, rel_ws, tmp_path):
    """Own case: 0007.png is a text file: one error naming it and its frame (it was silently cut
    at frame 7, exit 0)."""
    pattern = _seq_from_video(rel_ws["video"], tmp_path / "seq")
    (tmp_path / "seq" / "0007.png").write_text("not an image\n")
    before = tree_state(tmp_path / "seq")
    code, out, err = _track(capfd, rel_ws, pattern, tmp_path / "out")
    assert_one_error_line(code, err, "0007.png (frame 7) could not be decoded", exit_code=3)
    assert tree_state(tmp_path / "seq") == before


def test_image_sequence_not_starting_at_0_or_1(capfd, rel_ws, tmp_path):
    """Own case: a sequence 0003.png ... : one error saying where it starts and to renumber (was
    'could not be opened by OpenCV (corrupt file or unsupported container/codec)')."""
    pattern = _seq_from_video(rel_ws["video"], tmp_path / "seq")
    for i in range(3):
        (tmp_path / "seq" / f"{i:04d}.png").unlink()
    code, out, err = _track(capfd, rel_ws, pattern, tmp_path / "out")
    assert_one_error_line(code, err, "starts at 0003.png", "renumber", exit_code=3)


# ------------------------------------------------------------------ chunks of an interrupted build

def test_corrupt_chunk_is_rebuilt(capfd, rel_ws, tmp_path, partial_build):
    """One chunk of ``<out>.partial`` with 50 flipped bytes (its zip CRC fails): the resumed build
    says it renders that chunk again and completes (exit 0), the library identical array by array
    to a fresh build; was a BadZipFile traceback on every rerun."""
    def corrupt(partial):
        p = partial / "chunks" / "chunk_000002.npz"
        data = bytearray(p.read_bytes())
        for i in range(len(data) // 2, len(data) // 2 + 50):
            data[i] ^= 0xFF
        p.write_bytes(bytes(data))

    ws_before = tree_state(rel_ws["root"])
    code, out, err = _resume(capfd, rel_ws, tmp_path, partial_build, corrupt)
    assert code == 0, err
    assert "chunk_000002.npz unreadable" in out and "rendering it again" in out
    assert "Traceback" not in err
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(rel_ws["lib"])
    assert json.loads((tmp_path / "lib" / "manifest.json").read_text())["build_report"]["chunks_reused"] == 4
    assert not (tmp_path / "lib.partial").exists() and tree_state(rel_ws["root"]) == ws_before


def test_missing_and_truncated_chunks_are_rebuilt(capfd, rel_ws, tmp_path, partial_build):
    """Own case: one chunk file deleted and another cut to half its size: both are rendered
    again, the rest reused, and the library is identical to a fresh build (exit 0)."""
    def damage(partial):
        (partial / "chunks" / "chunk_000001.npz").unlink()
        p = partial / "chunks" / "chunk_000003.npz"
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])

    code, out, err = _resume(capfd, rel_ws, tmp_path, partial_build, damage, "--quiet")
    assert code == 0, err
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(rel_ws["lib"])
    assert json.loads((tmp_path / "lib" / "manifest.json").read_text())["build_report"]["chunks_reused"] == 3


def test_garbled_feature_shapes_record_is_reprobed(capfd, rel_ws, tmp_path, partial_build):
    """Own case: ``feature_shapes.json`` of the ``.partial`` holds garbage: the shapes are probed
    again and the build completes with the same library (was a JSONDecodeError traceback)."""
    code, out, err = _resume(capfd, rel_ws, tmp_path, partial_build,
                             lambda partial: (partial / "feature_shapes.json").write_text("{not json"), "--quiet")
    assert code == 0, err
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(rel_ws["lib"])


def test_partial_from_other_inputs_is_discarded(capfd, rel_ws, tmp_path, partial_build):
    """Own case: the ``.partial`` of the small build in front of a build with other inputs
    (d_l = 20): it is discarded with a message, nothing of it is reused, and the library equals
    one built without it."""
    other = tmp_path / "other.toml"
    other.write_text(SMALL_CONFIG.replace("d_l = 10.0", "d_l = 20.0"))
    assert run_main(capfd, "library", "build", "--config", other, "--out", tmp_path / "ref", "--quiet")[0] == 0
    shutil.copytree(partial_build, tmp_path / "lib.partial")
    code, out, err = run_main(capfd, "library", "build", "--config", other, "--out", tmp_path / "lib")
    assert code == 0, err
    assert "from a build with other inputs: starting over" in out
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(tmp_path / "ref")
    assert json.loads((tmp_path / "lib" / "manifest.json").read_text())["build_report"]["chunks_reused"] == 0


# ------------------------------------------------------------------ full disks

@pytest.mark.slow
def test_disk_too_small_is_refused_up_front(rel_ws, tmp_path):
    """A library build into a 1 MB tmpfs (the small library needs about 1.6 MB of chunks and
    arrays): refused before rendering with one line saying how much is needed and how much is
    free (exit 1); nothing is left on the disk."""
    with _tmpfs(tmp_path / "disk", "1m") as disk:
        r = run_cli("library", "build", "--config", rel_ws["cfg"], "--out", disk / "lib", "--quiet", cwd=tmp_path)
        line = assert_one_error_line(r.returncode, r.stderr, "not enough disk space", "MB is free", "choose another --out",
                                     exit_code=1)
        assert "needs about" in line
        assert not (disk / "lib").exists()


@pytest.mark.slow
def test_full_disk_during_assembly_is_one_line(rel_ws, tmp_path, partial_build):
    """The disk fills while the library is assembled (chunks complete, 0.4 MB free, the up-front
    check bypassed as if another process filled the disk): one line naming the file being
    written, exit 1, no traceback; the half-written library is removed, the chunks are kept, and
    the rerun on a disk with room resumes from them. Was SIGBUS (exit 135) with no message."""
    with _tmpfs(tmp_path / "disk", "1200k") as disk:
        shutil.copytree(partial_build, disk / "lib.partial")
        chunks_before = tree_state(disk / "lib.partial" / "chunks")
        r = _run_python(_main_without_disk_check(
            ["library", "build", "--config", rel_ws["cfg"], "--out", disk / "lib", "--quiet"]), tmp_path)
        assert_one_error_line(r.returncode, r.stderr, "disk full while writing", str(disk / "lib.partial" / "library"),
                              "rerun the same command to resume", exit_code=1)
        assert not (disk / "lib.partial" / "library").exists()
        assert tree_state(disk / "lib.partial" / "chunks") == chunks_before
        shutil.move(disk / "lib.partial", tmp_path / "lib.partial")
    r = run_cli("library", "build", "--config", rel_ws["cfg"], "--out", tmp_path / "lib", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(rel_ws["lib"])


@pytest.mark.slow
def test_full_disk_while_writing_chunks(rel_ws, tmp_path):
    """Own case: the disk fills while the workers write chunks (0.5 MB tmpfs, the up-front check
    bypassed): one line naming the chunk, exit 1; no temporary chunk file is left behind and the
    complete chunks are kept for the rerun."""
    with _tmpfs(tmp_path / "disk", "500k") as disk:
        r = _run_python(_main_without_disk_check(
            ["library", "build", "--config", rel_ws["cfg"], "--out", disk / "lib", "--quiet"]), tmp_path)
        assert_one_error_line(r.returncode, r.stderr, "disk full while writing", ".npz", exit_code=1)
        chunks = sorted(p.name for p in (disk / "lib.partial" / "chunks").iterdir())
        assert chunks and all(n.startswith("chunk_") and n.endswith(".npz") for n in chunks), chunks


# ------------------------------------------------------------------ signals and kills

def _busy_config(tmp_path) -> Path:
    cfg = tmp_path / "busy.toml"
    cfg.write_text(BUSY_CONFIG)
    return cfg


def _signal_while_workers_run(args, cwd, sig: str) -> int:
    """Run ``recogpose ARGS``, send ``sig`` to it once its workers run, check that every process
    of the command is gone within 20 s (and, for SIGTERM, exit 143 with one line); the exit code."""
    with _tagged_run(args, cwd) as (proc, tag, err):
        _workers_of(proc, tag)
        time.sleep(0.5)
        os.kill(proc.pid, getattr(signal, sig))
        proc.wait(timeout=20)
        _assert_all_gone(tag)
        if sig == "SIGTERM":
            assert proc.returncode == 143
            lines = _stderr_lines(err)
            assert lines == ["recogpose: terminated (SIGTERM)"], "\n".join(lines)
        return proc.returncode


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_killed_library_build_leaves_no_worker(rel_ws, tmp_path, sig):
    """``library build --workers 2`` sent SIGTERM (as by `timeout`) or SIGKILL while the workers
    render: SIGTERM stops the pool and exits 143 with the one line ``recogpose: terminated
    (SIGTERM)``; after SIGKILL the workers notice their parent died and exit. Within 20 s no
    process of the command remains (they used to keep running, then block forever); the
    unfinished build resumes to the right library."""
    cfg = _busy_config(tmp_path)
    args = ["library", "build", "--config", cfg, "--out", tmp_path / "lib", "--workers", "2", "--quiet"]
    returncode = _signal_while_workers_run(args, tmp_path, sig)
    if sig == "SIGKILL":
        assert returncode == -signal.SIGKILL
    assert not (tmp_path / "lib").exists()


@pytest.mark.slow
def test_killed_dask_build_leaves_no_worker(rel_ws, tmp_path):
    """``library build --executor dask --workers 2`` (a LocalCluster) killed with SIGKILL: the
    Dask workers exit with their parent within 20 s (they arm ``die_with_parent`` too)."""
    pytest.importorskip("dask.distributed")
    cfg = _busy_config(tmp_path)
    args = ["library", "build", "--config", cfg, "--out", tmp_path / "lib", "--workers", "2", "--executor", "dask",
            "--quiet"]
    with _tagged_run(args, tmp_path) as (proc, tag, err):
        _workers_of(proc, tag)  # the LocalCluster worker processes
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
        _assert_all_gone(tag)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_killed_batch_tracking_leaves_no_worker(rel_ws, tmp_path, sig):
    """``track --batch DIR --workers 2`` (four videos) sent SIGTERM or SIGKILL once its workers
    run: exit 143 and one line for SIGTERM; for both, no worker remains after 20 s and no video
    or library file changed."""
    videos = tmp_path / "videos"
    videos.mkdir()
    for i in range(4):
        shutil.copy(rel_ws["video"], videos / f"v{i}.avi")
    before, ws_before = tree_state(videos), tree_state(rel_ws["root"])
    args = ["track", "--batch", videos, "--library", rel_ws["lib"], "--config", rel_ws["cfg"], "--out",
            tmp_path / "out", "--workers", "2", "--quiet", "--no-overlay"]
    _signal_while_workers_run(args, tmp_path, sig)
    assert tree_state(videos) == before and tree_state(rel_ws["root"]) == ws_before


@pytest.mark.slow
def test_ctrl_c_during_build_then_resume_is_identical(capfd, rel_ws, tmp_path):
    """Own case: Ctrl-C (SIGINT to the whole process group) during ``library build --workers 2``
    once chunks are written: the one line ``recogpose: interrupted``, exit 130, no traceback
    from the workers (they ignore SIGINT; the parent stops them), no process left; rerunning the
    same command resumes and gives a library identical to a one-process build."""
    cfg = _busy_config(tmp_path)
    args = ["library", "build", "--config", cfg, "--out", tmp_path / "lib", "--workers", "2", "--quiet"]
    with _tagged_run(args, tmp_path) as (proc, tag, err):
        _wait_until(lambda: list((tmp_path / "lib.partial" / "chunks").glob("chunk_*.npz")), 60, "a first chunk")
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=20)
        _assert_all_gone(tag)
        assert proc.returncode == 130
        assert _stderr_lines(err) == ["recogpose: interrupted"], "\n".join(_stderr_lines(err))
    assert run_main(capfd, *args[:-3], "--quiet")[0] == 0  # resumed, in one process
    assert run_main(capfd, "library", "build", "--config", cfg, "--out", tmp_path / "lib1", "--quiet")[0] == 0
    assert _arrays_sha(tmp_path / "lib") == _arrays_sha(tmp_path / "lib1")


@pytest.mark.slow
def test_worker_killed_by_the_system(rel_ws, tmp_path):
    """Own case: one pool worker SIGKILLed mid-build (as the OOM killer does): one error line
    'a worker process died ... rerun the same command to resume', exit 1, the other worker
    stopped too (was a BrokenProcessPool traceback)."""
    cfg = _busy_config(tmp_path)
    args = ["library", "build", "--config", cfg, "--out", tmp_path / "lib", "--workers", "2", "--quiet"]
    with _tagged_run(args, tmp_path) as (proc, tag, err):
        _wait_until(lambda: list((tmp_path / "lib.partial" / "chunks").glob("chunk_*.npz")), 60, "a first chunk")
        workers = [p for p in _tagged(tag) if p != proc.pid and
                   b"resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes()]
        os.kill(workers[0], signal.SIGKILL)
        proc.wait(timeout=30)
        _assert_all_gone(tag)
        assert_one_error_line(proc.returncode, Path(err).read_text(), "a worker process died",
                              "rerun the same command to resume", exit_code=1)


def test_workers_zero_is_refused(capfd, rel_ws, tmp_path):
    """Own case: ``--workers 0`` for ``library build`` and ``track --batch``: one line each
    naming --workers, exit 2, nothing written."""
    code, out, err = run_main(capfd, "library", "build", "--config", rel_ws["cfg"], "--out", tmp_path / "lib",
                              "--workers", "0")
    assert_one_error_line(code, err, "--workers", exit_code=2)
    code, out, err = run_main(capfd, "track", "--batch", rel_ws["root"], "--library", rel_ws["lib"], "--out",
                              tmp_path / "out", "--workers", "0")
    assert_one_error_line(code, err, "--workers", exit_code=2)
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------ very large frames

def test_very_large_frames_warn_up_front(capfd, rel_ws, tmp_path):
    """A 2400x1800 video (4.3 megapixels, above the 4 MP threshold; the same line for 4000x3000):
    one ``recogpose: warning:`` line up front with the expected seconds per frame and memory and
    the ffmpeg command to downscale; the video itself is still read (here it is too short for the
    background model, which then stops with its own one-line error)."""
    video = tmp_path / "big.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (2400, 1800))
    frame = cv2.resize(cv2.imread(str(_seq_from_video(rel_ws["video"], tmp_path / "seq", 1)).replace("%04d", "0000")),
                       (2400, 1800))
    for _ in range(3):
        vw.write(frame)
    vw.release()
    before = tree_state(tmp_path)
    code, out, err = _track(capfd, rel_ws, video, tmp_path / "out")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    warn = [ln for ln in lines if ln.startswith("recogpose: warning: ")]
    assert len(warn) == 1, err
    for needle in ("2400x1800", "4.3 megapixels", "s per frame", "GB of memory", "scale=1280:-2"):
        assert needle in warn[0]
    assert_one_error_line(code, "\n".join(ln for ln in lines if ln not in warn), "frames", exit_code=3)
    assert tree_state(tmp_path) == before
