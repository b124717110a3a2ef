"""Forks are started with OpenCV's thread pool stopped, and both sides get their thread count back;
the stop signals are held back for the fork and handled once it is over, in the parent, and let
through in the child once its own handlers are set."""

import os
import signal
import threading

import cv2
import numpy as np
import pytest

from recogpose_core.parallel import can_fork, fork_map, fork_safe

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs fork")


@pytest.fixture
def cv2_threads():
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    yield 2
    cv2.setNumThreads(before)


def test_fork_safe_stops_the_pool_and_restores_it(cv2_threads):
    with fork_safe():
        assert cv2.getNumThreads() <= 1
    assert cv2.getNumThreads() == cv2_threads


def test_fork_map_children_compute_with_the_parents_thread_count(cv2_threads):
    img = (np.arange(64 * 80) % 7 == 0).astype(np.uint8).reshape(64, 80)
    k = np.ones((5, 5), np.uint8)

    def call(i):
        cv2.dilate(img, k)  # a parallel OpenCV call right after the fork
        return cv2.getNumThreads(), cv2.dilate(img, k, iterations=i + 1)

    for _ in range(3):  # forks right after parallel calls of the parent
        cv2.dilate(img, k)
        out = fork_map(call, 4, workers=2)
        assert [n for n, _ in out] == [cv2_threads] * 4
        for i, (_, d) in enumerate(out):
            np.testing.assert_array_equal(d, cv2.dilate(img, k, iterations=i + 1))
    assert cv2.getNumThreads() == cv2_threads


class _Stopped(Exception):
    pass


def _raise_stopped(signum, frame):
    raise _Stopped(signum)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_stop_signal_during_the_fork_is_handled_after_it(sig):
    """The handler runs on leaving the block (not inside the interpreter's at-fork callbacks,
    which would swallow its exception), and the block's body runs to its end."""
    signum = getattr(signal, sig)
    previous = signal.signal(signum, _raise_stopped)
    reached = []
    try:
        with pytest.raises(_Stopped):
            with fork_safe():
                # to this thread: one sent to the process may be taken by another thread of the
                # test process (an idle pool's, left by an earlier test) and handled whenever that
                # thread next runs, maybe after the block
                signal.pthread_kill(threading.get_ident(), signum)
                for _ in range(1000):  # bytecodes where a handler would run
                    pass
                reached.append(True)
        assert reached == [True]
        assert signum not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
        assert signal.getsignal(signum) is _raise_stopped
    finally:
        signal.signal(signum, previous)


def test_helpers_take_the_stop_signals_once_set_up():
    blocked = fork_map(lambda k: sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, [])), 2, workers=2)
    stops = {int(signal.SIGINT), int(signal.SIGTERM), int(signal.SIGHUP)}
    assert not stops & set(blocked[1])  # the helper's (index 1); index 0 ran here
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
