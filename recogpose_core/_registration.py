"""Chamfer registration of library boundaries to an observed silhouette (sections 2.3, 2.4).

Each retrieved candidate's library boundary points ``q`` (camera-frame units, x right, y up,
pelvis at the origin; ``PoseLibrary.boundary_points``) are matched to the observed boundary
(image pixels) by a scale and a translation, the 2D registration of ``CandidatePool``::

    u = tx + s * q_x,    v = ty - s * q_y

and scored by the *symmetric* chamfer distance, Q_frame of eq 12 (the generalization of the
half-chamfer distance of eq 9 to both directions), in pixels::

    Q = ( mean_i d(T(q_i), B_obs) + mean_j d(o_j, T(B_lib)) ) / 2

* forward term: library points ``T(q_i)`` to the observed boundary *pixels* (the full chain
  code contour), through one distance transform (with nearest-pixel labels) of the observed
  contour per frame, shared by all candidates;
* backward term: the observed boundary samples ``o_j`` (``Boundary.points``) to the
  registered library boundary *polyline* (closed, through the ``n`` library points).

Both terms measure distances to curves, so a perfect match scores 0 whatever the sampling
phase of the two point sets.

Fit: closed-form start (scale = ratio of the boundary heights, translation matching the
centroids of the evenly spaced samples), then ``iterations`` rounds of ICP-style refinement:
nearest-point correspondences in both directions (forward from the distance transform's
labels, backward by brute force over the polyline segments), each direction weighted equally,
and the weighted least-squares scale + translation in closed form (the fit uses every other
observed sample when there are more than 64; the final score uses all). Everything is
vectorized over the K candidates; no Python loop over candidates or points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._errors import InputError
from ._types import Boundary, check_array

__all__ = [
    "BoundaryField",
    "ChamferRegistration",
    "boundary_field",
    "symmetric_chamfer",
    "register_chamfer",
    "registered_image",
]


@dataclass(frozen=True)
class BoundaryField:
    """Per-frame lookup structure of an observed boundary (one distance transform).

    Attributes
    ----------
    origin : ndarray of shape (2,), int64
        Pixel ``(x, y)`` of the crop's top-left cell in the image.
    labels : ndarray of shape (h, w), int32
        Label of the nearest contour pixel of every crop cell.
    label_xy : ndarray of shape (L + 1, 2), float64
        Image pixel ``(x, y)`` of each label's contour pixel.
    points : ndarray of shape (m, 2), float64
        Evenly spaced observed boundary samples (image pixels), for the backward term.
    height : float
        Vertical extent of the observed contour, pixels.
    """

    origin: np.ndarray
    labels: np.ndarray
    label_xy: np.ndarray
    points: np.ndarray
    height: float

    def nearest(self, xy: np.ndarray) -> np.ndarray:
        """Nearest observed contour pixel to each of ``xy`` (..., 2) image points.

        Points outside the crop are clamped to its border first (the crop extends 15% of
        the silhouette height beyond the contour, where the nearest pixel barely changes).

        Returns
        -------
        ndarray of shape (..., 2), float64
        """
        h, w = self.labels.shape
        c = np.rint(xy - self.origin)
        cx = np.clip(c[..., 0], 0, w - 1).astype(np.intp)
        cy = np.clip(c[..., 1], 0, h - 1).astype(np.intp)
        return self.label_xy[self.labels[cy, cx]]


@dataclass(frozen=True)
class ChamferRegistration:
    """Registration of K candidates to one observed boundary.

    Attributes
    ----------
    registration : ndarray of shape (K, 3), float64
        ``(scale, tx, ty)`` as in :class:`~recogpose_core.CandidatePool`.
    q_frame : ndarray of shape (K,), float64
        Symmetric chamfer distance (pixels), the mean of ``forward`` and ``backward``.
    forward : ndarray of shape (K,), float64
        Mean distance of the registered library points to the observed contour, pixels.
    backward : ndarray of shape (K,), float64
        Mean distance of the observed samples to the registered library polyline, pixels.
    """

    registration: np.ndarray
    q_frame: np.ndarray
    forward: np.ndarray
    backward: np.ndarray

    def __len__(self) -> int:
        return int(self.q_frame.shape[0])


def boundary_field(boundary: Boundary, *, margin: float = 0.15) -> BoundaryField:
    """Distance transform (with nearest-pixel labels) of an observed boundary's contour.

    Parameters
    ----------
    boundary : Boundary
        Observed boundary (image pixels).
    margin : float, keyword-only
        Crop margin around the contour, as a fraction of its height.

    Returns
    -------
    BoundaryField
    """
    if not isinstance(boundary, Boundary):
        raise InputError(f"expected a Boundary, got {type(boundary).__name__}")
    c = boundary.contour.astype(np.int64)
    lo, hi = c.min(axis=0), c.max(axis=0)
    height = float(max(hi[1] - lo[1], 1))
    pad = int(np.ceil(margin * height)) + 2
    origin = lo - pad
    w, h = (hi - lo + 1 + 2 * pad).tolist()
    img = np.full((h, w), 255, np.uint8)
    rel = c - origin
    img[rel[:, 1], rel[:, 0]] = 0
    _, labels = cv2.distanceTransformWithLabels(img, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    label_xy = np.zeros((int(labels.max()) + 1, 2), np.float64)
    label_xy[labels[rel[:, 1], rel[:, 0]]] = c  # the zero pixels are the contour pixels
    return BoundaryField(
        origin=origin,
        labels=labels,
        label_xy=label_xy,
        points=boundary.points.astype(np.float64),
        height=height,
    )



def _closest_on_polyline(points: np.ndarray, poly: np.ndarray):
    """Closest point of each closed polyline to each query point.

    The nearest *vertex* is found by brute force over all vertices (one batched matrix
    product), then the closest point is searched on the two segments that meet there. This is
    the exact closest point except where two non-adjacent stretches of a boundary pass within
    half a sample spacing of the query point, where the error is below that half spacing.

    Parameters
    ----------
    points : ndarray of shape (m, 2)
    poly : ndarray of shape (K, n, 2)
        Closed polylines (the last vertex connects back to the first).

    Returns
    -------
    seg : ndarray of shape (K, m), int
        Index ``j`` of the closest segment ``poly[j] -> poly[(j+1) % n]``.
    t : ndarray of shape (K, m), float64
        Position along that segment in [0, 1].
    dist : ndarray of shape (K, m), float64
        Distance.
    """
    k, n = poly.shape[:2]
    p = poly.astype(np.float32)
    o = points.astype(np.float32)
    flat = p.reshape(k * n, 2)
    # points as complex numbers: one outer difference and one abs give all K*m*n distances
    oc = o[:, 0] + np.complex64(1j) * o[:, 1]
    pc = flat[:, 0] + np.complex64(1j) * flat[:, 1]
    dist_v = np.abs(np.subtract.outer(oc, pc))  # (m, K * n), float32, no BLAS
    nearest = np.argmin(dist_v.reshape(o.shape[0], k, n), axis=2).T  # (K, m)
    # the two segments at the nearest vertex, x and y as separate (K, m) planes (the same
    # elementwise arithmetic as on (K, m, 2) arrays, without gathers of 2-vectors)
    px, py = np.ascontiguousarray(poly[..., 0]), np.ascontiguousarray(poly[..., 1])  # (K, n)
    sx, sy = np.empty_like(px), np.empty_like(py)  # segment j's direction, poly[j + 1] - poly[j]
    np.subtract(px[:, 1:], px[:, :-1], out=sx[:, :-1])
    np.subtract(px[:, 0], px[:, -1], out=sx[:, -1])
    np.subtract(py[:, 1:], py[:, :-1], out=sy[:, :-1])
    np.subtract(py[:, 0], py[:, -1], out=sy[:, -1])
    ox, oy = points[:, 0][None, :], points[:, 1][None, :]
    rows = np.arange(k)[:, None] * n
    best = None
    for start in ((nearest - 1) % n, nearest):
        flat_idx = (rows + start).ravel()
        x0, y0 = px.take(flat_idx).reshape(k, -1), py.take(flat_idx).reshape(k, -1)
        dx, dy = sx.take(flat_idx).reshape(k, -1), sy.take(flat_idx).reshape(k, -1)
        wx, wy = ox - x0, oy - y0
        t = np.clip((wx * dx + wy * dy) / np.maximum(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
        ex, ey = wx - t * dx, wy - t * dy
        dist = np.sqrt(ex * ex + ey * ey)
        if best is None:
            best = (start, t, dist)
        else:
            better = dist < best[2]
            best = tuple(np.where(better, new, old) for new, old in zip((start, t, dist), best))
    return best


def registered_image(points_units: np.ndarray, registration) -> np.ndarray:
    """Library points (units, y up) in image pixels under one registration.

    ``u = tx + s q_x``, ``v = ty - s q_y`` (the 2D registration of ``CandidatePool``).

    Parameters
    ----------
    points_units : ndarray of shape (..., >= 2)
        Points in camera-frame units (x right, y up); columns past the second (depth) are ignored.
    registration : array-like of shape (3,)
        ``(s, tx, ty)``.

    Returns
    -------
    ndarray of shape (..., 2)
        ``(u, v)`` in pixels, in the dtype numpy gives ``tx + s * q_x`` (elementwise, no
        reduction: the same bits as writing the two expressions out).
    """
    s, tx, ty = registration
    return np.stack([tx + s * points_units[..., 0], ty - s * points_units[..., 1]], axis=-1)


def _as_image_model(points_units: np.ndarray) -> np.ndarray:
    """Library points (units, y up) to the model coordinates ``a = (q_x, -q_y)``."""
    a = np.array(points_units, dtype=np.float64)
    a[..., 1] *= -1.0
    return a


def symmetric_chamfer(points_px, field: BoundaryField) -> tuple[np.ndarray, np.ndarray]:
    """Forward and backward chamfer terms of already registered boundaries.

    Parameters
    ----------
    points_px : ndarray of shape (K, n, 2)
        Registered library boundary points, image pixels.
    field : BoundaryField

    Returns
    -------
    forward, backward : ndarray of shape (K,), float64
        Pixels; Q_frame is their mean.
    """
    p = np.asarray(points_px, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[1] < 3:
        raise ValueError(f"points_px must have shape (K, n >= 3, 2), got {p.shape}")
    fwd = np.linalg.norm(p - field.nearest(p), axis=-1).mean(axis=1)
    _, _, dist = _closest_on_polyline(field.points, p)
    return fwd, dist.mean(axis=1)


def register_chamfer(points_units, boundary: Boundary | BoundaryField, *, iterations: int = 5) -> ChamferRegistration:
    """Register K library boundaries to one observed boundary by scale + translation.

    Parameters
    ----------
    points_units : ndarray of shape (K, n, 2)
        Library boundary points of the candidates (camera-frame units, x right, y up).
    boundary : Boundary or BoundaryField
        Observed boundary (image pixels), or its precomputed :func:`boundary_field`.
    iterations : int, keyword-only
        Refinement rounds after the closed-form start (0 keeps the start).

    Returns
    -------
    ChamferRegistration
        ``registration`` (K, 3) ``(s, tx, ty)`` with ``u = tx + s q_x``, ``v = ty - s q_y``,
        and the symmetric chamfer distance ``q_frame`` (K,) in pixels (Q_frame, eq 12).
    """
    q = check_array("register_chamfer", "points_units", points_units, (None, None, 2), np.float64, copy_readonly=False)
    if q.shape[1] < 3:
        raise ValueError(f"points_units must have at least 3 points per candidate, got {q.shape[1]}")
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations must be a non-negative integer, got {iterations!r}")
    field = boundary if isinstance(boundary, BoundaryField) else boundary_field(boundary)
    k, n = q.shape[:2]
    if k == 0:
        z = np.zeros(0)
        return ChamferRegistration(np.zeros((0, 3)), z, z, z)
    a = _as_image_model(q)  # (K, n, 2): image-oriented model coordinates
    obs = field.points  # (m, 2)
    m = obs.shape[0]

    # closed-form start: height ratio, centroid match
    lib_h = np.maximum(a[..., 1].max(axis=1) - a[..., 1].min(axis=1), 1e-9)
    s = field.height / lib_h
    t = obs.mean(axis=0)[None, :] - s[:, None] * a.mean(axis=1)
    s_lo, s_hi = 0.5 * s, 2.0 * s

    # the fit uses at most ~64 observed samples (every other one of 100); the final score all
    obs_fit = obs[:: -(-m // 64)]
    m_fit = obs_fit.shape[0]
    wf, wb = 0.5 / n, 0.5 / m_fit  # each direction weighs the same in the fit
    for _ in range(int(iterations)):
        p = t[:, None, :] + s[:, None, None] * a
        near = field.nearest(p)  # forward pairs (a_i -> contour pixel)
        seg, tt, _ = _closest_on_polyline(obs_fit, p)  # backward pairs (o_j -> polyline)
        rows = np.arange(k)[:, None]
        a0 = a[rows, seg]
        ab = a0 + tt[..., None] * (a[rows, (seg + 1) % n] - a0)  # (K, m, 2) model points
        # weighted least squares over both pair sets: (a -> near) and (ab -> obs)
        sm = wf * a.sum(axis=1) + wb * ab.sum(axis=1)  # weights sum to 1
        dm = wf * near.sum(axis=1) + wb * obs_fit.sum(axis=0)[None, :]
        fa, ba = a - sm[:, None, :], ab - sm[:, None, :]
        num = wf * (fa * (near - dm[:, None, :])).sum(axis=(1, 2)) + wb * (ba * (obs_fit[None] - dm[:, None, :])).sum(axis=(1, 2))
        den = np.maximum(wf * (fa * fa).sum(axis=(1, 2)) + wb * (ba * ba).sum(axis=(1, 2)), 1e-12)
        s = np.clip(num / den, s_lo, s_hi)
        t = dm - s[:, None] * sm

    p = t[:, None, :] + s[:, None, None] * a
    fwd, bwd = symmetric_chamfer(p, field)
    reg = np.stack([s, t[:, 0], t[:, 1]], axis=-1)
    return ChamferRegistration(registration=reg, q_frame=0.5 * (fwd + bwd), forward=fwd, backward=bwd)
