"""Segmentation (section 2.1): background model, eq 1-5 by hand, graph cut eq 6, plugins.

All data are tiny synthetic images made here; the graph cut is real PyMaxflow and the
alternatives are real OpenCV subtractors.
"""

import itertools

import cv2
import numpy as np
import pytest

from recogpose_core import ConfigError, Frame, InputError, Segmenter
from recogpose_plugins.segmentation import (
    MIN_MODEL_FRAMES,
    DeltaThreshold,
    HoweGraphCut,
    HSVBackgroundModel,
    KNNSegmenter,
    MOG2Segmenter,
    fit_background_model,
    graph_cut,
    graph_cut_full,
    hsv_codes,
    mask_errors,
    neighbour_weights,
    register_stage_classes,
    scaled_deviation,
    trimmed_stats,
    trimmed_variance_factor,
)

TWO_PI = 2 * np.pi


# ------------------------------------------------------------------ helpers


def _model(h=0.5, s=0.4, v=0.6, sh=0.05, ss=0.1, sv=0.02, shape=(1, 1), offset=0):
    ones = np.ones(shape, np.float32)
    return HSVBackgroundModel(
        hue_offset=np.full(shape, offset, np.uint8),
        mean=np.stack([h * ones, s * ones, v * ones]),
        sigma=np.stack([sh * ones, ss * ones, sv * ones]),
        n_frames=10,
    )


def _codes(h, s, v):
    """One pixel of HSV codes from unit values (hue in turns)."""
    return np.array([[[round(h * 256) % 256, round(s * 255), round(v * 255)]]], np.uint8)


def _unit(c):
    return c[0, 0, 0] / 256.0, c[0, 0, 1] / 255.0, c[0, 0, 2] / 255.0


def _uniform_weights(shape):
    def weights(y0, y1, x0, x1):
        cr = np.ones((y1 - y0, x1 - x0), np.float32)
        cd = np.ones((y1 - y0, x1 - x0), np.float32)
        cr[:, -1] = 0
        cd[-1, :] = 0
        return cr, cd

    return weights


def _energy(labels, delta, cr, cd, *, delta_fg, nu, diagonal_c):
    """Eq 6 evaluated directly (unordered neighbour pairs once)."""
    L = labels.astype(int)
    e = delta_fg * L.sum() + (delta * (1 - L)).sum()
    e += nu * (cr[:, :-1] * (L[:, 1:] != L[:, :-1])).sum()
    e += nu * (cd[:-1, :] * (L[1:, :] != L[:-1, :])).sum()
    e += nu * diagonal_c * ((L[1:, 1:] != L[:-1, :-1]).sum() + (L[1:, :-1] != L[:-1, 1:]).sum())
    return e


def _textured_background(h=40, w=56, seed=0):
    rng = np.random.default_rng(seed)
    bg = rng.integers(40, 200, (h, w, 3)).astype(np.uint8)
    return cv2.GaussianBlur(bg, (5, 5), 0)


def _moving_square_frames(n=24, h=40, w=56, *, noise=2.0, seed=0, size=10, empty_after=None):
    """Textured static background, a red square moving right; returns frames and true masks."""
    rng = np.random.default_rng(seed + 1)
    bg = _textured_background(h, w, seed)
    frames, truth = [], []
    for i in range(n):
        img = bg.astype(np.float32) + rng.normal(0, noise, bg.shape)
        m = np.zeros((h, w), bool)
        if empty_after is None or i < empty_after:
            x0 = 2 + (i * 2) % (w - size - 4)
            y0 = h // 2 - size // 2
            m[y0 : y0 + size, x0 : x0 + size] = True
            img[m] = (30, 30, 220)
        frames.append(Frame(index=i, image=np.clip(img, 0, 255).astype(np.uint8)))
        truth.append(m)
    return frames, truth


# ------------------------------------------------------------------ eq 1-5 by hand


def test_eq1_to_eq5_by_hand():
    model = _model(h=0.5, s=0.4, v=0.6, sh=0.05, ss=0.1, sv=0.02)
    c = _codes(0.625, 0.2, 0.4)
    h, s, v = _unit(c)
    d1 = abs(h - 0.5) * min(s, 0.4)  # eq 1
    d_h = max(0.0, TWO_PI * d1 - 0.1) / 0.05  # eq 2
    d_s = abs(s - 0.4) / 0.1  # eq 3
    d_v = max(0.0, abs(v - 0.6 + 0.05) - 0.05) / 0.02  # eq 4 with sigma_V
    delta, (ph, ps, pv) = scaled_deviation(c, model, parts=True)
    assert ph[0, 0] == pytest.approx(d_h, rel=1e-5)
    assert ps[0, 0] == pytest.approx(d_s, rel=1e-5)
    assert pv[0, 0] == pytest.approx(d_v, rel=1e-5)
    assert delta[0, 0] == pytest.approx(0.4 * d_h + 0.2 * d_s + 0.4 * d_v, rel=1e-5)  # eq 5
    # the numbers themselves, so the hand formula above is not merely copied
    assert d_h == pytest.approx((TWO_PI * 0.125 * 0.2 - 0.1) / 0.05, abs=0.05)
    assert d_v == pytest.approx(5.0, abs=0.1)
    # eq 4 as printed divides by sigma_S instead
    _, (_, _, pv_s) = scaled_deviation(c, model, parts=True, eq4_sigma="s")
    assert pv_s[0, 0] == pytest.approx(d_v * 0.02 / 0.1, rel=1e-5)
    # other weights and dead zones are honoured
    d2 = scaled_deviation(c, model, w_h=1.0, w_s=0.0, w_v=0.0, z_h=0.0)
    assert d2[0, 0] == pytest.approx(TWO_PI * d1 / 0.05, rel=1e-5)


def test_eq4_dead_zone_is_one_sided_shadow_tolerant():
    model = _model(v=0.6, sv=0.02)
    darker = scaled_deviation(_codes(0.5, 0.4, 0.6 - 0.08), model, parts=True)[1][2]
    brighter = scaled_deviation(_codes(0.5, 0.4, 0.6 + 0.08), model, parts=True)[1][2]
    much_darker = scaled_deviation(_codes(0.5, 0.4, 0.6 - 0.3), model, parts=True)[1][2]
    assert darker[0, 0] == 0.0  # within z_V below the mean: a shadow costs nothing
    v = round((0.6 + 0.08) * 255) / 255
    assert brighter[0, 0] == pytest.approx((v - 0.6) / 0.02, rel=1e-4)
    v = round((0.6 - 0.3) * 255) / 255
    assert much_darker[0, 0] == pytest.approx((0.6 - v - 0.1) / 0.02, rel=1e-4)


def test_eq2_hue_dead_zone_and_saturation_weight():
    model = _model(h=0.5, s=0.8, sh=0.02)
    small = scaled_deviation(_codes(0.5 + 0.01, 0.8, 0.6), model, parts=True)[1][0]
    assert small[0, 0] == 0.0  # 2 pi * 0.01 * 0.8 = 0.05 < z_H
    grey = scaled_deviation(_codes(0.9, 0.02, 0.6), model, parts=True)[1][0]
    assert grey[0, 0] == 0.0  # at low saturation hue does not count (eq 1)
    big = scaled_deviation(_codes(0.8, 0.8, 0.6), model, parts=True)[1][0]
    h = round(0.8 * 256) / 256
    s = round(0.8 * 255) / 255
    assert big[0, 0] == pytest.approx((TWO_PI * (h - 0.5) * min(s, 0.8) - 0.1) / 0.02, rel=1e-4)


def test_dark_pixels_have_damped_saturation():
    img = np.array([[[2, 0, 0], [200, 100, 100]]], np.uint8)  # nearly black, and a bright blue
    plain = hsv_codes(img, dark_value=0.0)
    damped = hsv_codes(img)
    assert plain[0, 0, 1] == 255  # OpenCV: S = 1 at BGR (2, 0, 0)
    assert damped[0, 0, 1] == round(255 * 2 / 26)  # S * V / dark_value, V = 2 codes
    assert np.array_equal(plain[0, 1], damped[0, 1])  # bright pixels unchanged


# ------------------------------------------------------------------ robust model


def test_trimmed_variance_factor_and_consistency():
    assert trimmed_variance_factor(0.2) == pytest.approx(0.0214, abs=2e-4)
    assert trimmed_variance_factor(1.0) == 1.0
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 2.0, (4000, 50))
    mean, var = trimmed_stats(x, trim_fraction=0.2)
    sigma = np.sqrt(var / trimmed_variance_factor(0.2))
    assert np.abs(mean).max() < 0.2
    assert np.median(sigma) == pytest.approx(2.0, rel=0.1)


def test_trimmed_statistics_ignore_an_object_in_fewer_than_40_percent_of_frames():
    rng = np.random.default_rng(0)
    n = 100
    for share, limit in ((0.2, 1.0), (0.38, 4.0)):
        values = rng.normal(100, 2, (n, 4, 4))
        values[: int(share * n), 1:3, 1:3] = 250  # foreground on `share` of the frames
        mean, _ = trimmed_stats(values, trim_fraction=0.2)
        # below the 40 % breakdown the middle 20 % are all background (at 38 % they are its
        # upper tail: a bias under 2 sigma)
        assert np.abs(mean - 100).max() < limit, share
        assert abs(values[:, 1, 1].mean() - 100) > 25  # a plain mean would be ruined
    values[: int(0.45 * n), 1:3, 1:3] = 250  # beyond the documented assumption it breaks
    mean, _ = trimmed_stats(values, trim_fraction=0.2)
    assert mean[1, 1] > 120  # > 10 sigma off
    # through the whole model: a bright object parked on some pixels in 35 % of the frames
    frames = [_textured_background(20, 24, 1) for _ in range(40)]
    for i in range(14):
        frames[i] = frames[i].copy()
        frames[i][5:15, 5:15] = (255, 255, 255)
    codes = np.stack([hsv_codes(f) for f in frames])
    model = fit_background_model(codes)
    clean = hsv_codes(frames[-1])
    assert np.abs(model.mean[2] - clean[..., 2] / 255.0).max() < 0.01


def test_hue_wraparound_near_zero():
    """Background hue jittering across 0/1: linearized mean sits at the cut's opposite."""
    rng = np.random.default_rng(5)
    n = 30
    hue = (rng.integers(-6, 7, (n, 6, 6)) % 256).astype(np.uint8)  # codes ~250..255, 0..6
    sat = np.full((n, 6, 6), 200, np.uint8)
    val = np.full((n, 6, 6), 180, np.uint8)
    codes = np.stack([hue, sat, val], axis=-1)
    model = fit_background_model(codes)
    d = (model.hue_offset.astype(int) - 128) % 256  # circular mean ~0 -> offset ~128
    assert np.all(np.minimum(d, 256 - d) <= 3)
    assert np.abs(model.mean[0] - 0.5).max() < 0.02  # linearized: the mean is at 1/2 turn
    assert model.sigma[0].max() < 0.05  # a naive mean over 0..1 would give sigma ~ 0.5
    # a background-coloured pixel on either side of the wrap gives no hue deviation
    for code in (255, 1):
        frame = np.stack([np.full((6, 6), code), np.full((6, 6), 200), np.full((6, 6), 180)], -1).astype(np.uint8)
        assert scaled_deviation(frame, model, parts=True)[1][0].max() == 0.0
    opposite = np.stack([np.full((6, 6), 128), np.full((6, 6), 200), np.full((6, 6), 180)], -1).astype(np.uint8)
    assert scaled_deviation(opposite, model, parts=True)[1][0].min() > 10


def test_too_few_model_frames_is_a_clear_error():
    frames, _ = _moving_square_frames(MIN_MODEL_FRAMES - 1)
    with pytest.raises(InputError, match=f"at least {MIN_MODEL_FRAMES} frames"):
        list(HoweGraphCut().segment(frames))
    with pytest.raises(InputError, match="at least"):
        fit_background_model(np.zeros((3, 4, 4, 3), np.uint8))


# ------------------------------------------------------------------ graph cut (eq 6)


def test_graph_cut_is_the_exact_minimizer_on_a_tiny_grid():
    rng = np.random.default_rng(11)
    for trial in range(3):
        delta = rng.uniform(0, 3, (3, 4)).astype(np.float32)
        cr = np.ones((3, 4), np.float32)
        cd = np.ones((3, 4), np.float32)
        cr[:, -1] = 0
        cd[-1] = 0
        cr[1, 1] = 0.25
        kw = dict(delta_fg=1.2, nu=0.4, diagonal_c=0.3204)
        got = graph_cut_full(delta, cr, cd, **kw)
        best = min(
            _energy(np.array(bits).reshape(3, 4), delta, cr, cd, **kw)
            for bits in itertools.product((0, 1), repeat=12)
        )
        assert _energy(got, delta, cr, cd, **kw) == pytest.approx(best, abs=1e-6)


def test_diagonal_weight_equalizes_straight_and_diagonal_boundaries():
    """C_diag = 0.3204 makes a 45-degree boundary cost the same per unit length."""
    n = 40
    yy, xx = np.mgrid[:n, :n]
    straight = xx < n // 2
    diagonal = (xx + yy) < n
    ones_r = np.ones((n, n))
    ones_d = np.ones((n, n))
    zero = np.zeros((n, n))

    def costs(c):
        def pair_cost(L):
            return _energy(L, zero, ones_r, ones_d, delta_fg=0.0, nu=1.0, diagonal_c=c)

        # boundary lengths: n (straight) and n * sqrt(2) (diagonal, corner to corner)
        return pair_cost(straight) / n, pair_cost(diagonal) / (n * np.sqrt(2))

    # exact count: straight 1 + 2c per unit, 45 degrees (2 + 2c) / sqrt 2
    s, d = costs(1 / np.sqrt(2))
    assert d == pytest.approx(s, rel=0.03)  # c = 1/sqrt 2 equalizes them exactly
    c = 0.3204  # the paper's value: a 45-degree boundary costs ~1.14x per unit length
    s, d = costs(c)
    assert s == pytest.approx(1 + 2 * c, rel=0.03)
    assert d / s == pytest.approx((2 + 2 * c) / (np.sqrt(2) * (1 + 2 * c)), rel=0.03)


def test_neighbour_weights_reduce_c_only_for_new_edges():
    bg = np.zeros((4, 6), np.float32)
    bg[:, 3:] = 0.5  # an edge that is in the background
    frame = bg.copy()
    frame[1:3, 1] = 0.6  # an edge that is only in the frame
    cr, cd = neighbour_weights(frame, bg, tau=0.1, edge_c=0.25)
    assert cr[1, 0] == 0.25 and cr[1, 1] == 0.25  # both sides of the new bright column
    assert cr[0, 2] == 1.0  # the background's own edge keeps C = 1
    assert cd[0, 1] == 0.25 and cd[2, 1] == 0.25
    assert np.all(cr[:, -1] == 0) and np.all(cd[-1] == 0)


def _blob_scene(rng, h=60, w=80, n_blobs=3, noise_specks=40):
    delta = rng.uniform(0.0, 0.9, (h, w)).astype(np.float32)
    yy, xx = np.mgrid[:h, :w]
    for _ in range(n_blobs):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(4, 12), rng.uniform(3, 9)
        inside = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1
        delta[inside] = rng.uniform(1.0, 4.0, inside.sum())
    idx = rng.integers(0, h * w, noise_specks)
    delta.flat[idx] = rng.uniform(2, 12, noise_specks)
    delta[rng.integers(0, h), :] += 0.7  # a long thin weak streak
    return delta


def test_roi_cut_equals_full_cut():
    rng = np.random.default_rng(2)
    weights = _uniform_weights(None)
    for trial in range(12):
        delta = _blob_scene(rng)
        for nu in (0.5, 3.0):
            kw = dict(delta_fg=1.2, nu=nu, diagonal_c=0.3204)
            full = graph_cut(delta, weights, roi_margin=None, **kw)
            for margin in (1, 4, 10):
                roi = graph_cut(delta, weights, roi_margin=margin, **kw)
                assert np.array_equal(roi, full), (trial, nu, margin)


def test_roi_cut_equals_full_cut_on_a_segmented_frame():
    frames, truth = _moving_square_frames(20)
    seg = HoweGraphCut(sigma_floor=0.01)
    fitted = seg.fit([f.image for f in frames])
    for f in frames[::4]:
        delta, codes = seg.deviation(fitted, f.image)
        assert np.array_equal(seg.cut(fitted, delta, codes), seg.cut(fitted, delta, codes, roi_margin=None))


def test_cliff_effect_sweeping_delta_fg():
    """Section 3.4: moderate changes do little, then the foreground area jumps."""
    rng = np.random.default_rng(4)
    h, w = 60, 80
    delta = (0.8 + 0.05 * rng.standard_normal((h, w))).astype(np.float32)  # background noise level
    person = np.zeros((h, w), bool)
    person[15:50, 30:45] = True
    delta[person] = 6.0
    weights = _uniform_weights(None)
    sweep = np.round(np.arange(0.3, 3.01, 0.1), 2)
    areas = np.array(
        [graph_cut(delta, weights, delta_fg=d, nu=3.0, diagonal_c=0.3204).sum() for d in sweep]
    )
    assert np.all(np.diff(areas) <= 0)  # the foreground only shrinks as Delta_FG rises
    plateau = (sweep >= 1.0) & (sweep <= 3.0)
    assert np.all(np.abs(areas[plateau] - person.sum()) <= 0.05 * person.sum())
    jumps = np.abs(np.diff(areas)) / (h * w)
    assert jumps.max() > 0.5  # one step of 0.1 relabels more than half the image
    i = int(np.argmax(jumps))
    assert 0.5 <= sweep[i] <= 0.9  # at the background's noise level
    # near the person's own deviation it vanishes, again suddenly, not by shrinking
    high = [graph_cut(delta, weights, delta_fg=d, nu=3.0, diagonal_c=0.3204).sum() for d in (4.5, 5.0, 5.5, 6.0)]
    assert high[0] >= 0.9 * person.sum() and high[-1] == 0


def test_nu_controls_smoothness():
    h, w = 40, 60
    delta = np.zeros((h, w), np.float32)
    delta[10:30, 10:25] = 5.0  # a body
    delta[19:21, 25:50] = 5.0  # a thin arm, 2 px wide
    delta[5, 55] = 12.0  # an isolated noise pixel
    weights = _uniform_weights(None)
    areas = {}
    for nu in (0.0, 0.5, 3.0, 6.0):
        m = graph_cut(delta, weights, delta_fg=1.2, nu=nu, diagonal_c=0.3204)
        areas[nu] = (m[5, 55], m[19:21, 30:45].mean(), m[10:30, 10:25].mean())
    assert areas[0.0] == (True, 1.0, 1.0)  # no smoothing: the threshold
    assert areas[0.5][0] and areas[0.5][1] == 1.0
    assert not areas[3.0][0]  # the paper's nu removes the isolated speck
    assert areas[6.0][1] == 0.0  # a large nu also removes the thin arm ...
    assert areas[6.0][2] > 0.95  # ... but keeps the body


def test_graph_cut_of_an_empty_frame_is_empty():
    delta = np.full((30, 40), 0.5, np.float32)
    assert not graph_cut(delta, _uniform_weights(None), delta_fg=1.2, nu=3.0, diagonal_c=0.3204).any()


# ------------------------------------------------------------------ the plugins


@pytest.mark.parametrize("cls", [HoweGraphCut, DeltaThreshold, MOG2Segmenter, KNNSegmenter])
def test_segmenters_find_a_moving_square(cls):
    # MOG2/KNN take anything seen in > 10 % of their history for background, so the square
    # enters after the model frames here (the robust model tolerates it during them)
    frames, truth = _moving_square_frames(30)
    bg, _ = _moving_square_frames(12, empty_after=0, seed=0)
    frames = [Frame(index=i, image=f.image) for i, f in enumerate(bg + frames)]
    truth = [np.zeros_like(truth[0])] * 12 + truth
    kw = {"learning_rate": 0.01} if cls in (MOG2Segmenter, KNNSegmenter) else {}  # history 12 adapts fast
    masks = list(cls(n_model_frames=12, **kw).segment(iter(frames)))  # any iterable
    assert [m.index for m in masks] == list(range(42))
    ious = []
    for m, t in zip(masks[14:], truth[14:]):
        ious.append((m.mask & t).sum() / max(1, (m.mask | t).sum()))
    assert np.mean(ious) > 0.8, (cls.name, np.mean(ious))


def test_howe_graphcut_accuracy_on_the_square():
    frames, truth = _moving_square_frames(30, noise=3.0)
    masks = [m.mask for m in HoweGraphCut().segment(frames)]
    errs = [mask_errors(m, t) for m, t in zip(masks, truth)]
    assert np.mean([e.mislabelled for e in errs]) < 0.005
    assert np.mean([e.boundary_distance for e in errs]) < 1.0


def test_empty_frames_give_empty_masks():
    frames, truth = _moving_square_frames(24, empty_after=12)
    masks = list(HoweGraphCut().segment(frames))
    assert all(m.empty for m in masks[14:])
    assert not any(m.empty for m in masks[:12])
    assert all(m.bbox() is None for m in masks[14:])
    # without the graph cut, noise leaves a few pixels but nothing breaks
    masks = list(DeltaThreshold().segment(frames))
    assert max(m.area for m in masks[14:]) < 0.01 * masks[0].mask.size


def test_segment_refuses_size_changes_and_non_frames():
    frames, _ = _moving_square_frames(14)
    bad = frames[:12] + [Frame(index=12, image=np.zeros((20, 20, 3), np.uint8))]
    with pytest.raises(InputError, match="frame 12 is 20x20, earlier frames are 56x40"):
        list(HoweGraphCut(n_model_frames=10).segment(bad))
    with pytest.raises(InputError, match="expected Frame"):
        list(MOG2Segmenter().segment([f.image for f in frames]))


def test_streaming_after_the_model_frames():
    frames, _ = _moving_square_frames(25)
    seen = []

    def source():
        for f in frames:
            seen.append(f.index)
            yield f

    it = HoweGraphCut(n_model_frames=10).segment(source())
    first = next(it)
    assert first.index == 0 and len(seen) == 10  # buffered exactly the model frames
    rest = list(it)
    assert len(rest) == 24 and len(seen) == 25


def test_cleanup_radius_removes_specks():
    frames, truth = _moving_square_frames(20)
    img = frames[15].image.copy()
    img[2, 2] = (255, 255, 255)
    frames[15] = Frame(index=15, image=img)
    raw = list(DeltaThreshold().segment(frames))[15].mask
    clean = list(DeltaThreshold(cleanup_radius=1).segment(frames))[15].mask
    assert raw[2, 2] and not clean[2, 2]


def test_params_validate_and_hook_registers_the_four_plugins():
    classes = register_stage_classes()
    assert sorted(c.name for c in classes) == ["howe_graphcut", "knn", "mog2", "threshold"]
    assert all(issubclass(c, Segmenter) and c.kind == "segmenter" for c in classes)
    p = HoweGraphCut().params
    assert (p.n_model_frames, p.trim_fraction, p.z_h, p.z_v) == (300, 0.2, 0.1, 0.1)
    assert (p.w_h, p.w_s, p.w_v, p.delta_fg, p.nu, p.diagonal_c) == (0.4, 0.2, 0.4, 1.2, 3.0, 0.3204)
    with pytest.raises(ConfigError, match="eq4_sigma"):
        HoweGraphCut(eq4_sigma="x")
    with pytest.raises(ConfigError, match="delta_fg"):
        HoweGraphCut(delta_fg=-1)
    with pytest.raises(ConfigError, match="unknown key 'nu'"):
        DeltaThreshold(nu=3)


def test_mask_errors_measures():
    t = np.zeros((20, 20), bool)
    t[5:15, 5:15] = True
    e = mask_errors(t, t)
    assert (e.mislabelled, e.length_ratio, e.boundary_distance) == (0.0, 1.0, 0.0)
    shifted = np.roll(t, 2, axis=1)
    e = mask_errors(shifted, t)
    assert e.mislabelled == pytest.approx(40 / 400)
    assert 0.5 < e.boundary_distance < 2.0
    assert np.isnan(mask_errors(np.zeros_like(t), t).boundary_distance)
    assert mask_errors(np.zeros_like(t), np.zeros_like(t)).boundary_distance == 0.0


def test_grayscale_video_segments_on_value_alone():
    frames, truth = _moving_square_frames(24)
    gray = []
    for f, t in zip(frames, truth):
        g = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        g[t] = 235  # brighter than the background: eq 4 has no dead zone that way
        gray.append(Frame(index=f.index, image=cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)))
    masks = [m.mask for m in HoweGraphCut().segment(gray)]
    ious = [(m & t).sum() / max(1, (m | t).sum()) for m, t in zip(masks[8:], truth[8:])]
    assert np.mean(ious) > 0.8
    # a darker object within z_V of the background is taken for a shadow (eq 4)
    g_bg = cv2.cvtColor(_textured_background(40, 56, 0), cv2.COLOR_BGR2GRAY).astype(int)
    dark = []
    for f, t in zip(frames, truth):
        g = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        g[t] = np.clip(g_bg[t] - 15, 0, 255)  # 6 % darker than the background there
        dark.append(Frame(index=f.index, image=cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)))
    assert all(m.empty for m in list(HoweGraphCut().segment(dark))[8:])


# ------------------------------------------------------------------ cast-shadow test (not in the paper)


def _shadow_scene(n=24, h=56, w=80, *, seed=0, textured=True):
    """Static background (textured or flat grey-green), a red square with a cast shadow
    (background x 0.6) to its right and a grey patch (a garment: darker than the
    background, same chroma, flat) to its left; frames, square mask, shadow and garment masks."""
    rng = np.random.default_rng(seed)
    if textured:
        bg = np.clip(rng.normal(1.0, 0.12, (h, w, 1)), 0.6, 1.4) * np.array([90.0, 150.0, 110.0])
        bg = cv2.GaussianBlur(bg.astype(np.float32), (3, 3), 0)
    else:
        bg = np.full((h, w, 3), (90.0, 150.0, 110.0), np.float32)
    person = np.zeros((h, w), bool)
    person[10:44, 26:36] = True
    shadow = np.zeros((h, w), bool)
    shadow[28:48, 36:64] = True
    garment = np.zeros((h, w), bool)
    garment[10:44, 10:26] = True
    frames = []
    for i in range(n):
        img = bg + rng.normal(0, 1.5, bg.shape)
        if i >= 12:  # the first 12 frames are the empty scene (the model frames)
            img[shadow] *= 0.6
            img[garment] = np.array([90.0, 150.0, 110.0]) * 0.7 + rng.normal(0, 1.5, (garment.sum(), 3))
            img[person] = (30, 30, 220)
        frames.append(Frame(index=i, image=np.clip(img, 0, 255).astype(np.uint8)))
    return frames, person, shadow, garment


def test_shadow_mask_finds_the_shadow_not_the_garment():
    from recogpose_plugins.segmentation._shadow import shadow_mask

    frames, person, shadow, garment = _shadow_scene()
    codes = np.stack([hsv_codes(f.image) for f in frames[:12]])
    model = fit_background_model(codes)
    kw = dict(value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1)
    sm = shadow_mask(hsv_codes(frames[20].image), model, **kw)
    inner = cv2.erode(shadow.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)  # full windows
    assert sm[inner].mean() > 0.8  # the background's texture shows through the shadow
    assert sm[garment].mean() < 0.1  # same chroma, darker, but flat: not a shadow
    assert sm[person].mean() == 0.0  # red on green: other chroma
    colour_only = shadow_mask(hsv_codes(frames[20].image), model, **kw, min_correlation=-1.0, min_texture=0.0)
    assert colour_only[garment].mean() > 0.8  # what the texture test prevents
    flat = _shadow_scene(textured=False)
    model_flat = fit_background_model(np.stack([hsv_codes(f.image) for f in flat[0][:12]]))
    assert not shadow_mask(hsv_codes(flat[0][20].image), model_flat, **kw).any()  # no texture: never shadow
    with pytest.raises(ValueError, match="value_ratio"):
        shadow_mask(hsv_codes(frames[20].image), model, value_ratio=(0.9, 0.5), max_hue=0.03, max_saturation=0.1)


def test_howe_graphcut_with_the_shadow_test_drops_the_shadow_keeps_the_person():
    frames, person, shadow, garment = _shadow_scene()
    paper = [m.mask for m in HoweGraphCut(n_model_frames=12).segment(iter(frames))][12:]
    ours = [m.mask for m in HoweGraphCut(n_model_frames=12, shadow_value_ratio=(0.4, 0.95)).segment(iter(frames))][12:]
    assert np.mean([m[shadow].mean() for m in paper]) > 0.8  # the paper's cut takes the shadow for foreground
    assert np.mean([m[shadow].mean() for m in ours]) < 0.1
    for m in ours:
        assert m[person].mean() > 0.95 and m[garment].mean() > 0.9
    with pytest.raises(ConfigError, match="shadow_value_ratio"):
        HoweGraphCut(shadow_value_ratio=(0.95, 0.4))
    with pytest.raises(ConfigError, match="odd"):
        HoweGraphCut(shadow_window=6)


# ------------------------------------------------------------------ model refinement (no background video)


def test_trimmed_stats_masked_matches_trimmed_stats_and_brute_force():
    from recogpose_plugins.segmentation._background import trimmed_stats_masked

    rng = np.random.default_rng(4)
    v = rng.integers(0, 256, (40, 5, 6)).astype(np.uint8)
    none = np.zeros(v.shape, bool)
    for a, b in zip(trimmed_stats(v), trimmed_stats_masked(v, none, block=7)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-3)
    ex = rng.random(v.shape) < 0.5
    ex[:, 0, 0] = True  # no sample left: falls back to all samples
    ex[:35, 0, 1] = True  # 5 left (< min_samples 10): all samples too
    mean, var = trimmed_stats_masked(v, ex, trim_fraction=0.2, min_samples=10, block=4)
    for i in range(5):
        for j in range(6):
            keep = ~ex[:, i, j]
            vals = np.sort(v[keep, i, j] if keep.sum() >= 10 else v[:, i, j]).astype(float)
            m = max(1, int(round(0.2 * vals.size)))
            k0 = (vals.size - m) // 2
            assert mean[i, j] == pytest.approx(vals[k0:k0 + m].mean(), rel=1e-5)
            assert var[i, j] == pytest.approx(vals[k0:k0 + m].var(), rel=1e-4, abs=1e-3)


def test_trimmed_stats_masked_is_exact_with_ties_and_code_255():
    """Excluded samples sort as 255: valid 255s, ties and every-sample-excluded pixels give
    exactly the brute-force sums (float64 of integer sums, then float32)."""
    from recogpose_plugins.segmentation._background import trimmed_stats_masked

    rng = np.random.default_rng(9)
    v = rng.choice(np.array([0, 1, 128, 254, 255], np.uint8), (33, 4, 5))
    ex = rng.random(v.shape) < 0.4
    ex[:, 1, 1] = True
    v[:, 2, 2] = 255
    mean, var = trimmed_stats_masked(v, ex, trim_fraction=0.3, min_samples=10, block=3)
    for i in range(4):
        for j in range(5):
            keep = ~ex[:, i, j]
            vals = np.sort(v[keep, i, j] if keep.sum() >= 10 else v[:, i, j]).astype(np.int64)
            m = max(1, int(round(0.3 * vals.size)))
            k0 = (vals.size - m) // 2
            mid = vals[k0:k0 + m]
            mu = mid.sum() / m
            assert mean[i, j] == np.float32(mu)
            assert var[i, j] == np.float32(max((mid * mid).sum() / m - mu * mu, 0.0))


def test_refining_the_model_recovers_more_of_a_person_who_lingers():
    """A square whose pixels it covers in about 60 % of the model frames is mostly absorbed by
    the robust model (the paper's 40 % assumption); refits that leave out what the previous
    round found (dilated) recover much of it."""
    h, w, n = 40, 96, 40
    rng = np.random.default_rng(2)
    bg = _textured_background(h, w, 3)
    frames, truth = [], []
    for i in range(n):
        img = bg.astype(np.float32) + rng.normal(0, 2.0, bg.shape)
        m = np.zeros((h, w), bool)
        x0 = 10 + int(round(i * 0.7))  # slow: 0.7 px per frame, 16 px wide
        m[12:28, x0:x0 + 16] = True
        img[m] = (30, 30, 220)
        frames.append(Frame(index=i, image=np.clip(img, 0, 255).astype(np.uint8)))
        truth.append(m)

    def recall(seg):
        masks = [mm.mask for mm in seg.segment(iter(frames))]
        return np.mean([(mm & t).sum() / t.sum() for mm, t in zip(masks, truth)])

    paper = recall(HoweGraphCut(n_model_frames=n))
    refined = recall(HoweGraphCut(n_model_frames=n, refine_rounds=2, refine_margin=2))
    assert paper < 0.35 and refined > paper + 0.2, (paper, refined)
    # with a background video there is nothing to refine: the same masks
    empty = [Frame(index=i, image=np.clip(bg + rng.normal(0, 2.0, bg.shape), 0, 255).astype(np.uint8)) for i in range(12)]
    a = [mm.mask for mm in HoweGraphCut(n_model_frames=12).segment(iter(frames), background=iter(empty))]
    b = [mm.mask for mm in HoweGraphCut(n_model_frames=12, refine_rounds=2).segment(iter(frames), background=iter(empty))]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_shadow_that_loses_saturation_needs_the_drop_bound_and_the_garment_stays():
    """An outdoor shadow (darker and paler: saturation 0.4 -> about 0.24) fails the symmetric
    saturation bound (0.1) and passes with shadow_max_saturation_drop = 0.3; the flat garment
    stays foreground (the texture test), the red square too."""
    from recogpose_plugins.segmentation._shadow import shadow_mask

    frames, person, shadow, garment = _shadow_scene()
    pale = []
    for f in frames:
        img = f.image.astype(np.float32)
        if f.index >= 12:
            grey = img[shadow].mean(axis=1, keepdims=True)
            img[shadow] = 0.6 * img[shadow] + 0.4 * grey
        pale.append(Frame(index=f.index, image=np.clip(img, 0, 255).astype(np.uint8)))
    codes = np.stack([hsv_codes(f.image) for f in pale[:12]])
    model = fit_background_model(codes)
    kw = dict(value_ratio=(0.4, 0.95), max_hue=0.03, max_saturation=0.1)
    inner = cv2.erode(shadow.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    frame = hsv_codes(pale[20].image)
    assert shadow_mask(frame, model, **kw)[inner].mean() < 0.2
    drop = shadow_mask(frame, model, **kw, max_saturation_drop=0.3)
    assert drop[inner].mean() > 0.8 and drop[garment].mean() < 0.1 and drop[person].mean() == 0.0
    sym, ours = ([m.mask for m in HoweGraphCut(n_model_frames=12, shadow_value_ratio=(0.4, 0.95), **extra)
                  .segment(iter(pale))][12:] for extra in ({}, {"shadow_max_saturation_drop": 0.3}))
    # the cut keeps a rim along the shadow's edges, where the texture window straddles them
    assert np.mean([m[shadow].mean() for m in sym]) > 0.8 and np.mean([m[shadow].mean() for m in ours]) < 0.45
    assert all(m[person].mean() > 0.95 and m[garment].mean() > 0.9 for m in ours)
