"""Video input and output through OpenCV, with readable errors.

Everything that reads or writes video in recogpose goes through this module:

- :func:`read_video` yields :class:`~recogpose_core.Frame` objects (BGR uint8) from any
  container/codec OpenCV's FFmpeg backend reads, or from an image sequence pattern such as
  ``"frames/%04d.png"``; missing, unreadable, empty and corrupt inputs, grayscale input and
  frame-size changes give one :class:`~recogpose_core.InputError` each.
- :func:`video_info` reads the container's header (size, fps, frame count) without decoding.
- :class:`VideoWriter` writes a video atomically (a temporary file in the same directory,
  renamed over the target when closed without error), for overlay videos.
- :func:`write_image` writes one image (PNG masks, plots) atomically.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ._errors import InputError, RecogposeError, RecogposeWarning
from ._files import not_regular_reason
from ._outdir import file_mode, write_bytes_atomic
from ._types import Frame

__all__ = ["VideoInfo", "video_info", "read_video", "read_live", "paced", "is_live_source", "VideoWriter", "write_image",
           "is_grayscale", "working_shape", "WorkingScale"]

_FULL_DISK_BYTES = 1 << 20  # a writer that does not open with less free than this names the disk, not the codec


@dataclass(frozen=True)
class VideoInfo:
    """What a video's header says.

    Attributes
    ----------
    path : str
    width, height : int
        Frame size in pixels.
    fps : float
        Frames per second (0.0 when the container does not say).
    n_frames : int
        Frame count from the header (an estimate for some containers; -1 when unknown).
    fourcc : str
        Four-character codec code ("" when unknown).
    """

    path: str
    width: int
    height: int
    fps: float
    n_frames: int
    fourcc: str

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.height, self.width


LARGE_FRAME_PIXELS = 4_000_000
"""Frames above this many pixels get a :class:`RecogposeWarning` with the expected cost."""

# measured on two cores (docs/reliability.md): segmentation dominates and scales with the pixels
_SECONDS_PER_MEGAPIXEL = 0.8  # per frame
_GB_PER_MEGAPIXEL = 0.4  # working memory, plus the model frames below
_MODEL_FRAMES = 300  # frames the background model keeps (3 bytes per pixel, twice)


def _warn_large_frames(p: str, width: int, height: int, n_frames: int) -> None:
    mp = width * height / 1e6
    if width * height <= LARGE_FRAME_PIXELS:
        return
    model = min(n_frames, _MODEL_FRAMES) if n_frames > 0 else _MODEL_FRAMES
    gb = mp * (_GB_PER_MEGAPIXEL + model * 6e-3)
    warnings.warn(
        f"video {p!r} has very large frames, {width}x{height} ({mp:.1f} megapixels): expect about "
        f"{_SECONDS_PER_MEGAPIXEL * mp:.0f} s per frame and {gb:.0f} GB of memory; a person 100-300 px tall is "
        f"enough, so downscale it first, e.g. `ffmpeg -i IN -vf scale=1280:-2 OUT.mp4`",
        RecogposeWarning, stacklevel=3,
    )


def working_shape(shape: tuple[int, int], max_pixels: int | None) -> tuple[int, int]:
    """Frame size the front half of tracking works at: at most ``max_pixels`` pixels.

    A frame of ``H x W > max_pixels`` pixels is scaled by ``s = sqrt(max_pixels / (H W))``
    (the same factor on both axes): ``(floor(H s), floor(W s))``, at least 1 each; smaller
    frames (and ``max_pixels`` None) keep their size.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)``.
    max_pixels : int or None

    Returns
    -------
    (int, int)
        ``(h, w)``.
    """
    h, w = (int(x) for x in shape)
    if max_pixels is not None and max_pixels < 1:
        raise ValueError(f"max_pixels must be >= 1 or None, got {max_pixels}")
    if max_pixels is None or h * w <= max_pixels:
        return h, w
    s = math.sqrt(max_pixels / (h * w))
    return max(1, int(h * s)), max(1, int(w * s))


@dataclass(frozen=True)
class WorkingScale:
    """Maps frames to the working size and pixel coordinates back to the original frame.

    Attributes
    ----------
    original : (int, int)
        ``(H, W)`` of the video.
    working : (int, int)
        ``(h, w)`` the frames are resized to (:meth:`frame`).
    """

    original: tuple[int, int]
    working: tuple[int, int]

    @property
    def identity(self) -> bool:
        return self.original == self.working

    def frame(self, frame: Frame) -> Frame:
        """The frame at the working size (the same object when no resize is needed).

        Pixel averaging over ``k x k`` blocks (``cv2.INTER_AREA`` at the integer factor ``k =
        min(H // h, W // w)``, OpenCV's fast path), then bilinear to the working size (a factor
        below 2 left): 4 ms for 1920x1080 -> 800x450, against 24 ms for ``INTER_AREA`` at the
        fractional factor directly.
        """
        if self.identity:
            return frame
        h, w = self.working
        img = frame.image
        k = min(img.shape[0] // h, img.shape[1] // w)
        if k >= 2:
            img = cv2.resize(img, (img.shape[1] // k, img.shape[0] // k), interpolation=cv2.INTER_AREA)
        if img.shape[:2] != (h, w):
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
        return Frame(index=frame.index, image=img, time=frame.time)

    def mask(self, mask: np.ndarray) -> np.ndarray:
        """A working-size (h, w) bool mask at the original size (nearest neighbour)."""
        if self.identity:
            return mask
        h, w = self.original
        return cv2.resize(mask.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).view(bool)

    def points(self, xy: np.ndarray) -> np.ndarray:
        """Working pixel coordinates (..., 2) ``(x, y)`` -> original ones (pixel centres map
        to pixel centres: ``x_orig = (x + 1/2) W / w - 1/2``)."""
        if self.identity:
            return xy
        sx = self.original[1] / self.working[1]
        sy = self.original[0] / self.working[0]
        out = np.array(xy, np.float64, copy=True)
        out[..., 0] = (out[..., 0] + 0.5) * sx - 0.5
        out[..., 1] = (out[..., 1] + 0.5) * sy - 0.5
        return out

    def to_working(self, xy: np.ndarray) -> np.ndarray:
        """Original pixel coordinates (..., 2) ``(x, y)`` -> working ones (the inverse of
        :meth:`points`)."""
        if self.identity:
            return np.asarray(xy, np.float64)
        sx = self.original[1] / self.working[1]
        sy = self.original[0] / self.working[0]
        out = np.array(xy, np.float64, copy=True)
        out[..., 0] = (out[..., 0] + 0.5) / sx - 0.5
        out[..., 1] = (out[..., 1] + 0.5) / sy - 0.5
        return out


MIN_FRAME_SIDE = 16
"""Smallest frame width and height read (pixels): a smaller frame cannot show a person."""


def _check_frame_size(p: str, width: int, height: int) -> None:
    if min(width, height) < MIN_FRAME_SIDE:
        raise InputError(
            f"video {p!r} has {width}x{height} frames, too small to show a person; recogpose needs at "
            f"least {MIN_FRAME_SIDE}x{MIN_FRAME_SIDE} pixels (record or scale the video larger)"
        )


def _is_pattern(path: str) -> bool:
    return "%" in os.path.basename(path)


def _name_list(names: list[str], limit: int = 5) -> str:
    return ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _sequence_files(p: str) -> list[str]:
    """The files of an image-sequence pattern (``dir/%04d.png``), in frame order.

    OpenCV reads such a sequence from index 0 or 1 up to the first missing file and stops there
    without a word; a gap would cut the video (and renumber nothing: the frames after it would
    be lost). So the whole sequence is checked here, before anything is read.

    Raises
    ------
    InputError
        The pattern is not ``%d``/``%0Nd``, its directory is missing, no file matches, the
        first file is not number 0 or 1, or numbers are missing between the first and the last.
    """
    folder, base = os.path.split(p)
    m = re.fullmatch(r"(.*?)%(0?\d*)d(.*)", base)
    if m is None or "%" in m.group(1) + m.group(3):
        raise InputError(f"image pattern {p!r} must have one %d or %0Nd field (e.g. 'frames/%04d.png')")
    folder = folder or "."
    if not os.path.isdir(folder):
        raise InputError(f"image pattern {p!r}: directory {folder!r} does not exist; check the path")
    head, tail = m.group(1), m.group(3)
    numbers: dict[int, str] = {}
    others: dict[int, str] = {}  # same numbering, another extension (e.g. 0007.jpg among .png)
    stem_tail = tail.rpartition(".")[0] if "." in tail else tail  # splitext(".png") keeps ".png"
    for name in os.listdir(folder):
        mm = re.fullmatch(re.escape(head) + r"(\d+)" + re.escape(tail), name)
        if mm and base % int(mm.group(1)) == name:
            numbers[int(mm.group(1))] = name
            continue
        mm = re.fullmatch(re.escape(head) + r"(\d+)" + re.escape(stem_tail) + r"\.\w+", name)
        if mm:
            others[int(mm.group(1))] = name
    if not numbers:
        raise InputError(f"image pattern {p!r} matches no file in {folder!r} (expected names like {base % 0!r})")
    first, last = min(numbers), max(numbers)
    if first > 1:
        raise InputError(
            f"image sequence {p!r} starts at {numbers[first]}; OpenCV reads sequences numbered from 0 or 1: "
            f"renumber the files from {base % 0!r}"
        )
    missing = [i for i in range(first, last + 1) if i not in numbers]
    if missing:
        names = [base % i + (f" (there is {others[i]})" if i in others else "") for i in missing]
        raise InputError(
            f"image sequence {p!r} has {len(missing)} missing file(s) between {numbers[first]} and "
            f"{numbers[last]}: {_name_list(names)}; restore them (the frames after a gap would be numbered "
            f"wrongly and the frame-to-frame flow broken), or use only the frames before the gap "
            f"(--max-frames {missing[0] - first})"
        )
    return [os.path.join(folder, numbers[i]) for i in range(first, last + 1)]


def _open(path) -> tuple[cv2.VideoCapture, str, list[str] | None]:
    """Open ``path`` with OpenCV or raise an InputError naming the problem.

    Returns the capture, the path as a string and, for an image pattern, its files in order.
    """
    p = os.fspath(path)
    files = _sequence_files(p) if _is_pattern(p) else None
    if not _is_pattern(p):
        if not os.path.exists(p):
            raise InputError(f"video {p!r} does not exist; check the path")
        if os.path.isdir(p):
            raise InputError(
                f"video {p!r} is a directory; give a video file or an image pattern such as "
                f"'{os.path.join(p, '%04d.png')}'"
            )
        kind = not_regular_reason(os.stat(p).st_mode)
        if kind is not None:  # a named pipe would block OpenCV, /dev/zero never ends
            raise InputError(f"video {p!r} is {kind}, not a regular file; give a video file")
        if os.path.getsize(p) == 0:
            raise InputError(f"video {p!r} is an empty file (0 bytes); re-export the video")
    # image patterns go through OpenCV's image-sequence backend, which returns every image as
    # stored (FFmpeg's image2 demuxer would silently rescale frames of another size)
    cap = cv2.VideoCapture(p, cv2.CAP_IMAGES) if _is_pattern(p) else cv2.VideoCapture(p)
    if not cap.isOpened():
        cap.release()
        raise InputError(
            f"video {p!r} could not be opened by OpenCV (corrupt file or unsupported "
            f"container/codec); convert it, e.g. `ffmpeg -i IN -c:v mpeg4 OUT.avi`"
        )
    return cap, p, files


def _fourcc_str(code: float) -> str:
    c = int(code)
    if c <= 0:
        return ""
    s = "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))
    return s if s.isprintable() else ""


def video_info(path) -> VideoInfo:
    """Header information of a video (no frame is decoded).

    Parameters
    ----------
    path : str or os.PathLike
        Video file, or an image-sequence pattern (``"dir/%04d.png"``).

    Returns
    -------
    VideoInfo

    Raises
    ------
    InputError
        Missing, empty or unreadable file.
    """
    cap, p, _ = _open(path)
    try:
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fourcc = _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC))
    finally:
        cap.release()
    if w <= 0 or h <= 0:
        raise InputError(f"video {p!r} has no readable frame size (corrupt header); re-export it")
    _check_frame_size(p, w, h)
    if not np.isfinite(fps) or fps < 0 or fps > 1000:
        fps = 0.0
    return VideoInfo(path=p, width=w, height=h, fps=fps, n_frames=n if n > 0 else -1, fourcc=fourcc)


def is_grayscale(image: np.ndarray, *, tolerance: int = 2) -> bool:
    """True when a BGR image carries no colour (all three channels within ``tolerance``).

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8
    tolerance : int
        Largest channel difference still counted as gray (codecs add a little chroma noise).
    """
    if image.ndim == 2 or image.shape[2] == 1:
        return True
    b, g, r = cv2.split(np.ascontiguousarray(image))
    return bool(cv2.absdiff(b, g).max() <= tolerance and cv2.absdiff(g, r).max() <= tolerance)


def _to_bgr(image: np.ndarray, where: str, allow_grayscale: bool) -> np.ndarray:
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            raise InputError(f"{where}: unsupported pixel type {image.dtype}; re-export as 8-bit video")
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        if not allow_grayscale:
            raise InputError(
                f"{where}: the video is grayscale (one channel); pass allow_grayscale=True to "
                f"convert it (the hue/saturation terms of the background model then vanish)"
            )
        return cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    raise InputError(f"{where}: unsupported frame layout {image.shape}; expected (H, W, 3) colour frames")


def read_video(
    path, *, max_frames: int | None = None, start: int = 0, allow_grayscale: bool = True
) -> Iterator[Frame]:
    """Read a video frame by frame.

    Parameters
    ----------
    path : str or os.PathLike
        Any file OpenCV reads (AVI, MP4, MKV, ...), or an image-sequence pattern
        (``"dir/%04d.png"``).
    max_frames : int, optional
        Stop after this many frames.
    start : int
        Skip the first ``start`` frames (their indices still count from 0 of the file).
    allow_grayscale : bool
        When True (default) one-channel frames, and colour frames whose channels are all
        equal, are accepted (one-channel frames are converted to 3-channel BGR). When False
        such a video raises an InputError.

    Yields
    ------
    Frame
        ``index`` counting from 0 at the start of the file, ``image`` (H, W, 3) uint8 BGR,
        ``time = index / fps`` (``index`` when the container gives no fps).

    Raises
    ------
    InputError
        Missing, empty (no decodable frame), corrupt or unsupported file; grayscale input
        with ``allow_grayscale=False``; a frame whose size differs from the first frame's.
    """
    if max_frames is not None and max_frames < 0:
        raise ValueError(f"max_frames must be >= 0, got {max_frames}")
    if start < 0:
        raise ValueError(f"start must be >= 0, got {start}")
    cap, p, files = _open(path)  # missing/unreadable files fail here, at the call
    return _iter_frames(cap, p, max_frames=max_frames, start=start, allow_grayscale=allow_grayscale, files=files)


def is_live_source(source) -> bool:
    """True for a camera index (an int) or a stream URL (``scheme://...``): read with :func:`read_live`."""
    return isinstance(source, int) or (isinstance(source, str) and re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*://", source) is not None)


def read_live(source, *, max_frames: int | None = None) -> tuple[float, Iterator[Frame]]:
    """Open a live source OpenCV reads: a camera (``int`` index) or a stream URL.

    Returns
    -------
    fps : float
        The source's frame rate (30.0 when it does not say).
    frames : iterator of Frame
        Until the source ends (or ``max_frames``); ``index`` counts from 0.

    Raises
    ------
    InputError
        The source cannot be opened or gives no frame.
    """
    if max_frames is not None and max_frames < 0:
        raise ValueError(f"max_frames must be >= 0, got {max_frames}")
    what = f"camera {source}" if isinstance(source, int) else f"stream {source}"
    cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        cap.release()
        raise InputError(f"{what}: OpenCV cannot open it (check the index or URL, and that nothing else uses it)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    fps = fps if np.isfinite(fps) and 0 < fps <= 1000 else 30.0
    return fps, _iter_frames(cap, what, max_frames=max_frames, start=0, allow_grayscale=True)


def paced(frames: Iterator[Frame], fps: float) -> Iterator[Frame]:
    """Yield frames no faster than ``fps`` (a file read as a live source would deliver it)."""
    import time

    t0 = time.perf_counter()
    for k, fr in enumerate(frames):
        wait = t0 + k / fps - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        yield fr


def _iter_frames(cap, p, *, max_frames, start, allow_grayscale, files=None) -> Iterator[Frame]:
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not np.isfinite(fps) or fps <= 0 or fps > 1000:
            fps = 0.0
        shape = None
        index = 0
        produced = 0
        while max_frames is None or produced < max_frames:
            ok, image = cap.read()
            if not ok or image is None:
                if files is not None and index < len(files):  # an image sequence ends at its last file
                    raise InputError(
                        f"image sequence {p!r}: {files[index]} (frame {index}) could not be decoded (not an image, "
                        f"or corrupt); replace it with a good image, or use only the first {index} frames "
                        f"(--max-frames {index})"
                    )
                # end of the video, or a frame that did not decode: frames that still follow
                # mean the file is corrupt here (stopping would silently drop the rest)
                if cap.read()[0]:
                    raise InputError(
                        f"video {p!r} frame {index} could not be decoded (corrupt data) but later frames "
                        f"follow; re-encode the video (e.g. `ffmpeg -i IN -c:v mpeg4 OUT.avi`) or use only "
                        f"the first {index} frames (--max-frames {index})"
                    )
                listed = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
                if index < listed and produced > 0:
                    # the container lists more frames than decode: say so instead of ending silently
                    warnings.warn(
                        f"video {p!r}: frames {index}-{listed - 1} of the {listed} the file lists could "
                        f"not be decoded (corrupt or truncated end); using the first {index} frames",
                        RecogposeWarning, stacklevel=2,
                    )
                break
            if index < start:
                index += 1
                continue
            where = f"video {p!r} frame {index}"
            image = _to_bgr(image, where, allow_grayscale)
            if shape is None:
                shape = image.shape
                _check_frame_size(p, shape[1], shape[0])
                _warn_large_frames(p, shape[1], shape[0], len(files) if files is not None else
                                   int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0))
                if not allow_grayscale and is_grayscale(image):
                    raise InputError(
                        f"{where}: the video is grayscale (all colour channels equal); pass "
                        f"allow_grayscale=True to use it anyway (hue/saturation terms vanish)"
                    )
            elif image.shape != shape:
                raise InputError(
                    f"{where}: frame size changed from {shape[1]}x{shape[0]} to "
                    f"{image.shape[1]}x{image.shape[0]}; a static-camera video must keep one "
                    f"size (split or rescale the video first)"
                )
            yield Frame(index=index, image=image, time=index / fps if fps else float(index))
            index += 1
            produced += 1
        if produced == 0 and (max_frames is None or max_frames > 0):
            if index > 0:
                raise InputError(f"video {p!r} has only {index} frames, fewer than start={start}")
            raise InputError(
                f"video {p!r} contains no decodable frame (empty or corrupt); check the file "
                f"plays, or re-encode it"
            )
    finally:
        cap.release()


class VideoWriter:
    """Write a video atomically: frames go to a temporary file renamed on :meth:`close`.

    Use as a context manager; if the block raises, the temporary file is removed and the
    target is left untouched::

        with VideoWriter("out/overlay.avi", fps=10) as vw:
            for img in images:
                vw.write(img)

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its suffix picks the container (``.avi``, ``.mp4``, ...).
    fps : float
        Frame rate (> 0).
    fourcc : str
        Four-character codec code; ``"mp4v"`` (MPEG-4 part 2) is available in every OpenCV
        build with FFmpeg; ``"MJPG"`` is a larger but simpler alternative.
    """

    def __init__(self, path, *, fps: float, fourcc: str = "mp4v"):
        if not fps or fps <= 0 or not np.isfinite(fps):
            raise ValueError(f"fps must be positive, got {fps}")
        if len(fourcc) != 4:
            raise ValueError(f"fourcc must have four characters, got {fourcc!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.fourcc = fourcc
        self._writer: cv2.VideoWriter | None = None
        self._tmp: str | None = None
        self._shape: tuple[int, ...] | None = None
        self.n_frames = 0
        self._closed = False
        if not self.path.parent.exists():
            raise InputError(f"cannot write {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist")

    def _start(self, shape):
        fd, tmp = tempfile.mkstemp(prefix="." + self.path.stem + ".", suffix=".tmp" + self.path.suffix, dir=self.path.parent)
        os.fchmod(fd, file_mode())
        os.close(fd)
        self._tmp = tmp
        h, w = shape[:2]
        self._writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*self.fourcc), self.fps, (w, h), True)
        if not self._writer.isOpened():
            free = self._free_bytes()
            self._discard()
            if free < _FULL_DISK_BYTES:  # the container's header did not fit: say so, not the codec
                raise RecogposeError(
                    f"cannot write {str(self.path)!r}: {free / 1e6:.1f} MB free on its disk (a full disk?); "
                    f"free some space and run again"
                )
            raise RecogposeError(
                f"OpenCV cannot write {self.fourcc!r} video to {str(self.path)!r}; try fourcc='MJPG' "
                f"with an .avi file"
            )
        self._shape = (h, w, 3)

    def write(self, image: np.ndarray) -> None:
        """Append one frame.

        Parameters
        ----------
        image : ndarray of shape (H, W, 3) uint8 BGR, or (H, W) uint8 gray
            Every frame must have the size of the first.
        """
        if self._closed:
            raise ValueError("VideoWriter is closed")
        image = np.asarray(image)
        if image.dtype != np.uint8:
            raise ValueError(f"VideoWriter.write needs uint8 images, got {image.dtype}")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"VideoWriter.write needs (H, W, 3) or (H, W) images, got {image.shape}")
        if self._writer is None:
            self._start(image.shape)
        elif image.shape != self._shape:
            raise ValueError(
                f"VideoWriter.write: frame of size {image.shape[1]}x{image.shape[0]} after frames of "
                f"{self._shape[1]}x{self._shape[0]}"
            )
        self._writer.write(np.ascontiguousarray(image))
        self.n_frames += 1

    def _free_bytes(self) -> int:
        """Free bytes on the disk the video is written to."""
        return shutil.disk_usage(os.path.dirname(self._tmp or str(self.path)) or ".").free

    def _discard(self):
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp is not None and os.path.exists(self._tmp):
            os.remove(self._tmp)
        self._tmp = None

    def close(self) -> None:
        """Finish the file and rename it over the target (nothing is written for 0 frames)."""
        if self._closed:
            return
        self._closed = True
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        try:
            self._verify()
        except BaseException:
            self._discard()
            raise
        os.replace(self._tmp, self.path)
        self._tmp = None

    def _verify(self) -> None:
        """OpenCV's writer does not report failed writes (a full disk): read the file back."""
        cap = cv2.VideoCapture(self._tmp)
        try:
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        finally:
            cap.release()
        if n != self.n_frames:
            free = self._free_bytes()
            raise RecogposeError(
                f"writing {str(self.path)!r} failed: the video holds {n} of the {self.n_frames} frames written "
                f"({free / 1e6:.0f} MB free on its disk; a full disk?); free some space and run again"
            )

    def abort(self) -> None:
        """Drop everything written so far; the target is not touched."""
        self._closed = True
        self._discard()

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def write_image(path, image: np.ndarray, *, params: list[int] | tuple[int, ...] = ()) -> None:
    """Write one image atomically (encode in memory, temp file, rename).

    Parameters
    ----------
    path : str or os.PathLike
        Target file; the suffix picks the format (``.png``, ``.jpg``).
    image : ndarray of shape (H, W) or (H, W, 3), uint8 (or bool, written as 0/255)
    params : sequence of int
        ``cv2.imwrite`` flags, e.g. ``(cv2.IMWRITE_PNG_COMPRESSION, 3)``.
    """
    path = Path(path)
    if not path.parent.exists():
        raise InputError(f"cannot write {str(path)!r}: directory {str(path.parent)!r} does not exist")
    image = np.asarray(image)
    if image.dtype == np.bool_:
        image = image.astype(np.uint8) * 255
    if image.ndim not in (2, 3):
        raise ValueError(f"write_image needs (H, W) or (H, W, 3) images, got {image.shape}")
    ok, buf = cv2.imencode(path.suffix or ".png", image, list(params))
    if not ok:
        raise RecogposeError(f"OpenCV cannot encode an image as {path.suffix!r} for {str(path)!r}")
    write_bytes_atomic(path, buf.tobytes())
