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
   (least squares on the box-filtered structure tensor) refine it there.
7. A Gaussian-like smoothing of the final field (two box-filter passes whose combined
   standard deviation is about ``smooth_sigma``): flow inside a body part varies smoothly,
   and averaging removes the noise of weakly textured clothing (it also blurs motion
   boundaries by a few pixels).

Flow convention (``recogpose_core.Flow``): the field lives on the *current* frame's grid;
``field[y, x] = (dx, dy)`` means the point at ``(x, y)`` now was at ``(x - dx, y - dy)``
in the previous frame, so the matching always samples the previous frame at ``x - d``.
"""

from __future__ import annotations

import math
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
        description="Std (px) of the final Gaussian-like smoothing of the flow (two box passes; 0 = off): "
        "the regularization of weak texture.",
    )
    bias: float = Field(
        0.5, ge=0.0, le=1e6, description="SSD penalty per squared pixel of displacement (gray levels^2), breaks ties."
    )
    roi_margin: int = Field(
        24, ge=0, le=1024, description="Pixels added around the ROI's box before computing (covers the largest motion)."
    )

    @field_validator("block")
    @classmethod
    def _odd_block(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("block must be odd")
        return v


class _Workspace:
    """Reusable scratch buffers, so that a frame allocates (and page-faults) almost nothing.

    ``get(name, shape, dtype)`` returns a C-contiguous array of that shape backed by a
    buffer kept between calls (grown when too small). Contents are undefined. One workspace
    serves one thread.
    """

    def __init__(self):
        self._bufs: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
        size = math.prod(shape)
        buf = self._bufs.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = np.empty(max(size, int(size * 1.25)), dtype)
            self._bufs[name] = buf
        return buf[:size].reshape(shape)

    def copy(self, name: str, src: np.ndarray) -> np.ndarray:
        """A contiguous copy of ``src`` in the buffer ``name``."""
        dst = self.get(name, src.shape, src.dtype)
        np.copyto(dst, src)
        return dst

    def arange(self, n: int) -> np.ndarray:
        """``np.arange(n)`` (int64), read-only, from a cached array."""
        ar = self._bufs.get("__arange")
        if ar is None or ar.size < n:
            ar = np.arange(max(n, int(n * 1.25)), dtype=np.int64)
            ar.flags.writeable = False
            self._bufs["__arange"] = ar
        return ar[:n]


def _grid(w: int, h: int):
    """Pixel coordinates as a broadcastable pair: x (1, w) and y (h, 1), float32."""
    return np.arange(w, dtype=np.float32)[None, :], np.arange(h, dtype=np.float32)[:, None]


def _warp(img: np.ndarray, flow: np.ndarray, grid, ws: _Workspace, name: str = "warp") -> np.ndarray:
    """``img`` sampled at ``grid - flow`` (bilinear, border replicated), into a workspace buffer.

    ``grid`` gives the pixel coordinates (in ``img``) of the flow's grid, which may be a
    sub-window of ``img``; the result has the flow's (h, w).
    """
    h, w = flow.shape[:2]
    mx, my = ws.get("map_x", (h, w)), ws.get("map_y", (h, w))
    np.subtract(grid[0], flow[..., 0], out=mx)
    np.subtract(grid[1], flow[..., 1], out=my)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, dst=ws.get(name, (h, w)), borderMode=cv2.BORDER_REPLICATE)


def _block_search(cur: np.ndarray, ref: np.ndarray, out: np.ndarray, ws: _Workspace, *, radius: int,
                  block: int, bias: float) -> np.ndarray:
    """Best displacement ``d`` (sub-pixel) with ``ref(x - d) ~ cur(x)``, SSD over a block.

    Writes (h, w, 2) float32 into ``out`` and returns it.
    """
    h, w = cur.shape
    n = 2 * radius + 1
    hw = h * w
    pad = cv2.copyMakeBorder(ref, radius, radius, radius, radius, cv2.BORDER_REPLICATE,
                             dst=ws.get("pad", (h + 2 * radius, w + 2 * radius)))
    costs = ws.get("costs", (n * n, h, w))
    diff = ws.get("diff", (h, w))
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
    k = np.argmin(costs.reshape(n * n, hw), axis=0, out=ws.get("k", (hw,), np.int64))
    iy, ix = ws.get("iy", (hw,), np.int64), ws.get("ix", (hw,), np.int64)
    np.divmod(k, n, out=(iy, ix))
    at = ws.get("at", (hw,), np.int64)
    np.multiply(k, hw, out=at)
    at += ws.arange(hw)
    c0 = np.take(flat, at, out=ws.get("c0", (hw,)))
    idx = ws.get("idx", (hw,), np.int64)
    inner, ok = ws.get("inner", (hw,), np.bool_), ws.get("ok", (hw,), np.bool_)
    lo, hi, den = ws.get("lo", (hw,)), ws.get("hi", (hw,)), ws.get("den", (hw,))

    def parabola(i, step, dst):
        # both neighbours inside the search window, else no sub-pixel offset
        np.greater(i, 0, out=inner)
        np.less(i, n - 1, out=ok)
        np.logical_and(inner, ok, out=inner)
        np.logical_not(inner, out=ok)
        np.subtract(at, step * hw, out=idx)
        np.copyto(idx, at, where=ok)
        np.take(flat, idx, out=lo)
        np.add(at, step * hw, out=idx)
        np.copyto(idx, at, where=ok)
        np.take(flat, idx, out=hi)
        np.add(lo, hi, out=den)  # curvature: lo - 2 c0 + hi
        np.subtract(den, c0, out=den)
        np.subtract(den, c0, out=den)
        np.greater(den, 1e-6, out=ok)
        np.logical_and(ok, inner, out=ok)
        np.subtract(lo, hi, out=lo)
        np.multiply(den, 2.0, out=den)
        dst[...] = 0.0
        np.divide(lo, den, out=dst, where=ok)  # parabola vertex (lo - hi) / (2 curvature)
        np.clip(dst, -0.5, 0.5, out=dst)
        dst += i - radius

    off = ws.get("off", (hw,))
    parabola(ix, 1, off)
    out[..., 0] = off.reshape(h, w)
    parabola(iy, n, off)
    out[..., 1] = off.reshape(h, w)
    return out


def _gradients(img: np.ndarray, gx: np.ndarray, gy: np.ndarray, scale: float = 0.125):
    """Image gradients ``(d/dx, d/dy)`` by Sobel (``scale=1/8``: per pixel) into gx, gy."""
    cv2.Sobel(img, cv2.CV_32F, 1, 0, dst=gx, ksize=3, scale=scale)
    cv2.Sobel(img, cv2.CV_32F, 0, 1, dst=gy, ksize=3, scale=scale)
    return gx, gy


def _lucas_kanade_step(cur, half_grad_cur, prev, flow, grid, block: int, ws: _Workspace) -> np.ndarray:
    """One least-squares (Lucas-Kanade) update of ``flow`` (in place) over ``block`` windows.

    ``half_grad_cur`` is half the gradient of ``cur``; the gradient used is the mean of the
    current frame's and the warped previous frame's. All planes are contiguous (h, w).
    """
    h, w = cur.shape
    ref = _warp(prev, flow, grid, ws)
    gx, gy = _gradients(ref, ws.get("gx", (h, w)), ws.get("gy", (h, w)), scale=0.0625)
    cv2.add(gx, half_grad_cur[0], dst=gx)
    cv2.add(gy, half_grad_cur[1], dst=gy)
    e = cv2.subtract(ref, cur, dst=ws.get("e", (h, w)))  # ref(x - du) ~ ref - g . du = cur
    prods = ws.get("prods", (5, h, w))
    sums = ws.get("sums", (5, h, w))
    for k, (u, v) in enumerate(((gx, gx), (gx, gy), (gy, gy), (gx, e), (gy, e))):
        cv2.multiply(u, v, dst=prods[k])
        cv2.blur(prods[k], (block, block), dst=sums[k])
    a11, a12, a22, b1, b2 = sums
    a11 += 1.0  # Tikhonov term: no update where there is no texture
    a22 += 1.0
    det, t1, t2 = ws.get("det", (h, w)), ws.get("t1", (h, w)), ws.get("t2", (h, w))
    cv2.multiply(a11, a22, dst=det)
    cv2.multiply(a12, a12, dst=t1)
    cv2.subtract(det, t1, dst=det)
    du = ws.get("du", (2, h, w))
    for comp, (p, q, r, s_) in enumerate(((a22, b1, a12, b2), (a11, b2, a12, b1))):
        cv2.multiply(p, q, dst=t1)
        cv2.multiply(r, s_, dst=t2)
        cv2.subtract(t1, t2, dst=t1)
        cv2.divide(t1, det, dst=t1)
        np.clip(t1, -1.0, 1.0, out=du[comp])
    flow += cv2.merge([du[0], du[1]], dst=ws.get("du_xy", (h, w, 2)))
    return flow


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
    region: tuple[int, int, int, int] | None = None,
    workspace: _Workspace | None = None,
) -> np.ndarray:
    """Hierarchical block-matching flow between two gray images (module docstring).

    Parameters
    ----------
    previous, current : ndarray of shape (h, w), uint8 or float32
        Gray images.
    levels, search_radius, block, median, refine_iters, bias, finest_level, smooth_sigma
        See :class:`KrauseParams`.
    region : (x0, y0, x1, y1), optional
        Half-open window of the images where the flow is wanted: the pyramid levels use the
        whole images (context for large motions), the full-resolution stages (steps 6-7)
        only this window. None: everywhere.
    workspace : optional
        Scratch buffers reused between calls (:class:`KrauseFlow` keeps one). With one, the
        returned array is a view into it, valid until the next call.

    Returns
    -------
    ndarray of shape (h, w, 2) (or the region's shape), float32
        ``field[y, x] = (dx, dy)``: the point at ``(x, y)`` in ``current`` was at
        ``(x - dx, y - dy)`` in ``previous``. The largest recoverable motion is about
        ``search_radius * 2**(levels-1) + 2**(levels-1) - 1`` pixels.
    """
    prev = np.asarray(previous)
    cur = np.asarray(current)
    if prev.ndim != 2 or prev.shape != cur.shape:
        raise InputError(f"block_matching_flow needs two gray images of one shape, got {prev.shape}, {cur.shape}")
    own = workspace is None
    ws = _Workspace() if own else workspace
    h0, w0 = cur.shape
    if region is not None and not (0 <= region[0] < region[2] <= w0 and 0 <= region[1] < region[3] <= h0):
        raise InputError(f"block_matching_flow region {tuple(region)} is not a window of the {w0}x{h0} images")
    prev_f, cur_f = ws.get("prev0", (h0, w0)), ws.get("cur0", (h0, w0))
    np.copyto(prev_f, prev, casting="unsafe")
    np.copyto(cur_f, cur, casting="unsafe")
    prev, cur = prev_f, cur_f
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
        found = ws.get(f"found{lvl % 2}", (h, w, 2))
        if flow is None:
            flow = _block_search(c, p, found, ws, radius=search_radius, block=block, bias=bias)
        else:
            up = cv2.resize(flow, (w, h), dst=ws.get(f"up{lvl % 2}", (h, w, 2)), interpolation=cv2.INTER_LINEAR)
            up *= 2.0
            _block_search(c, _warp(p, up, grid, ws), found, ws, radius=1, block=block, bias=bias)
            found += up
            flow = found
        if median:
            flow = cv2.medianBlur(flow, median, dst=ws.get(f"med{lvl % 2}", (h, w, 2)))
    # full-resolution stages, only on `region`
    rx0, ry0, rx1, ry1 = (0, 0, w0, h0) if region is None else region
    hr, wr = ry1 - ry0, rx1 - rx0
    if finest > 0:
        full = cv2.resize(flow, (w0, h0), dst=ws.get("full", (h0, w0, 2)), interpolation=cv2.INTER_LINEAR)
        flow = np.multiply(full[ry0:ry1, rx0:rx1], float(2**finest), out=ws.get("flow_r", (hr, wr, 2)))
    elif region is not None:
        flow = ws.copy("flow_r", flow[ry0:ry1, rx0:rx1])
    if refine_iters:
        grid = (np.arange(rx0, rx1, dtype=np.float32)[None, :], np.arange(ry0, ry1, dtype=np.float32)[:, None])
        cur_r = cur if region is None else ws.copy("cur_r", cur[ry0:ry1, rx0:rx1])
        half_grad = _gradients(cur_r, ws.get("hgx", (hr, wr)), ws.get("hgy", (hr, wr)), scale=0.0625)
        for _ in range(refine_iters):
            flow = _lucas_kanade_step(cur_r, half_grad, prev, flow, grid, block, ws)
    if smooth_sigma > 0:
        # two box passes of side k approximate a Gaussian of variance 2 (k^2 - 1) / 12, at O(1)
        # cost per pixel whatever sigma
        k = max(3, int(round(math.sqrt(6.0 * smooth_sigma**2 + 1.0))) | 1)
        once = cv2.blur(flow, (k, k), dst=ws.get("smooth1", (hr, wr, 2)))
        flow = cv2.blur(once, (k, k), dst=ws.get("smooth2", (hr, wr, 2)))
    return np.array(flow, np.float32) if own else flow


class KrauseFlow(FlowEstimator):
    """Fast hierarchical block-matching flow (stand-in for Krause's algorithm, section 2.1)."""

    name: ClassVar[str] = "krause"
    Params: ClassVar[type[StageParams]] = KrauseParams

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._workspace = _Workspace()  # scratch buffers reused frame to frame (one thread)

    def estimate(self, previous: Frame, current: Frame, *, roi: Mask | None = None) -> Flow:
        """Flow from ``previous`` to ``current`` (on ``current``'s grid), in the ROI's box.

        Returns
        -------
        Flow
            ``field`` (H, W, 2) float32 px/frame; ``valid`` the ROI's bounding box grown by
            8 px, the field 0 outside it (``valid`` None when ``roi`` is None); all invalid
            for an empty ROI.
        """
        shape = check_pair(previous, current, roi)
        boxes = roi_boxes(shape, roi, margin=self.params.roi_margin)
        if boxes is None:
            return paste_flow(current.index, shape, None, None, None)
        box, valid_box = boxes
        p, c = gray_crops(previous, current, box)
        prm = self.params
        region = None  # full-resolution stages only where the flow is valid
        if valid_box is not None:
            bx, by = box[0], box[1]
            region = (valid_box[0] - bx, valid_box[1] - by, valid_box[2] - bx, valid_box[3] - by)
        field = block_matching_flow(
            p, c, levels=prm.levels, search_radius=prm.search_radius, block=prm.block,
            median=prm.median, refine_iters=prm.refine_iters, bias=prm.bias,
            finest_level=prm.finest_level, smooth_sigma=prm.smooth_sigma, region=region,
            workspace=self._workspace,
        )
        if valid_box is None:
            return paste_flow(current.index, shape, field, box, None)
        return paste_flow(current.index, shape, field, valid_box, valid_box)
