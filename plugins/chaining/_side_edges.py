"""Cues of the depth-order side vote beside its side lines (``side_cue_model``; not in the paper).

``"fitted"``: the side lines of :func:`~._side_cue.edge_order_score` at the legs' half-width
fitted to the silhouette in each frame (:func:`fitted_half_width`: the two legs drawn as bands
about their hip-knee-ankle lines, the half-width whose union best matches the silhouette), so
the predicted outline follows the cloth instead of a fixed 0.035 body heights.

``"orientation"``:

Where the two legs' image bands overlap, the near leg hides the far one: the only internal
contours there are the near leg's outline, which runs along the near leg's own axis, and the
far leg's outline is hidden (body-model capsules drawn in depth order, docs/body-model.md). So
inside the overlap (and inside the silhouette, away from its outer boundary, where either leg
may make the edge), the image gradient lies across the near leg's axis and not across the far
one's. :func:`occlusion_orientation_score` compares the gradient energy projected on each
leg's normal there: unlike the side lines of :func:`~._side_cue.edge_order_score`, it needs no
leg width (only a band generous enough to hold the crossing), so baggy cloth and a registration
a few pixels off do not move the predicted contour off the image's. Where the legs are parallel
the two normals agree and the score is near 0 (no verdict), which the vote's aggregation treats
as abstaining.
"""

from __future__ import annotations

import cv2
import numpy as np

from ._side_cue import EdgeSample, edge_order_score, polyline_nearest

__all__ = ["fitted_half_width", "model_cue", "occlusion_orientation_score", "segment_normals"]

#: half-widths :func:`fitted_half_width` tries, fractions of the silhouette height
HALF_WIDTHS = tuple(np.round(np.linspace(0.02, 0.09, 15), 4))


def segment_normals(polyline: np.ndarray) -> np.ndarray:
    """Unit normals (m - 1, 2) of the segments of a polyline (m, 2) (a zero-length segment: 0)."""
    d = np.diff(np.asarray(polyline, np.float64), axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 1e-9, n / np.maximum(length, 1e-9), 0.0)


def occlusion_orientation_score(sample: EdgeSample, legs: np.ndarray, *, depth: np.ndarray | None = None,
                                half_width: float = 0.05,
                                border_px: int = 3, hip_fraction: float = 0.25,
                                min_pixels: float = 10.0) -> tuple[float, float] | None:
    """Which of two legs is in front, from the orientation of the image gradients where they overlap.

    Over the silhouette's pixels (eroded by ``border_px``) within ``half_width`` body heights of
    both legs' hip-knee-ankle lines, and farther than ``hip_fraction`` of the legs' mean length from
    either hip (where the legs merge into the pelvis), the squared gradient across each leg's
    nearest segment is summed: ``E_0``, ``E_1``. Their difference is at most the gradient energy
    weighted by the sine of the angle between the two segments (where the legs run parallel the
    two projections agree), which normalizes it.

    Parameters
    ----------
    sample : EdgeSample
        The frame's gradients and silhouette (:func:`~._side_cue.edge_sample`).
    legs : ndarray of shape (2, 3, 2)
        The two legs' hip, knee and ankle, pixels of the frame.
    depth : ndarray of shape (2, 3), optional
        Their joints' depth toward the camera (any unit): then the leg in front is decided pixel
        by pixel (the nearer bone at each overlap pixel, interpolated along the bones) and the
        score says whether the image agrees with that depth order (> 0) or with the reverse.
        Without it leg 0 is taken to be in front everywhere.
    half_width : float
        Half-width of a leg's band, fraction of the silhouette height (generous: the score does
        not place an outline, it only needs the crossing inside both bands).
    border_px : int
        Erosion of the silhouette (>= 0), px: its outer boundary is either leg's outline.
    hip_fraction : float
        Pixels nearer either hip than this fraction of the legs' mean length are left out.
    min_pixels : float
        Crossing pixels needed for a verdict: the overlap's pixels weighted by that sine.

    Returns
    -------
    (score, pixels) or None
        ``score = (E_0 - E_1) / sum(|g|^2 sin)`` in [-1, 1] (> 0: leg 0 in front), ``pixels`` the
        weighted overlap; None where it is below ``min_pixels`` or has no gradient.
    """
    legs = np.asarray(legs, np.float64)
    if legs.shape != (2, 3, 2):
        raise ValueError(f"legs must have shape (2, 3, 2), got {legs.shape}")
    if half_width <= 0 or border_px < 0 or min_pixels <= 0:
        raise ValueError(f"half_width must be > 0, border_px >= 0, min_pixels > 0; got {half_width}, {border_px}, "
                         f"{min_pixels}")
    if depth is not None:
        depth = np.asarray(depth, np.float64)
        if depth.shape != (2, 3):
            raise ValueError(f"depth must have shape (2, 3), got {depth.shape}")
    if not np.isfinite(legs).all() or (depth is not None and not np.isfinite(depth).all()):
        return None
    legs = legs - np.asarray(sample.origin, np.float64)
    m = sample.mask
    if border_px:
        m = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(border_px),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    yy, xx = np.nonzero(m)
    if len(yy) == 0:
        return None
    pts = np.stack([xx, yy], axis=1).astype(np.float64)
    hw = half_width * sample.height
    d0, s0, t0 = polyline_nearest(legs[0], pts)
    d1, s1, t1 = polyline_nearest(legs[1], pts)
    length = 0.5 * float(np.linalg.norm(np.diff(legs, axis=1), axis=2).sum())  # the legs' mean length
    away = ((np.linalg.norm(pts - legs[0, 0], axis=1) > hip_fraction * length)
            & (np.linalg.norm(pts - legs[1, 0], axis=1) > hip_fraction * length))
    overlap = (d0 < hw) & (d1 < hw) & away
    n0, n1 = segment_normals(legs[0])[s0[overlap]], segment_normals(legs[1])[s1[overlap]]
    sin = np.abs(n0[:, 0] * n1[:, 1] - n0[:, 1] * n1[:, 0])  # where the legs run parallel, no contrast
    effective = float(sin.sum())
    if effective < min_pixels:
        return None
    g = sample.grad[:, yy[overlap], xx[overlap]].T.astype(np.float64)  # (n, 2)
    contrast = np.square((g * n0).sum(1)) - np.square((g * n1).sum(1))  # |contrast| <= |g|^2 sin
    if depth is not None:  # the front leg pixel by pixel: the nearer of the two bones there
        z0 = depth[0, s0[overlap]] + t0[overlap] * (depth[0, s0[overlap] + 1] - depth[0, s0[overlap]])
        z1 = depth[1, s1[overlap]] + t1[overlap] * (depth[1, s1[overlap] + 1] - depth[1, s1[overlap]])
        contrast = np.where(z0 >= z1, contrast, -contrast)
    most = float((np.square(g).sum(1) * sin).sum())
    if most <= 0:
        return None
    return float(contrast.sum()) / most, effective


def fitted_half_width(sample: EdgeSample, legs: np.ndarray, *, grid=HALF_WIDTHS,
                      hip_fraction: float = 0.125) -> tuple[float, float]:
    """The legs' half-width that best explains the silhouette, for the side lines of
    :func:`~._side_cue.edge_order_score` (the legs drawn as two bands of that half-width about
    their hip-knee-ankle lines: the generative model of the legs' outline).

    Over the rows from ``hip_fraction`` of a leg's length below the lower hip down to the lower
    ankle (the legs alone: no pelvis, no feet), the union of the two bands is compared with the
    silhouette; the half-width of the best intersection over union is taken.

    Parameters
    ----------
    sample : EdgeSample
    legs : ndarray of shape (2, 3, 2)
        The two legs' hip, knee and ankle, pixels of the frame.
    grid : sequence of float
        Half-widths tried, fractions of the silhouette height (> 0).
    hip_fraction : float

    Returns
    -------
    (half_width, iou)
        The best half-width (a fraction of the silhouette height) and its intersection over union
        (0 where the rows hold no silhouette; the half-width is then ``grid``'s first).
    """
    legs = np.asarray(legs, np.float64)
    grid = np.asarray(grid, np.float64)
    if legs.shape != (2, 3, 2):
        raise ValueError(f"legs must have shape (2, 3, 2), got {legs.shape}")
    if grid.ndim != 1 or len(grid) == 0 or not (grid > 0).all():
        raise ValueError(f"grid must be a non-empty sequence of positive half-widths, got {grid}")
    legs = legs - np.asarray(sample.origin, np.float64)
    h, w = sample.mask.shape
    length = 0.5 * float(np.linalg.norm(np.diff(legs, axis=1), axis=2).sum())
    y0 = max(0, int(np.ceil(legs[:, 0, 1].max() + hip_fraction * length)))
    y1 = min(h, int(np.floor(legs[:, 2, 1].max())) + 1)
    if not np.isfinite(legs).all() or y1 <= y0:
        return float(grid[0]), 0.0
    yy, xx = np.mgrid[y0:y1, 0:w]
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    d = np.minimum(polyline_nearest(legs[0], pts)[0], polyline_nearest(legs[1], pts)[0])
    m = sample.mask[y0:y1].ravel()
    best, best_hw = 0.0, float(grid[0])
    for hw in grid:
        band = d < hw * sample.height
        iou = float((band & m).sum()) / max(int((band | m).sum()), 1)
        if iou > best:
            best, best_hw = iou, float(hw)
    return best_hw, best


def model_cue(sample: EdgeSample, legs: np.ndarray, *, model: str) -> float | None:
    """One frame's relative cue in [-1, 1] (> 0: leg 0 in front) under ``side_cue_model`` ``"fitted"``
    or ``"orientation"``; None: no verdict.

    Parameters
    ----------
    sample : EdgeSample
    legs : ndarray of shape (2, 3, 2)
        The near and the far leg's hip, knee and ankle, pixels of the frame.
    model : {"fitted", "orientation"}
    """
    if model == "fitted":
        r = edge_order_score(sample, legs, half_width=fitted_half_width(sample, legs)[0])
        return None if r is None else r[1]
    if model == "orientation":
        r = occlusion_orientation_score(sample, legs)
        return None if r is None else r[0]
    raise ValueError(f"model must be 'fitted' or 'orientation', got {model!r}")
