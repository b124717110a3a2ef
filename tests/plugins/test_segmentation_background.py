"""A person who never leaves part of the view: the background-frames remedy (section 2.1)."""

import numpy as np
import pytest

from recogpose_core import Frame, InputError
from recogpose_plugins.segmentation import HoweGraphCut


def _frames(n, *, person, seed=0, start=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:48, 0:64]
    plate = np.stack([80 + xx, 120 + yy, 60 + xx // 2], -1).astype(np.float32)
    out = []
    for i in range(n):
        img = plate + rng.normal(0, 2.0, plate.shape)
        if person:
            # a lingering person: a red block that only sways by a pixel or two
            x0 = 24 + int(round(1.5 * np.sin(i / 3)))
            img[12:40, x0:x0 + 12] = (30, 30, 200)
        out.append(Frame(start + i, np.clip(img, 0, 255).astype(np.uint8)))
    return out


def test_lingering_person_needs_background_frames():
    seg = HoweGraphCut(n_model_frames=30)
    video = _frames(30, person=True, seed=1)
    truth = np.zeros((48, 64), bool)
    truth[14:38, 27:33] = True  # covered in every frame
    own = list(seg.segment(video))
    assert own[10].mask[truth].mean() < 0.2  # the model absorbed the person (assumption broken)
    with_bg = list(seg.segment(video, background=_frames(20, person=False, seed=2)))
    assert [m.index for m in with_bg] == [f.index for f in video]
    assert with_bg[10].mask[truth].mean() > 0.95
    assert with_bg[10].mask[:, :16].mean() < 0.01  # no false foreground away from the person


def test_background_frames_of_another_size_are_refused():
    seg = HoweGraphCut(n_model_frames=30)
    small = [Frame(i, np.zeros((24, 32, 3), np.uint8)) for i in range(12)]
    with pytest.raises(InputError, match="frame size"):
        list(seg.segment(_frames(12, person=True), background=small))
