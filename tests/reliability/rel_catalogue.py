"""Helpers of the hostile-input catalogue (docs/reliability.md); the fixtures are in conftest.py.

Every case runs the real CLI on tiny inputs made here, and checks three things: the exit
code, one ``recogpose: error: ...`` line without a traceback, and that no input or unrelated
file changed (:func:`tree_state`). Cases that need process-wide state (signals, kills, a full
disk) run the installed console script as a separate process (:func:`run_cli`); the others
call :func:`recogpose_registry.cli.main` in this process (:func:`run_main`), which is fast.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

# the shared CLI helpers live in tests/ (test_track_cli.py, test_cli_errors.py)
_TESTS = str(Path(__file__).resolve().parents[1])
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

from test_cli_errors import assert_one_error_line, run_main  # noqa: E402
from test_track_cli import make_walk_video, run_cli  # noqa: E402

from recogpose_registry.cli import main  # noqa: E402

__all__ = ["SMALL_CONFIG", "assert_one_error_line", "main", "make_walk_video", "run_cli", "run_main", "tree_state"]

SMALL_CONFIG = """\
extends = "demo"

[library]
clips = ["bundled:walk_01"]
d_l = 10.0
n_views = 4
"""
"""The catalogue's small library: one bundled walk, d_l = 10, 4 views."""


def tree_state(root) -> dict[str, tuple[int, str]]:
    """``{relative path: (mode, sha256)}`` of every file under ``root`` (``{}`` if absent).

    Compare before and after a case to show that nothing outside its own output changed.
    """
    root = Path(root)
    state: dict[str, tuple[int, str]] = {}
    if not root.exists():
        return state
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            if p.is_symlink() or not p.is_file():
                state[str(p.relative_to(root))] = (0, "special")
                continue
            state[str(p.relative_to(root))] = (p.stat().st_mode & 0o7777, hashlib.sha256(p.read_bytes()).hexdigest())
    return state


