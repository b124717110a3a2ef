"""Flow moments (eq 10), their distance D_F (eq 11) and the flow grid P* (eq 15).

The silhouette's optical flow ``F = (F^x, F^y)`` is summarised by low-degree moments about
the silhouette centroid ``(x̄, ȳ)`` (eq 10)::

    M_ij^c = sum_S (x - x̄)^i (y - ȳ)^j F^c(x, y) / sum_S |x - x̄|^i |y - ȳ|^j,   c in {x, y}

Each moment is a weighted mean of the flow component, so it has the units of the flow and
the positional powers cancel: dividing the flow by the silhouette height (``scale``) makes
the vector independent of the image scale of the person, so that library renders (a fixed
pixels-per-unit) and video (any distance to the camera) compare.

Which moments (the paper's "ten")
---------------------------------
Eq 10 with ``i, j >= 0, i + j <= 2`` lists six orders per component, twelve numbers; the
text says ten. The ten used by default (``relative=True``) are the first- and second-order
moments (``1 <= i + j <= 2``) of the flow *relative to its mean over the silhouette*: the
two zeroth-order moments ``M_00`` are exactly the mean flow, i.e. the translation of the
whole person across the image, which depends on the path walked and the camera rather than
the pose (library renders are pelvis-centred); subtracting it also removes the translation
from the second-order moments, whose weights do not sum to zero. First-order moments are
unchanged by the subtraction (their weights sum to zero about the centroid). The literal
twelve of eq 10 are ``orders=all_orders(2), relative=False``.
"""

from __future__ import annotations

import numpy as np

from ._errors import InputError

__all__ = [
    "all_orders",
    "moment_names",
    "flow_moments",
    "flow_distance",
    "grid_points",
    "silhouette_scale",
    "DEFAULT_ORDERS",
]


def all_orders(max_order: int = 2, *, min_order: int = 0) -> tuple[tuple[int, int], ...]:
    """Moment orders ``(i, j)`` with ``min_order <= i + j <= max_order``, by degree then i.

    >>> all_orders(2)
    ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
    """
    if max_order < 0 or min_order < 0 or min_order > max_order:
        raise InputError(f"moment orders need 0 <= min_order <= max_order, got {min_order}, {max_order}")
    return tuple((d - j, j) for d in range(min_order, max_order + 1) for j in range(d + 1))


DEFAULT_ORDERS: tuple[tuple[int, int], ...] = all_orders(2, min_order=1)
"""The default five orders per component (ten moments): ``1 <= i + j <= 2``."""


def moment_names(orders=DEFAULT_ORDERS) -> tuple[str, ...]:
    """Names of the entries of :func:`flow_moments`' vector: ``("Mx10", ..., "My02")``."""
    orders = _check_orders(orders)
    return tuple(f"M{c}{i}{j}" for c in "xy" for i, j in orders)


def _check_orders(orders) -> tuple[tuple[int, int], ...]:
    try:
        out = tuple((int(i), int(j)) for i, j in orders)
    except (TypeError, ValueError):
        raise InputError(f"orders must be a sequence of (i, j) integer pairs, got {orders!r}") from None
    if not out or any(i < 0 or j < 0 for i, j in out):
        raise InputError(f"orders must be a non-empty sequence of (i, j) with i, j >= 0, got {orders!r}")
    return out


def silhouette_scale(mask: np.ndarray, *, method: str = "height") -> float:
    """Size of a silhouette in pixels, to normalise flow by (``scale`` of :func:`flow_moments`).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
    method : {"height", "sqrt_area"}
        ``"height"``: rows spanned by the silhouette (bounding-box height);
        ``"sqrt_area"``: square root of the pixel count.

    Returns
    -------
    float
        0.0 for an empty mask.
    """
    mask = _check_mask(mask)
    if method == "height":
        rows = np.flatnonzero(mask.any(axis=1))
        return float(rows[-1] - rows[0] + 1) if rows.size else 0.0
    if method == "sqrt_area":
        return float(np.sqrt(np.count_nonzero(mask)))
    raise InputError(f"silhouette_scale method must be 'height' or 'sqrt_area', got {method!r}")


def _check_mask(mask) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise InputError(f"mask must have shape (H, W), got {m.shape}")
    if m.dtype != np.bool_:
        m = m.astype(bool)
    return m


def flow_moments(
    field: np.ndarray,
    mask: np.ndarray,
    *,
    max_order: int = 2,
    orders=None,
    scale: float | None = None,
    relative: bool = True,
) -> np.ndarray:
    """Flow moments of a silhouette (eq 10).

    Parameters
    ----------
    field : ndarray of shape (H, W, 2), float
        Flow ``(F^x, F^y)`` in pixels per frame (the ``Flow`` convention).
    mask : ndarray of shape (H, W), bool
        Silhouette S (restrict it to where the flow is valid before calling).
    max_order : int, default 2
        Used when ``orders`` is None: orders ``(i, j)`` with ``i + j <= max_order``
        (``i + j >= 1`` when ``relative``).
    orders : sequence of (int, int), optional
        Explicit moment orders; overrides ``max_order``.
    scale : float, optional
        The flow is divided by this (e.g. :func:`silhouette_scale`, the silhouette height
        in pixels, making the moments scale-invariant: body heights per frame). None: no
        division (pixels per frame).
    relative : bool, default True
        Subtract the silhouette's mean flow before taking the moments (removes the whole
        body's translation; see the module docstring).

    Returns
    -------
    ndarray of shape (2 * len(orders),), float32
        ``[M^x_o for o in orders] + [M^y_o for o in orders]`` (names: :func:`moment_names`).
        All zeros when the mask is empty. A moment whose denominator is zero (e.g. a
        silhouette one row tall for ``j > 0``) is 0.
    """
    f = np.asarray(field)
    if f.ndim != 3 or f.shape[2] != 2:
        raise InputError(f"flow field must have shape (H, W, 2), got {f.shape}")
    m = _check_mask(mask)
    if m.shape != f.shape[:2]:
        raise InputError(f"mask shape {m.shape} does not match the flow field's {f.shape[:2]}")
    if orders is None:
        orders = all_orders(int(max_order), min_order=1 if relative else 0)
    orders = _check_orders(orders)
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(f"scale must be a positive number of pixels, got {scale!r}")
    out = np.zeros(2 * len(orders), dtype=np.float64)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        return out.astype(np.float32)
    cols = np.flatnonzero(m.any(axis=0))
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    # Separable sums over the silhouette's box: sum_S X^i Y^j G = Y^j . (G @ X^i), so all
    # orders come from a few small matrix products on the box (no per-pixel lists).
    mc = m[y0:y1, x0:x1].astype(np.float64)  # (h, w)
    g = f[y0:y1, x0:x1].astype(np.float64) * mc[..., None]  # flow on S, 0 elsewhere
    n = mc.sum()
    xs = np.arange(x0, x1, dtype=np.float64)
    ys = np.arange(y0, y1, dtype=np.float64)
    dx = xs - (mc.sum(axis=0) * xs).sum() / n
    dy = ys - (mc.sum(axis=1) * ys).sum() / n
    top = max(max(i, j) for i, j in orders)
    powers = np.arange(top + 1, dtype=np.float64)[:, None]
    xp, yp = dx[None, :] ** powers, dy[None, :] ** powers  # (top+1, w), (top+1, h); 0**0 = 1
    num = np.matmul(yp, np.matmul(np.moveaxis(g, 2, 0), xp.T))  # (2, j, i): sum X^i Y^j F^c
    den = np.abs(yp) @ (mc @ np.abs(xp).T)  # (j, i): sum |X|^i |Y|^j
    ii = np.array([i for i, _ in orders])
    jj = np.array([j for _, j in orders])
    num, den = num[:, jj, ii], den[jj, ii]  # (2, K), (K,)
    if relative:  # moments of F - mean(F): subtract mean * sum X^i Y^j / den
        weight = (yp @ (mc @ xp.T))[jj, ii]
        # g.sum(axis=(0, 1)) adds the pixels in order, two components at a time; the last row of
        # the running sums is the same values, several times faster
        total = np.cumsum(g.reshape(-1, 2), axis=0)[-1]
        num = num - (total / n)[:, None] * weight[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        mom = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)  # (2, K)
    if scale is not None:
        mom /= float(scale)
    k = len(orders)
    out[:k] = mom[0]
    out[k:] = mom[1]
    return out.astype(np.float32)


def flow_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """D_F (eq 11): Euclidean distance between moment vectors.

    Parameters
    ----------
    a : ndarray of shape (D,) or (..., D)
        Query moment vector(s).
    b : ndarray of shape (E, D) or broadcastable against ``a``
        Library moment vectors.

    Returns
    -------
    ndarray, float64
        ``||a - b||_2`` over the last axis, broadcast (``(E,)`` for one query).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim == 0 or b.ndim == 0 or a.shape[-1] != b.shape[-1]:
        raise InputError(
            f"flow moment vectors must share their last dimension, got {a.shape} and {b.shape}"
        )
    d = b - a
    return np.sqrt(np.einsum("...k,...k->...", d, d))


def grid_points(mask: np.ndarray, *, target: int = 200) -> np.ndarray:
    """P* of eq 15: a low-resolution grid intersected with the silhouette.

    The grid step is ``max(1, round(sqrt(area / target)))`` pixels, so ``|P*|`` is close to
    ``target`` (about 200 in the paper) whatever the person's size; the grid is anchored at
    the silhouette's bounding box, offset by half a step.

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
    target : int, default 200
        Wanted number of points.

    Returns
    -------
    ndarray of shape (N, 2), int64
        Pixel coordinates ``(x, y)`` of the points, row by row (empty (0, 2) for an empty
        mask).
    """
    m = _check_mask(mask)
    if int(target) < 1:
        raise InputError(f"grid_points target must be >= 1, got {target!r}")
    area = int(np.count_nonzero(m))
    if area == 0:
        return np.zeros((0, 2), dtype=np.int64)
    step = max(1, int(round(np.sqrt(area / int(target)))))
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    y0, x0 = rows[0] + step // 2, cols[0] + step // 2
    sub = m[y0 : rows[-1] + 1 : step, x0 : cols[-1] + 1 : step]
    gy, gx = np.nonzero(sub)
    if gy.size == 0:  # thin silhouette missed by the grid: evenly chosen silhouette pixels
        ys, xs = np.nonzero(m)
        pick = np.unique(np.linspace(0, area - 1, min(int(target), area)).astype(np.int64))
        return np.stack([xs[pick], ys[pick]], axis=1).astype(np.int64)
    return np.stack([x0 + gx * step, y0 + gy * step], axis=1).astype(np.int64)
