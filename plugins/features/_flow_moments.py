"""Flow-moments feature D_F (section 2.1 and 2.3, eq 10-11).

Descriptor: the moment vector of :func:`recogpose_core.flow_moments` of the observation's
flow over its silhouette (restricted to where the flow is valid), the flow divided by the
silhouette's height in pixels so that renders and video of any scale compare. By default
the paper's "ten" moments: first and second order, of the flow relative to its mean over
the silhouette (docs/flow.md explains the choice; ``moments="absolute"`` gives eq 10's
literal twelve, zeroth order included).

No flow (first frame of a video, a frame after a lost one, or a flow valid nowhere on the
silhouette): the descriptor is the zero vector, and :meth:`FlowMoments.distances` of a zero
query is 0 for every entry: the feature abstains (all entries tie) instead of favouring
the library's stillest poses.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from recogpose_core import (
    Feature,
    InputError,
    Observation,
    StageParams,
    all_orders,
    flow_distance,
    flow_moments,
    moment_names,
    silhouette_scale,
)

from . import _blocks

__all__ = ["FlowMoments", "FlowMomentsParams"]


class FlowMomentsParams(StageParams):
    """Parameters of :class:`FlowMoments`."""

    moments: Literal["relative", "absolute"] = Field(
        "relative",
        description="'relative': moments of order 1..max_order of the flow minus its silhouette mean "
        "(the paper's ten for max_order=2); 'absolute': eq 10 literally, orders 0..max_order (twelve).",
    )
    max_order: int = Field(2, ge=1, le=4, description="Highest total order i + j of eq 10 (the paper: 2).")
    scale: Literal["height", "sqrt_area", "none"] = Field(
        "height",
        description="Divide the flow by the silhouette's height (or sqrt of its area) in pixels; 'none' keeps px/frame.",
    )


class FlowMoments(Feature):
    """Low-degree moments of the silhouette's optical flow; D_F = Euclidean distance (eq 10-11)."""

    name: ClassVar[str] = "flow_moments"
    Params: ClassVar[type[StageParams]] = FlowMomentsParams

    @property
    def orders(self) -> tuple[tuple[int, int], ...]:
        """The moment orders ``(i, j)`` used, per flow component."""
        p = self.params
        return all_orders(p.max_order, min_order=1 if p.moments == "relative" else 0)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the descriptor's entries (``"Mx10"``, ...)."""
        return moment_names(self.orders)

    @property
    def size(self) -> int:
        """Length of the descriptor (10 by default)."""
        return 2 * len(self.orders)

    def describe(self, observation: Observation) -> np.ndarray:
        """Moment vector of an observation's flow over its silhouette (eq 10).

        Parameters
        ----------
        observation : Observation
            Uses ``observation.mask.mask`` (H, W) bool and ``observation.flow.field``
            (H, W, 2) float32 px/frame (and ``flow.valid`` when set).

        Returns
        -------
        ndarray of shape (size,), float32
            Entries named by :attr:`names`; the zero vector when there is no flow or no
            silhouette (see the module docstring).
        """
        mask = observation.mask.mask
        flow = observation.flow
        if flow is None or not mask.any():
            return np.zeros(self.size, np.float32)
        if flow.field.shape[:2] != mask.shape:
            raise InputError(
                f"flow_moments: frame {observation.index} has a {flow.field.shape[:2]} flow for a "
                f"{mask.shape} mask; compute the flow on the same frames as the mask"
            )
        region = mask if flow.valid is None else mask & flow.valid
        if not region.any():
            return np.zeros(self.size, np.float32)
        scale = None if self.params.scale == "none" else silhouette_scale(mask, method=self.params.scale)
        return flow_moments(
            flow.field, region, orders=self.orders, scale=scale, relative=self.params.moments == "relative"
        )

    def prepare(self, library: np.ndarray) -> np.ndarray:
        """The library moment vectors as one C-contiguous float64 array, once per library.

        The values of the default preparation (float32), widened once here instead of in every
        frame's :meth:`distances`: the same distances, bit for bit, without an (E, size)
        conversion per frame.
        """
        return np.ascontiguousarray(np.asarray(library, dtype=np.float32), dtype=np.float64)

    def distances(self, query: np.ndarray, library: np.ndarray) -> np.ndarray:
        """D_F (eq 11) of one moment vector to many.

        Parameters
        ----------
        query : ndarray of shape (size,)
        library : ndarray of shape (E, size)

        Returns
        -------
        ndarray of shape (E,), float64
            Euclidean distances; all 0 when ``query`` is the zero vector (no flow observed).
        """
        q = np.asarray(query)
        lib = np.asarray(library)
        if q.shape != (self.size,):
            raise InputError(f"flow_moments query must have shape ({self.size},), got {q.shape}")
        if lib.ndim != 2 or lib.shape[1] != self.size:
            raise InputError(
                f"flow_moments library descriptors have shape {lib.shape}, the feature expects "
                f"(E, {self.size}); rebuild the library with the same [features.flow_moments] params"
            )
        if not q.any():
            return np.zeros(lib.shape[0], np.float64)
        if lib.dtype == np.float64 and lib.flags.c_contiguous:
            return _row_distances(q, lib)
        return flow_distance(q, lib)


def _row_distances(query: np.ndarray, library: np.ndarray) -> np.ndarray:
    """:func:`recogpose_core.flow_distance` of one query to a C-contiguous float64 library,
    bit for bit.

    The differences go through flat slices of ``_blocks.CACHE_ROWS`` rows against the query
    tiled once to that length (NumPy runs ``library - query``, an (E, D) array broadcast
    against a (D,) vector, D elements at a time); then the same ``einsum`` and square root.

    Parameters
    ----------
    query : ndarray of shape (D,)
    library : ndarray of shape (E, D), float64, C-contiguous

    Returns
    -------
    ndarray of shape (E,), float64
    """
    e, dim = library.shape
    step = max(1, min(_blocks.CACHE_ROWS, e)) * dim
    tiled = np.tile(np.asarray(query, dtype=np.float64), step // dim)
    d = np.empty(library.shape)
    flat_lib, flat_d = library.reshape(-1), d.reshape(-1)
    for s in range(0, e * dim, step):
        stop = min(e * dim, s + step)
        np.subtract(flat_lib[s:stop], tiled[: stop - s], out=flat_d[s:stop])
    out = np.einsum("...k,...k->...", d, d)
    return np.sqrt(out, out=out)
