import cv2
import numpy as np
import pytest

from recogpose_core import InputError
from recogpose_core._video import read_video
from recogpose_core.synth import SynthSpec, default_background_path, synthesize_background


def test_background_video_is_the_empty_scene(tmp_path):
    spec = SynthSpec(seed=5, image_size=(96, 72), noise_sigma=2.0, codec="MJPG")
    path = synthesize_background(tmp_path, spec=spec, seconds=0.25)
    frames = list(read_video(path))
    assert len(frames) == 15 and frames[0].shape == (72, 96)
    plate = cv2.resize(cv2.imread(str(default_background_path())), (96, 72), interpolation=cv2.INTER_AREA)
    diff = np.abs(np.stack([f.image for f in frames]).astype(float) - plate).mean()
    assert diff < 12  # noise, flicker, blur and compression only: no actor, no shadow
    assert not any(frames[0].image is f.image for f in frames[1:])


def test_background_length_must_be_positive(tmp_path):
    with pytest.raises(InputError, match="positive"):
        synthesize_background(tmp_path, seconds=0)
