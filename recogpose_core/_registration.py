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
observed sample when there are more than 64, ``fit_samples``; the final score uses all). Everything is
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
        xy = np.asarray(xy, dtype=np.float64)
        return self.label_xy.take(self._nearest_labels(xy[..., 0], xy[..., 1]), axis=0)

    def _nearest_labels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Label of the nearest contour pixel to each point ``(x, y)`` (two same-shape planes).

        The arithmetic of :meth:`nearest` on separate x and y planes (NumPy's loops over
        ``(..., 2)`` arrays broadcast against 2-vectors run two elements at a time).
        """
        h, w = self.labels.shape
        cx, cy = np.rint(x - float(self.origin[0])), np.rint(y - float(self.origin[1]))
        np.minimum(np.maximum(cx, 0.0, out=cx), w - 1, out=cx)  # np.clip, without its wrapper
        np.minimum(np.maximum(cy, 0.0, out=cy), h - 1, out=cy)
        flat = cy.astype(np.intp)
        flat *= w
        flat += cx.astype(np.intp)
        return self.labels.ravel().take(flat)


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
    px, py = np.ascontiguousarray(poly[..., 0]), np.ascontiguousarray(poly[..., 1])
    return _closest_on_planes(points, px, py)


def _closest_on_planes(points: np.ndarray, px: np.ndarray, py: np.ndarray):
    """:func:`_closest_on_polyline` with the polylines as x and y planes ``px, py`` (K, n).

    Same results as :func:`_closest_on_polyline`, bit for bit.
    """
    k, n = px.shape
    m = points.shape[0]
    o = points.astype(np.float32)
    # points as complex numbers: one outer difference and one abs give all K*m*n distances
    oc = o[:, 0] + np.complex64(1j) * o[:, 1]
    pc = px.astype(np.float32).ravel() + np.complex64(1j) * py.astype(np.float32).ravel()
    dist_v = np.abs(np.subtract.outer(oc, pc))  # (m, K * n), float32, no BLAS
    nearest = np.argmin(dist_v.reshape(m, k, n), axis=2).T  # (K, m)
    # segment j's direction, poly[j + 1] - poly[j]
    sx, sy = np.empty_like(px), np.empty_like(py)
    np.subtract(px[:, 1:], px[:, :-1], out=sx[:, :-1])
    np.subtract(px[:, 0], px[:, -1], out=sx[:, -1])
    np.subtract(py[:, 1:], py[:, :-1], out=sy[:, :-1])
    np.subtract(py[:, 0], py[:, -1], out=sy[:, -1])
    ox, oy = points[:, 0], points[:, 1]
    # the two segments at the nearest vertex, both at once: start[0] = nearest - 1, start[1] = nearest
    start = np.empty((2, k, m), nearest.dtype)
    np.subtract(nearest, 1, out=start[0])
    start[0][start[0] < 0] = n - 1  # (nearest - 1) % n
    start[1] = nearest
    flat_idx = start + np.arange(k)[:, None] * n
    x0, y0 = px.take(flat_idx), py.take(flat_idx)
    dx, dy = sx.take(flat_idx), sy.take(flat_idx)
    wx, wy = np.subtract(ox, x0, out=x0), np.subtract(oy, y0, out=y0)
    # t = clip((w . d) / max(|d|^2, 1e-12), 0, 1), with in-place temporaries
    t = wx * dx
    t += wy * dy
    den = dx * dx
    den += dy * dy
    t /= np.maximum(den, 1e-12, out=den)
    np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
    ex, ey = wx - t * dx, wy - t * dy
    ex *= ex
    ey *= ey
    ex += ey
    dist = np.sqrt(ex, out=ex)
    better = dist[1] < dist[0]
    return tuple(np.where(better, v[1], v[0]) for v in (start, t, dist))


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
    return _chamfer_planes(np.ascontiguousarray(p[..., 0]), np.ascontiguousarray(p[..., 1]), field)


def _chamfer_planes(px: np.ndarray, py: np.ndarray, field: BoundaryField):
    """:func:`symmetric_chamfer` of the registered points as x and y planes ``px, py`` (K, n)."""
    lbl = field._nearest_labels(px, py)
    ex, ey = px - field.label_xy[:, 0].take(lbl), py - field.label_xy[:, 1].take(lbl)
    fwd = np.sqrt(ex * ex + ey * ey).mean(axis=1)  # np.linalg.norm(p - near, axis=-1), planewise
    _, _, dist = _closest_on_planes(field.points, px, py)
    return fwd, dist.mean(axis=1)


def register_chamfer(points_units, boundary: Boundary | BoundaryField, *, iterations: int = 5,
                     fit_samples: int = 64) -> ChamferRegistration:
    """Register K library boundaries to one observed boundary by scale + translation.

    Parameters
    ----------
    points_units : ndarray of shape (K, n, 2)
        Library boundary points of the candidates (camera-frame units, x right, y up).
    boundary : Boundary or BoundaryField
        Observed boundary (image pixels), or its precomputed :func:`boundary_field`.
    iterations : int, keyword-only
        Refinement rounds after the closed-form start (0 keeps the start).
    fit_samples : int, keyword-only
        The refinement uses every ``ceil(m / fit_samples)``-th of the ``m`` observed samples
        (at most about ``fit_samples`` of them); the final score uses all ``m``.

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
    if int(fit_samples) != fit_samples or fit_samples < 3:
        raise ValueError(f"fit_samples must be an integer >= 3, got {fit_samples!r}")
    field = boundary if isinstance(boundary, BoundaryField) else boundary_field(boundary)
    k, n = q.shape[:2]
    if k == 0:
        z = np.zeros(0)
        return ChamferRegistration(np.zeros((0, 3)), z, z, z)
    a = _as_image_model(q)  # (K, n, 2): image-oriented model coordinates
    # the arithmetic runs on separate x and y planes (K, n) (NumPy's loops over (K, n, 2)
    # arrays broadcast against (K, 1, 2) ones run two elements at a time); the reductions keep
    # the orders of the (K, n, 2) sums: sequential along the points (``_sum_points``) and
    # NumPy's pairwise order over the interleaved (x, y) values (the ``pairs`` buffers)
    ax, ay = np.ascontiguousarray(a[..., 0]), np.ascontiguousarray(a[..., 1])
    obs = field.points  # (m, 2)
    m = obs.shape[0]

    # closed-form start: height ratio, centroid match
    lib_h = np.maximum(ay.max(axis=1) - ay.min(axis=1), 1e-9)
    s = field.height / lib_h
    a_sum = a.sum(axis=1)  # (K, 2); a.mean(axis=1) is a_sum / n
    t = obs.mean(axis=0)[None, :] - s[:, None] * (a_sum / n)
    s_lo, s_hi = 0.5 * s, 2.0 * s

    # the fit uses at most ~fit_samples observed samples (64: every other one of 100); the final score all
    obs_fit = obs[:: -(-m // int(fit_samples))]
    m_fit = obs_fit.shape[0]
    wf, wb = 0.5 / n, 0.5 / m_fit  # each direction weighs the same in the fit
    a_term, obs_term = wf * a_sum, wb * obs_fit.sum(axis=0)[None, :]
    ofx, ofy = obs_fit[:, 0], obs_fit[:, 1]
    lx, ly = field.label_xy[:, 0], field.label_xy[:, 1]
    rows, following = np.arange(k)[:, None] * n, np.roll(np.arange(n), -1)  # following[j] = (j + 1) % n
    fwd_pairs, bwd_pairs = np.empty((k, n, 2)), np.empty((k, m_fit, 2))
    for _ in range(int(iterations)):
        px, py = t[:, 0:1] + s[:, None] * ax, t[:, 1:2] + s[:, None] * ay
        lbl = field._nearest_labels(px, py)  # forward pairs (a_i -> contour pixel)
        nx, ny = lx.take(lbl), ly.take(lbl)
        seg, tt, _ = _closest_on_planes(obs_fit, px, py)  # backward pairs (o_j -> polyline)
        i0, i1 = rows + seg, rows + following.take(seg)
        a0x, a0y = ax.take(i0), ay.take(i0)
        abx, aby = a0x + tt * (ax.take(i1) - a0x), a0y + tt * (ay.take(i1) - a0y)  # (K, m) model points
        # weighted least squares over both pair sets: (a -> near) and (ab -> obs)
        sm = a_term + wb * _sum_points(abx, aby)  # weights sum to 1
        dm = wf * _sum_points(nx, ny) + obs_term
        fax, fay = ax - sm[:, 0:1], ay - sm[:, 1:2]
        bax, bay = abx - sm[:, 0:1], aby - sm[:, 1:2]
        np.multiply(fax, nx - dm[:, 0:1], out=fwd_pairs[..., 0])
        np.multiply(fay, ny - dm[:, 1:2], out=fwd_pairs[..., 1])
        np.multiply(bax, ofx - dm[:, 0:1], out=bwd_pairs[..., 0])
        np.multiply(bay, ofy - dm[:, 1:2], out=bwd_pairs[..., 1])
        num = wf * fwd_pairs.sum(axis=(1, 2)) + wb * bwd_pairs.sum(axis=(1, 2))
        np.multiply(fax, fax, out=fwd_pairs[..., 0])
        np.multiply(fay, fay, out=fwd_pairs[..., 1])
        np.multiply(bax, bax, out=bwd_pairs[..., 0])
        np.multiply(bay, bay, out=bwd_pairs[..., 1])
        den = np.maximum(wf * fwd_pairs.sum(axis=(1, 2)) + wb * bwd_pairs.sum(axis=(1, 2)), 1e-12)
        s = np.clip(num / den, s_lo, s_hi)
        t = dm - s[:, None] * sm

    px, py = t[:, 0:1] + s[:, None] * ax, t[:, 1:2] + s[:, None] * ay
    fwd, bwd = _chamfer_planes(px, py, field)
    reg = np.stack([s, t[:, 0], t[:, 1]], axis=-1)
    return ChamferRegistration(registration=reg, q_frame=0.5 * (fwd + bwd), forward=fwd, backward=bwd)


def _sum_points(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``np.stack([x, y], -1).sum(axis=1)`` of two (K, m) planes, as (K, 2).

    NumPy sums a (K, m, 2) array along its middle axis sequentially, point after point; so it
    does an (m, K, 2) array along its first axis, with long inner loops.
    """
    k, m = x.shape
    xy = np.empty((m, k, 2))
    xy[..., 0], xy[..., 1] = x.T, y.T
    return xy.sum(axis=0)
