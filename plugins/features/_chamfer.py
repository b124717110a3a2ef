"""Half-chamfer feature D_chi (section 2.3, eq 9).

Descriptor
----------
The ``n`` evenly spaced boundary points (topmost first, clockwise), normalized for
translation and scale: the centroid of the ``n`` points is moved to the origin and
coordinates are divided by the silhouette *height* (extent of the pixel contour in y). Height
rather than width or area, because the height of a person changes little with the pose
while arm and leg spread change the width. Axes stay in image orientation (x right, y down);
units are fractions of the silhouette height.

Distance and its direction
--------------------------
Eq 9, ``D_chi(S, S') = 1/n sum_i min_j |P_i^S - P_j^S'|``, averages over the points of ``S``
the distance to the nearest point of ``S'``. Here ``S`` is the **library** shape and ``S'`` the
**observed** one: the observed point set is rasterized once per frame on a normalized grid
and its distance transform (``cv2.distanceTransform``, exact Euclidean) gives
``min_j |p - P_j^S'|`` for any ``p``, so the whole library is scored with ``E * n`` table
lookups (one vectorized ``cv2.remap``) and no per-pair loop. The other direction would need
one distance transform per library view. It also suits the data: rendered library
silhouettes are clean, so a library shape is penalized for every part that the observation
does not show, while observed segmentation debris far from the body does not enter.

Discretization (stated): the grid has ``grid_resolution`` cells per silhouette height and
spans ``+-grid_extent`` heights around the centroid. Query points are rounded to cells (their
distance transform is exact to those cell centres); library points are rounded to the
nearest cell as well (nearest lookup), so ``D_chi(S, S) = 0`` exactly and the error of any
other distance is at most ``1 / grid_resolution`` heights. Library points outside the grid
(rare: more than ``grid_extent`` heights from the centroid) are clamped to the border and the
clamping distance is added, an upper bound by the triangle inequality.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import Feature, Observation, StageParams

from . import _blocks
from ._blocks import row_blocks
from ._turning import boundary_samples

__all__ = ["HalfChamfer", "normalize_points", "PreparedChamfer"]


def normalize_points(points, height: float) -> np.ndarray:
    """Translate the centroid of ``points`` to the origin and divide by ``height``.

    Parameters
    ----------
    points : ndarray of shape (n, 2)
        Boundary points, pixels.
    height : float
        Silhouette height in pixels (> 0).

    Returns
    -------
    ndarray of shape (n, 2), float32
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape (n, 2), got {p.shape}")
    if not height > 0:
        raise ValueError(f"height must be positive, got {height}")
    return ((p - p.mean(axis=0)) / float(height)).astype(np.float32)


@dataclass(frozen=True)
class PreparedChamfer:
    """A library's half-chamfer descriptors as lookup maps on the normalized grid.

    Attributes
    ----------
    map_x, map_y : ndarray of shape (E, n), float32
        Grid cell (integer-valued) of each library point, clamped to the grid.
    excess : ndarray of shape (E,), float32
        Mean clamping distance per entry (heights); zero for entries inside the grid.
    grid_rows : tuple of (int, int), optional
        First and last grid row of the library the maps were made from (a part made by
        :meth:`take_rows` keeps its library's): the query's distance field is only needed there.
        None: every row.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    excess: np.ndarray
    grid_rows: tuple[int, int] | None = None

    def __len__(self) -> int:
        return int(self.map_x.shape[0])

    def take_rows(self, rows) -> "PreparedChamfer":
        """The entries ``rows`` (R,) as a prepared library of their own (contiguous copies)."""
        r = np.asarray(rows)
        return PreparedChamfer(map_x=np.ascontiguousarray(self.map_x[r]), map_y=np.ascontiguousarray(self.map_y[r]),
                               excess=np.ascontiguousarray(self.excess[r]), grid_rows=self.grid_rows)


def _lookup_sums(dt: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Row sums of ``dt[my, mx]`` for (R, n) integer-valued float32 maps, by ``cv2.remap``
    (nearest) and ``cv2.reduce``.

    ``cv2.remap`` needs maps under 32767 rows and columns, so ``g`` rows of ``n`` lookups are
    laid side by side per map row (a free reshape of the C-contiguous maps); the last
    ``R mod g`` rows go through a second, padded lookup, so the maps are never copied. The rows
    go through in blocks of about ``_blocks.CACHE_ROWS`` (the looked-up values of a block stay in
    the CPU cache between the remap and the reduce; each row's sum is the same whatever the
    blocking).

    Returns
    -------
    ndarray of shape (R,), float32
    """
    r, n = mx.shape
    g = max(1, min(32, 32000 // n))
    main = r - r % g
    step = g * max(1, min(_blocks.CACHE_ROWS // g, 32766))
    sums = np.empty(r, np.float32)
    for s in range(0, main, step):
        e = min(main, s + step)
        looked = cv2.remap(dt, mx[s:e].reshape((e - s) // g, g * n), my[s:e].reshape((e - s) // g, g * n),
                           cv2.INTER_NEAREST)
        sums[s:e] = cv2.reduce(looked.reshape(e - s, n), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
    if main < r:
        tx, ty = np.zeros((g, n), mx.dtype), np.zeros((g, n), my.dtype)
        tx[: r - main], ty[: r - main] = mx[main:], my[main:]
        looked = cv2.remap(dt, tx.reshape(1, g * n), ty.reshape(1, g * n), cv2.INTER_NEAREST)
        sums[main:] = cv2.reduce(looked.reshape(g, n)[: r - main], 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
    return sums


class HalfChamfer(Feature):
    """Half-chamfer distance D_chi of library boundary points to the observed boundary (eq 9)."""

    name = "half_chamfer"

    class Params(StageParams):
        n_points: int = Field(64, ge=8, le=1024, description="Boundary samples n of eq 9 (the paper does not state n).")
        grid_resolution: int = Field(
            100, ge=16, le=1000, description="Distance-transform cells per silhouette height (lookup precision 1/this)."
        )
        grid_extent: float = Field(
            1.25, gt=0.5, le=5.0, description="Half-size of the grid around the centroid, in silhouette heights."
        )

    @property
    def grid_size(self) -> int:
        """Cells per side of the square grid, ``2 * round(extent * resolution) + 1``."""
        return 2 * int(round(self.params.grid_extent * self.params.grid_resolution)) + 1

    def describe(self, observation: Observation) -> np.ndarray:
        """Normalized boundary points of the observation.

        Returns
        -------
        ndarray of shape (n_points, 2), float32
            Centroid-centred, divided by the contour height, image axes (y down).
        """
        pts = boundary_samples(observation, self.params.n_points, self.name)
        ys = observation.boundary.contour[:, 1]
        height = max(float(ys.max() - ys.min()), 1.0)
        return normalize_points(pts, height)

    # -- grid helpers -------------------------------------------------------------------------
    def _to_cells(self, points: np.ndarray) -> np.ndarray:
        """Normalized points (..., 2) -> float64 grid coordinates (..., 2), unrounded."""
        c = (self.grid_size - 1) / 2.0
        return np.asarray(points, dtype=np.float64) * self.params.grid_resolution + c

    def distance_field(self, query: np.ndarray, *, grid_rows: tuple[int, int] | None = None) -> np.ndarray:
        """Distance transform of one observed descriptor on the normalized grid.

        Parameters
        ----------
        query : ndarray of shape (n, 2)
            A :meth:`describe` output.
        grid_rows : tuple of (int, int), optional, keyword-only
            Compute only the grid rows from ``grid_rows[0]`` to ``grid_rows[1]`` (and those
            holding query points); the other rows are ``inf``. The rows computed are the same
            values as the whole grid's: the transform of a band of full-width rows holding
            every query point is the whole transform's band (each row's pass runs over the same
            columns). None: every row.

        Returns
        -------
        ndarray of shape (G, G), float32
            Distance (in silhouette heights) from each cell centre to the nearest query point
            (rounded to its cell).
        """
        q = np.asarray(query, dtype=np.float64)
        n = self.params.n_points
        if q.shape != (n, 2):
            raise ValueError(f"half_chamfer query must have shape ({n}, 2), got {q.shape}")
        g = self.grid_size
        cells = np.clip(np.rint(self._to_cells(q)), 0, g - 1).astype(np.intp)
        lo, hi = 0, g - 1
        if grid_rows is not None:
            lo = max(0, min(int(grid_rows[0]), int(cells[:, 1].min())))
            hi = min(g - 1, max(int(grid_rows[1]), int(cells[:, 1].max())))
        img = np.full((hi - lo + 1, g), 255, np.uint8)
        img[cells[:, 1] - lo, cells[:, 0]] = 0
        band = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        band *= np.float32(1.0 / self.params.grid_resolution)
        if hi - lo + 1 == g:
            return band
        dt = np.full((g, g), np.inf, np.float32)
        dt[lo : hi + 1] = band
        return dt

    def _field_of(self, query: np.ndarray, grid_rows: tuple[int, int] | None = None) -> np.ndarray:
        """:meth:`distance_field` of ``query`` over ``grid_rows``, reused when the last call had the
        same query and rows (a retriever scores one frame's query against several parts of the
        library)."""
        q = np.ascontiguousarray(query)
        key = (q.dtype.str, q.shape, q.tobytes(), grid_rows)
        last = getattr(self, "_last_field", None)
        if last is not None and last[0] == key:
            return last[1]
        dt = self.distance_field(q, grid_rows=grid_rows)
        dt.flags.writeable = False
        self._last_field = (key, dt)
        return dt

    def prepare(self, library: np.ndarray) -> PreparedChamfer:
        """Grid cells of every library point, computed once per library.

        Parameters
        ----------
        library : ndarray of shape (E, n, 2)
            :meth:`describe` outputs of the library views.
        """
        lib = np.asarray(library)
        n = self.params.n_points
        if lib.ndim != 3 or lib.shape[1:] != (n, 2):
            raise ValueError(
                f"half_chamfer library must have shape (E, {n}, 2), got {lib.shape}; rebuild the "
                "library with the same [features.half_chamfer] n_points"
            )
        g = self.grid_size
        e = lib.shape[0]
        map_x, map_y = np.empty((e, n), np.float32), np.empty((e, n), np.float32)
        excess = np.empty(e, np.float32)
        for b in row_blocks(e):  # float64 temporaries of one block only (memory-mapped libraries)
            cells = np.rint(self._to_cells(lib[b]))
            clamped = np.clip(cells, 0, g - 1)
            over = np.hypot(*(cells - clamped).transpose(2, 0, 1)) / self.params.grid_resolution
            excess[b] = over.mean(axis=1)
            map_x[b], map_y[b] = clamped[..., 0], clamped[..., 1]
        rows = (int(map_y.min()), int(map_y.max())) if map_y.size else None
        return PreparedChamfer(map_x=map_x, map_y=map_y, excess=excess, grid_rows=rows)

    def score(self, query: np.ndarray, prepared: PreparedChamfer, rows: np.ndarray | None = None) -> np.ndarray:
        """D_chi (eq 9) of every prepared library entry (or ``rows``) to the query.

        One distance transform of the query and one ``cv2.remap`` (nearest) over the
        ``E * n`` library points of each block of :data:`BLOCK_ROWS` entries, then a row mean.

        Returns
        -------
        ndarray of shape (E,) or (R,), float32
            Distances in silhouette heights.
        """
        if not isinstance(prepared, PreparedChamfer):
            prepared = self.prepare(prepared)
        dt = self._field_of(query, prepared.grid_rows)
        n_out = len(prepared) if rows is None else np.asarray(rows).shape[0]
        out = np.empty(n_out, np.float32)
        for b in row_blocks(n_out):  # one remap per block: bounded temporaries, under cv2's map limit
            if rows is None:
                mx, my, ex = prepared.map_x[b], prepared.map_y[b], prepared.excess[b]
            else:
                r = np.asarray(rows)[b]
                mx, my, ex = prepared.map_x[r], prepared.map_y[r], prepared.excess[r]
            out[b] = _lookup_sums(dt, np.ascontiguousarray(mx), np.ascontiguousarray(my)) * np.float32(1.0 / mx.shape[1]) + ex
        return out

    def distances(self, query: np.ndarray, library: np.ndarray) -> np.ndarray:
        """D_chi (eq 9) of many library descriptors (E, n, 2) to one query (n, 2).

        Returns
        -------
        ndarray of shape (E,), float64
            Mean over each library shape's points of the distance to the nearest query point,
            in silhouette heights.
        """
        return self.score(query, self.prepare(library)).astype(np.float64)
