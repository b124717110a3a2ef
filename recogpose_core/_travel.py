"""Forward-travel prior: people move the way they face (an addition to section 2.4).

The mirror line-of-sight inverse of a pose (section 3.4, Figure 5) has the same silhouette
and, under orthographic projection, the same image flow, so silhouettes and flow cannot tell
a person walking toward the camera from one walking away, facing it. Where the person
travels, the image can: approaching, the silhouette grows; moving right, it moves right. A
walker or runner faces the way they travel, so a candidate whose facing disagrees with the
observed travel direction is penalized.

Observed rates, per frame, from a least-squares line through a centred window of frames:

* approach rate ``a = d log h / dt`` (1/s; ``h`` the silhouette height): under perspective
  ``a = -V_z / Z`` with ``V_z`` the depth velocity (away from the camera) and ``Z`` the
  distance, so ``a > 0`` when approaching;
* lateral rate ``u = (dx/dt) / h`` (silhouette heights per second; ``x`` the silhouette
  centroid, image right): ``u = V_x / H`` for a person of height ``H``.

Cost of a candidate facing ``phi`` (degrees, 0 = toward the camera, 90 = image right, the
convention of :func:`~recogpose_core._motion_terms.facing_from_joints`)::

    travel(phi) = max(0, -a cos phi) + max(0, -u sin phi)

zero when the facing agrees with both rates' signs, growing with how fast the person
travels against it. A person standing or moving in place has ``a, u ~ 0``: no effect.
Gait makes ``h`` and ``x`` oscillate at the step frequency; a window of about one gait
cycle (1 s) averages that out.
"""

from __future__ import annotations

import numpy as np

__all__ = ["travel_rates", "travel_cost", "slope_from_sums"]


def _window_slopes(y: np.ndarray, half: int) -> np.ndarray:
    """Least-squares slope of ``y`` against the frame index over ``[i - half, i + half]`` (clipped)."""
    n = y.shape[0]
    t = np.arange(n, dtype=np.float64)
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones(n), t, t * t, y, t * y)]
    i = np.arange(n)
    lo, hi = np.maximum(0, i - half), np.minimum(n, i + half + 1)
    return slope_from_sums(*(v[hi] - v[lo] for v in c))


def slope_from_sums(s0, s1, s2, sy, sty):
    """Least-squares slope from the window sums of ``1, t, t^2, y, t y`` (arrays or scalars).

    A stream that keeps running (sequential) prefix sums of the five series gets the
    window sums, and so the slopes, bit for bit as :func:`_window_slopes` does.
    """
    den = s0 * s2 - s1 * s1
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (s0 * sty - s1 * sy) / den
    return np.where(den > 0, out, 0.0)


def travel_rates(heights, centres_x, *, fps: float, half_window_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Approach and lateral rates of a run of consecutive frames.

    Parameters
    ----------
    heights : array_like of shape (N,)
        Silhouette height per frame, pixels (> 0).
    centres_x : array_like of shape (N,)
        Silhouette centroid x per frame, pixels (image right).
    fps : float, keyword-only
        Frame rate.
    half_window_s : float, keyword-only
        Half-width of the regression window, seconds (at least one frame each side).

    Returns
    -------
    approach : ndarray of shape (N,), float64
        ``d log h / dt`` in 1/s (> 0: approaching the camera).
    lateral : ndarray of shape (N,), float64
        ``(dx / dt) / h`` in silhouette heights per second (> 0: moving to image right).
        Both are zero for fewer than three frames.
    """
    h = np.asarray(heights, dtype=np.float64)
    x = np.asarray(centres_x, dtype=np.float64)
    if h.ndim != 1 or x.shape != h.shape:
        raise ValueError(f"heights and centres_x must have the same shape (N,), got {h.shape} and {x.shape}")
    if not fps > 0 or not half_window_s > 0:
        raise ValueError(f"fps and half_window_s must be positive, got {fps} and {half_window_s}")
    if (h <= 0).any() or not np.isfinite(h).all() or not np.isfinite(x).all():
        raise ValueError("heights must be positive and heights and centres_x finite")
    n = h.shape[0]
    if n < 3:
        return np.zeros(n), np.zeros(n)
    half = max(1, int(round(half_window_s * fps)))
    approach = _window_slopes(np.log(h), half) * fps
    lateral = _window_slopes(x, half) * fps / h
    return approach, lateral


def travel_cost(facing_deg, approach: float, lateral: float) -> np.ndarray:
    """Disagreement of candidate facings with the observed travel direction (module docstring).

    Parameters
    ----------
    facing_deg : array_like of shape (K,)
        Candidate pelvis facings, degrees (0 = toward the camera, 90 = image right).
    approach, lateral : float
        The frame's rates from :func:`travel_rates`.

    Returns
    -------
    ndarray of shape (K,), float64
        ``max(0, -a cos phi) + max(0, -u sin phi)``, in 1/s.
    """
    phi = np.radians(np.asarray(facing_deg, dtype=np.float64))
    return np.maximum(0.0, -approach * np.cos(phi)) + np.maximum(0.0, -lateral * np.sin(phi))
