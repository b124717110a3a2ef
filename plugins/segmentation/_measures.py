"""Accuracy of a foreground mask against ground truth: the three measures of section 2.1.

The paper compares segmentations with a rendering of motion capture by (a) the fraction of
the image area labelled wrongly, (b) boundary length ("simpler boundaries, less than half
the length") and (c) the mean distance between the boundaries (3.4 px for its method vs
7.8 px for the HumanEva baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["MaskErrors", "mask_errors", "boundary_length", "boundary_pixels"]


@dataclass(frozen=True)
class MaskErrors:
    """Errors of one predicted mask against ground truth.

    Attributes
    ----------
    mislabelled : float
        Fraction of all pixels where prediction and truth differ (0..1).
    length_ratio : float
        Total boundary length of the prediction / that of the truth (NaN if the truth is empty).
    boundary_distance : float
        Symmetric mean boundary distance in pixels: the mean, over the predicted boundary
        pixels, of the distance to the nearest true boundary pixel, and the same the other way,
        averaged. 0 when both masks are empty, NaN when only one is.
    """

    mislabelled: float
    length_ratio: float
    boundary_distance: float


def _check(mask, name):
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"{name} must be an (H, W) mask, got shape {m.shape}")
    return m.astype(bool, copy=False)


def boundary_pixels(mask: np.ndarray) -> np.ndarray:
    """Foreground pixels with a 4-neighbour in the background (or at the image edge).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool

    Returns
    -------
    ndarray of shape (H, W), bool
    """
    m = _check(mask, "mask").astype(np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    er = cv2.erode(m, cross, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (m > er)


def boundary_length(mask: np.ndarray) -> float:
    """Total length in pixels of all boundaries (outer and holes) of a mask.

    Sum of ``cv2.arcLength`` over every contour (``RETR_LIST``, 8-connected pixel chains:
    straight steps 1, diagonal steps sqrt 2).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool

    Returns
    -------
    float
    """
    m = _check(mask, "mask").astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    total = 0.0
    for c in contours:
        total += 1.0 if len(c) == 1 else cv2.arcLength(c, True)
    return float(total)


def _mean_distance(from_b: np.ndarray, to_b: np.ndarray) -> float:
    dist = cv2.distanceTransform((~to_b).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return float(dist[from_b].mean())


def mask_errors(pred: np.ndarray, truth: np.ndarray) -> MaskErrors:
    """The paper's three segmentation measures for one frame.

    Parameters
    ----------
    pred, truth : ndarray of shape (H, W), bool

    Returns
    -------
    MaskErrors
    """
    p = _check(pred, "pred")
    t = _check(truth, "truth")
    if p.shape != t.shape:
        raise ValueError(f"pred {p.shape} and truth {t.shape} must have the same shape")
    mis = float(np.count_nonzero(p != t)) / p.size
    lt = boundary_length(t)
    ratio = boundary_length(p) / lt if lt > 0 else float("nan")
    bp, bt = boundary_pixels(p), boundary_pixels(t)
    if not bp.any() and not bt.any():
        dist = 0.0
    elif not bp.any() or not bt.any():
        dist = float("nan")
    else:
        dist = 0.5 * (_mean_distance(bp, bt) + _mean_distance(bt, bp))
    return MaskErrors(mislabelled=mis, length_ratio=ratio, boundary_distance=dist)
