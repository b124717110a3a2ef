"""Silhouette boundary extraction: chain code and evenly spaced boundary points.

Section 2.1 of the paper represents each segmented (or rendered) silhouette by the chain
code of its outer boundary; section 2.3 samples ``n`` points spaced evenly along that
boundary, the first at the topmost point, progressing clockwise. Both the observed video
masks (segmentation, retrieval) and the rendered library views go through
:func:`extract_boundary`, so they are described identically.

Conventions
-----------
* Image coordinates: ``(x, y)`` = (column, row) of a pixel, y pointing *down*. A pixel's
  integer coordinate is its centre.
* Orientation: *clockwise on screen*, i.e. from the topmost pixel the boundary first heads
  right (for a convex top). In y-down coordinates this is a positive shoelace area.
* Start: the topmost boundary pixel (smallest y); ties go to the leftmost (smallest x).
* Freeman chain code (:data:`CHAIN_STEPS`): code ``c`` is the step
  ``(dx, dy) = CHAIN_STEPS[c]`` in image coordinates, directions counted counter-clockwise on
  screen from +x in steps of 45 degrees::

        3  2  1          code: 0 = right (+x), 1 = up-right, 2 = up (-y), 3 = up-left,
         \\ | /                 4 = left, 5 = down-left, 6 = down (+y), 7 = down-right
       4 -- * -- 0
         / | \\
        5  6  7

  ``chain[i]`` is the step from ``contour[i]`` to ``contour[(i + 1) % K]`` (the code is
  closed: the last step returns to the start).
"""

from __future__ import annotations

import cv2
import numpy as np

from ._types import Boundary

__all__ = [
    "CHAIN_STEPS",
    "extract_boundary",
    "largest_component",
    "chain_code",
    "chain_to_contour",
    "resample_closed",
]

CHAIN_STEPS: np.ndarray = np.array(
    [[1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1], [0, 1], [1, 1]], dtype=np.int32
)
"""(8, 2) int32: ``CHAIN_STEPS[c] = (dx, dy)`` of Freeman code ``c`` (image coords, y down)."""
CHAIN_STEPS.flags.writeable = False

# (dx + 1) * 3 + (dy + 1) -> code; 255 marks the invalid zero step
_STEP_TO_CODE = np.full(9, 255, dtype=np.uint8)
_STEP_TO_CODE[(CHAIN_STEPS[:, 0] + 1) * 3 + (CHAIN_STEPS[:, 1] + 1)] = np.arange(8, dtype=np.uint8)


def _check_mask(mask) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must have shape (H, W), got {m.shape}")
    if m.dtype != np.bool_:
        if m.dtype.kind not in "biu":
            raise ValueError(f"mask must be a boolean (H, W) array, got dtype {m.dtype}")
        m = m != 0
    return m


def largest_component(mask) -> tuple[np.ndarray, tuple[int, int]] | None:
    """Largest 8-connected foreground component of a mask, cropped to its bounding box.

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool

    Returns
    -------
    (crop, (x0, y0)) or None
        ``crop`` (h, w) uint8 in {0, 1} holding only the largest component (ties: the lowest
        OpenCV label, i.e. the first met in raster order), and the pixel offset of its top-left
        corner in ``mask``. None when the mask is empty.
    """
    m = _check_mask(mask)
    # label only the bounding box of all foreground (a person covers a few % of a frame)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(m.any(axis=0))
    bx, by = int(cols[0]), int(rows[0])
    u8 = np.ascontiguousarray(m[by : rows[-1] + 1, bx : cols[-1] + 1]).view(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(u8, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x0, y0, w, h = (int(v) for v in stats[k, :4])
    lab = labels[y0 : y0 + h, x0 : x0 + w]
    crop = (lab == k).view(np.uint8) if n > 2 else u8[y0 : y0 + h, x0 : x0 + w]
    return np.ascontiguousarray(crop), (x0 + bx, y0 + by)


def chain_code(contour) -> np.ndarray:
    """Freeman chain code of a closed 8-connected pixel contour.

    Parameters
    ----------
    contour : ndarray of shape (K, 2), int
        Consecutive pixels ``(x, y)``, each an 8-neighbour of the next (and the last of the
        first). ``K >= 2``.

    Returns
    -------
    ndarray of shape (K,), uint8
        ``chain[i]`` = code of the step ``contour[(i+1) % K] - contour[i]`` (see
        :data:`CHAIN_STEPS`).
    """
    c = np.asarray(contour)
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
        raise ValueError(f"contour must have shape (K >= 2, 2), got {c.shape}")
    c = c.astype(np.int64, copy=False)
    d = np.empty_like(c)
    np.subtract(c[1:], c[:-1], out=d[:-1])
    np.subtract(c[0], c[-1], out=d[-1])
    if np.abs(d).max() > 1:
        raise ValueError("contour is not 8-connected: consecutive pixels more than one step apart")
    codes = _STEP_TO_CODE[d[:, 0] * 3 + d[:, 1] + 4]
    if (codes == 255).any():
        raise ValueError("contour repeats a pixel consecutively (zero step has no chain code)")
    return codes


def chain_to_contour(chain, start=(0, 0)) -> np.ndarray:
    """Pixels traced by a chain code (inverse of :func:`chain_code`).

    Parameters
    ----------
    chain : ndarray of shape (K,), uint8
    start : (x, y)
        Pixel of ``contour[0]``.

    Returns
    -------
    ndarray of shape (K, 2), int32
        ``contour[0] = start``; the last step of a closed code (back to the start) is dropped.
    """
    ch = np.asarray(chain)
    if ch.ndim != 1 or ch.size == 0:
        raise ValueError(f"chain must have shape (K >= 1,), got {ch.shape}")
    if ch.max() > 7:
        raise ValueError("chain codes must lie in 0..7")
    steps = CHAIN_STEPS[ch[:-1].astype(np.intp)]
    out = np.empty((ch.size, 2), dtype=np.int32)
    out[0] = start
    np.cumsum(steps, axis=0, out=out[1:])
    out[1:] += np.asarray(start, dtype=np.int32)
    return out


def resample_closed(points, n_points: int) -> np.ndarray:
    """``n_points`` points evenly spaced by arc length along a closed polyline.

    Parameters
    ----------
    points : ndarray of shape (K, 2)
        Polyline vertices in order; the segment from the last back to the first closes it.
    n_points : int
        Number of samples (>= 1).

    Returns
    -------
    ndarray of shape (n_points, 2), float64
        Sample ``k`` lies at arc length ``k * L / n_points`` from ``points[0]`` (L = perimeter),
        so the first sample is ``points[0]``. A zero-length polyline gives ``n`` copies of it.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise ValueError(f"points must have shape (K >= 1, 2), got {p.shape}")
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    closed = np.concatenate([p, p[:1]], axis=0)
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0.0:
        return np.repeat(p[:1], n_points, axis=0)
    t = np.arange(n_points, dtype=np.float64) * (total / n_points)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=-1)


_STEP_LENGTH = np.hypot(CHAIN_STEPS[:, 0], CHAIN_STEPS[:, 1])


def _resample_chain(contour: np.ndarray, chain: np.ndarray, n_points: int) -> np.ndarray:
    """:func:`resample_closed` of a pixel contour, using its chain code for the step lengths."""
    s = np.concatenate([[0.0], np.add.accumulate(_STEP_LENGTH[chain])])
    t = np.arange(n_points) * (s[-1] / n_points)
    closed = np.concatenate([contour, contour[:1]]).astype(np.float64)
    out = np.empty((n_points, 2), np.float32)
    out[:, 0] = np.interp(t, s, closed[:, 0])
    out[:, 1] = np.interp(t, s, closed[:, 1])
    return out


def extract_boundary(mask, *, n_points: int = 100) -> Boundary | None:
    """Outer boundary of the largest silhouette component (sections 2.1 and 2.3).

    Keeps the largest 8-connected foreground component, traces its outer contour with
    OpenCV (``cv2.findContours``, ``RETR_EXTERNAL``, ``CHAIN_APPROX_NONE``: every boundary
    pixel), orders it clockwise on screen starting at the topmost pixel (ties: leftmost),
    computes its Freeman chain code (:data:`CHAIN_STEPS`) and samples ``n_points`` points
    evenly spaced by arc length along it, the first at the topmost pixel (the points
    ``{P_i}`` of eq 8-9). Holes are ignored (outer boundary only).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
        Foreground mask (integer masks are accepted, nonzero = foreground).
    n_points : int, keyword-only
        Number of evenly spaced boundary points ``n`` (>= 3).

    Returns
    -------
    Boundary or None
        ``contour`` (K, 2) int32 pixels ``(x, y)``, ``chain`` (K,) uint8, ``points``
        (n_points, 2) float32 in pixels. None when the mask is empty or its largest
        component is a single pixel (no boundary to trace).
    """
    if int(n_points) != n_points or n_points < 3:
        raise ValueError(f"n_points must be an integer >= 3, got {n_points!r}")
    m = _check_mask(mask)
    u8 = (m if m.flags.c_contiguous else np.ascontiguousarray(m)).view(np.uint8)
    # one outer contour per 8-connected component: the usual single-blob case needs no labelling
    contours, _ = cv2.findContours(u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if len(contours) == 0:
        return None
    if len(contours) > 1:
        crop, (x0, y0) = largest_component(m)
        contours, _ = cv2.findContours(
            crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(x0, y0)
        )
    c = contours[0].reshape(-1, 2)
    if c.shape[0] < 2:
        return None
    # orientation: OpenCV's oriented area is positive for clockwise-on-screen (y-down) order
    if cv2.contourArea(c, oriented=True) < 0:
        c = np.concatenate([c[:1], c[:0:-1]])  # reverse, keeping the start pixel first
    # start at the topmost pixel, ties leftmost; OpenCV already starts outer contours at the
    # first pixel in raster order, so the sort only runs for unusual inputs
    ys = c[:, 1]
    y0 = ys.min()
    if c[0, 1] != y0 or c[0, 0] != c[ys == y0, 0].min():
        k = int(np.lexsort((c[:, 0], ys))[0])
        c = np.concatenate([c[k:], c[:k]])
    c = np.ascontiguousarray(c, dtype=np.int32)
    chain = chain_code(c)
    points = _resample_chain(c, chain, int(n_points))
    return Boundary(contour=c, chain=chain, points=points)
