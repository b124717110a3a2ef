"""`recogpose track --jsonl/--lag/--realtime` and resume, end to end (real subprocesses).

Uses the tiny library, config and walk video of tests/test_track_cli.py; an empty-scene video
gives the background model, so masks (and lines) stream from the first frame.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from test_track_cli import console_script, make_walk_video, run_cli, write_tiny_config


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("track_stream")
    cfg = write_tiny_config(root / "tiny.toml")
    lib = root / "lib"
    built = run_cli("library", "build", "--config", cfg, "--out", lib, "--quiet")
    assert built.returncode == 0, built.stderr
    video, bg = root / "walk.avi", root / "bg.avi"
    make_walk_video(video, n_empty=10, n_person=40, gap=range(30, 33))
    make_walk_video(bg, n_empty=20, n_person=0)
    return {"root": root, "cfg": cfg, "lib": lib, "video": video, "bg": bg}


def _track(s, out, *extra, **kw):
    return run_cli("track", s["video"], "--library", s["lib"], "--out", out, "--config", s["cfg"], "--quiet",
                   "--no-overlay", "--no-viewer", "--background", s["bg"], *extra, **kw)


def _frames(path):
    return json.loads(Path(path).read_text())["frames"]


def test_realtime_source_streams_lines_long_before_the_input_ends(setup):
    s = setup
    out = s["root"] / "rt"
    proc = subprocess.Popen([console_script(), "track", str(s["video"]), "--library", str(s["lib"]), "--out", str(out),
                             "--config", str(s["cfg"]), "--quiet", "--no-overlay", "--no-viewer", "--background",
                             str(s["bg"]), "--realtime", "--jsonl", "-"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    stamps, lines = [], []
    for line in proc.stdout:
        stamps.append(time.monotonic())
        lines.append(json.loads(line))
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 0, err
    # 50 frames read at 15 frames/s take 3.3 s: the first line comes while most of them are unread
    assert len(lines) == 50
    assert stamps[-1] - stamps[0] > 0.5 * 50 / 15.0
    # the lines are the raw track's frames, in order; without --lag every decision is exact
    assert lines == _frames(out / "track_raw.json")
    assert "35 frames decided exactly, 0 by the lag" in err


def test_lag_bounds_the_wait_and_track_json_is_still_written(setup):
    s = setup
    exact = _frames(s["root"] / "rt" / "track_raw.json") if (s["root"] / "rt").exists() else None
    res = _track(s, s["root"] / "lag", "--lag", "0", "--jsonl", s["root"] / "lag.jsonl")
    assert res.returncode == 0, res.stderr
    lines = [json.loads(x) for x in (s["root"] / "lag.jsonl").read_text().splitlines()]
    assert [x["index"] for x in lines] == list(range(50))
    assert lines == _frames(s["root"] / "lag" / "track_raw.json")
    assert "by the lag" in res.stdout and "0 by the lag" not in res.stdout
    assert (s["root"] / "lag" / "track.json").is_file()
    if exact is not None:
        assert [x["valid"] for x in lines] == [x["valid"] for x in exact]


def test_bad_stream_options_get_one_line(setup):
    s = setup
    res = _track(s, s["root"] / "bad", "--lag", "-1")
    assert res.returncode != 0 and "--lag" in res.stderr and "Traceback" not in res.stderr
    (s["root"] / "taken.jsonl").write_text("user file\n")
    res = _track(s, s["root"] / "bad", "--jsonl", s["root"] / "taken.jsonl")
    assert res.returncode != 0 and "exists" in res.stderr and "Traceback" not in res.stderr
    assert (s["root"] / "taken.jsonl").read_text() == "user file\n"


def test_killed_run_resumes_from_its_checkpoint_to_the_same_track(setup):
    s = setup
    ref = s["root"] / "ref"
    res = _track(s, ref, "--checkpoint-every", "5")
    assert res.returncode == 0, res.stderr
    out = s["root"] / "killed"
    ckpt = out.parent / f".{out.name}.checkpoint"
    args = [console_script(), "track", str(s["video"]), "--library", str(s["lib"]), "--out", str(out), "--config",
            str(s["cfg"]), "--quiet", "--no-overlay", "--no-viewer", "--background", str(s["bg"]), "--realtime",
            "--checkpoint-every", "5"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while not (ckpt / "state.pkl").exists() or _consumed(ckpt) < 20:
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    res = _track(s, out, "--checkpoint-every", "5")
    assert res.returncode == 0, res.stderr
    assert "resuming after frame" in res.stderr
    assert int(res.stderr.split("resuming after frame ")[1].split()[0]) >= 20
    for name in ("track.json", "track_raw.json"):
        a, b = json.loads((out / name).read_text()), json.loads((ref / name).read_text())
        assert a["frames"] == b["frames"]
        assert a["extra"]["diagnostics"] == b["extra"]["diagnostics"]
    assert (out / "diagnostics.csv").read_text() == (ref / "diagnostics.csv").read_text()
    assert not ckpt.exists()  # published: the checkpoint is gone


def _consumed(ckpt: Path) -> int:
    import pickle

    try:
        with open(ckpt / "state.pkl", "rb") as fh:
            return int(pickle.load(fh)["consumed"])
    except Exception:  # being written
        return 0
