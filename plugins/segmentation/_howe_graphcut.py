"""``howe_graphcut``: the paper's segmenter (section 2.1, eq 1-6)."""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np
from pydantic import Field, model_validator

from recogpose_core import Frame, StageParams
from recogpose_core.io import WorkingScale
from recogpose_core.io import is_grayscale
from recogpose_core.parallel import fork_map
from recogpose_core.silhouette import TargetParams

from dataclasses import dataclass

from ._background import MIN_MODEL_FRAMES, DeviationTerms, HSVBackgroundModel, fit_background_model, hsv_codes, unit_plane
from ._common import BufferedSegmenter, morphological_cleanup
from ._graphcut import graph_cut, neighbour_weights
from ._shadow import ShadowTest

__all__ = ["HoweGraphCut", "HoweParams", "DeviationParams", "DeviationSegmenter", "FittedHSV"]


class DeviationParams(StageParams):
    """Background model and scaled-deviation parameters (eq 1-5), shared with ``threshold``."""

    n_model_frames: int = Field(300, ge=10, le=3000, description="Frames the background model is fitted on (the first N; all if fewer).")
    trim_fraction: float = Field(0.2, gt=0.0, le=1.0, description="Middle fraction of each pixel's sorted values used for the robust mean/variance.")
    consistent_sigma: bool = Field(True, description="Rescale the trimmed variance to estimate the Gaussian's variance (divide by the middle-fraction variance of a unit Gaussian, 0.0214 for 0.2).")
    sigma_floor: float = Field(0.02, gt=0.0, le=1.0, description="Smallest per-pixel standard deviation (unit HSV: hue in turns, S and V in [0, 1]); covers codec noise on pixels whose model-frame values barely vary.")
    dark_value: float = Field(0.1, ge=0.0, lt=1.0, description="Saturation is damped below this value (S = (max-min)/max(V, dark_value)): near-black pixels have no reliable hue or saturation; 0 = plain HSV.")
    z_h: float = Field(0.1, ge=0.0, le=1.0, description="Hue dead zone z_H of eq 2.")
    z_v: float = Field(0.1, ge=0.0, le=1.0, description="Value dead zone z_V of eq 4 (tolerates darkening up to z_V: shadows).")
    w_h: float = Field(0.4, ge=0.0, le=100.0, description="Weight of Delta_H in eq 5.")
    w_s: float = Field(0.2, ge=0.0, le=100.0, description="Weight of Delta_S in eq 5.")
    w_v: float = Field(0.4, ge=0.0, le=100.0, description="Weight of Delta_V in eq 5.")
    eq4_sigma: Literal["v", "s"] = Field("v", description="Denominator of eq 4: 'v' = sigma_V (shipped; the printed sigma_S reads as a typo, see docs/segmentation.md), 's' = as printed.")
    delta_fg: float = Field(1.2, gt=0.0, le=1000.0, description="Foreground cost Delta_FG of eq 6 (threshold on Delta for `threshold`).")
    cleanup_radius: int = Field(0, ge=0, le=100, description="Radius of an optional opening+closing of the mask (0 = off).")
    refine_rounds: int = Field(
        0, ge=0, le=5,
        description="Background model fitted on the video itself (no background video): refit it this many "
        "times leaving out the pixels each round segments as foreground (dilated by refine_margin); repairs "
        "the model where the person covers a pixel in more than 40 % of the model frames (not in the paper). "
        "0 = the paper's single fit.",
    )
    refine_margin: int = Field(5, ge=0, le=50, description="Dilation (pixels) of the foreground left out by refine_rounds.")
    refine_stride: int = Field(
        1, ge=1, le=30,
        description="refine_rounds segment and refit on every refine_stride-th model frame only (at least "
        f"{MIN_MODEL_FRAMES} frames; an approximation, not in the paper: the refits cost 1/refine_stride, the refitted "
        "model rests on fewer frames). 1 = every model frame.",
    )
    refine_max_frames: int | None = Field(
        None, ge=MIN_MODEL_FRAMES, le=3000,
        description="refine_rounds segment and refit on at most this many model frames (every k-th, k = "
        "ceil(N / refine_max_frames), at least refine_stride; at least 10 frames kept): a video with no more model frames is refitted on all "
        "of them, bit for bit as with null; a longer one (e.g. 300 model frames against 150) on evenly spaced ones. "
        "An approximation, not in the paper (docs/segmentation.md). null = every model frame.",
    )
    refine_scale: float = Field(
        1.0, ge=0.2, le=1.0,
        description="refine_rounds segment the model frames at this fraction of each side (block averaging, then "
        "bilinear; the rounds' masks upsampled by nearest neighbour before the last refit), and every fit but the "
        "last is at that size too; the last refit is at full size. An approximation, not in the paper: the rounds "
        "cost about refine_scale^2 of their full-size cost. 1 = full size.",
    )
    fit_workers: int = Field(
        2, ge=1, le=64,
        description="Processes (this one included; forked helpers, see recogpose_core.parallel.fork_map) the "
        "refine_rounds' masks of the model frames are shared by, and threads of the fit's HSV codes of the model "
        "frames, its statistics (first fit and refits), circular mean hue and shadow-test code bounds; the same "
        "masks and model bit for bit. 1 = in line.",
    )
    shadow_value_ratio: tuple[float, float] | None = Field(
        None, description="Cast-shadow test (not in the paper; _shadow.py): pixels with lo <= V / mu_V <= hi and "
        "the background's hue, saturation and texture count as background (Delta = 0). null = off (the paper)."
    )
    shadow_max_hue: float = Field(0.03, ge=0.0, le=1.0, description="Shadow test: largest chroma-weighted hue difference |H - mu_H| min(S, mu_S) (turns).")
    shadow_max_saturation: float = Field(0.1, ge=0.0, le=1.0, description="Shadow test: largest |S - mu_S|.")
    shadow_max_saturation_drop: float | None = Field(None, ge=0.0, le=1.0, description="Shadow test: largest drop mu_S - S (outdoor shadows on sunlit grass lose saturation); null = shadow_max_saturation (symmetric).")
    shadow_window: int = Field(7, ge=3, le=101, description="Shadow test: side of the window of the texture correlation (odd).")
    shadow_min_correlation: float = Field(0.5, ge=-1.0, le=1.0, description="Shadow test: smallest correlation of frame and background value over the window (the background's texture shows through a shadow, not through a garment).")
    shadow_min_texture: float = Field(0.01, ge=0.0, le=1.0, description="Shadow test: smallest local std of the background value for the texture test to count (no shadow on textureless background).")

    max_pixels: int | None = Field(
        None, ge=10_000, le=100_000_000,
        description="Working resolution (not in the paper): frames with more pixels are resized to at most this many "
        "(the same factor on both axes; block averaging, then bilinear) before segmentation, and boundary, flow, retrieval and chain work "
        "at that size; joints_2d, masks and overlays come back in the original pixels. null = the video's own size.",
    )
    target: TargetParams | None = Field(
        None, description="Which person's mask `recogpose track` follows (recogpose_core._target; not in the "
        "paper): blobs linked into people, the target by the default rule or --target. null = the whole mask "
        "(the paper's)."
    )

    @model_validator(mode="after")
    def _check_shadow(self):
        r = self.shadow_value_ratio
        if r is not None and not 0.0 < r[0] < r[1] <= 1.0:
            raise ValueError(f"shadow_value_ratio must be [lo, hi] with 0 < lo < hi <= 1, got {list(r)}")
        if self.shadow_window % 2 == 0:
            raise ValueError(f"shadow_window must be odd, got {self.shadow_window}")
        return self


class HoweParams(DeviationParams):
    """Parameters of ``howe_graphcut``."""

    nu: float = Field(3.0, ge=0.0, le=1000.0, description="Smoothness weight nu of eq 6.")
    diagonal_c: float = Field(0.3204, ge=0.0, le=1.0, description="C of diagonal neighbours, the paper's value (meant to equalize diagonal and straight boundaries; exact counting gives 1/sqrt 2, see docs/segmentation.md).")
    tau: float = Field(0.1, ge=0.0, le=1.0, description="Edge test |I(p)-I(q)| - |mu(p)-mu(q)| > tau on the value plane (unit V) that lowers a 4-neighbour C.")
    edge_c: float = Field(0.25, ge=0.0, le=1.0, description="C of a 4-neighbour pair across an edge present in the frame but not in the background.")
    roi_margin: int | None = Field(8, ge=1, le=4096, description="Cut only the components of the seeds dilated by this many pixels (measured equal to the full cut at 8, not proved; see docs/segmentation.md); null = exact full-frame cut.")
    seed_window: int = Field(7, ge=1, le=101, description="Seeds: pixels of {Delta > Delta_FG} whose window of this side holds the excess any foreground region needs (nu (4 C_min + 4 C_diag)); 1 = all of them.")


@dataclass(frozen=True)
class FittedHSV:
    """A fitted background model with the per-pixel constants of eq 1-5 for these params."""

    model: HSVBackgroundModel
    terms: DeviationTerms
    shadow: ShadowTest | None = None
    grey: bool = False
    """The model frames carry no colour (:func:`recogpose_core.io.is_grayscale`): hue and
    saturation codes are set to 0 in the model and in every frame, so that only value
    counts (a codec's chroma noise on a grey video is neither hue nor saturation)."""


class DeviationSegmenter(BufferedSegmenter):
    """Base of the segmenters built on the robust HSV model (eq 1-5)."""

    Params = DeviationParams

    def codes(self, image: np.ndarray, *, grey: bool = False, out: np.ndarray | None = None) -> np.ndarray:
        """HSV codes (H, W, 3) uint8 of a BGR image (:func:`hsv_codes`, written into ``out``
        when given); with ``grey`` the hue and saturation codes are 0 (see :attr:`FittedHSV.grey`)."""
        codes = hsv_codes(image, dark_value=self.params.dark_value, out=out)
        if grey:
            codes[..., :2] = 0
        return codes

    def _codes_stack(self, images, *, grey: bool, n: int | None = None, prepare=None,
                     threads: int = 1) -> np.ndarray:
        """HSV codes of ``n`` images (default ``len(images)``; any iterable of equal-size BGR
        images) written into one (n, H, W, 3) uint8 array as they come (no list of frames to
        stack): the same values as ``np.stack([self.codes(prepare(im), grey=grey) for im in
        images])`` (``prepare`` an image-to-image callable, e.g. a resize; default none).
        ``threads > 1`` converts batches of the images in that many threads (OpenCV releases the
        GIL; each frame's codes are its own, so the bits are the same)."""
        n = len(images) if n is None else n
        out = None
        done = 0
        it = iter(images)
        batch = max(1, 4 * threads)

        def one(item):
            i, im = item
            if prepare is not None:
                im = prepare(im)
            if im.shape != out.shape[1:]:
                raise ValueError(f"_codes_stack: image {i} is {im.shape}, the first {out.shape[1:]}")
            self.codes(im, grey=grey, out=out[i])

        pool = None
        try:
            while True:
                items = [(done + q, im) for q, im in zip(range(batch), it)]
                if not items:
                    break
                done += len(items)
                if done > n:
                    raise ValueError(f"_codes_stack: expected {n} images, got more")
                if out is None:
                    first = items[0][1] if prepare is None else prepare(items[0][1])
                    out = np.empty((n,) + first.shape, np.uint8)
                    self.codes(first, grey=grey, out=out[0])
                    items = items[1:]
                if threads > 1 and len(items) > 1:
                    if pool is None:
                        from concurrent.futures import ThreadPoolExecutor

                        pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="recogpose-codes")
                    list(pool.map(one, items))
                else:
                    for item in items:
                        one(item)
        finally:
            if pool is not None:
                pool.shutdown()
        if done != n:
            raise ValueError(f"_codes_stack: expected {n} images, got {done}")
        return out

    def _fit(self, images: list[np.ndarray], *, codes: np.ndarray | None = None,
             exclude: np.ndarray | None = None, grey: bool | None = None) -> FittedHSV:
        p = self.params
        if grey is None:
            grey = all(is_grayscale(im) for im in images)
        if codes is None:
            codes = self._codes_stack(images, grey=grey)
        model = fit_background_model(
            codes, trim_fraction=p.trim_fraction, sigma_floor=p.sigma_floor, consistent_sigma=p.consistent_sigma,
            exclude=exclude, threads=p.fit_workers,
        )
        terms = DeviationTerms.make(model, z_h=p.z_h, z_v=p.z_v, w_h=p.w_h, w_s=p.w_s, w_v=p.w_v, eq4_sigma=p.eq4_sigma)
        shadow = None
        if p.shadow_value_ratio is not None:
            shadow = ShadowTest.make(model, value_ratio=p.shadow_value_ratio, max_hue=p.shadow_max_hue,
                                     max_saturation=p.shadow_max_saturation, window=p.shadow_window,
                                     max_saturation_drop=p.shadow_max_saturation_drop,
                                     min_correlation=p.shadow_min_correlation, min_texture=p.shadow_min_texture,
                                     threads=p.fit_workers)
        return FittedHSV(model=model, terms=terms, shadow=shadow, grey=grey)

    def fit_video(self, images: list[np.ndarray]) -> FittedHSV:
        """:meth:`fit`, then ``refine_rounds`` refits without the pixels segmented as foreground.

        The robust model assumes the person covers a pixel in fewer than 40 % of the model
        frames; walking along the line of sight in a short clip breaks that, and the model
        absorbs part of the person. Each round segments the model frames with the current
        model, dilates the masks by ``refine_margin`` and refits on the remaining samples
        (:func:`~._background.trimmed_stats_masked`). With ``refine_stride`` k > 1 the rounds
        use every k-th model frame only (at least ``MIN_MODEL_FRAMES`` of them), and with
        ``refine_max_frames`` M every ceil(N / M)-th when that is larger. With
        ``refine_scale`` s < 1 the first fit, the rounds' masks and the refits before the last
        work on the model frames resized to ``(floor(H s), floor(W s))`` (the masks dilated by
        ``ceil(refine_margin s)`` there); the last round's masks are upsampled (nearest
        neighbour) and dilated by ``refine_margin`` at full size, and the last refit is at full
        size. The masks of a round are shared by ``fit_workers`` processes
        (:func:`recogpose_core.parallel.fork_map`: each mask depends on its frame and the model
        alone, so the bits are the same).
        """
        p = self.params
        if p.refine_rounds == 0 or len(images) < MIN_MODEL_FRAMES:
            return self.fit(images)  # (which refuses too few frames)
        grey = all(is_grayscale(im) for im in images)
        full = (h, w) = images[0].shape[:2]
        small = (max(1, int(h * p.refine_scale)), max(1, int(w * p.refine_scale)))
        scale = WorkingScale(full, small)
        if scale.identity:
            codes = r_codes = self._codes_stack(images, grey=grey, threads=p.fit_workers)  # once for every fit
        else:  # the codes of the frames at the rounds' size (the small images are not kept)
            codes = None
            r_codes = self._codes_stack(images, grey=grey, prepare=lambda im: scale.frame(Frame(index=0, image=im)).image,
                                        threads=p.fit_workers)
        # every fit is given its codes: the images only count the frames there
        fitted = self.fit(images, codes=r_codes, grey=grey)
        stride = p.refine_stride
        if p.refine_max_frames is not None:
            stride = max(stride, -(-len(images) // p.refine_max_frames))
        stride = max(1, min(stride, len(images) // MIN_MODEL_FRAMES))
        images, r_codes = images[::stride], r_codes[::stride]
        # full-size codes: of the rounds' frames only (the last refit's), computed once
        codes = codes[::stride] if codes is not None else self._codes_stack(images, grey=grey, threads=p.fit_workers)
        disc = lambda r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)  # noqa: E731
        k_full, k_small = disc(p.refine_margin), disc(math.ceil(p.refine_margin * p.refine_scale))
        n = len(codes)
        chunks = np.array_split(np.arange(n), max(1, min(4 * p.fit_workers, n)))
        for r in range(p.refine_rounds):
            at_full = scale.identity or r == p.refine_rounds - 1  # the last refit is at full size
            oh, ow = full if at_full else small

            def excluded(j, fitted=fitted, at_full=at_full):
                """Dilated masks of the model frames of chunk j, bit-packed (N_j, oh * ow / 8)."""
                out = np.empty((len(chunks[j]), oh, ow), bool)
                for q, i in enumerate(chunks[j]):
                    mask = morphological_cleanup(self._mask_codes(fitted, r_codes[i]), radius=p.cleanup_radius)
                    if at_full:
                        out[q] = cv2.dilate(scale.mask(mask).view(np.uint8), k_full).view(bool)
                    else:
                        out[q] = cv2.dilate(mask.view(np.uint8), k_small).view(bool)
                return np.packbits(out.reshape(len(out), -1), axis=1)

            packed = np.concatenate(fork_map(excluded, len(chunks), workers=p.fit_workers))
            exclude = np.unpackbits(packed, axis=1, count=oh * ow).view(bool).reshape(n, oh, ow)
            fitted = self.fit(images, codes=codes if at_full else r_codes, exclude=exclude, grey=grey)
        return fitted

    def deviation(self, fitted: FittedHSV, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Composite scaled deviation (eq 5) and HSV codes of one BGR image (Delta = 0 on
        cast shadows when ``shadow_value_ratio`` is set).

        Returns
        -------
        delta : ndarray of shape (H, W), float32
        codes : ndarray of shape (H, W, 3), uint8
        """
        codes = self.codes(image, grey=fitted.grey)
        return self._deviation_codes(fitted, codes), codes

    @staticmethod
    def _deviation_codes(fitted: FittedHSV, codes: np.ndarray) -> np.ndarray:
        """:meth:`deviation` of a frame's HSV codes (H, W, 3) uint8 -> Delta (H, W) float32."""
        delta = fitted.terms.apply(codes)
        if fitted.shadow is not None:
            delta[fitted.shadow.apply(codes)] = 0.0
        return delta

    def _mask(self, fitted: FittedHSV, image: np.ndarray) -> np.ndarray:
        return self._mask_codes(fitted, self.codes(image, grey=fitted.grey))

    def _mask_codes(self, fitted: FittedHSV, codes: np.ndarray) -> np.ndarray:
        """The mask before cleanup from a frame's HSV codes (H, W, 3) uint8 -> (H, W) bool."""
        raise NotImplementedError


class HoweGraphCut(DeviationSegmenter):
    """HSV robust-Gaussian background model + graph cut (Howe 2008, section 2.1, eq 1-6)."""

    name = "howe_graphcut"
    Params = HoweParams

    def cut(self, fitted: FittedHSV, delta: np.ndarray, codes: np.ndarray, *, roi_margin="params",
            window_delta=None) -> np.ndarray:
        """Graph cut of eq 6 given Delta and the frame's HSV codes.

        Parameters
        ----------
        fitted : FittedHSV
        delta : ndarray of shape (H, W), float32
        codes : ndarray of shape (H, W, 3), uint8
            HSV codes of the frame; its value plane is the intensity I of the edge test.
        roi_margin : int or None, optional
            Overrides the param (None = full-frame cut).
        window_delta : callable, optional
            Delta of a window (see :func:`~._graphcut.graph_cut`).

        Returns
        -------
        ndarray of shape (H, W), bool
        """
        p = self.params
        mu_v = fitted.model.mean[2]

        def weights(y0, y1, x0, x1):
            value = unit_plane(cv2.extractChannel(codes[y0:y1, x0:x1], 2), 1 / 255)
            return neighbour_weights(value, mu_v[y0:y1, x0:x1], tau=p.tau, edge_c=p.edge_c)

        margin = p.roi_margin if roi_margin == "params" else roi_margin
        return graph_cut(
            delta, weights, delta_fg=p.delta_fg, nu=p.nu, diagonal_c=p.diagonal_c,
            min_c=min(1.0, p.edge_c), roi_margin=margin, seed_window=p.seed_window, window_delta=window_delta,
        )

    def _mask_codes(self, fitted: FittedHSV, codes: np.ndarray) -> np.ndarray:
        """The graph cut of :meth:`_deviation_codes`, with the shadow test only where it can
        change the mask (the same bits): at the pixels whose Delta exceeds Delta_FG (the seed
        test sees no other), and over the windows the cut reads Delta in."""
        shadow = fitted.shadow
        if shadow is None:
            return self.cut(fitted, fitted.terms.apply(codes), codes)
        delta = fitted.terms.apply(codes)
        delta[shadow.apply(codes, where=delta > np.float32(self.params.delta_fg))] = 0.0

        def window_delta(y0, y1, x0, x1):
            d = delta[y0:y1, x0:x1].copy()
            d[shadow.apply(codes, box=(y0, y1, x0, x1))] = 0.0
            return d

        return self.cut(fitted, delta, codes, window_delta=window_delta)
