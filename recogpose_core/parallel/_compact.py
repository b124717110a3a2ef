"""Compact, exact transfer form of mostly-zero image arrays (masks, flow fields) between processes.

A mask or a flow field of a frame is zero outside a box around the person (a flow estimator
with a region of interest leaves the field 0 and ``valid`` False outside the ROI's box). Sent
whole through a pipe, a 656x490 frame's flow is 2.5 MB, its mask and its ``valid`` plane
0.3 MB each; the box of the nonzero bytes, with bool planes packed 8 pixels a byte, is a few
percent of that. :func:`compact_array` keeps that box; :meth:`CompactArray.expand` rebuilds the
array bit for bit (zeros outside the box are all-zero bytes, so ``-0.0`` and NaN payloads inside
survive) into a fresh buffer of numpy's own allocation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CompactArray", "compact_array"]


@dataclass(frozen=True)
class CompactArray:
    """An array kept as the box of its nonzero bytes (see :func:`compact_array`).

    Attributes
    ----------
    shape : tuple of int
        Shape of the whole array, ``(H, W, ...)``.
    dtype : str
        Its dtype (``np.dtype(...).str``).
    box : (int, int, int, int)
        ``(y0, y1, x0, x1)``, half-open; empty (``y0 == y1``) for an all-zero array.
    data : ndarray
        The box's values, ``(y1 - y0, x1 - x0, ...)``; for a bool array the box's bits,
        packed (``np.packbits``, uint8).
    """

    shape: tuple
    dtype: str
    box: tuple
    data: np.ndarray

    def expand(self) -> np.ndarray:
        """The array, bit for bit: zeros with the box filled in.

        Returns
        -------
        ndarray of shape ``shape``, dtype ``dtype``
            A new C-contiguous array.
        """
        out = np.zeros(self.shape, np.dtype(self.dtype))
        y0, y1, x0, x1 = self.box
        if y1 > y0:
            if out.dtype == np.bool_:
                n = (y1 - y0) * (x1 - x0)
                cells = np.unpackbits(self.data, count=n * int(np.prod(self.shape[2:], dtype=np.int64)))
                out[y0:y1, x0:x1] = cells.view(np.bool_).reshape((y1 - y0, x1 - x0) + tuple(self.shape[2:]))
            else:
                out[y0:y1, x0:x1] = self.data
        return out


def compact_array(a: np.ndarray) -> CompactArray:
    """The box of ``a``'s nonzero bytes over its first two axes, bool planes bit-packed.

    Parameters
    ----------
    a : ndarray of shape (H, W, ...)
        Any fixed-size dtype.

    Returns
    -------
    CompactArray
        ``compact_array(a).expand()`` equals ``a`` bit for bit (same shape and dtype).
    """
    a = np.asarray(a)
    if a.ndim < 2:
        raise ValueError(f"compact_array needs an array of at least 2 dimensions, got shape {a.shape}")
    if a.dtype.hasobject:
        raise ValueError("compact_array needs a fixed-size dtype, not object")
    h, w = a.shape[:2]
    a = np.ascontiguousarray(a)
    pixel = a.dtype.itemsize * int(np.prod(a.shape[2:], dtype=np.int64))  # bytes per (y, x) cell
    # nonzero tests on the widest unsigned words that tile a row (rows) or a cell (columns)
    rows = np.zeros(0, np.int64)
    if a.size:
        rows = np.flatnonzero(np.bitwise_or.reduce(a.view(_word(w * pixel)).reshape(h, -1), axis=1))
    if rows.size == 0:
        box = (0, 0, 0, 0)
        data = np.zeros((0,), np.uint8)
    else:
        band = a[rows[0]:rows[-1] + 1].view(_word(pixel)).reshape(rows[-1] + 1 - rows[0], w, -1)
        cols = np.flatnonzero(np.bitwise_or.reduce(np.bitwise_or.reduce(band, axis=0), axis=1))
        box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        crop = a[box[0]:box[1], box[2]:box[3]]
        data = np.packbits(crop.reshape(-1).view(np.uint8)) if a.dtype == np.bool_ else np.ascontiguousarray(crop)
    return CompactArray(shape=tuple(int(d) for d in a.shape), dtype=a.dtype.str, box=box, data=data)


def _word(nbytes: int) -> np.dtype:
    """The widest unsigned integer dtype (<= 8 bytes) whose size divides ``nbytes``."""
    for size in (8, 4, 2):
        if nbytes % size == 0:
            return np.dtype(f"u{size}")
    return np.dtype(np.uint8)
