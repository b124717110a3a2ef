"""What every background-subtraction Segmenter shares: model-frame buffering and checks.

``segment(frames)`` takes any iterable of frames. The first ``n_model_frames`` are buffered
(all of them when the video is shorter), the background model is fitted on them, masks are
yielded for the buffered frames in order, and every later frame is segmented as it arrives
(streaming: memory stays at the buffer).
"""

from __future__ import annotations

import abc
from typing import Any, Iterable, Iterator

import cv2
import numpy as np

from recogpose_core import ConfigError, Frame, InputError, Mask, Segmenter

from ._background import MIN_MODEL_FRAMES

MAX_MODEL_BYTES = 32 << 30
"""Most bytes of model frames buffered for the background model (the default 300 frames of a
4k video are 7.5 GB); n_model_frames x frame size beyond this is refused before reading on."""

__all__ = ["BufferedSegmenter", "morphological_cleanup"]


def morphological_cleanup(mask: np.ndarray, *, radius: int) -> np.ndarray:
    """Opening then closing with a disc of ``radius`` pixels (0 returns ``mask``).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
    radius : int

    Returns
    -------
    ndarray of shape (H, W), bool
    """
    if radius <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    return m.astype(bool)


class BufferedSegmenter(Segmenter, abc.ABC):
    """Segmenter with a background model fitted on the first ``n_model_frames`` frames.

    Subclasses implement :meth:`fit` (model from a list of BGR images) and
    :meth:`mask_image` (one boolean mask from the model and one image); their ``Params``
    have ``n_model_frames`` and ``cleanup_radius``.
    """

    def fit(self, images: list[np.ndarray], **kwargs) -> Any:
        """Background model from the model frames.

        Parameters
        ----------
        images : list of ndarray (H, W, 3) uint8 BGR
            At least :data:`MIN_MODEL_FRAMES` of them, all the same size.
        **kwargs
            Passed to the subclass's ``_fit`` (e.g. precomputed codes, samples to leave out).
        """
        if len(images) < MIN_MODEL_FRAMES:
            raise InputError(
                f"segmenter {self.name!r}: the background model needs at least {MIN_MODEL_FRAMES} "
                f"frames, got {len(images)}; give a longer video (the paper models 300 frames)"
            )
        return self._fit(images, **kwargs)

    def fit_video(self, images: list[np.ndarray]) -> Any:
        """Background model from the first frames of the video itself (no empty-scene video).

        The default is :meth:`fit`; a segmenter may refine it (the person is in these frames).
        """
        return self.fit(images)

    @abc.abstractmethod
    def _fit(self, images: list[np.ndarray]) -> Any:
        """Model from >= MIN_MODEL_FRAMES images (checked)."""

    @abc.abstractmethod
    def _mask(self, model: Any, image: np.ndarray) -> np.ndarray:
        """(H, W) bool foreground mask of one image."""

    def mask_image(self, model: Any, image: np.ndarray) -> np.ndarray:
        """Foreground mask of one BGR image under a fitted model.

        Parameters
        ----------
        model : object returned by :meth:`fit`
        image : ndarray of shape (H, W, 3), uint8

        Returns
        -------
        ndarray of shape (H, W), bool
        """
        mask = self._mask(model, image)
        return morphological_cleanup(mask, radius=self.params.cleanup_radius)

    def segment(self, frames: Iterable[Frame], *, background: Iterable[Frame] | None = None) -> Iterator[Mask]:
        """Masks of all frames, in order (see :class:`recogpose_core.Segmenter`).

        With ``background`` (frames of the empty scene), the model is fitted on its first
        ``n_model_frames`` frames and the video is streamed without buffering.

        Raises
        ------
        InputError
            Fewer than :data:`MIN_MODEL_FRAMES` model frames, a frame of another size than
            the first, or an item that is not a Frame.
        """
        it = iter(frames)
        n_model = self.params.n_model_frames
        buffered: list[Frame] = []
        shape = None
        if background is not None:
            images = []
            for frame in background:
                shape = self._check(frame, shape)
                images.append(frame.image)
                if len(images) >= n_model:
                    break
            model = self.fit(images)
            for frame in it:
                shape = self._check(frame, shape)
                yield Mask(index=frame.index, mask=self.mask_image(model, frame.image))
            return
        for frame in it:
            shape = self._check(frame, shape)
            buffered.append(frame)
            if len(buffered) >= n_model:
                break
        model = self.fit_video([f.image for f in buffered])
        for frame in buffered:
            yield Mask(index=frame.index, mask=self.mask_image(model, frame.image))
        buffered.clear()
        for frame in it:
            shape = self._check(frame, shape)
            yield Mask(index=frame.index, mask=self.mask_image(model, frame.image))

    def _check(self, frame, shape):
        if not isinstance(frame, Frame):
            raise InputError(f"segmenter {self.name!r}: expected Frame objects, got {type(frame).__name__}")
        if shape is None:
            n_model = self.params.n_model_frames
            need = n_model * frame.image.nbytes
            if need > MAX_MODEL_BYTES:
                raise ConfigError(
                    f"segmenter {self.name!r}: n_model_frames = {n_model} frames of {frame.shape[1]}x{frame.shape[0]} "
                    f"would buffer {need / 2**30:.0f} GB for the background model, more than "
                    f"{MAX_MODEL_BYTES >> 30} GB; lower [segmenter] n_model_frames (the paper uses 300)"
                )
        elif frame.shape != shape:
            raise InputError(
                f"segmenter {self.name!r}: frame {frame.index} is {frame.shape[1]}x{frame.shape[0]}, "
                f"earlier frames are {shape[1]}x{shape[0]}; one video must keep one frame size"
            )
        return frame.shape
