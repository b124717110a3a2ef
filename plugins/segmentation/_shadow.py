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

from dataclasses import dataclass, field

import cv2
import numpy as np

from ._background import HSVBackgroundModel, _in_blocks, unit_plane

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
    _bounds : (ndarray (H, W, 3) uint8, ndarray (H, W, 3) uint8)
        Per-pixel code intervals of the value and saturation tests (:meth:`_code_bounds`).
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
    _bounds: tuple = field(default=None, repr=False, compare=False)
    _mu_v_pad: np.ndarray | None = field(default=None, repr=False, compare=False)
    _exact: bool | None = field(default=None, repr=False, compare=False)

    @classmethod
    def make(cls, model: HSVBackgroundModel, *, value_ratio: tuple[float, float], max_hue: float,
             max_saturation: float, window: int = 7, min_correlation: float = 0.5,
             min_texture: float = 0.01, max_saturation_drop: float | None = None,
             threads: int = 1) -> "ShadowTest":
        lo, hi = (float(x) for x in value_ratio)
        if not 0.0 < lo < hi <= 1.0:
            raise ValueError(f"value_ratio must satisfy 0 < lo < hi <= 1, got {value_ratio}")
        if int(window) < 3 or int(window) % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {window}")
        f32 = np.float32
        mu_v = np.ascontiguousarray(model.mean[2])
        mb = _box(mu_v, int(window))
        std_b = np.sqrt(np.maximum(_box(mu_v * mu_v, int(window)) - mb * mb, f32(0)))
        out = cls(model=model, inv_mu_v=f32(1) / np.maximum(mu_v, f32(1 / 255)), mean_b=mb, std_b=std_b,
                  textured=std_b >= f32(min_texture), value_ratio=(lo, hi), max_hue=float(max_hue),
                  max_saturation=float(max_saturation), window=int(window), min_correlation=float(min_correlation),
                  max_saturation_drop=None if max_saturation_drop is None else float(max_saturation_drop))
        object.__setattr__(out, "_bounds", out._code_bounds(threads=threads))
        return out

    def _value_ratio(self, vc: np.ndarray) -> np.ndarray:
        """``V / mu_V`` of value codes (H, W) as :meth:`apply` computes it (float32)."""
        v = vc.astype(np.float32)
        v *= np.float32(1 / 255)
        return v * self.inv_mu_v

    def _saturation_ok(self, sc: np.ndarray, *, upper: bool) -> np.ndarray:
        """The saturation test of saturation codes (H, W), as a monotone half: ``upper``
        False is true from the interval's lower end on, True up to its upper end."""
        mu_s = self.model.mean[1]
        s = sc.astype(np.float32)
        s *= np.float32(1 / 255)
        ds = s - mu_s
        if self.max_saturation_drop is None:
            inside = np.abs(ds) <= self.max_saturation
            return inside | (ds <= 0) if upper else inside | (ds >= 0)
        return ds <= self.max_saturation if upper else ds >= -self.max_saturation_drop

    def _code_bounds(self, *, threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel code intervals of the value and saturation tests (and ``textured``).

        Both tests are monotone in the code (float rounding is monotone): ``V / mu_V`` and
        ``S - mu_S`` never decrease with the code, so each test holds on an interval of
        codes, found by binary search on the very expressions of the test. Returns ``lower,
        upper`` of shape (H, W, 3) uint8 for ``cv2.inRange`` over (H, S, V) codes; hue is
        not bounded, an empty interval is ``[1, 0]``. The four searches run in ``threads``
        threads (numpy releases the GIL; each is computed alone, the same bits).
        """
        lo, hi = self.value_ratio
        shape = self.inv_mu_v.shape

        def first(pred) -> np.ndarray:
            # smallest code c in 0..256 with pred(c) true (256: none); pred monotone up
            a = np.zeros(shape, np.int32)
            b = np.full(shape, 256, np.int32)
            while True:
                open_ = a < b
                if not open_.any():
                    return a
                mid = (a + b) // 2
                ok = pred(np.minimum(mid, 255).astype(np.uint8)) & open_
                b = np.where(ok, mid, b)
                a = np.where(open_ & ~ok, mid + 1, a)

        preds = (lambda c: self._value_ratio(c) >= lo, lambda c: ~(self._value_ratio(c) <= hi),
                 lambda c: self._saturation_ok(c, upper=False), lambda c: ~self._saturation_ok(c, upper=True))
        found = [None] * len(preds)

        def search(k: int) -> None:
            found[k] = first(preds[k])

        _in_blocks(search, range(len(preds)), threads=threads)
        v_lo, v_hi, s_lo, s_hi = found[0], found[1] - 1, found[2], found[3] - 1
        empty = ~self.textured | (v_lo > v_hi) | (s_lo > s_hi)
        lower = np.stack([np.zeros(shape, np.int32), s_lo, v_lo], axis=-1)
        upper = np.stack([np.full(shape, 255, np.int32), s_hi, v_hi], axis=-1)
        lower[empty], upper[empty] = 1, 0
        return lower.clip(0, 255).astype(np.uint8), upper.clip(0, 255).astype(np.uint8)

    def apply(self, codes: np.ndarray, *, box: tuple[int, int, int, int] | None = None,
              where: np.ndarray | None = None) -> np.ndarray:
        """Shadow pixels of one frame's HSV codes (H, W, 3) uint8 -> (H, W) bool.

        The value and saturation tests are one ``cv2.inRange`` against the per-pixel code
        intervals of :meth:`make`; the hue and texture tests are evaluated on the pixels
        that pass them only (a few percent of the frame; the texture test's window sums are
        box filters over the frame, or over ``box`` and the window's half width around it,
        or with ``where`` sums over each tested pixel's window alone). The same pixels as
        :meth:`apply_reference`, to the bit.

        Parameters
        ----------
        codes : ndarray of shape (H, W, 3), uint8
        box : (y0, y1, x0, x1), optional, keyword-only
            Test only this window of the frame.
        where : ndarray of shape (H, W), bool, optional, keyword-only
            Test only these pixels (the others come out False).

        Returns
        -------
        ndarray of shape (H, W), or (y1 - y0, x1 - x0) with ``box``, bool
            With ``box``, ``apply(codes)[y0:y1, x0:x1]``; with ``where``, ``apply(codes) &
            where``; both to the bit. The box filters run on the window padded by the half
            width with the frame's own pixels (reflected only at the frame's edges, as over
            the whole frame); a single pixel's sums are the float64 sums of its reflected
            window's float32 values scaled by ``1 / window^2``, what ``cv2.boxFilter``
            computes: the sums of these planes (codes / 255, their squares and products with
            mu_V) are exact in float64 (:meth:`_sums_exact`; else the test runs over the
            whole frame), so they depend neither on where a row starts nor on the order of
            the terms.
        """
        h_img, w_img = self._check(codes)
        y0, y1, x0, x1 = (0, h_img, 0, w_img) if box is None else (int(b) for b in box)
        if not (0 <= y0 < y1 <= h_img and 0 <= x0 < x1 <= w_img):
            raise ValueError(f"shadow test: box {box} is not a window of the {h_img}x{w_img} frame")
        if box is not None and (y0, y1, x0, x1) != (0, h_img, 0, w_img) and not self._sums_exact():
            # the box filters' running sums might round differently on a window: the frame's
            out = self.apply(codes, where=where)[y0:y1, x0:x1]
            return np.ascontiguousarray(out)
        r = self.window // 2
        # (else a window reflected more than once, or sums of the planes that float64 might round)
        sparse = where is not None and min(h_img, w_img) > r and self._sums_exact()
        f32 = np.float32
        lower, upper = self._bounds
        win = (slice(y0, y1), slice(x0, x1))
        out = cv2.inRange(codes[win], lower[win], upper[win])
        if where is not None:
            if where.shape != (h_img, w_img) or where.dtype != bool:
                raise ValueError(f"shadow test: where must be an ({h_img}, {w_img}) bool array, got {where.shape} {where.dtype}")
            out = cv2.bitwise_and(out, where[win].view(np.uint8))
        idx = np.flatnonzero(out.view(bool))  # in the window (a bool view: numpy's fast nonzero)
        out = np.zeros(out.shape, bool)
        if idx.size == 0:
            return out
        if box is None:
            at = idx
        else:
            wy, wx = np.divmod(idx, x1 - x0)
            at = (wy + y0) * w_img + (wx + x0)  # in the frame
        keep = self._hue_ok(codes, at)
        idx, at = idx[keep], at[keep]
        if idx.size and sparse:
            # each candidate's window in the frame padded by the half width (reflected, as the
            # box filter's border): its pixels are the window's top-left corner plus offsets
            pw = w_img + 2 * r
            wy, wx = np.divmod(at, w_img)
            d = np.arange(2 * r + 1)
            nb = (wy * pw + wx)[:, None] + (d[:, None] * pw + d[None, :]).ravel()[None, :]  # (K, window^2)
            vpad = cv2.copyMakeBorder(cv2.extractChannel(codes, 2), r, r, r, r, cv2.BORDER_REFLECT)
            v = unit_plane(vpad.ravel()[nb], 1 / 255)
            planes = np.stack([v, v * v, v * self._padded_mu_v().ravel()[nb]]).astype(np.float64)  # (3, K, window^2)
            sums = (planes @ np.ones(planes.shape[2])) * (1.0 / (self.window * self.window))  # exact sums, any order
            idx = idx[self._texture_ok(*sums.astype(f32), at)]
        elif idx.size:
            py0, py1, px0, px1 = max(0, y0 - r), min(h_img, y1 + r), max(0, x0 - r), min(w_img, x1 + r)
            v = unit_plane(cv2.extractChannel(codes[py0:py1, px0:px1], 2), 1 / 255)
            if box is None:
                pad_at = at
            else:
                wy, wx = np.divmod(at, w_img)
                pad_at = (wy - py0) * (px1 - px0) + (wx - px0)
            sums = [_box(a, self.window).ravel()[pad_at] for a in (v, v * v, v * self.model.mean[2][py0:py1, px0:px1])]
            idx = idx[self._texture_ok(*sums, at)]
        out.ravel()[idx] = True
        return out

    def _sums_exact(self) -> bool:
        """Whether float64 sums of the window's V, V^2 and V mu_V planes are exact in any order:
        every term a multiple of 2^-46 (codes / 255 are multiples of 2^-31 from 1/255 on; a
        product with a nonzero mu_V >= 2^-14 of 2^-46) and a window's sum below 2^7, so 53 bits
        hold every partial sum. A mean value code under 2^-14 * 255 = 0.016 (possible only
        with more than 320 model frames) is not: then the sparse sums are not used."""
        if self._exact is None:
            mu_v = self.model.mean[2]
            exact = not np.any((mu_v > 0) & (mu_v < np.float32(2.0**-14))) and self.window * self.window < 128
            object.__setattr__(self, "_exact", exact)
        return self._exact

    def _padded_mu_v(self) -> np.ndarray:
        """``mu_V`` padded by the window's half width as the box filter's border reflects it
        (H + 2r, W + 2r) float32, made once."""
        if self._mu_v_pad is None:
            r = self.window // 2
            pad = cv2.copyMakeBorder(np.ascontiguousarray(self.model.mean[2]), r, r, r, r, cv2.BORDER_REFLECT)
            object.__setattr__(self, "_mu_v_pad", pad)
        return self._mu_v_pad

    def _check(self, codes: np.ndarray) -> tuple[int, int]:
        shape = self.model.hue_offset.shape
        if codes.ndim != 3 or codes.shape[:2] != shape or codes.dtype != np.uint8:
            raise ValueError(f"shadow test: codes {codes.shape} {codes.dtype} do not match the model {shape}")
        return shape

    def _hue_ok(self, codes: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The hue test at flat pixel indices ``idx`` (K,) -> (K,) bool."""
        f32 = np.float32
        m = self.model
        flat = codes.reshape(-1, 3)
        mu_h, mu_s = m.mean[0].ravel()[idx], m.mean[1].ravel()[idx]
        s = flat[idx, 1].astype(f32)
        s *= f32(1 / 255)
        h = (flat[idx, 0] + m.hue_offset.ravel()[idx]).astype(f32)  # uint8 add wraps: linearized hue
        h *= f32(1 / 256)
        return np.abs(h - mu_h) * np.minimum(s, mu_s) <= self.max_hue

    def _texture_ok(self, mv: np.ndarray, mvv: np.ndarray, mvb: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The texture test from the window means of V, V^2 and V mu_V at flat pixel indices
        ``idx`` (each (K,) float32) -> (K,) bool."""
        f32 = np.float32
        var_v = np.maximum(mvv - mv * mv, f32(0))
        cov = mvb - mv * self.mean_b.ravel()[idx]
        ncc = cov / np.maximum(np.sqrt(var_v) * self.std_b.ravel()[idx], f32(1e-6))
        return ncc >= self.min_correlation

    def apply_reference(self, codes: np.ndarray) -> np.ndarray:
        """:meth:`apply` computed over the whole frame (the reference its tests compare with)."""
        m = self.model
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
