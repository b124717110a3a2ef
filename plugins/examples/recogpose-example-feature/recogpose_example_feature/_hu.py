"""Silhouette Hu-moment retrieval feature (an example of a third-party Feature plugin)."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import pydantic

from recogpose_core import Feature, InputError, Observation, StageParams

__all__ = ["HuMoments", "hu_descriptor"]

N_HU = 7
HU_FLOOR = 1e-10
"""Hu invariants much smaller than this count as 0 in the log scaling."""


def hu_descriptor(mask: np.ndarray) -> np.ndarray:
    """Log-scaled Hu moment invariants of a binary silhouette.

    Each of the seven Hu invariants ``h`` (OpenCV, from the binary image moments) is mapped
    to ``sign(h) * log10(1 + |h| / HU_FLOOR)``: for ``|h| >> HU_FLOOR`` this is
    ``log10|h| + 10`` (so all seven get comparable magnitudes), and unlike the plain
    ``log10|h|`` it is continuous through 0, so the near-zero higher invariants of
    symmetric shapes (1e-20 one way, -1e-22 the other) do not become large differences.

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
        Silhouette, True on the person; must not be empty.

    Returns
    -------
    ndarray of shape (7,), float32

    Raises
    ------
    ValueError
        ``mask`` is not 2-D.
    InputError
        ``mask`` has no foreground pixel (nothing to describe).
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"hu_descriptor: mask must have shape (H, W), got {mask.shape}")
    if not mask.any():
        raise InputError(
            "hu_moments: the silhouette mask is empty, so it has no Hu moments; "
            "describe only frames with a person (Observation.missing is False)"
        )
    moments = cv2.moments(mask.astype(np.uint8), binaryImage=True)
    hu = cv2.HuMoments(moments).reshape(N_HU)
    return (np.sign(hu) * np.log10(1.0 + np.abs(hu) / HU_FLOOR)).astype(np.float32)


class HuMoments(Feature):
    """Silhouette Hu moment invariants (log-scaled) with an L1 or L2 distance (example plugin)."""

    name = "hu_moments"

    class Params(StageParams):
        metric: Literal["l1", "l2"] = pydantic.Field(
            default="l1", description="Distance between log-scaled Hu vectors: 'l1' (sum of |d|) or 'l2' (Euclidean)."
        )

    def describe(self, observation: Observation) -> np.ndarray:
        """Hu descriptor of ``observation.mask.mask``.

        Returns
        -------
        ndarray of shape (7,), float32

        Raises
        ------
        InputError
            The observation's mask is empty.
        """
        try:
            return hu_descriptor(observation.mask.mask)
        except InputError as exc:
            raise InputError(f"frame {observation.index}: {exc}") from None

    def distances(self, query: np.ndarray, library: np.ndarray) -> np.ndarray:
        """Distance of one descriptor to many.

        Parameters
        ----------
        query : ndarray of shape (7,)
        library : ndarray of shape (E, 7)

        Returns
        -------
        ndarray of shape (E,), float64
        """
        query = np.asarray(query, dtype=np.float64)
        library = np.asarray(library, dtype=np.float64)
        if query.shape != (N_HU,):
            raise ValueError(f"hu_moments: query must have shape ({N_HU},), got {query.shape}")
        if library.ndim != 2 or library.shape[1] != N_HU:
            raise ValueError(f"hu_moments: library must have shape (E, {N_HU}), got {library.shape}")
        diff = library - query
        if self.params.metric == "l1":
            return np.abs(diff).sum(axis=1)
        return np.sqrt((diff * diff).sum(axis=1))
