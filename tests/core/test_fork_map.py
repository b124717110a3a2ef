"""fork_map: in-memory work shared with forked helpers, the same results as in line; the
segmenter's refits shared that way give the same model bit for bit."""

from __future__ import annotations

import multiprocessing
import os
import signal

import numpy as np
import pytest

from recogpose_core import Frame, RecogposeError
from recogpose_core.parallel import fork_map


def test_results_in_order_and_computed_in_several_processes():
    big = np.arange(1000.0)  # seen by the helpers without being sent
    out = fork_map(lambda k: (k, os.getpid(), float(big[k::7].sum())), 7, workers=3)
    assert [k for k, _, _ in out] == list(range(7))
    assert [s for _, _, s in out] == [float(big[k::7].sum()) for k in range(7)]
    assert len({pid for _, pid, _ in out}) == 3 and os.getpid() in {pid for _, pid, _ in out}
    assert not multiprocessing.active_children()
    assert fork_map(lambda k: k, 1, workers=4) == [0]
    with pytest.raises(ValueError, match="workers"):
        fork_map(lambda k: k, 3, workers=0)


def test_an_error_in_a_helper_is_raised_and_no_helper_is_left():
    def fn(k):
        if k == 1:
            raise KeyError("helper failed")
        return k

    with pytest.raises(KeyError, match="helper failed"):
        fork_map(fn, 4, workers=2)
    assert not multiprocessing.active_children()


def test_a_helper_killed_is_one_error():
    def fn(k):
        if k % 2 == 1:
            os.kill(os.getpid(), signal.SIGKILL)
        return k

    with pytest.raises(RecogposeError, match="helper process died"):
        fork_map(fn, 4, workers=2)
    assert not multiprocessing.active_children()


def test_refits_shared_by_two_processes_give_the_same_model_and_masks():
    from recogpose_plugins.segmentation import HoweGraphCut

    h, w, n = 40, 72, 30
    rng = np.random.default_rng(5)
    bg = rng.integers(40, 200, (h, w, 3)).astype(np.float32)
    frames = []
    for i in range(n):
        img = bg + rng.normal(0, 3.0, bg.shape)
        img[10:30, 8 + i:24 + i] = (30, 30, 220)  # slow: lingers over its pixels
        frames.append(Frame(index=i, image=np.clip(img, 0, 255).astype(np.uint8)))
    images = [f.image for f in frames]
    one = HoweGraphCut(n_model_frames=n, refine_rounds=2, refine_margin=2, fit_workers=1).fit_video(images)
    two = HoweGraphCut(n_model_frames=n, refine_rounds=2, refine_margin=2, fit_workers=2).fit_video(images)
    first = HoweGraphCut(n_model_frames=n, fit_workers=2).fit_video(images)
    assert not np.array_equal(one.model.mean, first.model.mean)  # the refits changed the model
    for a, b in ((one.model.mean, two.model.mean), (one.model.sigma, two.model.sigma),
                 (one.model.hue_offset, two.model.hue_offset)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        HoweGraphCut(fit_workers=0)


def test_refit_statistics_in_threads_are_the_same_bits():
    from recogpose_plugins.segmentation._background import trimmed_stats_masked

    rng = np.random.default_rng(3)
    values = rng.integers(0, 256, (40, 30, 50)).astype(np.uint8)
    exclude = rng.random(values.shape) < 0.4
    one = trimmed_stats_masked(values, exclude, block=128)
    two = trimmed_stats_masked(values, exclude, block=128, threads=2)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)


def test_a_hung_helper_is_replaced_by_the_caller_with_the_same_results():
    import threading

    parent = os.getpid()

    def fn(k):
        if os.getpid() != parent:  # in the helper: hang without using CPU, like a lock held at the fork
            threading.Event().wait()
        return k * k

    with pytest.warns(RuntimeWarning, match="used no CPU"):
        out = fork_map(fn, 5, workers=2, stall_seconds=0.5)
    assert out == [k * k for k in range(5)]
    assert not multiprocessing.active_children()
    with pytest.raises(ValueError, match="stall_seconds"):
        fork_map(fn, 3, workers=2, stall_seconds=0)
