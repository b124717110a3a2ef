"""``dis``: OpenCV's Dense Inverse Search flow (Kroeger et al. 2016), an alternative estimator."""

from __future__ import annotations

from typing import ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import Flow, FlowEstimator, Frame, Mask, StageParams

from ._roi import check_pair, gray_crops, paste_flow, roi_boxes

__all__ = ["DISFlow", "DISParams"]

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class DISParams(StageParams):
    """Parameters of :class:`DISFlow`."""

    preset: Literal["ultrafast", "fast", "medium"] = Field(
        "fast", description="OpenCV DIS preset (speed/accuracy trade-off)."
    )
    roi_margin: int = Field(
        24, ge=0, le=1024, description="Pixels added around the ROI's box before computing (covers the largest motion)."
    )


class DISFlow(FlowEstimator):
    """OpenCV DIS optical flow (presets ultrafast/fast/medium), masked to the ROI's box."""

    name: ClassVar[str] = "dis"
    Params: ClassVar[type[StageParams]] = DISParams

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._dis = cv2.DISOpticalFlow_create(_PRESETS[self.params.preset])

    def estimate(self, previous: Frame, current: Frame, *, roi: Mask | None = None) -> Flow:
        """Flow from ``previous`` to ``current`` on ``current``'s grid (``Flow`` convention).

        DIS is run backward (current -> previous) and negated, so the field lives on the
        current frame. ``valid`` as for ``krause``.
        """
        shape = check_pair(previous, current, roi)
        boxes = roi_boxes(shape, roi, margin=self.params.roi_margin)
        if boxes is None:
            return paste_flow(current.index, shape, None, None, None)
        box, valid_box = boxes
        p, c = gray_crops(previous, current, box)
        back = self._dis.calc(c, p, None)
        return paste_flow(current.index, shape, np.negative(back, out=back), box, valid_box)
