"""Own cases: ``recogpose track`` of one video runs its front half in a forked worker process
(``--front process``, the default); stopping the command in any way leaves no process behind."""

from __future__ import annotations

import os
import signal

import pytest

from test_rel_processes import _assert_all_gone, _stderr_lines, _tagged, _tagged_run, _wait_until
from test_track_cli import make_walk_video


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGKILL"])
def test_stopped_track_leaves_no_front_process(rel_ws, tmp_path, sig):
    """A video read at its own frame rate (``--realtime``, so that the run lasts) is stopped
    once its front-half process runs: Ctrl-C (SIGINT to the process group) exits 130, SIGTERM
    143 with one line each; after SIGKILL of the tracking process alone the worker notices and
    exits. Within 20 s no process of the command remains and no output is published."""
    video = tmp_path / "long.avi"
    make_walk_video(video, n_empty=150, n_person=40)
    args = ["track", video, "--library", rel_ws["lib"], "--config", rel_ws["cfg"], "--out", tmp_path / "out",
            "--realtime", "--quiet", "--no-overlay", "--no-viewer"]
    with _tagged_run(args, tmp_path) as (proc, tag, err):
        _wait_until(lambda: [p for p in _tagged(tag) if p != proc.pid], 60.0, "the front-half process")
        if sig == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        else:
            os.kill(proc.pid, getattr(signal, sig))
        proc.wait(timeout=30)
        _assert_all_gone(tag)
        if sig == "SIGINT":
            assert proc.returncode == 130
            assert _stderr_lines(err) == ["recogpose: interrupted"]
        elif sig == "SIGTERM":
            assert proc.returncode == 143
            assert _stderr_lines(err) == ["recogpose: terminated (SIGTERM)"]
        else:
            assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "out").exists()
