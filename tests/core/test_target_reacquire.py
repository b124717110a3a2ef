"""A lost target re-acquired (recogpose_core._target.TargetSelector), on small synthetic clips
made in the test by test_target.py's clip maker (filled rectangles as bodies, each with its
own grey level)."""

from __future__ import annotations

import numpy as np
import pytest

from recogpose_core import Frame, Mask
from recogpose_core._target import TargetParams, TargetSelector

from test_target import _centre_x, _clip

H, W, FPS = 120, 200, 10.0
PARAMS = TargetParams(min_height_px=20, min_area_px=60, min_presence_s=0.5, lookahead_s=1.0, max_gap_s=1.0)
FLASH, BACK = 15, 30  # a flash on frames 15-16, nothing of the walker on 17-29, back on 30


def _walker(i, k=1):
    """A walker (at mask scale ``k``) moving right 3 px a frame, as (x0, y0, w, h)."""
    return (k * (10 + 3 * i), k * 40, k * 16, k * 60)


def _lost_clip(n=45, *, k=1, other=None):
    """The walker lost from frame FLASH to BACK - 1: two flash frames (the whole mask on), then a
    drop-out; ``other``: (grey, box fn) of a second person. At mask scale ``k``."""
    people = [(60, lambda i: None if FLASH <= i < BACK else _walker(i, k))]
    if other is not None:
        people.append(other)
    clip = _clip(people, n, shape=(k * H, k * W))
    out = []
    for f, m in clip:
        mask = m.mask
        if FLASH <= f.index < FLASH + 2:
            mask = np.ones_like(mask)
        out.append((f, Mask(index=m.index, mask=mask)))
    return out


def _consumed_select(sel, clip):
    """Run ``sel.select`` frame by frame; per output, how many input frames had been read."""
    read = [0]

    def feed():
        for pair in clip:
            read[0] += 1
            yield pair

    return [(f, m, tf, read[0]) for f, m, tf in sel.select(feed())]


def test_a_target_lost_to_a_flash_and_a_drop_out_is_reacquired_streamed():
    """Lost for 1.5 s (longer than max_gap_s: its tracklet ends), the walker comes back where
    their motion puts them and is followed again, frame by frame with a fixed lag."""
    clip = _lost_clip()
    sel = TargetSelector(PARAMS, fps=FPS)
    out = _consumed_select(sel, clip)
    status = [tf.status for _, _, tf, _ in out]
    assert all(s == "ok" for s in status[6:FLASH]), status[:FLASH]
    assert all(s in ("hidden", "absent", "occluded") for s in status[FLASH:BACK]), status[FLASH:BACK]
    assert all(tf.reason for _, _, tf, _ in out[FLASH:BACK])  # each with a reason
    back = [i for i in range(BACK, len(out)) if status[i] == "ok"]
    assert back and back[0] == BACK and len(back) >= len(out) - BACK - 4, status[BACK:]
    for i in back:
        assert abs(_centre_x(out[i][1].mask) - (10 + 3 * i + 8)) < 1.5
    assert "re-acquired 1 time" in sel.describe()
    # streamed: once the target is chosen, each frame comes out with a fixed lag (the look-ahead)
    lag = max(read - 1 - tf.index for _, _, tf, read in out[10:])
    assert lag <= sel.lookahead
    # off: the target stays lost
    off = list(TargetSelector(PARAMS.model_copy(update={"reacquire_s": 0.0}), fps=FPS).select(iter(_lost_clip())))
    assert not any(tf.ok for _, _, tf in off[BACK:])


def test_a_second_person_where_the_target_was_lost_is_not_taken():
    """Someone else (another grey level, a little taller) steps in where the walker's motion
    puts them, three frames after the drop-out, and walks back: never the target. The walker
    comes back where their motion puts them, well apart from the other, and is re-acquired."""
    def other(i):
        return None if i < FLASH + 3 else (10 + 3 * (FLASH + 3) - 2 * (i - FLASH - 3), 38, 16, 62)

    out = list(TargetSelector(PARAMS, fps=FPS).select(iter(_lost_clip(other=(200, other)))))
    for i, (_, m, tf) in enumerate(out):
        if tf.ok:
            assert tf.blob.height == 60, (i, tf.blob.bbox)  # the walker's height, never the other's 62
            assert abs(_centre_x(m.mask) - (10 + 3 * i + 8)) < 1.5, i
    assert not any(tf.ok for _, _, tf in out[FLASH:BACK])
    assert sum(tf.ok for _, _, tf in out[BACK:]) >= len(out) - BACK - 6


def test_reacquisition_is_the_same_at_two_mask_scales():
    """The same clip at two mask sizes (the working resolution): the same status on every frame."""
    runs = []
    for k in (1, 2):
        p = PARAMS.model_copy(update={"min_height_px": 20 * k, "min_area_px": 60 * k * k})
        out = list(TargetSelector(p, fps=FPS).select(iter(_lost_clip(k=k))))
        runs.append([tf.status for _, _, tf in out])
    assert runs[0] == runs[1]
    assert runs[0][BACK] == "ok"
