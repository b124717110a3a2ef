"""What every flow plugin shares: frame checks, the ROI box, gray crops, pasting the result.

An estimator computes only inside a box around the ROI (the current silhouette), grown by
``margin`` pixels so that points that moved in from outside the box still find their match,
and marks as valid the silhouette's box grown by ``VALID_MARGIN`` pixels (at most ``margin``:
the valid box always lies inside the computed one).
"""

from __future__ import annotations

import cv2
import numpy as np

from recogpose_core import Flow, Frame, InputError, Mask

__all__ = ["VALID_MARGIN", "check_pair", "roi_boxes", "gray_crops", "paste_flow"]

VALID_MARGIN = 8
"""Pixels around the ROI's bounding box that are marked valid."""


def check_pair(previous: Frame, current: Frame, roi: Mask | None) -> tuple[int, int]:
    """Check that two frames (and the ROI) share one size; return ``(H, W)``."""
    if not isinstance(previous, Frame) or not isinstance(current, Frame):
        raise InputError("flow estimation needs two recogpose_core.Frame objects (previous, current)")
    if previous.shape != current.shape:
        raise InputError(
            f"frames {previous.index} and {current.index} differ in size "
            f"({previous.shape} vs {current.shape}); flow needs frames of one video"
        )
    if roi is not None and roi.mask.shape != current.shape:
        raise InputError(f"roi mask shape {roi.mask.shape} does not match the frames' {current.shape}")
    return current.shape


def _grow(box, by, shape):
    x0, y0, x1, y1 = box
    h, w = shape
    return max(0, x0 - by), max(0, y0 - by), min(w, x1 + by), min(h, y1 + by)


def roi_boxes(shape: tuple[int, int], roi: Mask | None, *, margin: int):
    """Compute box and valid box ``(x0, y0, x1, y1)`` (half-open) for an ROI.

    Returns
    -------
    (compute_box, valid_box) : tuple of 4-tuples, or None
        The whole frame (and ``valid_box = None``: valid everywhere) when ``roi`` is None;
        None when the ROI is empty (nothing to compute).
    """
    h, w = shape
    if roi is None:
        return (0, 0, w, h), None
    bb = roi.bbox()
    if bb is None:
        return None
    return _grow(bb, margin, shape), _grow(bb, min(VALID_MARGIN, margin), shape)


def gray_crops(previous: Frame, current: Frame, box) -> tuple[np.ndarray, np.ndarray]:
    """Gray uint8 crops ``(previous, current)`` of the box, each of shape (h, w)."""
    x0, y0, x1, y1 = box
    p = cv2.cvtColor(np.ascontiguousarray(previous.image[y0:y1, x0:x1]), cv2.COLOR_BGR2GRAY)
    c = cv2.cvtColor(np.ascontiguousarray(current.image[y0:y1, x0:x1]), cv2.COLOR_BGR2GRAY)
    return p, c


def paste_flow(index: int, shape, crop_field: np.ndarray | None, box, valid_box) -> Flow:
    """Full-frame :class:`Flow` from a flow computed on ``box``.

    ``crop_field`` is (h, w, 2) float32 on the box (None: nothing computed, all invalid); it
    is copied, so it may be a scratch buffer.
    Outside the box the field is 0; ``valid`` is the valid box (None = everywhere).
    """
    h, w = shape
    if crop_field is None:
        return Flow(index=index, field=np.zeros((h, w, 2), np.float32), valid=np.zeros((h, w), bool))
    field = np.zeros((h, w, 2), np.float32)
    x0, y0, x1, y1 = box
    field[y0:y1, x0:x1] = crop_field
    field.flags.writeable = False  # ours alone: Flow then keeps it without another copy
    if box == (0, 0, w, h) and valid_box is None:
        return Flow(index=index, field=field)
    valid = np.zeros((h, w), bool)
    vx0, vy0, vx1, vy1 = valid_box if valid_box is not None else box
    valid[vy0:vy1, vx0:vx1] = True
    valid.flags.writeable = False
    return Flow(index=index, field=field, valid=valid)
