"""FrameSlots: frames handed to a forked process through shared slots arrive as the same bytes, in
order, with a bounded queue; and track_frames' front process uses them (same results)."""

from __future__ import annotations

import multiprocessing
import time

import numpy as np
import pytest

from recogpose_core import Frame
from recogpose_core._pipeline import _frame_transfer, run_ahead_process
from recogpose_core.parallel import FrameSlots


def _frames(n, shape=(6, 5, 3)):
    rng = np.random.default_rng(3)
    return [Frame(index=i, image=rng.integers(0, 256, size=shape, dtype=np.uint8), time=i / 10) for i in range(n)]


def test_frames_cross_to_a_forked_worker_bit_for_bit_in_order_through_reused_slots():
    frames = _frames(40)
    slots = FrameSlots(frames[0].image.shape, np.uint8, depth=2)
    send, receive = _frame_transfer(slots)
    seen = []

    def make(src):
        for fr, tag in src:
            yield fr.index, fr.time, fr.image.tobytes(), tag

    # the consumer is slow at first: the reader fills the queue and reuses every slot many times
    for k, (i, t, data, tag) in enumerate(run_ahead_process(make, ((f, f.index * 7) for f in frames), depth=2,
                                                             send=send, receive=receive)):
        if k == 0:
            time.sleep(0.3)  # not a timing test: lets the reader run ahead to the queue's bound
        seen.append(i)
        assert t == frames[i].time and tag == 7 * i
        assert data == frames[i].image.tobytes()
    assert seen == list(range(40))
    assert slots.n == 4  # depth + 2 slots for 40 frames
    assert not multiprocessing.active_children()


def test_a_frame_of_another_size_travels_pickled_and_bad_slots_are_refused():
    slots = FrameSlots((4, 4, 3), np.uint8, depth=1)
    send, receive = _frame_transfer(slots)
    odd = _frames(1, shape=(3, 4, 3))[0]
    item = (odd, None, 0.5)
    assert send(0, item) is item and receive(item) is item
    good = _frames(1, shape=(4, 4, 3))[0]
    sent = send(5, (good, "s", 1.0))
    assert sent[0] == "slot" and not any(isinstance(x, np.ndarray) for x in sent)
    back = receive(sent)
    np.testing.assert_array_equal(back[0].image, good.image)
    assert back[0].index == good.index and back[1:] == ("s", 1.0)
    with pytest.raises(ValueError, match="FrameSlots holds"):
        slots.put(0, np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="depth"):
        FrameSlots((2, 2), np.uint8, depth=0)


def test_a_stage_prepares_in_a_background_thread_and_its_error_is_left_for_the_stage():
    import threading

    from recogpose_core._pipeline import _prepare_in_background

    done = threading.Event()

    class Ready:
        def prepare(self):
            assert threading.current_thread().name == "recogpose-prepare"
            done.set()

    class Broken:
        def prepare(self):
            raise ImportError("no such module")

    _prepare_in_background(Ready())
    assert done.wait(30)
    _prepare_in_background(Broken())  # no error here (the stage's own call meets it)
    _prepare_in_background(object())  # no prepare: nothing to do
    from recogpose_plugins.smoothing import LowPassSmoother

    LowPassSmoother().prepare()
    import sys

    assert "scipy.signal" in sys.modules
