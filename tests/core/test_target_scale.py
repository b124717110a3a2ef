"""The target selector at a working size, and a followed person whose mask loses part of the
body (recogpose_core._target.TargetSelector), on small synthetic clips made in the test by
test_target.py's clip maker (filled rectangles as bodies)."""

from __future__ import annotations

import numpy as np

from recogpose_core import Mask
from recogpose_core._target import TargetParams, TargetSelector
from recogpose_core.io import WorkingScale

from test_target import _clip

FPS = 10.0


def _walker_60px_at(k: float):
    """A person 60 px tall and 16 px wide in the video, walking right 12 px a frame, drawn at
    ``k`` times the video's size (the working size): (x0, y0, w, h) in working pixels."""
    return lambda i: (k * (40 + 12 * i), k * 200, k * 16, k * 60)


def test_a_person_60_px_tall_is_tracked_at_any_working_size():
    """The default params (blobs under 30 px are not people) count the video's pixels: a person
    60 px tall in a 640x480 video is followed whether the masks come at the video's size or at a
    quarter of it (15 px tall there), and the masks of one size give the same frames ok as the other."""
    params = TargetParams(min_presence_s=0.5, lookahead_s=1.0)
    n = 30
    full = _clip([(200, _walker_60px_at(1.0))], n, shape=(480, 640))
    small = _clip([(200, _walker_60px_at(0.25))], n, shape=(120, 160))
    sel_full = TargetSelector(params, fps=FPS)
    sel_full.use_scale(WorkingScale((480, 640), (480, 640)))
    ok_full = [tf.index for _, _, tf in sel_full.select(iter(full)) if tf.ok]
    sel = TargetSelector(params, fps=FPS)
    sel.use_scale(WorkingScale((480, 640), (120, 160)))
    ok_small = [tf.index for _, _, tf in sel.select(iter(small)) if tf.ok]
    assert len(ok_full) >= n - 2, ok_full
    assert ok_small == ok_full
    # the selector is told nothing of the scale: 15 px is below 30 working pixels, nobody is found
    blind = TargetSelector(params, fps=FPS)
    assert not any(tf.ok for _, _, tf in blind.select(iter(small)))
    # a speck (under 30 px in the video) is still no person at the working size
    speck = _clip([(200, lambda i: (0.25 * (40 + 12 * i), 50, 0.25 * 10, 0.25 * 24))], n, shape=(120, 160))
    sel = TargetSelector(params, fps=FPS)
    sel.use_scale(WorkingScale((480, 640), (120, 160)))
    assert not any(tf.ok for _, _, tf in sel.select(iter(speck)))


def _shrinking(n, height):
    """A walker 60 px tall whose mask is ``height(i)`` px tall from the top (legs lost below)."""
    return _clip([(60, lambda i: (10 + 3 * i, 20, 16, height(i)))], n, shape=(120, 240))


PARAMS = TargetParams(min_height_px=10, min_area_px=40, min_presence_s=0.5, lookahead_s=1.0, max_gap_s=1.0)


def test_legs_lost_from_the_mask_make_the_frame_partial_not_a_pose():
    """Frames 15-18 lose the legs (the blob is 40 px against 60): partial, with a reason; the
    frames around them stay ok. With min_height_fraction 0 the rule is off."""
    clip = _shrinking(30, lambda i: 40 if 15 <= i <= 18 else 60)
    out = [tf for _, _, tf in TargetSelector(PARAMS, fps=FPS).select(iter(clip))]
    st = [tf.status for tf in out]
    assert all(s == "partial" for s in st[15:19]), st
    assert "missing from the mask" in out[15].reason and out[15].blob is None
    assert all(s == "ok" for s in st[6:15] + st[19:]), st
    off = [tf for _, _, tf in TargetSelector(PARAMS.model_copy(update={"min_height_fraction": 0.0}),
                                             fps=FPS).select(iter(clip))]
    assert all(tf.ok for tf in off[6:]), [tf.status for tf in off]


def test_a_slow_or_a_lasting_change_of_height_is_the_person():
    """Crouching from 60 to 36 px over 3 s never trips the rule (the median height follows), and
    a sudden drop that lasts beyond shrink_s (1 s) is taken as the new height after it."""
    slow = _shrinking(40, lambda i: int(round(60 - 24 * min(1.0, max(0.0, (i - 8) / 30)))))
    out = [tf for _, _, tf in TargetSelector(PARAMS, fps=FPS).select(iter(slow))]
    assert all(tf.ok for tf in out[6:]), [tf.status for tf in out]
    sudden = _shrinking(40, lambda i: 40 if i >= 15 else 60)
    st = [tf.status for _, _, tf in TargetSelector(PARAMS, fps=FPS).select(iter(sudden))]
    assert all(s == "partial" for s in st[15:25]), st
    assert all(s == "ok" for s in st[27:]), st


def test_all_people_applies_the_same_rule():
    """link_people (--all-people) marks the same frames partial as the followed target's selector."""
    from recogpose_core._target import link_people

    clip = _shrinking(30, lambda i: 40 if 15 <= i <= 18 else 60)
    people = link_people(iter(clip), fps=FPS, params=PARAMS)
    assert len(people.persons) == 1
    st = [tf.status for tf in people.frames[people.persons[0]]]
    assert all(s == "partial" for s in st[15:19]) and all(s == "ok" for s in st[19:]), st
    off = link_people(iter(clip), fps=FPS, params=PARAMS.model_copy(update={"min_height_fraction": 0.0}))
    assert all(tf.ok for tf in off.frames[off.persons[0]][15:19])


def test_arms_coming_down_are_no_lost_legs():
    """Jumping jacks: the arms overhead make the blob 75 px tall, lowered 60 px, the feet where
    they were. Shorter from above (the top drops): every frame stays ok."""
    clip = _clip([(60, lambda i: (10 + 3 * i, 20 if (i // 3) % 2 else 5, 16, 60 if (i // 3) % 2 else 75))], 30,
                 shape=(120, 240))
    out = [tf for _, _, tf in TargetSelector(PARAMS, fps=FPS).select(iter(clip))]
    assert all(tf.ok for tf in out[6:]), [tf.status for tf in out]
