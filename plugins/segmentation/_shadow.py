"""Cast-shadow test in HSV against the background model (not in the paper).

A cast shadow darkens the background it falls on and leaves its chromaticity: in HSV, the
value drops by a bounded ratio while hue and saturation stay (Cucchiara et al., "Detecting
moving objects, ghosts, and shadows in video streams", IEEE PAMI 2003). A pixel is shadow
when

* ``lo <= V / mu_V <= hi`` (darker than the background, but not black),
* ``-max_saturation_drop <= S - mu_S <= max_saturation`` (the drop bound defaults to
  ``max_saturation``: the symmetric test; outdoors a shadow on sunlit grass or leaves loses
  much of its saturation, 0.17-0.19 in the median on the Sports2D demo clip, while it keeps
  its hue and texture), and
* ``|H - mu_H| min(S, mu_S) <= max_hue``: the chroma-weighted hue difference of eq 1, in
  turns (hue counts only as far as both colours are saturated).

* the background's texture shows through: over a ``window`` x ``window`` neighbourhood the
  frame's value correlates with the background's (normalized cross-correlation >=
  ``min_correlation``) and the background has texture to correlate (local standard
  deviation of ``mu_V`` >= ``min_texture``).

The colour tests alone fail the classic way: a grey garment a little darker than a grey
background looks like a shadow (measured: up to a third of a body lost on the synthetic
clips). A shadow keeps the texture of what it falls on, a garment replaces it, so the
texture test tells them apart where the background has texture (grass, paving joints,
gravel); on a textureless background a shadow stays foreground, as without the test.

The paper reports shadow artifacts around the feet (Figure 2) and trades them against
missed body parts through nu and z_V; this test removes them from the foreground evidence
instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._background import HSVBackgroundModel

__all__ = ["ShadowTest", "shadow_mask"]


@dataclass(frozen=True)
class ShadowTest:
    """The shadow test of one background model, its per-pixel background terms precomputed.

    Build with :meth:`make` once per model; :meth:`apply` per frame.

    Attributes
    ----------
    model : HSVBackgroundModel
    inv_mu_v : ndarray (H, W) float32
        ``1 / max(mu_V, 1/255)``.
    mean_b, std_b : ndarray (H, W) float32
        Window mean and standard deviation of ``mu_V``.
    textured : ndarray (H, W) bool
        ``std_b >= min_texture``.
    value_ratio, max_hue, max_saturation, window, min_correlation, max_saturation_drop : see
        :func:`shadow_mask`
    """

    model: HSVBackgroundModel
    inv_mu_v: np.ndarray
    mean_b: np.ndarray
    std_b: np.ndarray
    textured: np.ndarray
    value_ratio: tuple[float, float]
    max_hue: float
    max_saturation: float
    window: int
    min_correlation: float
    max_saturation_drop: float | None = None

    @classmethod
    def make(cls, model: HSVBackgroundModel, *, value_ratio: tuple[float, float], max_hue: float,
             max_saturation: float, window: int = 7, min_correlation: float = 0.5,
             min_texture: float = 0.01, max_saturation_drop: float | None = None) -> "ShadowTest":
        lo, hi = (float(x) for x in value_ratio)
        if not 0.0 < lo < hi <= 1.0:
            raise ValueError(f"value_ratio must satisfy 0 < lo < hi <= 1, got {value_ratio}")
        if int(window) < 3 or int(window) % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {window}")
        f32 = np.float32
        mu_v = np.ascontiguousarray(model.mean[2])
        mb = _box(mu_v, int(window))
        std_b = np.sqrt(np.maximum(_box(mu_v * mu_v, int(window)) - mb * mb, f32(0)))
        return cls(model=model, inv_mu_v=f32(1) / np.maximum(mu_v, f32(1 / 255)), mean_b=mb, std_b=std_b,
                   textured=std_b >= f32(min_texture), value_ratio=(lo, hi), max_hue=float(max_hue),
                   max_saturation=float(max_saturation), window=int(window), min_correlation=float(min_correlation),
                   max_saturation_drop=None if max_saturation_drop is None else float(max_saturation_drop))

    def apply(self, codes: np.ndarray) -> np.ndarray:
        """Shadow pixels of one frame's HSV codes (H, W, 3) uint8 -> (H, W) bool."""
        m = self.model
        if codes.ndim != 3 or codes.shape[:2] != m.hue_offset.shape or codes.dtype != np.uint8:
            raise ValueError(f"shadow test: codes {codes.shape} {codes.dtype} do not match the model {m.hue_offset.shape}")
        f32 = np.float32
        lo, hi = self.value_ratio
        mu_h, mu_s, mu_v = m.mean
        v = codes[..., 2].astype(f32)
        v *= f32(1 / 255)
        ratio = v * self.inv_mu_v
        out = (ratio >= lo) & (ratio <= hi) & self.textured
        s = codes[..., 1].astype(f32)
        s *= f32(1 / 255)
        if self.max_saturation_drop is None:
            out &= np.abs(s - mu_s) <= self.max_saturation
        else:
            ds = s - mu_s
            out &= (ds <= self.max_saturation) & (ds >= -self.max_saturation_drop)
        h = (codes[..., 0] + m.hue_offset).astype(f32)  # uint8 add wraps: linearized hue
        h *= f32(1 / 256)
        out &= np.abs(h - mu_h) * np.minimum(s, mu_s) <= self.max_hue
        if not out.any():
            return out
        w = self.window
        mv = _box(v, w)
        var_v = np.maximum(_box(v * v, w) - mv * mv, f32(0))
        cov = _box(v * mu_v, w) - mv * self.mean_b
        ncc = cov / np.maximum(np.sqrt(var_v) * self.std_b, f32(1e-6))
        out &= ncc >= self.min_correlation
        return out


def _box(a: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_32F, (window, window), borderType=cv2.BORDER_REFLECT)


def shadow_mask(codes: np.ndarray, model: HSVBackgroundModel, *, value_ratio: tuple[float, float],
                max_hue: float, max_saturation: float, window: int = 7, min_correlation: float = 0.5,
                min_texture: float = 0.01, max_saturation_drop: float | None = None) -> np.ndarray:
    """Pixels whose colour is a darkened copy of the background's (module docstring).

    One-shot form of :class:`ShadowTest` (which precomputes the background's terms for many
    frames).

    Parameters
    ----------
    codes : ndarray of shape (H, W, 3), uint8
        HSV codes of the frame (``hsv_codes``), hue not linearized.
    model : HSVBackgroundModel
    value_ratio : (float, float), keyword-only
        ``(lo, hi)`` bounds of ``V / mu_V``, ``0 < lo < hi <= 1``.
    max_hue : float, keyword-only
        Largest chroma-weighted hue difference (turns x saturation).
    max_saturation : float, keyword-only
        Largest saturation difference (unit saturation).
    max_saturation_drop : float, optional, keyword-only
        Largest saturation *drop* ``mu_S - S`` (default: ``max_saturation``).
    window : int, keyword-only
        Side of the texture window (odd, >= 3).
    min_correlation : float, keyword-only
        Smallest normalized cross-correlation of frame and background value in the window.
    min_texture : float, keyword-only
        Smallest local standard deviation of the background's value (unit V) for the
        correlation to count; below it a pixel is never shadow.

    Returns
    -------
    ndarray of shape (H, W), bool
    """
    return ShadowTest.make(model, value_ratio=value_ratio, max_hue=max_hue, max_saturation=max_saturation,
                           window=window, min_correlation=min_correlation, min_texture=min_texture,
                           max_saturation_drop=max_saturation_drop).apply(codes)
