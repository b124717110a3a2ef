"""The target rule's thin gaps (max_split_gap): a band lost across the body is no occluder."""

from __future__ import annotations

import numpy as np

from recogpose_core import Mask
from recogpose_core._target import TargetSelector, link_people

from test_target import FPS, PARAMS, W, _clip

N, BAND = 30, set(range(12, 16))
ON = PARAMS.model_copy(update={"min_height_px": 10, "max_split_gap": 0.1})
OFF = ON.model_copy(update={"max_split_gap": 0.0})


def _walker(i):
    return (20 + 4 * i, 20, 18, 90)  # rows 20-109: a band at rows 80-86 leaves parts of 60 and 24 rows


def _statuses(clip, params):
    out = list(TargetSelector(params, fps=FPS).select(iter(clip)))
    return [tf.status for _, _, tf in out], out


def _banded(rows):
    return _clip([(60, _walker)], N, cut=lambda i: rows if i in BAND else None)


def test_a_two_pixel_gap_stays_ok():
    clip = _banded(slice(80, 82))
    for params in (OFF, ON):
        status, _ = _statuses(clip, params)
        assert status[10:] == ["ok"] * (N - 10), status


def test_a_thin_band_is_bridged_and_a_wide_one_stays_partial():
    thin = _banded(slice(80, 86))  # 6 rows: 0.07 of the body's height
    status, out = _statuses(thin, OFF)
    assert all(status[i] == "partial" and "split" in out[i][2].reason for i in BAND)  # the rule off
    status, out = _statuses(thin, ON)
    assert status[10:] == ["ok"] * (N - 10), status
    for i in BAND:  # the band filled in the target's mask, nothing outside the body added
        x0, y0, w, h = _walker(i)
        mask = out[i][1].mask
        assert mask[y0:y0 + h, x0:x0 + w].all() and mask.sum() == w * h
        assert out[i][2].blob.bridged
    wide = _banded(slice(80, 92))  # 12 rows: 0.13 of the body's height, more than max_split_gap
    status, out = _statuses(wide, ON)
    assert all(status[i] == "partial" and "split" in out[i][2].reason for i in BAND)


def test_a_vertical_occluder_bar_stays_partial():
    clip = _clip([(60, _walker)], N)
    cut = np.ones(W, bool)
    cut[100:108] = False  # a post in front: cuts the body side by side
    clip = [(f, Mask(index=m.index, mask=m.mask & cut[None, :])) for f, m in clip]
    status, out = _statuses(clip, ON.model_copy(update={"max_split_gap": 0.3}))
    split = [i for i in range(N) if 20 + 4 * i + 3 < 100 and 20 + 4 * i + 18 - 3 > 108]
    assert split and all(status[i] == "partial" and "split" in out[i][2].reason for i in split)


def test_a_bridged_blob_away_from_the_extrapolated_box_stays_partial():
    """The parts of a split that a closing joins, but 30 px beside where the target's box was
    going for the band's frames: not taken for the target's body."""
    def jumping(i):
        x0, y0, w, h = _walker(i)
        return (x0 + (30 if i in BAND else 0), y0, w, h)
    clip = _clip([(60, jumping)], N, cut=lambda i: slice(80, 86) if i in BAND else None)
    status, out = _statuses(clip, ON)
    assert all(status[i] == "ok" for i in range(10, N) if i not in BAND)
    assert all(status[i] == "partial" and "split" in out[i][2].reason for i in BAND), status
    status, _ = _statuses(_clip([(60, jumping)], N), ON)  # the same jump found whole: ok
    assert status[10:] == ["ok"] * (N - 10), status


def test_link_people_bridges_the_same_gaps():
    people = link_people(iter(_banded(slice(80, 86))), fps=FPS, params=ON)
    assert len(people.persons) == 1
    frames = people.frames[people.persons[0]]
    assert all(frames[i].ok for i in range(N))
