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


def _slow_every(stages, k: int, period: int, pause: float):
    """The pipeline's segmenter with a pause before the masks of frames ``k, k + period, ...``
    (its calls count the frames: the fit's model frames are masked in order)."""
    seg = stages.segmenter
    mask_image, calls = seg.mask_image, [0]

    def slow(*a, **kw):
        if calls[0] % period == k:
            time.sleep(pause)
        calls[0] += 1
        return mask_image(*a, **kw)

    seg.mask_image = slow
    return stages


def test_track_frames_gives_the_same_bits_in_a_process_a_thread_and_in_line(tmp_path, monkeypatch):
    """A tiny walk tracked with the front half in a forked process, a thread and in line:
    masks, pools, raw and smoothed tracks and reports identical; a bad value is refused.
    ``retrieval="balance"`` is also run with both of its paths forced: the front process pauses
    before every third mask (the tracking process then waits, and retrieves that frame), and the
    tracking process pauses on the same frames' masks (the front then retrieves the next frame
    itself, with the pool it waits for from the tracking process); there the contention guard is
    lifted, so that the hand-over happens on a busy test machine too."""
    from recogpose_core.io import read_video
    from recogpose_core.library import PoseLibrary
    from recogpose_core.parallel import RunQueueShare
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
                "process/balance": dict(front="process", retrieval="balance"),
                "process/balance, both sides": dict(front="process", retrieval="balance")}
    for name, kw in settings.items():
        masks = []
        stages = build_pipeline(cfg, catalog)
        pause = 0.0
        if name == "process/balance, both sides":
            stages, pause = _slow_every(stages, 1, 3, 0.3), 0.3
            monkeypatch.setattr(RunQueueShare, "sample", lambda self, reading=None: 0.0)  # idle cores

        def on_mask(f, m):
            masks.append((f.index, f.image.sum(), m.mask.copy()))
            if pause and f.index % 3 == 1:
                time.sleep(pause)

        res = track_frames(read_video(video), stages, lib, fps=15.0, **kw, on_mask=on_mask)
        runs[name] = (res, masks)
        assert not multiprocessing.active_children()
    ref, ref_masks = runs["off"]
    assert ref.track.valid.sum() > 10
    n_person = sum(p is not None for p in ref.pools)
    assert ref.retrieved == (0, n_person)
    assert runs["process/front"][0].retrieved == (n_person, 0)
    assert runs["process/main"][0].retrieved == (0, n_person)
    assert sum(runs["process/balance"][0].retrieved) == n_person
    both = runs["process/balance, both sides"][0]
    assert sum(both.retrieved) == n_person and min(both.retrieved) > 0, both.retrieved
    assert both.timings["front_wait_pool"] > 0  # the front waited for pools the tracking process made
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


def test_balance_hands_back_the_pool_asked_for_skipping_earlier_ones():
    """The pool queue of ``retrieval="balance"``: ``pool_of`` skips the pools of earlier frames,
    gives None for an empty pool, and refuses a queue that has passed the frame asked for."""
    from recogpose_core._pipeline import _Balance
    from recogpose_core._types import CandidatePool

    def pool(i, k):
        return CandidatePool(index=i, entries=np.arange(k, dtype=np.int64), mirrored=np.zeros(k, bool),
                             registration=np.ones((k, 3)), q_frame=np.arange(k, dtype=np.float64))

    b = _Balance()
    try:
        for i, k in ((3, 2), (5, 4), (6, 0), (9, 1)):
            b.send(i, pool(i, k))
        got = b.pool_of(5)
        assert got.index == 5 and len(got) == 4
        np.testing.assert_array_equal(got.entries, np.arange(4))
        assert b.pool_of(6) is None  # empty: a global search next
        with pytest.raises(RuntimeError, match="pool of frame 7"):
            b.pool_of(7)
    finally:
        b.close()


def test_run_queue_share_is_the_waited_share_of_the_window():
    """``RunQueueShare``: wait / (run + wait) between the oldest kept reading and the newest;
    None before two readings and for an interval with neither; a real reading is in [0, 1]."""
    from recogpose_core.parallel import RunQueueShare, thread_schedstat

    r = RunQueueShare(window=3)
    assert r.sample((100, 50)) is None
    assert r.sample((100, 50)) is None  # neither ran nor waited
    assert r.sample((400, 150)) == pytest.approx(100 / 400)
    assert r.sample((700, 150)) == pytest.approx(100 / 700)  # (100, 50) has left the window
    assert r.sample((700, 450)) == pytest.approx(300 / 600)
    with pytest.raises(ValueError, match="window"):
        RunQueueShare(window=1)
    if thread_schedstat() is not None:  # Linux with schedstats
        live = RunQueueShare(window=2)
        live.sample()
        sum(range(200_000))
        share = live.sample()
        assert share is None or 0.0 <= share <= 1.0


def test_balance_keeps_frames_in_the_front_while_the_cores_are_contended(monkeypatch):
    """The contention guard of ``retrieval="balance"``: a frame goes to the waiting tracking
    process only while both processes' run-queue shares are at most ``CONTENDED_SHARE`` and
    known; otherwise it is kept and counted in ``guarded``."""
    from recogpose_core._pipeline import _Balance

    b = _Balance()
    try:
        shares = iter([0.05, 0.05, 0.5, 0.05, None])
        monkeypatch.setattr(b._front_share, "sample", lambda: next(shares))
        b.waiting.value, b.read_all.value = 1, 1  # the tracking process waits; the video is read
        b.tracking_share.value = 0.1
        assert b.hand_over()  # both low
        b.tracking_share.value = 0.3
        assert not b.hand_over()  # the tracking process's cores are contended
        b.tracking_share.value = 0.1
        assert not b.hand_over()  # the front's are
        b.waiting.value = 0
        assert not b.hand_over()  # not waiting: no hand-over, and no guard either
        b.waiting.value = 1
        assert not b.hand_over()  # the front's share unknown
        assert b.guarded == 3
        b.tracking_share.value = -1.0  # unknown
        monkeypatch.setattr(b._front_share, "sample", lambda: 0.0)
        assert not b.hand_over() and b.guarded == 4
    finally:
        b.close()


def test_get_or_flag_raises_the_flag_only_while_it_waits():
    """``run_ahead_process(waiting=)``'s get: the flag is 1 while the consumer waits for an item
    and 0 once it has it."""
    import threading

    from recogpose_core._pipeline import _get_or_flag

    ctx = multiprocessing.get_context("fork")
    q, flag = ctx.Queue(), ctx.RawValue("b", 0)
    seen = []
    try:
        def feed():
            while not flag.value:  # the consumer is waiting
                time.sleep(0.001)
            seen.append(flag.value)
            q.put("late")

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        assert _get_or_flag(q, flag, timeout=30.0) == "late"
        th.join()
        assert seen == [1] and flag.value == 0
        q.put("ready")
        assert _get_or_flag(q, flag, timeout=30.0) == "ready" and flag.value == 0
    finally:
        q.close()
        q.cancel_join_thread()
