"""Target selection (recogpose_core._target) on small synthetic mask sequences made here.

Each "person" is a filled rectangle (a body) moving over frames, drawn into a BGR frame
with its own grey level (the linker's appearance) and into the mask the segmenter would give.
"""

from __future__ import annotations

import numpy as np
import pytest

from recogpose_core import Frame, InputError, Mask
from recogpose_core._target import (
    TargetChoice,
    TargetParams,
    TargetSelector,
    find_blobs,
    link_people,
    parse_target_box,
    parse_target_point,
)

H, W, FPS = 120, 200, 10.0
PARAMS = TargetParams(min_height_px=20, min_area_px=60, min_presence_s=0.5, lookahead_s=3.0, max_gap_s=1.0)


def _clip(people, n, *, shape=(H, W), cut=None):
    """people: list of (grey, fn(i) -> (x0, y0, w, h) or None); cut: fn(i) -> mask rows to clear
    or None. Returns [(Frame, Mask)] of ``shape`` (rows, columns)."""
    rows_, cols_ = shape
    out = []
    for i in range(n):
        img = np.full((rows_, cols_, 3), 120, np.uint8)
        m = np.zeros((rows_, cols_), bool)
        for grey, box in people:
            b = box(i)
            if b is None:
                continue
            x0, y0, w, h = (int(round(v)) for v in b)
            xa, xb, ya, yb = max(0, x0), min(cols_, x0 + w), max(0, y0), min(rows_, y0 + h)
            if xa >= xb or ya >= yb:
                continue
            img[ya:yb, xa:xb] = grey
            m[ya:yb, xa:xb] = True
        rows = None if cut is None else cut(i)
        if rows is not None:
            m[rows] = False
        out.append((Frame(index=i, image=img), Mask(index=i, mask=m)))
    return out


def _small_static(i):  # a small person in place all the time (the man on the box)
    return (20 + 2 * (i % 2), 10, 10, 30)


def _walker(enter, leave, speed=-6.0, h=70, w=18):
    """A large person walking right to left, entering at the right border at frame ``enter``."""
    def box(i):
        if not enter <= i < leave:
            return None
        x = W - 6 + speed * (i - enter)
        return (x, 45, w, h)
    return box


def _centre_x(mask):
    xs = np.flatnonzero(mask.any(axis=0))
    return (xs[0] + xs[-1] + 1) / 2.0


def test_find_blobs_groups_near_parts_and_flags_the_border():
    m = np.zeros((H, W), bool)
    m[20:80, 30:45] = True   # body
    m[82:90, 30:45] = True   # feet cut off by a 2-px gap: same blob
    m[20:70, 190:200] = True  # at the right border
    m[5:8, 100:103] = True   # a speck: not a person
    blobs = find_blobs(m, params=PARAMS)
    assert [b.bbox for b in blobs] == [(30, 20, 45, 90), (190, 20, 200, 70)]
    assert blobs[0].border == "" and blobs[1].border == "right"
    assert blobs[0].area == 15 * 60 + 15 * 8


def test_default_rule_picks_the_larger_later_person_and_never_the_other():
    n = 50
    enter, leave = 8, 8 + 34  # enters at the right edge, walks out at the left edge
    clip = _clip([(40, _small_static), (220, _walker(enter, leave))], n)
    sel = TargetSelector(PARAMS, fps=FPS)
    out = list(sel.select(iter(clip)))
    assert [f.index for f, _, _ in out] == list(range(n))
    status = [tf.status for _, _, tf in out]
    # before she enters and after she leaves: invalid, never the small person
    assert all(s == "absent" for s in status[:enter]), status[:enter]
    assert all(s == "absent" for s in status[leave:]), status[leave:]
    assert status[enter] == "partial" and "right" in out[enter][2].reason
    ok = [i for i, s in enumerate(status) if s == "ok"]
    assert len(ok) >= 25
    for i in ok:
        mask = out[i][1].mask
        assert mask.any() and not mask[10:40, 20:32].any()  # never the small person's pixels
        assert mask.sum() == np.logical_and(mask, clip[i][1].mask).sum()
        assert abs(_centre_x(mask) - (W - 6 - 6.0 * (i - enter) + 9)) < 1.5
    # the left border cuts her on the way out
    assert "partial" in status[leave - 4:leave]
    assert sel.describe().startswith("person ")


def test_short_lookahead_cannot_see_a_late_entry_and_keeps_to_its_choice():
    """With a look-ahead shorter than the entry delay the rule commits to the small person
    (the only one it knows) and keeps to it when the larger one comes: one person per track."""
    clip = _clip([(40, _small_static), (220, _walker(30, 60))], 60)
    sel = TargetSelector(PARAMS.model_copy(update={"lookahead_s": 0.5}), fps=FPS)
    out = list(sel.select(iter(clip)))
    ok = [(i, tf) for i, (_, _, tf) in enumerate(out) if tf.ok]
    assert ok and len({tf.person for _, tf in ok}) == 1
    assert all(_centre_x(out[i][1].mask) < 40 for i, _ in ok)


def test_point_choice_follows_the_small_person():
    clip = _clip([(40, _small_static), (220, _walker(8, 42))], 50)
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("25,20@3"))
    out = list(sel.select(iter(clip)))
    assert all(tf.ok for _, _, tf in out)
    assert all(_centre_x(m.mask) < 40 for _, m, _ in out)


def test_box_choice_at_a_frame_and_its_errors():
    clip = _clip([(40, _small_static), (220, _walker(8, 42))], 50)
    # at frame 20 the walker is at x = 194 - 72 = 122
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_box("115,40,30,80@20"))
    out = list(sel.select(iter(clip)))
    assert out[20][2].ok and _centre_x(out[20][1].mask) > 100
    assert all(not tf.ok for _, _, tf in out[:8])  # before she enters: not the other person
    with pytest.raises(InputError, match="no person at the point 150,5 in frame 2"):
        list(TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("150,5@2")).select(iter(clip)))
    with pytest.raises(InputError, match="ends before frame 99"):
        list(TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("25,20@99")).select(iter(clip)))
    for bad in ("1,2,3", "a,b", "1,2@-1", "1,2@x", "nan,1"):
        with pytest.raises(ValueError):
            parse_target_point(bad)
    with pytest.raises(ValueError):
        parse_target_box("1,2,0,5")
    with pytest.raises(ValueError):
        TargetChoice(point=(1, 2), box=(1, 2, 3, 4))


def test_crossing_keeps_identity_and_flags_the_overlap():
    """Two people of different grey cross; the target is occluded while they overlap and
    is the same person (its own trajectory) after."""
    n = 40
    a = lambda i: (10 + 5 * i, 30, 16, 60)    # grey 30, left to right
    b = lambda i: (180 - 5 * i, 32, 16, 62)   # grey 230, right to left
    clip = _clip([(30, a), (230, b)], n)
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("18,50@0"))
    out = list(sel.select(iter(clip)))
    status = [tf.status for _, _, tf in out]
    overlap = [i for i in range(n) if abs((10 + 5 * i) - (180 - 5 * i)) < 16]
    assert overlap and all(status[i] == "occluded" for i in overlap), [status[i] for i in overlap]
    for i, (_, m, tf) in enumerate(out):
        if tf.ok:
            assert abs(_centre_x(m.mask) - (10 + 5 * i + 8)) < 1.5, i
    after = [i for i in range(max(overlap) + 1, n - 4) if status[i] == "ok"]
    assert len(after) >= n - max(overlap) - 8


def test_hidden_target_coasts_and_is_found_again():
    walker = lambda i: None if 15 <= i < 19 else (20 + 3 * i, 30, 16, 60)
    clip = _clip([(60, walker)], 40)
    out = list(TargetSelector(PARAMS, fps=FPS).select(iter(clip)))
    status = [tf.status for _, _, tf in out]
    assert status[15:19] == ["hidden"] * 4
    assert all(s == "ok" for s in status[19:36]) and len({tf.person for _, _, tf in out if tf.ok}) == 1


def test_link_people_gives_every_person_once():
    clip = _clip([(40, _small_static), (220, _walker(8, 42))], 50)
    people = link_people(iter(clip), fps=FPS, params=PARAMS)
    assert len(people.persons) == 2
    firsts = [next(tf.index for tf in people.frames[p] if tf.status != "absent") for p in people.persons]
    assert firsts == [0, 8]
    for p in people.persons:
        assert len(people.frames[p]) == 50
    # no frame has the same pixels on both
    for i in range(50):
        a, b = (people.frames[p][i].mask for p in people.persons)
        assert not (a & b).any()


def test_a_post_in_front_splits_the_target_and_the_frames_are_partial():
    """A vertical post in front of the walker cuts its blob in two: those frames are partial."""
    n = 30
    walker = lambda i: (20 + 5 * i, 30, 20, 60)
    clip = _clip([(60, walker)], n)
    post = slice(100, 108)
    cut = np.ones(W, bool)
    cut[post] = False
    clip = [(f, Mask(index=m.index, mask=m.mask & cut[None, :])) for f, m in clip]
    out = list(TargetSelector(PARAMS, fps=FPS).select(iter(clip)))
    status = [tf.status for _, _, tf in out]
    split = [i for i in range(n) if 20 + 5 * i + 3 < post.start and 20 + 5 * i + 20 - 3 > post.stop]
    assert split and all(status[i] == "partial" and "split" in out[i][2].reason for i in split)
    assert all(status[i] == "ok" for i in range(n) if 20 + 5 * i + 20 < post.start - 2)
    assert len({tf.person for _, _, tf in out if tf.person is not None}) == 1


def test_link_people_drops_a_shadow_that_follows_a_person_and_chains_a_jump():
    """A small blob always just below a person (a shadow on a wall) is not a person; a person
    who vanishes for 3 frames and comes back 30 px on (a flip) is the same person."""
    n = 40
    body = lambda i: None if 20 <= i < 23 else (20 + 2 * i + (30 if i >= 23 else 0), 10, 16, 50)
    shade = lambda i: (22 + 2 * i, 66, 10, 22)  # follows the body, 0.44 of its height
    other = lambda i: (170, 40, 14, 46)  # someone else, far away
    clip = _clip([(30, body), (90, shade), (230, other)], n)
    people = link_people(iter(clip), fps=FPS, params=PARAMS.model_copy(update={"min_area_px": 40}))
    assert len(people.persons) == 2, people.persons
    walker = next(p for p in people.persons if people.frames[p][0].ok and _centre_x(people.frames[p][0].mask) < 100)
    ok = [tf.index for tf in people.frames[walker] if tf.ok]
    assert ok[0] == 0 and ok[-1] == n - 1 and len(ok) >= n - 6
    assert all(_centre_x(people.frames[walker][i].mask) > 80 for i in range(25, n) if people.frames[walker][i].ok)


def test_point_and_box_are_in_the_video_pixels_when_masks_come_at_a_working_size():
    """Masks at half the video's size (``max_pixels``): ``--target`` and ``--target-box`` are
    given in the video's pixels and mapped to the masks' (``use_scale``), and the error lists
    the people in the video's pixels."""
    from recogpose_core.io import WorkingScale

    scale = WorkingScale((2 * H, 2 * W), (H, W))
    clip = _clip([(40, _small_static), (220, _walker(8, 42))], 50)
    # the small person at (25, 20) of the masks is at about (50.5, 40.5) of the video; in the
    # masks' pixels (50, 40) is empty ground, so an unmapped point would find no one there
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("50,40@3"))
    sel.use_scale(scale)
    assert sel.choice.point == pytest.approx((24.75, 19.75))
    out = list(sel.select(iter(clip)))
    assert all(tf.ok for _, _, tf in out) and all(_centre_x(m.mask) < 40 for _, m, _ in out)
    assert sel.describe().endswith("(--target 50,40@3)")
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_box("230,80,60,160@20"))
    sel.use_scale(scale)
    assert sel.choice.box == pytest.approx((115, 40, 30, 80))
    out = list(sel.select(iter(clip)))
    assert out[20][2].ok and _centre_x(out[20][1].mask) > 100
    sel = TargetSelector(PARAMS, fps=FPS, choice=parse_target_point("300,10@2"))
    sel.use_scale(scale)
    with pytest.raises(InputError, match=r"no person at the point 300,10 in frame 2 .*40,20,20,60"):
        list(sel.select(iter(clip)))
