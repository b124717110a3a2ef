"""``mog2`` and ``knn``: OpenCV's adaptive background subtractors, for comparison.

Both are trained on the same first ``n_model_frames`` frames as ``howe_graphcut`` (each fed
once, learning rate automatic), then every frame, the model frames included, is segmented
in order while the model keeps adapting (their normal operation). Shadow detection is on;
pixels marked shadow (127) are background.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import StageParams
from recogpose_core.silhouette import TargetParams

from ._common import BufferedSegmenter

__all__ = ["MOG2Segmenter", "KNNSegmenter", "MOG2Params", "KNNParams"]


class _OpenCVParams(StageParams):
    n_model_frames: int = Field(300, ge=10, le=3000, description="Frames fed to train the model before segmenting (the first N; all if fewer).")
    detect_shadows: bool = Field(True, description="Mark shadows (labelled background).")
    learning_rate: float = Field(-1.0, ge=-1.0, le=1.0, description="Model update rate while segmenting; -1 = OpenCV's automatic 1/history.")
    cleanup_radius: int = Field(0, ge=0, le=100, description="Radius of an optional opening+closing of the mask (0 = off).")
    target: TargetParams | None = Field(None, description="Which person's mask `recogpose track` follows (see howe_graphcut); null = the whole mask.")


class MOG2Params(_OpenCVParams):
    var_threshold: float = Field(16.0, gt=0.0, le=1e6, description="Squared Mahalanobis distance threshold (cv2 varThreshold).")


class KNNParams(_OpenCVParams):
    dist2_threshold: float = Field(400.0, gt=0.0, le=1e7, description="Squared distance threshold (cv2 dist2Threshold).")


class _OpenCVSubtractor(BufferedSegmenter):
    def _create(self):  # pragma: no cover - abstract in effect
        raise NotImplementedError

    def _fit(self, images: list[np.ndarray]):
        sub = self._create(history=max(len(images), 1))
        for im in images:
            sub.apply(im, learningRate=-1)
        return sub

    def _mask(self, model, image: np.ndarray) -> np.ndarray:
        out = model.apply(image, learningRate=self.params.learning_rate)
        return out == 255  # 127 = shadow -> background


class MOG2Segmenter(_OpenCVSubtractor):
    """OpenCV MOG2 Gaussian-mixture background subtraction (shadows = background)."""

    name = "mog2"
    Params = MOG2Params

    def _create(self, *, history: int):
        return cv2.createBackgroundSubtractorMOG2(
            history=history, varThreshold=self.params.var_threshold, detectShadows=self.params.detect_shadows
        )


class KNNSegmenter(_OpenCVSubtractor):
    """OpenCV KNN background subtraction (shadows = background)."""

    name = "knn"
    Params = KNNParams

    def _create(self, *, history: int):
        return cv2.createBackgroundSubtractorKNN(
            history=history, dist2Threshold=self.params.dist2_threshold, detectShadows=self.params.detect_shadows
        )
