"""``farneback``: OpenCV's polynomial-expansion flow (Farneback 2003), an alternative estimator."""

from __future__ import annotations

from typing import ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import Flow, FlowEstimator, Frame, Mask, StageParams

from ._roi import check_pair, gray_crops, paste_flow, roi_boxes

__all__ = ["FarnebackFlow", "FarnebackParams"]


class FarnebackParams(StageParams):
    """Parameters of :class:`FarnebackFlow` (those of ``cv2.calcOpticalFlowFarneback``)."""

    pyr_scale: float = Field(0.5, gt=0.0, lt=1.0, description="Scale between pyramid levels.")
    levels: int = Field(3, ge=1, le=8, description="Pyramid levels.")
    winsize: int = Field(15, ge=3, le=63, description="Averaging window (px).")
    iterations: int = Field(3, ge=1, le=20, description="Iterations per level.")
    poly_n: Literal[5, 7] = Field(5, description="Pixel neighbourhood of the polynomial expansion.")
    poly_sigma: float = Field(1.1, gt=0.0, le=10.0, description="Gaussian sigma of the expansion (1.1 for poly_n=5, 1.5 for 7).")
    gaussian_window: bool = Field(False, description="Gaussian instead of box averaging window (slower, more accurate).")
    roi_margin: int = Field(
        24, ge=0, le=1024, description="Pixels added around the ROI's box before computing (covers the largest motion)."
    )


class FarnebackFlow(FlowEstimator):
    """OpenCV Farneback dense flow, masked to the ROI's box."""

    name: ClassVar[str] = "farneback"
    Params: ClassVar[type[StageParams]] = FarnebackParams

    def estimate(self, previous: Frame, current: Frame, *, roi: Mask | None = None) -> Flow:
        """Flow from ``previous`` to ``current`` on ``current``'s grid (``Flow`` convention).

        Computed backward (current -> previous) and negated; ``valid`` as for ``krause``.
        """
        shape = check_pair(previous, current, roi)
        prm = self.params
        boxes = roi_boxes(shape, roi, margin=prm.roi_margin)
        if boxes is None:
            return paste_flow(current.index, shape, None, None, None)
        box, valid_box = boxes
        p, c = gray_crops(previous, current, box)
        flags = cv2.OPTFLOW_FARNEBACK_GAUSSIAN if prm.gaussian_window else 0
        back = cv2.calcOpticalFlowFarneback(
            c, p, None, prm.pyr_scale, prm.levels, prm.winsize, prm.iterations, prm.poly_n, prm.poly_sigma, flags
        )
        return paste_flow(current.index, shape, np.negative(back, out=back), box, valid_box)
