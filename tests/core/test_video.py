"""Video reading/writing through OpenCV with real small files made in tmp_path."""

import os

import cv2
import numpy as np
import pytest

from recogpose_core import Frame, InputError, VideoWriter, read_video, video_info, write_image
from recogpose_core._video import is_grayscale

EXCERPT = os.path.join(os.path.dirname(__file__), "..", "..", "recogpose_core", "data", "video", "vtest_excerpt.avi")


def _colour_frames(n, h=48, w=64):
    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    base = cv2.GaussianBlur(base, (7, 7), 0)
    out = []
    for i in range(n):
        f = base.copy()
        cv2.circle(f, (10 + 3 * i, h // 2), 6, (0, 0, 255), -1)
        out.append(f)
    return out


def _write(path, frames, *, fourcc="MJPG", fps=10.0, is_color=True):
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), is_color)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def test_read_real_video_frames_and_info(tmp_path):
    frames = _colour_frames(12)
    p = _write(tmp_path / "a.avi", frames)
    info = video_info(p)
    assert (info.width, info.height) == (64, 48)
    assert info.fps == pytest.approx(10.0)
    assert info.n_frames == 12
    got = list(read_video(p))
    assert len(got) == 12
    assert all(isinstance(f, Frame) for f in got)
    assert [f.index for f in got] == list(range(12))
    assert got[3].time == pytest.approx(0.3)
    assert got[0].image.shape == (48, 64, 3) and got[0].image.dtype == np.uint8
    # MJPG is lossy but close: the red disc is where it was drawn
    assert np.abs(got[5].image.astype(int) - frames[5].astype(int)).mean() < 6
    assert len(list(read_video(p, max_frames=4))) == 4
    assert [f.index for f in read_video(p, start=10)] == [10, 11]


def test_bundled_excerpt_is_readable():
    info = video_info(EXCERPT)
    assert (info.width, info.height, info.n_frames) == (384, 288, 60)
    frames = list(read_video(EXCERPT, max_frames=3))
    assert not is_grayscale(frames[0].image)


def test_missing_directory_empty_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_video(tmp_path / "nope.avi")
    with pytest.raises(InputError, match="is a directory"):
        read_video(tmp_path)
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty file"):
        video_info(empty)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(np.random.default_rng(0).integers(0, 255, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="could not be opened|no decodable frame"):
        list(read_video(junk))
    # a container with a header and no frame at all
    vw = cv2.VideoWriter(str(tmp_path / "noframes.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 32))
    vw.release()
    with pytest.raises(InputError, match="could not be opened|no decodable frame|empty file"):
        list(read_video(tmp_path / "noframes.avi"))


def test_grayscale_video_converted_or_refused(tmp_path):
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in _colour_frames(6)]
    p = _write(tmp_path / "g.avi", gray, is_color=False)
    frames = list(read_video(p))
    assert len(frames) == 6 and frames[0].image.shape == (48, 64, 3)
    assert is_grayscale(frames[0].image)
    with pytest.raises(InputError, match="grayscale"):
        list(read_video(p, allow_grayscale=False))
    # one-channel image sequences are converted too
    for i, g in enumerate(gray):
        cv2.imwrite(str(tmp_path / f"g{i:03d}.png"), g)
    seq = list(read_video(str(tmp_path / "g%03d.png")))
    assert len(seq) == 6 and seq[0].image.shape == (48, 64, 3)


def test_frame_size_change_is_refused(tmp_path):
    frames = _colour_frames(4)
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), f)
    cv2.imwrite(str(tmp_path / "f004.png"), cv2.resize(frames[0], (32, 24)))
    it = read_video(str(tmp_path / "f%03d.png"))
    got = [next(it) for _ in range(4)]
    assert len(got) == 4
    with pytest.raises(InputError, match="frame size changed from 64x48 to 32x24"):
        next(it)


def test_video_writer_is_atomic(tmp_path):
    target = tmp_path / "out.avi"
    frames = _colour_frames(5)
    with VideoWriter(target, fps=10) as vw:
        for f in frames:
            vw.write(f)
        assert not target.exists()  # still a temporary file
    assert target.exists() and vw.n_frames == 5
    assert len(list(read_video(target))) == 5
    # an error inside the block leaves neither the target nor a temp file
    target2 = tmp_path / "broken.avi"
    with pytest.raises(RuntimeError):
        with VideoWriter(target2, fps=10) as vw:
            vw.write(frames[0])
            raise RuntimeError("boom")
    assert not target2.exists()
    assert sorted(os.listdir(tmp_path)) == ["out.avi"]
    with VideoWriter(tmp_path / "x.avi", fps=5) as vw:
        vw.write(frames[0])
        with pytest.raises(ValueError, match="after frames of"):
            vw.write(frames[0][:10])
    with pytest.raises(InputError, match="does not exist"):
        VideoWriter(tmp_path / "no" / "x.avi", fps=5)


def test_write_image_atomic(tmp_path):
    m = np.zeros((8, 9), bool)
    m[2:5, 3:6] = True
    write_image(tmp_path / "m.png", m)
    back = cv2.imread(str(tmp_path / "m.png"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(back > 0, m)
    assert os.listdir(tmp_path) == ["m.png"]
