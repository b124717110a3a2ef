"""--all-people (recogpose_core._target.link_people): one person per real person, on small
synthetic mask sequences made in the test (filled rectangles as bodies, by test_target.py's clip maker)."""

from __future__ import annotations

import numpy as np
import pytest

from recogpose_core._target import TargetParams, link_people

from test_target import _clip as _target_clip

H, W, FPS = 150, 320, 10.0
PARAMS = TargetParams(min_height_px=15, min_area_px=40, min_presence_s=0.5, max_gap_s=1.0, min_whole_s=0.5)


def _clip(people, n, *, cut=None):
    """The clip maker of test_target.py at this file's frame size."""
    return _target_clip(people, n, shape=(H, W), cut=cut)


def _walkers_and_junk(n=40):
    a = lambda i: (20 + 3 * i, 70, 16, 60)           # walks right
    b = lambda i: (200 - 3 * i, 62, 18, 70)          # walks left, crossing a
    rng = np.random.default_rng(3)
    on = rng.random(n) < 0.4                         # a flickering patch: there in about 40 % of the frames
    flicker = lambda i: (270, 10, 14, 30) if on[i] else None
    streak = lambda i: (240 + (i % 3), 100, 70, 8)   # a flare streak: always there, wide and flat
    return _clip([(40, a), (220, b), (250, flicker), (180, streak)], n), (a, b)


def test_two_people_and_a_flickering_patch_give_two_tracks():
    clip, (a, b) = _walkers_and_junk()
    people = link_people(iter(clip), fps=FPS, params=PARAMS.model_copy(update={"min_height_px": 5}))
    assert len(people.persons) == 2, (people.persons, people.rejected)
    reasons = set(people.rejected.values())
    assert "comes and goes" in reasons and "not person-shaped" in reasons, people.rejected
    # each track follows one walker: every ok frame's mask is that walker's box
    followed = set()
    for pid in people.persons:
        mine = set()
        for tf in people.frames[pid]:
            if tf.ok:
                x0, y0, x1, y1 = tf.blob.bbox
                mine |= {k for k, box in enumerate((a, b)) if box(tf.index) == (x0, y0, x1 - x0, y1 - y0)}
                assert len(mine) == 1, (pid, tf.index, tf.blob.bbox)
        assert sum(tf.ok for tf in people.frames[pid]) >= 20
        followed |= mine
    assert followed == {0, 1}


def test_without_the_rules_the_junk_counts_as_people():
    """The same clip with the person rules off: the patch and the streak become people."""
    clip, _ = _walkers_and_junk()
    off = PARAMS.model_copy(update={"min_height_px": 5, "min_seen_fraction": 0.0, "min_aspect": 0.0})
    assert len(link_people(iter(clip), fps=FPS, params=off).persons) > 2


def _split_walker(n, split):
    body = lambda i: (20 + 4 * i, 30, 16, 70)
    # frames in `split`: a band across the waist is missing, the body comes in two parts
    return _clip([(60, body)], n, cut=lambda i: slice(62, 72) if i in split else None)


def test_a_person_briefly_split_is_one_track():
    """A band across the waist missing for 0.7 s (shorter than max_gap_s): the two halves are
    fragments of the person, who is found whole again after."""
    n, split = 40, set(range(12, 19))
    people = link_people(iter(_split_walker(n, split)), fps=FPS, params=PARAMS)
    assert len(people.persons) == 1, (people.persons, people.rejected)
    frames = people.frames[people.persons[0]]
    assert all(frames[i].ok for i in range(n) if i not in split)
    assert not any(frames[i].ok for i in split)  # never half a body
    assert sorted(people.rejected.values()) == ["fragment of 1", "fragment of 1"], people.rejected
    # with the fragment rule loosened (the halves stacked one above the other still count)
    # a half is a person of its own
    loose = PARAMS.model_copy(update={"fragment_fraction": 1.0, "fragment_height_ratio": 0.01})
    loose_people = link_people(iter(_split_walker(n, split)), fps=FPS, params=loose)
    assert len(loose_people.persons) >= 2


def test_a_person_lost_for_a_moment_is_stitched():
    """Gone for 0.4 s and back 1.5 heights on (a jump, too far for the linker): one person."""
    n = 40
    body = lambda i: None if 18 <= i < 22 else (20 + 3 * i + (90 if i >= 22 else 0), 40, 16, 60)
    people = link_people(iter(_clip([(60, body)], n)), fps=FPS, params=PARAMS)
    assert len(people.persons) == 1 and list(people.rejected.values()) == ["stitched into 1"]
    ok = [tf.index for tf in people.frames[1] if tf.ok]
    assert ok == [i for i in range(n) if not 18 <= i < 22]
    far = PARAMS.model_copy(update={"stitch_distance": 0.2})
    assert len(link_people(iter(_clip([(60, body)], n)), fps=FPS, params=far).persons) == 2


def test_person_rule_params_are_validated():
    with pytest.raises(ValueError):
        TargetParams(min_seen_fraction=1.5)
    with pytest.raises(ValueError):
        TargetParams(fragment_height_ratio=0.0)
    with pytest.raises(ValueError):
        TargetParams(min_whole_s=-1)
