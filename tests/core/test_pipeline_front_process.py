"""The front half in a forked process (run_ahead_process, track_frames(front=...)): the same
results as in line, in order, errors where they belong, and no process left behind."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time

import numpy as np
import pytest

from recogpose_core import RecogposeError
from recogpose_core._pipeline import run_ahead_process


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _pids(src):
    for x in src:
        yield x, os.getpid()


def test_items_come_in_order_from_a_child_process_and_finish_reports_back():
    state = {"n": 0}
    into: dict = {}

    def make(src):
        for x in src:
            state["n"] += 1  # the child's copy
            yield x * 2, os.getpid()

    out = list(run_ahead_process(make, range(40), finish=lambda: {"n": state["n"]}, into=into))
    assert [x for x, _ in out] == [2 * i for i in range(40)]
    assert {pid for _, pid in out} != {os.getpid()} and len({pid for _, pid in out}) == 1
    assert into["n"] == 40 and state["n"] == 0  # counted in the child, reported back
    assert set(into) == {"n", "wait_front", "front_wait_input", "front_wait_output"}  # and the waits (wall s)
    assert all(into[k] >= 0 for k in ("wait_front", "front_wait_input", "front_wait_output"))
    assert not multiprocessing.active_children()


def test_an_error_in_the_worker_comes_after_the_items_before_it():
    def make(src):
        for x in src:
            if x == 3:
                raise KeyError("boom")
            yield x

    got = []
    with pytest.raises(KeyError, match="boom"):
        for x in run_ahead_process(make, range(10)):
            got.append(x)
    assert got == [0, 1, 2]
    assert not multiprocessing.active_children()


def test_an_error_of_the_source_read_here_is_raised_in_order():
    def source():
        yield 1
        yield 2
        raise ValueError("bad frame")

    got = []
    with pytest.raises(ValueError, match="bad frame"):
        for x, _ in run_ahead_process(_pids, source()):
            got.append(x)
    assert got == [1, 2]


def test_an_unpicklable_error_still_arrives_as_one_message():
    class Odd(Exception):
        def __init__(self, a, b):
            super().__init__(f"{a}/{b}")

    def make(src):
        for x in src:
            raise Odd(1, 2)
            yield x

    with pytest.raises(Exception, match="1/2"):
        list(run_ahead_process(make, range(3)))


@pytest.mark.parametrize("how", ["close", "error", "interrupt"])
def test_the_worker_is_stopped_when_the_consumer_stops(how):
    def make(src):
        for x in src:
            yield x, os.getpid()

    gen = run_ahead_process(make, iter(range(10**9)), depth=1)
    first, pid = next(gen)
    assert first == 0 and _alive(pid)
    if how == "close":
        gen.close()
    else:
        exc = KeyboardInterrupt if how == "interrupt" else RuntimeError
        with pytest.raises(exc):
            try:
                next(gen)
                raise exc()
            finally:
                gen.close()  # what leaving a for loop over it does
    for _ in range(50):
        if not _alive(pid):
            break
        time.sleep(0.1)
    assert not _alive(pid)
    assert not multiprocessing.active_children()


def test_items_closed_before_their_first_item_stop_the_worker():
    """A stop between the fork and the first item read (Ctrl-C while the consumer prepares)
    stops the worker too: a generator never started would skip its cleanup, and the exiting
    interpreter would then wait forever for a worker blocked on its full queue."""
    def make(src):
        for x in src:
            yield x

    before = {p.pid for p in multiprocessing.active_children()}
    items = run_ahead_process(make, iter(range(10**9)), depth=1)
    (worker,) = [p for p in multiprocessing.active_children() if p.pid not in before]
    items.close()
    assert not _alive(worker.pid)
    assert not multiprocessing.active_children()
    items.close()  # once is enough; again does nothing


def test_a_killed_worker_is_one_error_not_a_hang():
    def make(src):
        for x in src:
            yield x, os.getpid()

    gen = run_ahead_process(make, iter(range(10**9)), depth=1)
    _, pid = next(gen)
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(RecogposeError, match="front-half process died"):
        for _ in gen:
            pass


def test_depth_is_checked():
    with pytest.raises(ValueError, match="depth"):
        run_ahead_process(_pids, range(3), depth=0)


def test_track_frames_gives_the_same_bits_in_a_process_a_thread_and_in_line(tmp_path):
    """A tiny walk tracked with the front half in a forked process, a thread and in line:
    masks, pools, raw and smoothed tracks and reports identical; a bad value is refused."""
    from recogpose_core.io import read_video
    from recogpose_core.library import PoseLibrary
    from recogpose_core.pipeline import track_frames
    from recogpose_registry import load_catalog
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import load_config_file, resolve_config

    from test_track_cli import make_walk_video, run_cli, write_tiny_config

    cfg_path = write_tiny_config(tmp_path / "tiny.toml")
    assert run_cli("library", "build", "--config", cfg_path, "--out", tmp_path / "lib", "--quiet").returncode == 0
    video = tmp_path / "walk.avi"
    make_walk_video(video)
    catalog = load_catalog()
    cfg = resolve_config(load_config_file(cfg_path), catalog)
    lib = PoseLibrary.open(tmp_path / "lib")
    runs = {}
    settings = {"off": dict(front="off"), "thread": dict(front="thread"), "process": dict(front="process"),
                "process/front": dict(front="process", retrieval="front"),
                "process/main": dict(front="process", retrieval="main"),
                "process/balance": dict(front="process", retrieval="balance")}
    for name, kw in settings.items():
        masks = []
        res = track_frames(read_video(video), build_pipeline(cfg, catalog), lib, fps=15.0, **kw,
                           on_mask=lambda f, m: masks.append((f.index, f.image.sum(), m.mask.copy())))
        runs[name] = (res, masks)
        assert not multiprocessing.active_children()
    ref, ref_masks = runs["off"]
    assert ref.track.valid.sum() > 10
    n_person = sum(p is not None for p in ref.pools)
    assert ref.retrieved == (0, n_person)
    assert runs["process/front"][0].retrieved == (n_person, 0)
    assert runs["process/main"][0].retrieved == (0, n_person)
    assert sum(runs["process/balance"][0].retrieved) == n_person
    for front in settings:
        if front == "off":
            continue
        res, masks = runs[front]
        np.testing.assert_array_equal(res.raw_track.joints_3d, ref.raw_track.joints_3d)
        np.testing.assert_array_equal(res.raw_track.joints_2d, ref.raw_track.joints_2d)
        np.testing.assert_array_equal(res.track.joints_3d, ref.track.joints_3d)
        assert [r for r in res.reports] == [r for r in ref.reports]
        assert len(res.pools) == len(ref.pools)
        for a, b in zip(res.pools, ref.pools):
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a.entries, b.entries)
                np.testing.assert_array_equal(a.q_frame, b.q_frame)
        assert len(masks) == len(ref_masks)
        for (i, s, m), (i0, s0, m0) in zip(masks, ref_masks):
            assert i == i0 and s == s0
            np.testing.assert_array_equal(m, m0)
        assert res.timings["segment"] > 0 and res.timings["flow"] > 0  # measured in the worker, reported back
    with pytest.raises(ValueError, match="front must be one of"):
        track_frames(read_video(video), build_pipeline(cfg, catalog), lib, fps=15.0, front="processes")
    with pytest.raises(ValueError, match="retrieval must be one of"):
        track_frames(read_video(video), build_pipeline(cfg, catalog), lib, fps=15.0, retrieval="both")
