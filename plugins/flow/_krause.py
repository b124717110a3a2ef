"""``krause``: fast hierarchical block-matching flow, the default FlowEstimator (section 2.1).

The paper used Krause's fast flow algorithm for frame-rate conversion (E. Krause, MIT
thesis, 1987). The thesis is not available to us, so this plugin is a *stand-in* written in
the same spirit, not a reimplementation: a fast, local, frame-rate-conversion style
estimator that trades accuracy for speed and is meant to be masked by the silhouette.

Algorithm (all steps vectorized over pixels with NumPy/OpenCV; the only Python loops run
over pyramid levels and over the few candidate displacements):

1. Gaussian pyramid of both gray frames (``levels``, halving each time).
2. Coarsest level: exhaustive block matching, SSD over a ``block`` x ``block`` window
   (box filter), over integer displacements ``|dx|, |dy| <= search_radius``, with a tiny
   bias toward small displacements so that flat regions do not pick random matches.
3. Sub-pixel refinement: a parabola through the SSD at the best integer displacement and
   its two neighbours, separately in x and y.
4. Median filter (``median`` x ``median``) of the flow: the regularization that removes
   isolated bad matches.
5. Each finer level down to ``finest_level``: the flow is upsampled (x2), the previous
   frame is warped by it, and a +-1 pixel block search (steps 2-4) corrects it. By default
   the search stops at half resolution (``finest_level=1``), which is 4x cheaper than a
   full-resolution search.
6. The flow is upsampled to full resolution and ``refine_iters`` Lucas-Kanade steps
   (least squares on the box-filtered structure tensor, the update median filtered like
   the flow) refine it there.
7. A Gaussian smoothing (``smooth_sigma``) of the final field: flow inside a body part
   varies smoothly, and averaging removes the noise of weakly textured clothing (it also
   blurs motion boundaries by a few pixels).

Flow convention (``recogpose_core.Flow``): the field lives on the *current* frame's grid;
``field[y, x] = (dx, dy)`` means the point at ``(x, y)`` now was at ``(x - dx, y - dy)``
in the previous frame, so the matching always samples the previous frame at ``x - d``.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field, field_validator

from recogpose_core import Flow, FlowEstimator, Frame, InputError, Mask, StageParams

from ._roi import check_pair, gray_crops, paste_flow, roi_boxes

__all__ = ["KrauseFlow", "KrauseParams", "block_matching_flow"]


class KrauseParams(StageParams):
    """Parameters of :class:`KrauseFlow`."""

    levels: int = Field(4, ge=1, le=7, description="Pyramid levels (reduced automatically for small ROIs).")
    search_radius: int = Field(
        2, ge=1, le=6, description="Integer search radius (px) at the coarsest level; finer levels search +-1."
    )
    block: int = Field(7, ge=3, le=21, description="Side (px) of the square SSD matching window (odd).")
    median: Literal[0, 3, 5] = Field(5, description="Median filter size applied to the flow after each level: 0 (off), 3 or 5.")
    finest_level: int = Field(
        1, ge=0, le=3,
        description="Finest pyramid level searched by block matching (0 = full resolution; 1 = half, then upsampled).",
    )
    refine_iters: int = Field(1, ge=0, le=5, description="Lucas-Kanade refinement steps at full resolution.")
    smooth_sigma: float = Field(
        3.0, ge=0.0, le=10.0,
        description="Gaussian sigma (px) of the final smoothing of the flow (0 = off): the regularization of weak texture.",
    )
    bias: float = Field(
        0.5, ge=0.0, description="SSD penalty per squared pixel of displacement (gray levels^2), breaks ties."
    )
    roi_margin: int = Field(
        24, ge=0, description="Pixels added around the ROI's box before computing (covers the largest motion)."
    )

    @field_validator("block")
    @classmethod
    def _odd_block(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("block must be odd")
        return v


def _grid(w: int, h: int):
    return np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))


def _warp(img: np.ndarray, flow: np.ndarray, grid) -> np.ndarray:
    """``img`` sampled at ``x - flow(x)`` (bilinear, border replicated)."""
    gx, gy = grid
    return cv2.remap(img, gx - flow[..., 0], gy - flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _block_search(cur: np.ndarray, ref: np.ndarray, *, radius: int, block: int, bias: float) -> np.ndarray:
    """Best displacement ``d`` (sub-pixel) with ``ref(x - d) ~ cur(x)``, SSD over a block.

    Returns (h, w, 2) float32.
    """
    h, w = cur.shape
    n = 2 * radius + 1
    hw = h * w
    pad = cv2.copyMakeBorder(ref, radius, radius, radius, radius, cv2.BORDER_REPLICATE)
    costs = np.empty((n * n, h, w), np.float32)
    diff = np.empty((h, w), np.float32)
    for iy in range(n):
        dy = iy - radius
        for ix in range(n):
            dx = ix - radius
            np.subtract(cur, pad[radius - dy : radius - dy + h, radius - dx : radius - dx + w], out=diff)
            np.multiply(diff, diff, out=diff)
            c = costs[iy * n + ix]
            cv2.blur(diff, (block, block), dst=c, borderType=cv2.BORDER_REPLICATE)
            if dx or dy:
                c += np.float32(bias * (dx * dx + dy * dy))
    flat = costs.reshape(-1)
    k = np.argmin(costs.reshape(n * n, hw), axis=0)
    iy, ix = np.divmod(k, n)
    at = k * hw + np.arange(hw)
    c0 = flat[at]

    def parabola(i, step):
        inner = (i > 0) & (i < n - 1)  # both neighbours inside the search window
        lo = flat[np.where(inner, at - step * hw, at)]
        hi = flat[np.where(inner, at + step * hw, at)]
        den = lo - 2.0 * c0 + hi
        ok = inner & (den > 1e-6)
        off = np.divide(lo - hi, 2.0 * den, out=np.zeros_like(den), where=ok)
        return np.clip(off, -0.5, 0.5)

    out = np.empty((h, w, 2), np.float32)
    out[..., 0] = (ix - radius + parabola(ix, 1)).reshape(h, w)
    out[..., 1] = (iy - radius + parabola(iy, n)).reshape(h, w)
    return out


def _gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference image gradients ``(d/dx, d/dy)`` (Sobel, scaled to per pixel)."""
    return (cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125),
            cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125))


def _lucas_kanade_step(
    cur: np.ndarray, grad_cur, prev: np.ndarray, flow: np.ndarray, grid, block: int, median: int
) -> np.ndarray:
    """One least-squares (Lucas-Kanade) update of ``flow`` over ``block`` windows, median filtered."""
    ref = _warp(prev, flow, grid)
    rgx, rgy = _gradients(ref)
    gx = 0.5 * (rgx + grad_cur[0])
    gy = 0.5 * (rgy + grad_cur[1])
    e = ref - cur  # ref(x - du) ~ ref(x) - g . du = cur  =>  g . du = ref - cur
    prods = cv2.merge([gx * gx, gx * gy, gy * gy, gx * e])
    s4 = cv2.blur(prods, (block, block))
    b2 = cv2.blur(gy * e, (block, block))
    a11, a12, a22, b1 = s4[..., 0] + 1.0, s4[..., 1], s4[..., 2] + 1.0, s4[..., 3]
    det = a11 * a22 - a12 * a12
    du = np.empty_like(flow)
    du[..., 0] = (a22 * b1 - a12 * b2) / det
    du[..., 1] = (a11 * b2 - a12 * b1) / det
    np.clip(du, -1.0, 1.0, out=du)
    if median:  # the per-pixel least squares is noisy on weak texture: regularize the update
        du = cv2.medianBlur(du, median)
    return flow + du


def block_matching_flow(
    previous: np.ndarray,
    current: np.ndarray,
    *,
    levels: int = 4,
    search_radius: int = 2,
    block: int = 7,
    median: int = 5,
    refine_iters: int = 1,
    bias: float = 0.5,
    finest_level: int = 1,
    smooth_sigma: float = 3.0,
) -> np.ndarray:
    """Hierarchical block-matching flow between two gray images (module docstring).

    Parameters
    ----------
    previous, current : ndarray of shape (h, w), uint8 or float32
        Gray images.
    levels, search_radius, block, median, refine_iters, bias, finest_level, smooth_sigma
        See :class:`KrauseParams`.

    Returns
    -------
    ndarray of shape (h, w, 2), float32
        ``field[y, x] = (dx, dy)``: the point at ``(x, y)`` in ``current`` was at
        ``(x - dx, y - dy)`` in ``previous``. The largest recoverable motion is about
        ``search_radius * 2**(levels-1) + 2**(levels-1) - 1`` pixels.
    """
    prev = np.asarray(previous, np.float32)
    cur = np.asarray(current, np.float32)
    if prev.ndim != 2 or prev.shape != cur.shape:
        raise InputError(f"block_matching_flow needs two gray images of one shape, got {prev.shape}, {cur.shape}")
    pyr_p, pyr_c = [prev], [cur]
    while len(pyr_p) < levels and min(pyr_p[-1].shape) >= 2 * max(12, block):
        pyr_p.append(cv2.pyrDown(pyr_p[-1]))
        pyr_c.append(cv2.pyrDown(pyr_c[-1]))
    flow = None
    finest = min(finest_level, len(pyr_p) - 1)
    for lvl in range(len(pyr_p) - 1, finest - 1, -1):
        p, c = pyr_p[lvl], pyr_c[lvl]
        h, w = c.shape
        grid = _grid(w, h)
        if flow is None:
            flow = _block_search(c, p, radius=search_radius, block=block, bias=bias)
        else:
            flow = 2.0 * cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
            flow = flow + _block_search(c, _warp(p, flow, grid), radius=1, block=block, bias=bias)
        if median:
            flow = cv2.medianBlur(np.ascontiguousarray(flow, np.float32), median)
    if finest > 0:
        h, w = cur.shape
        grid = _grid(w, h)
        flow = float(2**finest) * cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
    if refine_iters:
        grad_cur = _gradients(cur)
        for _ in range(refine_iters):
            flow = _lucas_kanade_step(cur, grad_cur, prev, flow, grid, block, median)
    if smooth_sigma > 0:
        flow = cv2.GaussianBlur(flow, (0, 0), smooth_sigma)
    return np.ascontiguousarray(flow, np.float32)


class KrauseFlow(FlowEstimator):
    """Fast hierarchical block-matching flow (stand-in for Krause's algorithm, section 2.1)."""

    name: ClassVar[str] = "krause"
    Params: ClassVar[type[StageParams]] = KrauseParams

    def estimate(self, previous: Frame, current: Frame, *, roi: Mask | None = None) -> Flow:
        """Flow from ``previous`` to ``current`` (on ``current``'s grid), in the ROI's box.

        Returns
        -------
        Flow
            ``field`` (H, W, 2) float32 px/frame, 0 outside the computed box; ``valid`` the
            ROI's bounding box grown by 8 px (None when ``roi`` is None); all invalid for an
            empty ROI.
        """
        shape = check_pair(previous, current, roi)
        boxes = roi_boxes(shape, roi, margin=self.params.roi_margin)
        if boxes is None:
            return paste_flow(current.index, shape, None, None, None)
        box, valid_box = boxes
        p, c = gray_crops(previous, current, box)
        prm = self.params
        field = block_matching_flow(
            p, c, levels=prm.levels, search_radius=prm.search_radius, block=prm.block,
            median=prm.median, refine_iters=prm.refine_iters, bias=prm.bias,
            finest_level=prm.finest_level, smooth_sigma=prm.smooth_sigma,
        )
        return paste_flow(current.index, shape, field, box, valid_box)
