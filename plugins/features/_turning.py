"""Turning-angle feature D_theta (section 2.3, eq 8).

Descriptor
----------
The silhouette's outer boundary is sampled at ``n`` points ``P_1..P_n`` spaced evenly by arc
length, ``P_1`` at the topmost pixel, progressing clockwise on screen
(:func:`recogpose_core.extract_boundary`). The descriptor is the *turning function*: the
tangent angle ``theta(P_i)`` at each point, integrated (unwrapped) from ``P_1``.

Angle convention (stated, as eq 8 leaves it open):

* angles are radians, counter-clockwise from image +x with the image y axis flipped to point
  *up* (the usual mathematical orientation);
* the tangent at ``P_i`` is the central chord ``P_{i+1} - P_{i-1}`` (cyclic);
* ``theta_1`` is the *absolute* tangent direction at the topmost point, wrapped to
  (-pi, pi]. It is **not** subtracted: like the paper's rotation-variant flow moments, the
  feature keeps the silhouette's orientation (upright people, section 2.1). At the topmost
  point of a clockwise boundary the tangent heads right, so ``theta_1`` is near 0, far from
  the wrap at +-pi, and no 2 pi ambiguity arises between shapes;
* ``theta_i = theta_1 + sum_{k=2..i} wrap(a_k - a_{k-1})``, i.e. the cumulative turning. A
  clockwise loop turns by -2 pi in total, so ``theta_n`` is close to ``theta_1 - 2 pi``.

Scale and translation invariance hold by construction: only directions of chords between
boundary points enter. D_theta (eq 8) is the mean absolute difference of two turning
functions compared point by point (same index ``i``), in radians.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import Feature, InputError, Observation, StageParams, resample_closed

from . import _blocks
from ._blocks import row_blocks

__all__ = ["TurningAngle", "turning_function"]


def turning_function(points) -> np.ndarray:
    """Integrated tangent angle at each of ``n`` evenly spaced boundary points (eq 8).

    Parameters
    ----------
    points : ndarray of shape (n, 2) or (..., n, 2)
        Boundary points in image coordinates ``(x, y)``, y down, in clockwise-on-screen
        order from the topmost point (``n >= 3``).

    Returns
    -------
    ndarray of shape (n,) or (..., n), float32
        ``theta_i`` in radians (convention in the module docstring).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 2 or p.shape[-1] != 2 or p.shape[-2] < 3:
        raise ValueError(f"points must have shape (..., n >= 3, 2), got {p.shape}")
    chord = np.roll(p, -1, axis=-2) - np.roll(p, 1, axis=-2)
    a = np.arctan2(-chord[..., 1], chord[..., 0])  # y flipped to point up
    turn = np.diff(a, axis=-1)
    turn = (turn + np.pi) % (2.0 * np.pi) - np.pi
    theta = np.empty_like(a)
    theta[..., 0] = a[..., 0]
    np.cumsum(turn, axis=-1, out=theta[..., 1:])
    theta[..., 1:] += a[..., :1]
    return theta.astype(np.float32)


def boundary_samples(observation: Observation, n_points: int, feature: str) -> np.ndarray:
    """``n_points`` evenly spaced boundary points of an observation, (n, 2) float64 pixels.

    Uses ``observation.boundary.points`` when it already has ``n_points`` samples, else
    resamples the full pixel contour (:func:`recogpose_core.resample_closed`), so the
    descriptor does not depend on the ``n_points`` the boundary was extracted with.
    """
    b = observation.boundary
    if b is None:
        raise InputError(
            f"feature {feature!r}: frame {observation.index} has no silhouette boundary (empty "
            "mask); mark the frame missing instead of describing it"
        )
    if b.points.shape[0] == n_points:
        return b.points.astype(np.float64)
    if b.contour.shape[0] < 2:
        raise InputError(f"feature {feature!r}: frame {observation.index} has a degenerate boundary")
    return resample_closed(b.contour, n_points)


class TurningAngle(Feature):
    """Turning-angle function of the silhouette boundary; D_theta = mean |theta - theta'| (eq 8)."""

    name = "turning_angle"

    class Params(StageParams):
        n_points: int = Field(
            64,
            ge=8,
            le=1024,
            description="Boundary samples n of eq 8 (the paper does not state n; 64 resolves limbs "
            "of a 100-300 px person while keeping a 60,000-entry library at 15 MB).",
        )

    def describe(self, observation: Observation) -> np.ndarray:
        """Turning function of the observation's boundary.

        Returns
        -------
        ndarray of shape (n_points,), float32
            ``theta_i`` (radians) at the ``n_points`` evenly spaced boundary points.
        """
        return turning_function(boundary_samples(observation, self.params.n_points, self.name))

    def _check(self, query, n_lib_cols):
        q = np.asarray(query, dtype=np.float32)
        n = self.params.n_points
        if q.shape != (n,):
            raise ValueError(f"turning_angle query must have shape ({n},), got {q.shape}")
        if n_lib_cols != n:
            raise ValueError(
                f"turning_angle library descriptors have {n_lib_cols} samples, the feature uses {n}; "
                "rebuild the library with the same [features.turning_angle] n_points"
            )
        return q

    def distances(self, query: np.ndarray, library: np.ndarray) -> np.ndarray:
        """D_theta (eq 8) of one turning function to many.

        Parameters
        ----------
        query : ndarray of shape (n,)
        library : ndarray of shape (E, n)

        Returns
        -------
        ndarray of shape (E,), float64
            Mean absolute difference, radians.
        """
        lib = np.asarray(library)
        if lib.ndim != 2:
            raise ValueError(f"turning_angle library must have shape (E, n), got {lib.shape}")
        return self.score(query, self.prepare(lib)).astype(np.float64)

    def prepare(self, library: np.ndarray) -> np.ndarray:
        """The library turning functions as one C-contiguous (E, n) float32 array.

        A float32 C-contiguous (memory-mapped) array is used as is, not copied.
        """
        lib = library if _is_ready(library) else np.ascontiguousarray(library, dtype=np.float32)
        if lib.ndim != 2:
            raise ValueError(f"turning_angle library must have shape (E, n), got {lib.shape}")
        return lib

    def score(self, query: np.ndarray, prepared: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """D_theta of ``query`` to every prepared entry (or ``rows``), (E,) or (R,) float32.

        Per block of ``_blocks.CACHE_ROWS`` entries (a few hundred KB, in cache): one
        ``cv2.absdiff`` against the query tiled to the block and an OpenCV row ``reduce``; no
        Python loop over entries, no (E, n) temporary, the same values as ``|a - b|`` summed
        row by row whatever the blocking.
        """
        n_lib = prepared.shape[0] if rows is None else np.asarray(rows).shape[0]
        q = self._check(query, prepared.shape[1])
        out = np.empty(n_lib, np.float32)
        tiled = np.ascontiguousarray(np.broadcast_to(q, (min(_blocks.CACHE_ROWS, max(n_lib, 1)), q.shape[0])))
        for b in row_blocks(n_lib, block=_blocks.CACHE_ROWS):
            lib = prepared[b] if rows is None else prepared[np.asarray(rows)[b]]
            lib = np.ascontiguousarray(lib, dtype=np.float32)
            diff = cv2.absdiff(lib, tiled[: lib.shape[0]])
            out[b] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
        out *= np.float32(1.0 / prepared.shape[1])
        return out


def _is_ready(a) -> bool:
    """A float32 C-contiguous ndarray (or memmap): usable without a copy."""
    return isinstance(a, np.ndarray) and a.dtype == np.float32 and a.flags.c_contiguous
