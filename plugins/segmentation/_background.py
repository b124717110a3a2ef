"""Per-pixel robust HSV background model and the scaled deviations of eq 1-5 (section 2.1).

Colour representation
---------------------
Frames are converted with OpenCV's ``COLOR_BGR2HSV_FULL`` into uint8 *codes*: hue 0..255 for
a full turn, saturation and value 0..255. The model and the deviations work in *unit HSV*:
hue in turns ``[0, 1)`` (code / 256), saturation and value in ``[0, 1]`` (code / 255).

Hue is angular (footnote 1 of the paper): for every pixel the model finds the circular mean
``c`` of its hue over the model frames and puts the discontinuity opposite it, so the
linearized hue ``h_lin = (h - c + 1/2) mod 1`` places the background's hue near 1/2, far
from the cut (done on the uint8 codes, whose addition wraps modulo one turn). The same
linearization is applied to every later frame before eq 1.

Robust Gaussian
---------------
Mean and variance of each plane come from the middle ``trim_fraction`` (20 %) of the sorted
values of the first N frames (``np.partition``, vectorized over all pixels). The middle 20 %
are background as long as the person covers the pixel in fewer than 40 % of the model frames
(the paper's assumption): the 40th-60th percentiles are then still background values, though
from one tail of their distribution when all foreground values lie on one side (the test
suite measures the bias: under 2 sigma at 38 % coverage, a breakdown beyond 40 %). The variance of the middle
fraction ``p`` of a Gaussian is only ``v(p) = 1 - 2 a phi(a) / (2 Phi(a) - 1)`` (``a =
Phi^-1((1 + p) / 2)``) times the Gaussian's (0.021 for p = 0.2), so it is divided by
``v(p)`` to make it a consistent estimate of sigma^2 (``consistent_sigma``); sigma is then
floored at ``sigma_floor`` (codec and quantization noise; avoids division by zero on pixels
whose middle values are all equal).
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist
from typing import Literal

import cv2
import numpy as np

from recogpose_core import InputError

__all__ = [
    "MIN_MODEL_FRAMES",
    "MIN_REFIT_SAMPLES",
    "HSVBackgroundModel",
    "hsv_codes",
    "codes_to_unit",
    "unit_plane",
    "trimmed_stats",
    "trimmed_stats_masked",
    "trimmed_variance_factor",
    "circular_mean_hue",
    "fit_background_model",
    "scaled_deviation",
    "DeviationTerms",
]

MIN_MODEL_FRAMES = 10
"""Fewest frames a background model is built from (the middle 20 % is then 2 values)."""

MIN_REFIT_SAMPLES = MIN_MODEL_FRAMES
"""Fewest samples a pixel keeps in a refit that leaves samples out (``exclude`` of
:func:`fit_background_model`); with fewer it uses all its samples, so every statistic rests
on as many frames as the smallest model. (Measured: with 3 instead, the refits of a slowly
moving person alternate between two models instead of improving.)"""


def hsv_codes(image: np.ndarray, *, dark_value: float = 0.1, out: np.ndarray | None = None) -> np.ndarray:
    """BGR uint8 image -> HSV codes (``COLOR_BGR2HSV_FULL``), saturation damped when dark.

    HSV saturation ``S = (max - min) / max`` is undefined at black and pure noise near it
    (a pixel of BGR (2, 0, 0) has S = 1 and an arbitrary hue), which would make eq 1 and
    eq 3 fire on every dark pixel. Below ``dark_value`` the divisor is held at
    ``dark_value``: ``S = (max - min) / max(max, dark_value)``, so saturation (and with it
    the hue term of eq 1) fades out linearly in the dark. Pixels with ``V >= dark_value``
    are unchanged; ``dark_value = 0`` gives OpenCV's plain HSV.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8, BGR
    dark_value : float
        In unit value (0..1).
    out : ndarray of shape (H, W, 3), uint8, C-contiguous, optional
        Written in place and returned (e.g. one frame of a stack of model frames).

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
        Hue 0..255 per full turn, saturation and value 0..255.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"hsv_codes needs an (H, W, 3) uint8 BGR image, got {image.shape} {image.dtype}")
    if out is not None and (out.shape != image.shape or out.dtype != np.uint8 or not out.flags.c_contiguous):
        raise ValueError(f"hsv_codes: out must be a C-contiguous {image.shape} uint8 array, got {out.shape} {out.dtype}")
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV_FULL, dst=out)
    v0 = int(round(dark_value * 255))
    if v0 > 0:
        # the dark pixels found by one vectorized pass over the codes (a numpy comparison of
        # the strided value plane and boolean indexing cost several times more)
        dark = cv2.inRange(hsv, (0, 0, 0), (255, 255, v0 - 1))
        if cv2.countNonZero(dark):
            at = 3 * np.flatnonzero(dark.view(bool)) + 1  # their saturation codes
            flat = hsv.reshape(-1)
            # S' = S * V / v0 on dark pixels (integer arithmetic, rounded)
            flat[at] = ((flat[at].astype(np.uint16) * flat[at + 1] + v0 // 2) // v0).astype(np.uint8)
    return hsv


_UNIT_SCALE = np.array([1.0 / 256.0, 1.0 / 255.0, 1.0 / 255.0], dtype=np.float32)


def codes_to_unit(codes: np.ndarray) -> np.ndarray:
    """HSV codes -> unit HSV (hue in turns [0, 1), S and V in [0, 1]).

    Parameters
    ----------
    codes : ndarray of shape (..., 3), uint8

    Returns
    -------
    ndarray of shape (..., 3), float32
    """
    return codes.astype(np.float32) * _UNIT_SCALE


def unit_plane(plane: np.ndarray, scale: float) -> np.ndarray:
    """A uint8 code plane in float32 units: the bits of ``plane.astype(float32) * float32(scale)``.

    For ``scale`` 1/256 and 1/255 the two are the same on every code (tested on all 256 at every
    position of the vectorized loop); one OpenCV pass (``cv2.multiply`` with ``scale``) instead of
    numpy's conversion and product. OpenCV reads an (n, 1) array with n <= 4 as a scalar, so a
    single column goes through numpy.

    Parameters
    ----------
    plane : ndarray of shape (H, W), uint8, C-contiguous
    scale : float
        1/256 (hue codes per turn) or 1/255 (saturation and value codes).

    Returns
    -------
    ndarray of shape (H, W), float32
    """
    if plane.ndim != 2 or plane.dtype != np.uint8:
        raise ValueError(f"unit_plane needs an (H, W) uint8 plane, got {plane.shape} {plane.dtype}")
    if scale not in (1 / 256, 1 / 255):
        raise ValueError(f"unit_plane: scale must be 1/256 or 1/255, got {scale!r}")
    if plane.shape[1] < 2 or not plane.flags.c_contiguous:
        out = plane.astype(np.float32)
        out *= np.float32(scale)
        return out
    return cv2.multiply(plane, 1.0, scale=scale, dtype=cv2.CV_32F)


def trimmed_variance_factor(trim_fraction: float) -> float:
    """Variance of the middle ``trim_fraction`` of a unit Gaussian, ``v(p)``.

    Dividing the variance of the middle values by this makes it a consistent estimate of
    the Gaussian's variance (``v(0.2) = 0.0214``).
    """
    if not 0.0 < trim_fraction <= 1.0:
        raise ValueError(f"trim_fraction must be in (0, 1], got {trim_fraction}")
    if trim_fraction >= 1.0:
        return 1.0
    # the standard normal quantile (the standard library's, no scipy import at start-up; it
    # differs from scipy.special.ndtri in the last bit of float64 for some p, never in the
    # float32 the factor is used at: checked for trim fractions 0.001 ... 0.999)
    a = NormalDist().inv_cdf(0.5 + trim_fraction / 2.0)
    pdf = float(np.exp(-a**2 / 2.0) / np.sqrt(2.0 * np.pi))  # its density (norm.pdf), the same bits
    return 1.0 - 2.0 * a * pdf / trim_fraction


def trimmed_stats(values: np.ndarray, *, trim_fraction: float = 0.2, threads: int = 1,
                  block_rows: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (uncorrected, ddof 0) variance of the middle values along axis 0.

    Parameters
    ----------
    values : ndarray of shape (N, ...), any real dtype
        N samples per element (frames x pixels).
    trim_fraction : float
        Fraction of the samples kept: the ``m = max(1, round(trim_fraction * N))`` values
        at sorted positions ``(N - m) // 2 ... (N - m) // 2 + m - 1``.
    threads : int, keyword-only
        With ``values`` of 3 or more dimensions, blocks of ``block_rows`` along axis 1 are
        computed by this many threads at once (numpy releases the GIL in them). Each element's
        partition, sums and variance are those of the whole array (the partition works on each
        element's samples alone, the reductions along axis 0 add the samples in the same order),
        so the bits do not depend on it.
    block_rows : int, keyword-only

    Returns
    -------
    mean, var : ndarray of shape values.shape[1:], float32
    """
    values = np.asarray(values)
    n = values.shape[0]
    if n < 1:
        raise ValueError("trimmed_stats needs at least one sample")
    if block_rows < 1:
        raise ValueError(f"trimmed_stats: block_rows must be >= 1, got {block_rows}")
    m = max(1, int(round(trim_fraction * n)))
    k0 = (n - m) // 2
    kth = [k0] if m == 1 else [k0, k0 + m - 1]

    def stats(v):
        # partition puts the kth elements in sorted place and everything between them is the
        # middle block (in some order): one O(N) pass per pixel, no full sort.
        mid = np.partition(v, kth, axis=0)[k0 : k0 + m].astype(np.float32)
        return mid.mean(axis=0, dtype=np.float32), mid.var(axis=0, dtype=np.float32)

    if threads <= 1 or values.ndim < 3 or values.shape[1] <= block_rows:
        return stats(values)
    mean = np.empty(values.shape[1:], np.float32)
    var = np.empty(values.shape[1:], np.float32)

    def one(r0: int) -> None:
        r = slice(r0, r0 + block_rows)
        mean[r], var[r] = stats(values[:, r])

    _in_blocks(one, range(0, values.shape[1], block_rows), threads=threads)
    return mean, var


def _in_blocks(fn, starts, *, threads: int = 1) -> None:
    """``fn(start)`` for every start, in ``threads`` threads (1: in line); the first error is raised."""
    starts = list(starts)
    if threads <= 1 or len(starts) < 2:
        for b0 in starts:
            fn(b0)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="recogpose-fit") as ex:
        for _ in ex.map(fn, starts):
            pass


def trimmed_stats_masked(values: np.ndarray, exclude: np.ndarray, *, trim_fraction: float = 0.2,
                         min_samples: int = 10, block: int = 16384, threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """:func:`trimmed_stats` over the samples not excluded, per element.

    Each element keeps its ``n_v`` valid samples and takes the middle ``m = max(1, round(
    trim_fraction * n_v))`` of them (sorted positions ``k0 = (n_v - m) // 2`` to ``k0 + m - 1``);
    an element with fewer than ``min_samples`` valid samples uses all its samples (as
    :func:`trimmed_stats`). Vectorized over blocks of ``block`` elements: each element's
    samples are sorted with the excluded ones set to 255 (the first ``n_v`` sorted values are
    then exactly the sorted valid ones, since no valid code exceeds 255; uint8 rows sort by
    counting, ``kind="stable"``), and the sums of the middle values and of their squares are
    integer sums of the middle block alone, so they are exact.

    Parameters
    ----------
    values : ndarray of shape (N, ...), uint8
    exclude : ndarray of the same shape, bool
    trim_fraction : float, keyword-only
    min_samples : int, keyword-only
    block : int, keyword-only
    threads : int, keyword-only
        Blocks computed by this many threads at once (numpy and OpenCV release the GIL in
        them; every element is computed alone, so the bits do not depend on it).

    Returns
    -------
    mean, var : ndarray of shape values.shape[1:], float32
        ``mean = S1 / m`` and ``var = max(S2 / m - mean^2, 0)`` in float64 (``S1``, ``S2``
        the sums of the middle values and of their squares), rounded to float32.
    """
    values = np.asarray(values)
    if values.dtype != np.uint8 or exclude.shape != values.shape:
        raise ValueError(f"trimmed_stats_masked needs uint8 values and a same-shape mask, got {values.dtype} "
                         f"{values.shape} and {exclude.shape}")
    n = values.shape[0]
    flat, ex = values.reshape(n, -1), exclude.reshape(n, -1)
    mean = np.empty(flat.shape[1], np.float32)
    var = np.empty(flat.shape[1], np.float32)

    def one(b0: int) -> None:
        b = slice(b0, min(b0 + block, flat.shape[1]))
        exb = ex[:, b]
        nv = n - exb.view(np.uint8).sum(axis=0, dtype=np.int32)  # rows summed: contiguous adds
        few = nv < min_samples
        if np.any(nv < n):
            # excluded samples set to 255 sort after (or among equal) valid ones
            drop = (exb & ~few[None, :]).view(np.uint8) * np.uint8(255)
            v = cv2.transpose(cv2.max(flat[:, b], drop))  # (B, N): contiguous rows to sort
        else:
            v = cv2.transpose(np.ascontiguousarray(flat[:, b]))
        nv = np.where(few, n, nv)
        v.sort(axis=1, kind="stable")
        m = np.maximum(1, np.rint(trim_fraction * nv).astype(np.int64))
        k0 = (nv - m) // 2
        s1 = np.empty(len(nv), np.int64)
        s2 = np.empty(len(nv), np.int64)
        whole = nv == n  # every sample valid: the same middle block, a plain slice
        if whole.any():
            mw = int(m[whole][0])
            kw = (n - mw) // 2
            mid = v[whole, kw : kw + mw].astype(np.uint16)
            s1[whole] = mid.sum(axis=1, dtype=np.int64)
            s2[whole] = (mid * mid).sum(axis=1, dtype=np.int64)  # 255^2 fits uint16
        part = ~whole
        if part.any():
            # the middle block of each row, padded to the longest with zeros: integer sums
            mp, kp = m[part], k0[part]
            j = np.arange(int(mp.max()))
            mid = np.take_along_axis(v[part], np.minimum(kp[:, None] + j[None, :], n - 1), axis=1).astype(np.uint16)
            mid[j[None, :] >= mp[:, None]] = 0
            s1[part] = mid.sum(axis=1, dtype=np.int64)
            s2[part] = (mid * mid).sum(axis=1, dtype=np.int64)
        mu = s1.astype(np.float64) / m
        mean[b] = mu
        var[b] = np.maximum(s2.astype(np.float64) / m - mu * mu, 0.0)

    _in_blocks(one, range(0, flat.shape[1], block), threads=threads)
    return mean.reshape(values.shape[1:]), var.reshape(values.shape[1:])


def circular_mean_hue(hue_codes: np.ndarray, *, exclude: np.ndarray | None = None, threads: int = 1) -> np.ndarray:
    """Per-pixel circular mean ("centre of mass in a polar view") of hue codes.

    Parameters
    ----------
    hue_codes : ndarray of shape (N, H, W), uint8 (256 codes per turn)
    exclude : ndarray of shape (N, H, W), bool, optional, keyword-only
        Samples left out (e.g. where a first pass saw the person).
    threads : int, keyword-only
        Bands of rows summed by this many threads at once (OpenCV releases the GIL); each
        pixel's sums add its frames in order, so the bits do not depend on it.

    Returns
    -------
    ndarray of shape (H, W), uint8
        Mean hue code (0 where the mean resultant vanishes).
    """
    ang = np.arange(256, dtype=np.float32) * np.float32(2 * np.pi / 256)
    cos_t, sin_t = np.cos(ang), np.sin(ang)
    c = np.zeros(hue_codes.shape[1:], np.float32)
    s = np.zeros(hue_codes.shape[1:], np.float32)
    cos_t, sin_t = cos_t.reshape(1, 256), sin_t.reshape(1, 256)
    rows = hue_codes.shape[1]
    band = max(1, -(-rows // max(1, threads)))

    def sums(r0: int) -> None:
        r = slice(r0, r0 + band)
        cb, sb = c[r], s[r]
        for i, frame in enumerate(hue_codes[:, r]):  # one table look-up per frame keeps memory at (H, W)
            frame = np.ascontiguousarray(frame)
            if exclude is None:
                cb += cv2.LUT(frame, cos_t)
                sb += cv2.LUT(frame, sin_t)
            else:
                # the sums skip the excluded samples (adding 0 there would change no bit: no
                # partial sum is -0, the tables hold no -0)
                keep = np.logical_not(exclude[i, r]).view(np.uint8)
                cv2.add(cb, cv2.LUT(frame, cos_t), dst=cb, mask=keep)
                cv2.add(sb, cv2.LUT(frame, sin_t), dst=sb, mask=keep)

    _in_blocks(sums, range(0, rows, band), threads=threads)
    mean = np.arctan2(s, c) * np.float32(256 / (2 * np.pi))
    return (np.rint(mean).astype(np.int32) % 256).astype(np.uint8)


@dataclass(frozen=True)
class HSVBackgroundModel:
    """Robust per-pixel Gaussian background model in unit HSV (planar arrays).

    Attributes
    ----------
    hue_offset : ndarray of shape (H, W), uint8
        Linearization of hue (footnote 1): ``(hue_code + hue_offset) mod 256`` puts the
        background's circular mean hue at code 128 (1/2 turn), the cut opposite it.
    mean : ndarray of shape (3, H, W), float32
        Trimmed means ``(mu_H, mu_S, mu_V)`` in unit HSV; ``mu_H`` in linearized hue.
    sigma : ndarray of shape (3, H, W), float32
        Trimmed standard deviations ``(sigma_H, sigma_S, sigma_V)`` (consistent, floored).
    n_frames : int
        Frames the model was fitted on.
    """

    hue_offset: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    n_frames: int

    def __post_init__(self):
        ho = np.ascontiguousarray(self.hue_offset, np.uint8)
        if ho.ndim != 2:
            raise ValueError(f"HSVBackgroundModel.hue_offset must be (H, W), got {ho.shape}")
        for name in ("mean", "sigma"):
            a = np.ascontiguousarray(getattr(self, name), np.float32)
            if a.shape != (3,) + ho.shape:
                raise ValueError(f"HSVBackgroundModel.{name} must be {(3,) + ho.shape}, got {a.shape}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        if np.any(self.sigma <= 0):
            raise ValueError("HSVBackgroundModel.sigma must be positive everywhere (use a floor)")
        ho.flags.writeable = False
        object.__setattr__(self, "hue_offset", ho)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return self.hue_offset.shape


def fit_background_model(
    codes: np.ndarray,
    *,
    trim_fraction: float = 0.2,
    sigma_floor: float = 0.02,
    consistent_sigma: bool = True,
    exclude: np.ndarray | None = None,
    threads: int = 1,
) -> HSVBackgroundModel:
    """Fit the robust HSV model to the model frames (section 2.1, footnote 1).

    Parameters
    ----------
    codes : ndarray of shape (N, H, W, 3), uint8
        HSV codes (:func:`hsv_codes`) of the model frames, ``N >= MIN_MODEL_FRAMES``.
    trim_fraction : float
        Middle fraction of each pixel's sorted values used (paper: 0.2).
    sigma_floor : float
        Smallest standard deviation, in unit HSV (hue in turns).
    consistent_sigma : bool
        Divide the middle-values variance by :func:`trimmed_variance_factor` (see module
        docstring); False uses the raw trimmed variance.
    exclude : ndarray of shape (N, H, W), bool, optional
        Samples left out of every statistic (where a first pass found the person; see
        ``refine_rounds`` of the segmenters); pixels with fewer than
        :data:`MIN_REFIT_SAMPLES` samples left use all of them.
    threads : int
        Threads of :func:`circular_mean_hue`, :func:`trimmed_stats` and
        :func:`trimmed_stats_masked` (the same bits for any number).

    Returns
    -------
    HSVBackgroundModel

    Raises
    ------
    InputError
        Fewer than ``MIN_MODEL_FRAMES`` frames.
    """
    codes = np.asarray(codes)
    if codes.ndim != 4 or codes.shape[3] != 3 or codes.dtype != np.uint8:
        raise ValueError(f"fit_background_model needs (N, H, W, 3) uint8 HSV codes, got {codes.shape} {codes.dtype}")
    n = codes.shape[0]
    if n < MIN_MODEL_FRAMES:
        raise InputError(
            f"the background model needs at least {MIN_MODEL_FRAMES} frames, got {n}; give a "
            f"longer video (the paper uses 300 frames)"
        )
    if exclude is not None:
        exclude = np.asarray(exclude, bool)
        if exclude.shape != codes.shape[:3]:
            raise ValueError(f"exclude must have shape {codes.shape[:3]}, got {exclude.shape}")
        few = (n - exclude.view(np.uint8).sum(axis=0, dtype=np.int32)) < MIN_REFIT_SAMPLES  # frames summed: contiguous adds
        exclude = exclude & ~few[None]
    centre = circular_mean_hue(codes[..., 0], exclude=exclude, threads=threads)
    # linearize in code space: uint8 arithmetic wraps mod 256, centre goes to 128 (= 1/2 turn)
    offset = (128 - centre.astype(np.int16)).astype(np.uint8)
    hue_lin = codes[..., 0] + offset  # uint8 + uint8 wraps modulo 256
    factor = trimmed_variance_factor(trim_fraction) if consistent_sigma else 1.0
    mean = np.empty((3,) + codes.shape[1:3], np.float32)
    var = np.empty((3,) + codes.shape[1:3], np.float32)
    for ch, plane in enumerate((hue_lin, codes[..., 1], codes[..., 2])):
        if exclude is None:
            mean[ch], var[ch] = trimmed_stats(plane, trim_fraction=trim_fraction, threads=threads)
        else:
            mean[ch], var[ch] = trimmed_stats_masked(plane, exclude, trim_fraction=trim_fraction,
                                                     min_samples=MIN_REFIT_SAMPLES, threads=threads)
    scale = _UNIT_SCALE[:, None, None]
    mean *= scale
    sigma = np.sqrt(var / np.float32(factor)) * scale
    np.maximum(sigma, np.float32(sigma_floor), out=sigma)
    return HSVBackgroundModel(hue_offset=offset, mean=mean, sigma=sigma, n_frames=n)


@dataclass(frozen=True)
class DeviationTerms:
    """Per-pixel constants of eq 1-5 for one model and one parameter set (precomputed once).

    Attributes
    ----------
    hue_offset : ndarray (H, W) uint8
    mu_h, mu_s : ndarray (H, W) float32
    mu_v_shift : ndarray (H, W) float32
        ``mu_V - z_V / 2`` (eq 4).
    b_h : ndarray (H, W) float32
        ``2 pi w_H / sigma_H`` (eq 2 with the weight of eq 5 folded in).
    a_s : ndarray (H, W) float32
        ``w_S / sigma_S``.
    a_v : ndarray (H, W) float32
        ``w_V / sigma_{S or V}``.
    zh_turns, half_zv : float
        ``z_H / (2 pi)`` and ``z_V / 2``.
    """

    hue_offset: np.ndarray
    mu_h: np.ndarray
    mu_s: np.ndarray
    mu_v_shift: np.ndarray
    b_h: np.ndarray
    a_s: np.ndarray
    a_v: np.ndarray
    zh_turns: float
    half_zv: float

    @classmethod
    def make(cls, model: HSVBackgroundModel, *, z_h=0.1, z_v=0.1, w_h=0.4, w_s=0.2, w_v=0.4, eq4_sigma="v"):
        """Fold the parameters of eq 1-5 into per-pixel arrays (see :func:`scaled_deviation`)."""
        if eq4_sigma not in ("s", "v"):
            raise ValueError(f"eq4_sigma must be 's' or 'v', got {eq4_sigma!r}")
        mu, sig = model.mean, model.sigma
        f32 = np.float32
        return cls(
            hue_offset=model.hue_offset,
            mu_h=mu[0],
            mu_s=mu[1],
            mu_v_shift=mu[2] - f32(z_v / 2),
            b_h=f32(2 * np.pi * w_h) / sig[0],
            a_s=f32(w_s) / sig[1],
            a_v=f32(w_v) / (sig[1] if eq4_sigma == "s" else sig[2]),
            zh_turns=float(z_h / (2 * np.pi)),
            half_zv=float(z_v / 2),
        )

    def apply(self, codes: np.ndarray) -> np.ndarray:
        """Delta (eq 5) of one frame's HSV codes (H, W, 3) uint8 -> (H, W) float32."""
        if codes.shape[:2] != self.hue_offset.shape or codes.ndim != 3 or codes.dtype != np.uint8:
            raise ValueError(
                f"scaled deviation: frame HSV codes have shape {codes.shape} {codes.dtype}, model is "
                f"{self.hue_offset.shape + (3,)} uint8"
            )
        f32 = np.float32
        hc, sc, vc = cv2.split(codes)
        # eq 1: linearized hue (uint8 wrap = mod 1 turn), |H - mu_H| min(S, mu_S)
        h = unit_plane(hc + self.hue_offset, 1 / 256)  # numpy uint8 add wraps mod 256
        cv2.absdiff(h, self.mu_h, dst=h)
        s = unit_plane(sc, 1 / 255)
        m = cv2.min(s, self.mu_s)
        h *= m
        # eq 2 (2 pi and w_H folded into b_h): max(0, dH* - z_H / 2pi) * 2pi w_H / sigma_H
        h -= f32(self.zh_turns)
        cv2.threshold(h, 0.0, 0.0, cv2.THRESH_TOZERO, dst=h)  # = np.maximum(h, 0) here (no NaN), 4x cheaper
        h *= self.b_h
        # eq 3: |S - mu_S| w_S / sigma_S
        cv2.absdiff(s, self.mu_s, dst=s)
        s *= self.a_s
        h += s
        # eq 4: max(0, |V - mu_V + z_V/2| - z_V/2) w_V / sigma
        v = unit_plane(vc, 1 / 255)
        cv2.absdiff(v, self.mu_v_shift, dst=v)
        v -= f32(self.half_zv)
        cv2.threshold(v, 0.0, 0.0, cv2.THRESH_TOZERO, dst=v)
        v *= self.a_v
        h += v  # eq 5
        return h


def scaled_deviation(
    codes: np.ndarray,
    model: HSVBackgroundModel,
    *,
    z_h: float = 0.1,
    z_v: float = 0.1,
    w_h: float = 0.4,
    w_s: float = 0.2,
    w_v: float = 0.4,
    eq4_sigma: Literal["s", "v"] = "v",
    parts: bool = False,
):
    """Composite scaled deviation Delta of one frame from the model (eq 1-5).

    .. math::

        \\Delta_H^* = |H - \\mu_H| \\min(S, \\mu_S)                          (1)

        \\Delta_H = \\max(0, 2\\pi \\Delta_H^* - z_H) / \\sigma_H             (2)

        \\Delta_S = |S - \\mu_S| / \\sigma_S                                  (3)

        \\Delta_V = \\max(0, |V - \\mu_V + z_V/2| - z_V/2) / \\sigma_{S|V}     (4)

        \\Delta = w_H \\Delta_H + w_S \\Delta_S + w_V \\Delta_V               (5)

    Eq 4 as printed divides by ``sigma_S``; ``eq4_sigma="v"`` divides by ``sigma_V``
    (see docs/segmentation.md for the measured comparison). The dead zone of eq 4 is
    one-sided: a pixel darker than the model by up to ``z_V`` (a shadow) costs nothing, a
    brighter one costs from the first step. For many frames build :class:`DeviationTerms`
    once and call its ``apply``.

    Parameters
    ----------
    codes : ndarray of shape (H, W, 3), uint8
        HSV codes of the frame (:func:`hsv_codes`), hue not linearized.
    model : HSVBackgroundModel
    z_h, z_v, w_h, w_s, w_v : float
        Paper: 0.1, 0.1, 0.4, 0.2, 0.4.
    eq4_sigma : {"s", "v"}
    parts : bool
        Also return the unweighted ``(Delta_H, Delta_S, Delta_V)``.

    Returns
    -------
    delta : ndarray of shape (H, W), float32
    (delta_h, delta_s, delta_v) : tuple of ndarray (H, W), float32, only with ``parts``
    """
    kw = dict(z_h=z_h, z_v=z_v, eq4_sigma=eq4_sigma)
    delta = DeviationTerms.make(model, w_h=w_h, w_s=w_s, w_v=w_v, **kw).apply(codes)
    if not parts:
        return delta
    comps = tuple(
        DeviationTerms.make(model, w_h=float(i == 0), w_s=float(i == 1), w_v=float(i == 2), **kw).apply(codes)
        for i in range(3)
    )
    return delta, comps
