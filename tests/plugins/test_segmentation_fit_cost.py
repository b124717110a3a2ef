"""The background fit and its refits: exact fast paths, the reduced-size refits
(``refine_scale``), and a fit cost that does not grow with the video's length."""

from __future__ import annotations

import cv2
import numpy as np
import pytest


from recogpose_core import ConfigError, Frame
from recogpose_plugins.segmentation import HoweGraphCut
from recogpose_plugins.segmentation._background import trimmed_stats_masked


def _reference_trimmed_stats_masked(values, exclude, *, trim_fraction=0.2, min_samples=10):
    """The former implementation (one sort and one gather of every element's middle block),
    kept here as the reference of the fast path."""
    n = values.shape[0]
    flat, ex = values.reshape(n, -1), exclude.reshape(n, -1)
    nv = n - np.count_nonzero(ex, axis=0)
    few = nv < min_samples
    drop = (ex & ~few[None, :]).view(np.uint8) * np.uint8(255)
    v = np.maximum(flat, drop).T.copy()
    nv = np.where(few, n, nv)
    v.sort(axis=1, kind="stable")
    m = np.maximum(1, np.rint(trim_fraction * nv).astype(np.int64))
    k0 = (nv - m) // 2
    j = np.arange(int(m.max()))
    mid = np.take_along_axis(v, np.minimum(k0[:, None] + j[None, :], n - 1), axis=1).astype(np.int64)
    mid[j[None, :] >= m[:, None]] = 0
    s1, s2 = mid.sum(axis=1), (mid * mid).sum(axis=1)
    mu = s1.astype(np.float64) / m
    var = np.maximum(s2.astype(np.float64) / m - mu * mu, 0.0)
    return mu.astype(np.float32).reshape(values.shape[1:]), var.astype(np.float32).reshape(values.shape[1:])


@pytest.mark.parametrize("n, p_ex, trim, block", [(40, 0.3, 0.2, 97), (25, 0.9, 0.35, 64), (13, 0.0, 0.2, 1000),
                                                  (60, 0.05, 0.5, 7)])
def test_trimmed_stats_masked_fast_path_equals_the_reference(n, p_ex, trim, block):
    """Blocks where every sample is valid (a plain slice of the middle) and blocks with
    exclusions (a gather per element), elements left with too few samples, ties and code 255:
    the same bits as the reference."""
    rng = np.random.default_rng(n)
    values = rng.integers(0, 256, (n, 17, 23), dtype=np.uint8)
    values[:, :3] = 255  # ties at the top code
    values[:, 3:5] = rng.integers(120, 123, (n, 2, 23))  # many ties
    exclude = np.zeros(values.shape, bool)
    exclude[:, 8:] = rng.random((n, 9, 23)) < p_ex  # the upper rows: no exclusion (fast slice)
    exclude[: n - 5, 16, :4] = True  # fewer than min_samples left: all samples used
    got = trimmed_stats_masked(values, exclude, trim_fraction=trim, block=block)
    ref = _reference_trimmed_stats_masked(values, exclude, trim_fraction=trim)
    for a, b in zip(got, ref):
        assert a.dtype == np.float32 and np.array_equal(a, b)


def test_trimmed_stats_masked_fails_when_a_middle_sample_is_changed():
    """The comparison above can fail: one middle value changed changes the result."""
    rng = np.random.default_rng(0)
    values = rng.integers(0, 256, (30, 4, 4), dtype=np.uint8)
    exclude = np.zeros(values.shape, bool)
    a = trimmed_stats_masked(values, exclude)
    order = np.argsort(values[:, 0, 0], kind="stable")
    values[order[15], 0, 0] ^= 1
    assert not np.array_equal(trimmed_stats_masked(values, exclude)[0], a[0])


def _lingering_square(n=40, h=40, w=96, seed=2):
    """A square that covers its pixels in about 60 % of the frames (the model absorbs it)."""
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur(np.random.default_rng(seed + 1).integers(40, 200, (h, w, 3)).astype(np.uint8), (5, 5), 0)
    images, truth = [], []
    for i in range(n):
        img = bg.astype(np.float32) + rng.normal(0, 2.0, bg.shape)
        m = np.zeros((h, w), bool)
        x0 = 10 + int(round(i * 0.7))
        m[12:28, x0:x0 + 16] = True
        img[m] = (30, 30, 220)
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        truth.append(m)
    return images, truth


def _recall(seg, images, truth):
    fitted = seg.fit_video(images)
    return np.mean([(seg.mask_image(fitted, im) & t).sum() / t.sum() for im, t in zip(images, truth)])


def test_refits_at_half_size_recover_the_lingering_person_like_full_size_refits():
    images, truth = _lingering_square()
    kw = dict(n_model_frames=len(images), refine_margin=2, fit_workers=1)
    paper = _recall(HoweGraphCut(n_model_frames=len(images)), images, truth)
    full = _recall(HoweGraphCut(refine_rounds=2, **kw), images, truth)
    half = _recall(HoweGraphCut(refine_rounds=2, refine_scale=0.5, **kw), images, truth)
    assert paper < 0.5 and full > paper + 0.2, (paper, full)
    assert half > paper + 0.2 and abs(half - full) < 0.1, (paper, full, half)
    # the last refit is at full size, on every model frame
    fitted = HoweGraphCut(refine_rounds=2, refine_scale=0.5, **kw).fit_video(images)
    assert fitted.model.shape == images[0].shape[:2] and fitted.model.n_frames == len(images)


def test_refine_scale_one_is_the_full_size_refit_bit_for_bit():
    images, _ = _lingering_square(n=24)
    a = HoweGraphCut(n_model_frames=24, refine_rounds=2, refine_margin=2, fit_workers=1).fit_video(images)
    b = HoweGraphCut(n_model_frames=24, refine_rounds=2, refine_margin=2, fit_workers=1, refine_scale=1.0).fit_video(images)
    c = HoweGraphCut(n_model_frames=24, refine_rounds=2, refine_margin=2, fit_workers=1, refine_scale=0.5).fit_video(images)
    for name in ("mean", "sigma", "hue_offset"):
        assert np.array_equal(getattr(a.model, name), getattr(b.model, name))
    assert not np.array_equal(a.model.mean, c.model.mean)  # the half-size rounds do change it


@pytest.mark.parametrize("bad", [0.1, 0.0, 1.5, -1.0])
def test_refine_scale_is_validated(bad):
    with pytest.raises(ConfigError, match="refine_scale"):
        HoweGraphCut(refine_scale=bad)
    assert HoweGraphCut(refine_scale=0.2).params.refine_scale == 0.2


def test_presets_refit_at_half_size_in_recogpose_and_not_in_howe2008():
    from recogpose_registry import load_catalog, load_preset, resolve_config

    catalog = load_catalog()
    ours = resolve_config(load_preset("recogpose"), catalog).segmenter.validated
    paper = resolve_config(load_preset("howe2008"), catalog).segmenter.validated
    assert ours.refine_scale == 0.5 and ours.refine_stride == 1 and ours.refine_rounds == 2
    assert paper.refine_scale == 1.0 and paper.refine_stride == 1 and paper.refine_rounds == 0


class _Counting(HoweGraphCut):
    """Counts the frames the fit and its refits touch."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.fitted_on: list[int] = []
        self.masked = 0

    def _fit(self, images, **kw):
        self.fitted_on.append(len(images))
        return super()._fit(images, **kw)

    def _mask_codes(self, fitted, codes):
        self.masked += 1
        return super()._mask_codes(fitted, codes)


@pytest.mark.parametrize("stride, scale", [(1, 1.0), (1, 0.5), (2, 0.5)])
def test_fit_cost_does_not_grow_with_the_video_length(stride, scale):
    """Videos of 30, 90 and 300 frames: the fit and its refits use the same number of model
    frames (``n_model_frames``) and segment the same number of them, whatever the length; the
    frames after the model frames are each segmented once."""
    n_model = 20
    counts = []
    for length in (30, 90, 300):
        rng = np.random.default_rng(length)
        bg = rng.integers(60, 180, (24, 32, 3)).astype(np.uint8)

        def frames():
            for i in range(length):
                img = bg.copy()
                x = 2 + i % 20
                img[8:16, x:x + 6] = (20, 20, 230)
                yield Frame(index=i, image=img)

        seg = _Counting(n_model_frames=n_model, refine_rounds=2, refine_margin=1, refine_stride=stride,
                        refine_scale=scale, fit_workers=1)
        it = seg.segment(frames())
        next(it)  # the model is fitted before the first mask comes out
        fit_counts = (tuple(seg.fitted_on), seg.masked - 1)
        n_masks = 1 + sum(1 for _ in it)
        assert n_masks == length
        assert seg.masked == fit_counts[1] + length  # every frame once after the fit
        counts.append(fit_counts)
    assert counts[0] == counts[1] == counts[2], counts
    fitted_on, masked = counts[0]
    assert fitted_on == (n_model, n_model // stride, n_model // stride)
    assert masked == 2 * (n_model // stride)


def _reference_cut_region(delta, inside, c_right, c_down, *, delta_fg, nu, diagonal_c):
    """The former construction of the region's graph (terminal costs by ``np.where`` sums)."""
    import maxflow

    h, w = delta.shape
    sure_fg = inside & (delta - delta_fg > nu * (4.0 + 4.0 * diagonal_c))
    free = inside & ~sure_fg
    fixed_bg = ~inside
    n = int(free.sum())
    out = sure_fg.copy()
    if n == 0:
        return out
    idx = np.full((h, w), -1, np.int32)
    idx[free] = np.arange(n, dtype=np.int32)
    src = np.where(free, np.float64(delta_fg), 0.0)
    snk = np.where(free, delta.astype(np.float64), 0.0)
    ii, jj, ww = [], [], []
    diag = nu * diagonal_c
    pairs = (
        ((slice(None), slice(0, w - 1)), (slice(None), slice(1, w)), nu * c_right[:, : w - 1]),
        ((slice(0, h - 1), slice(None)), (slice(1, h), slice(None)), nu * c_down[: h - 1, :]),
        ((slice(0, h - 1), slice(0, w - 1)), (slice(1, h), slice(1, w)), diag),
        ((slice(0, h - 1), slice(1, w)), (slice(1, h), slice(0, w - 1)), diag),
    )
    for ps, qs, cap in pairs:
        cap = np.broadcast_to(np.asarray(cap, np.float64), free[ps].shape)
        fp, fq = free[ps], free[qs]
        both = fp & fq
        ii.append(idx[ps][both])
        jj.append(idx[qs][both])
        ww.append(cap[both])
        src[ps] += np.where(fp & fixed_bg[qs], cap, 0.0)
        snk[ps] += np.where(fp & sure_fg[qs], cap, 0.0)
        src[qs] += np.where(fq & fixed_bg[ps], cap, 0.0)
        snk[qs] += np.where(fq & sure_fg[ps], cap, 0.0)
    i, j, c = np.concatenate(ii), np.concatenate(jj), np.concatenate(ww)
    g = maxflow.Graph[float](n, i.size)
    nodes = g.add_nodes(n)
    if i.size:
        g.add_edges(nodes[i], nodes[j], c, c)
    g.add_grid_tedges(nodes, src[free], snk[free])
    g.maxflow()
    out[free] = g.get_grid_segments(nodes)
    return out


def test_region_cut_equals_the_former_construction():
    """Random deviations with strong blobs (sure foreground), weak areas and edges, regions
    of every shape: the in-place terminal costs give the same cut as the former sums."""
    from recogpose_plugins.segmentation._graphcut import _cut_region, neighbour_weights

    rng = np.random.default_rng(5)
    for trial in range(12):
        h, w = rng.integers(8, 40, 2)
        delta = (rng.gamma(1.0, 1.0, (h, w)) * rng.choice([0.5, 1.5, 3.0])).astype(np.float32)
        delta[rng.random((h, w)) < 0.05] = 30.0  # sure foreground
        inside = cv2.dilate((rng.random((h, w)) < 0.1).view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)
        value = rng.random((h, w)).astype(np.float32)
        cr, cd = neighbour_weights(value, np.full((h, w), 0.5, np.float32), tau=0.1, edge_c=0.25)
        kw = dict(delta_fg=1.2, nu=float(rng.choice([1.0, 3.0])), diagonal_c=0.3204)
        got = _cut_region(delta, inside, cr, cd, **kw)
        assert np.array_equal(got, _reference_cut_region(delta, inside, cr, cd, **kw)), trial
