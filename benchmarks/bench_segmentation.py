"""Benchmark of the segmentation plugins (section 2.1): accuracy against exact masks, speed,
parameter sensitivity (section 3.4) and stability on real video.

Accuracy: rendered evaluation clips of ``recogpose_core.synth`` (a clothed 3D actor driven
by real CMU motion, perspective camera, rendered with pyrender over the real background
plate ``recogpose_core/data/background/vtest_median.png`` with a soft ground shadow,
illumination flicker, lens blur, Gaussian sensor noise sigma 3 and lossy mp4v compression;
656x490), whose ground truth holds the exact foreground mask of every frame. Every
segmenter fits its background model on the same first frames of each clip (all of them:
the clips are shorter than 300 frames) and segments every frame. Measures per frame, the
three of the paper (section 2.1): mislabelled pixels (% of the image), boundary length
ratio to the truth (all contours), symmetric mean boundary distance (px); averaged over
frames and clips.

Speed: wall-clock and process CPU time per frame (model fitting excluded and reported
apart) at 656x490 (the clips) and 768x576 (real vtest.avi), on this 2-core machine; other
engineers' jobs run at the same time, so the load average is printed with the figures.

Real video: ``../shared/data/video/vtest.avi`` (no ground truth): masks of every
segmenter, a contact sheet and the per-frame foreground fraction; stability as the
1-frame blip rate: pixels whose label differs from both the previous and the next frame
while those two agree (on-off-on or off-on-off), in % of the image per frame. At 10 fps a
walking person's edges move monotonically, so blips are noise, not motion.

Run from the repository root::

    /work/venv/bin/python benchmarks/bench_segmentation.py [--clips 5] [--vtest-frames 400]

Writes ``docs/bench/segmentation.md``, ``docs/img/segmentation_vtest.png``,
``docs/img/segmentation_vtest_fraction.png``, ``docs/img/segmentation_synth.png`` and
``docs/img/segmentation_sweep.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from recogpose_core import read_video  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.pipeline import draw_mask  # noqa: E402
from recogpose_plugins.segmentation import (  # noqa: E402
    DeltaThreshold,
    HoweGraphCut,
    KNNSegmenter,
    MOG2Segmenter,
    mask_errors,
)

ROOT = Path(__file__).resolve().parents[1]
VTEST = ROOT.parent / "shared" / "data" / "video" / "vtest.avi"

VARIANTS = [
    ("howe_graphcut (eq 4 / sigma_V, shipped)", HoweGraphCut, {}),
    ("howe_graphcut (eq 4 / sigma_S, as printed)", HoweGraphCut, {"eq4_sigma": "s"}),
    ("threshold (no graph cut)", DeltaThreshold, {}),
    ("mog2", MOG2Segmenter, {}),
    ("knn", KNNSegmenter, {}),
]

CLIP_SPECS = [  # (bundled mocap clip, SynthSpec overrides): subjects crossing the view
    ("walk_01", dict(seed=1, heading_deg=80.0)),
    ("walk_03", dict(seed=2, heading_deg=90.0, distance_m=5.5, turn_radius_m=None)),
    ("run_02", dict(seed=3, heading_deg=-90.0, distance_m=5.5, turn_radius_m=None)),
    ("walk_05", dict(seed=4, heading_deg=100.0, distance_m=5.0)),  # turns: covers ~50 %
    ("walk_02", dict(seed=5, heading_deg=-90.0, distance_m=5.0, turn_radius_m=None)),
]
VIOLATING_SPEC = ("walk_03", dict(seed=2, heading_deg=-60.0))
"""A clip whose subject walks towards the camera and covers some pixels in ~70 % of the
frames: it breaks the model's documented assumption (< 40 %), reported separately."""


@dataclass
class Scores:
    mis: list = field(default_factory=list)
    ratio: list = field(default_factory=list)
    dist: list = field(default_factory=list)
    wall: list = field(default_factory=list)
    cpu: list = field(default_factory=list)
    fit_s: list = field(default_factory=list)
    missing: int = 0


def load_clips(specs, cache: Path, fps: float):
    from recogpose_core.library import bundled_clip_path
    from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_clip
    from recogpose_plugins.motion import BvhSource

    clips = []
    for name, kw in specs:
        tag = "_".join(f"{k[:3]}{v}" for k, v in sorted(kw.items()) if k != "seed")
        d = cache / f"{name}_s{kw['seed']}_{fps:g}fps_{tag}"
        if not (d / "gt.json").exists():
            motion = BvhSource().read(bundled_clip_path(name))
            synthesize_clip(motion, d, spec=SynthSpec(fps=fps, duration_s=None, **kw), progress=True)
        gt = load_ground_truth(d)
        frames = [f.image for f in read_video(gt.video_path)]
        masks = gt.masks()
        k = min(len(frames), len(masks))
        clips.append((d.name, frames[:k], masks[:k]))
        print(f"{d.name}: {k} frames, the subject covers some pixel in {100 * masks[:k].mean(0).max():.0f} % of them")
    return clips


def run_variant(cls, kw, frames, *, n_model=300):
    """Fit on the first frames, then mask every frame; per-frame wall and CPU time."""
    seg = cls(**kw)
    t0 = time.perf_counter()
    fitted = seg.fit(frames[:n_model])
    fit_s = time.perf_counter() - t0
    masks, wall, cpu = [], [], []
    for im in frames:
        w0, c0 = time.perf_counter(), time.process_time()
        masks.append(seg.mask_image(fitted, im))
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return masks, np.array(wall) * 1000, np.array(cpu) * 1000, fit_s


def accuracy(clips):
    results = {}
    for label, cls, kw in VARIANTS:
        sc = Scores()
        for name, frames, truth in tqdm(clips, desc=label[:28], unit="clip"):
            masks, wall, cpu, fit_s = run_variant(cls, kw, frames)
            sc.wall += list(wall)
            sc.cpu += list(cpu)
            sc.fit_s.append(fit_s)
            for m, t in zip(masks, truth):
                if not t.any():
                    continue
                e = mask_errors(m, t)
                sc.mis.append(e.mislabelled)
                sc.ratio.append(e.length_ratio)
                if np.isnan(e.boundary_distance):
                    sc.missing += 1
                else:
                    sc.dist.append(e.boundary_distance)
        results[label] = sc
    return results


def roi_equality(clips, *, step=10, margin=8):
    """Frames (every ``step``-th) where the ROI cut equals the full-frame cut; differing pixels."""
    seg = HoweGraphCut(roi_margin=margin)
    same = total = 0
    differing_px = 0
    for _, frames, _ in clips:
        fitted = seg.fit(frames[:300])
        for im in frames[::step]:
            delta, codes = seg.deviation(fitted, im)
            a = seg.cut(fitted, delta, codes)
            b = seg.cut(fitted, delta, codes, roi_margin=None)
            same += int(np.array_equal(a, b))
            differing_px += int((a != b).sum())
            total += 1
    return same, total, differing_px


def sweep(clip, out_png):
    """Section 3.4: mislabelled pixels against Delta_FG and nu (model fitted once)."""
    name, frames, truth = clip
    idx = list(range(0, len(frames), max(1, len(frames) // 12)))
    base = HoweGraphCut()
    fitted = base.fit(frames[:300])
    devs = [base.deviation(fitted, frames[i]) for i in idx]
    fgs = [0.3, 0.5, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0]
    nus = [0.0, 0.5, 1.0, 2.0, 3.0, 4.5, 6.0, 9.0, 12.0]

    def score(seg):
        mis, area = [], []
        for (delta, codes), i in zip(devs, idx):
            m = seg.cut(fitted, delta, codes)
            mis.append(np.mean(m != truth[i]))
            area.append(m.mean())
        return 100 * np.mean(mis), 100 * np.mean(area)

    r_fg = [score(HoweGraphCut(delta_fg=d)) for d in tqdm(fgs, desc="sweep delta_fg")]
    r_nu = [score(HoweGraphCut(nu=v)) for v in tqdm(nus, desc="sweep nu")]
    gt_area = 100 * np.mean([truth[i].mean() for i in idx])
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].semilogx(fgs, [r[1] for r in r_fg], "o-", label="foreground area")
    ax[0].semilogx(fgs, [r[0] for r in r_fg], "s-", label="mislabelled")
    ax[0].axhline(gt_area, color="grey", ls=":", label="true area")
    ax[0].axvline(1.2, color="k", lw=0.8)
    ax[0].set_xlabel("Delta_FG (nu = 3)")
    ax[0].set_ylabel("% of image")
    ax[0].set_yscale("log")
    ax[0].legend(fontsize=8)
    ax[1].plot(nus, [r[1] for r in r_nu], "o-", label="foreground area")
    ax[1].plot(nus, [r[0] for r in r_nu], "s-", label="mislabelled")
    ax[1].axhline(gt_area, color="grey", ls=":")
    ax[1].axvline(3.0, color="k", lw=0.8)
    ax[1].set_xlabel("nu (Delta_FG = 1.2)")
    ax[1].set_yscale("log")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"howe_graphcut parameter sensitivity on {name} ({len(idx)} frames)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return fgs, r_fg, nus, r_nu, gt_area


def synth_figure(clip, out_png):
    name, frames, truth = clip
    seg = HoweGraphCut()
    fitted = seg.fit(frames[:300])
    picks = np.linspace(len(frames) * 0.15, len(frames) - 1, 4).astype(int)
    tiles = []
    for i in picks:
        m = seg.mask_image(fitted, frames[i])
        img = frames[i].copy()
        fp, fn = m & ~truth[i], ~m & truth[i]
        img[m & truth[i]] = (0.5 * img[m & truth[i]] + (0, 110, 0)).astype(np.uint8)
        img[fp] = (255, 0, 255)
        img[fn] = (0, 255, 255)
        ys, xs = np.nonzero(truth[i] | m)
        bh = max(ys.max() - ys.min() + 40, int((xs.max() - xs.min() + 20) * 300 / 220))
        bw = int(bh * 220 / 300)  # keep the tile's aspect ratio
        cy, cx = (ys.min() + ys.max()) // 2, (xs.min() + xs.max()) // 2
        pad = cv2.copyMakeBorder(img, bh, bh, bw, bw, cv2.BORDER_CONSTANT, value=(0, 0, 0))
        crop = pad[cy + bh - bh // 2 : cy + bh + bh // 2, cx + bw - bw // 2 : cx + bw + bw // 2]
        tile = cv2.resize(crop, (220, 300), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, f"frame {i}", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        tiles.append(tile)
    sheet = np.hstack(tiles)
    cv2.putText(sheet, "green: correct fg  magenta: false fg  yellow: missed", (5, 295),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    cv2.imwrite(str(out_png), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def blip_rate(masks):
    """% of image per frame whose label differs from both neighbours while those agree."""
    m = np.stack(masks)
    prev, cur, nxt = m[:-2], m[1:-1], m[2:]
    blips = (prev == nxt) & (cur != prev)
    return 100 * blips.mean(axis=(1, 2))


def vtest(n_frames, out_sheet, out_plot):
    frames = [f.image for f in read_video(VTEST, max_frames=n_frames)]
    n_model = min(300, len(frames))
    out = {}
    for label, cls, kw in VARIANTS:
        if "sigma_S" in label:
            continue
        masks, wall, cpu, fit_s = run_variant(cls, kw, frames, n_model=n_model)
        frac = np.array([m.mean() for m in masks]) * 100
        blips = blip_rate(masks)
        small = np.mean([
            np.sum(cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)[2][1:, 4] < 20)
            for m in masks
        ])
        out[label] = dict(masks=masks, frac=frac, blips=blips, small=small, wall=wall, cpu=cpu, fit_s=fit_s)
        print(f"  vtest {label}: fg {frac.mean():.2f} %, blips {blips.mean():.3f} %/frame, "
              f"{small:.1f} specks (<20 px)/frame, {np.median(wall):.1f} ms/frame wall")
    # contact sheet: 8 frames, overlay of howe_graphcut masks
    howe = out[VARIANTS[0][0]]["masks"]
    picks = np.linspace(n_model, len(frames) - 1, 8).astype(int) if len(frames) > n_model + 8 else np.linspace(0, len(frames) - 1, 8).astype(int)
    tiles = []
    for i in picks:
        t = draw_mask(frames[i], howe[i], colour=(0, 0, 255), alpha=0.5)
        t = cv2.resize(t, (288, 216), interpolation=cv2.INTER_AREA)
        cv2.putText(t, f"frame {i}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        mk = cv2.resize(howe[i].astype(np.uint8) * 255, (288, 216), interpolation=cv2.INTER_AREA)
        tiles.append(np.vstack([t, cv2.cvtColor(mk, cv2.COLOR_GRAY2BGR)]))
    rows = [np.hstack(tiles[:4]), np.hstack(tiles[4:])]
    cv2.imwrite(str(out_sheet), np.vstack(rows), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    fig, ax = plt.subplots(figsize=(10, 3.4))
    for label, r in out.items():
        ax.plot(r["frac"], lw=0.9, label=f"{label.split(' (')[0]} (blips {r['blips'].mean():.3f} %)")
    ax.axvline(n_model - 0.5, color="k", lw=0.8, ls=":")
    ax.text(n_model, ax.get_ylim()[1] * 0.95, " end of model frames", fontsize=8, va="top")
    ax.set_xlabel("frame")
    ax.set_ylabel("foreground (% of image)")
    ax.set_title("vtest.avi (768x576, real): foreground fraction per frame")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_plot, dpi=110)
    plt.close(fig)
    return out, len(frames), n_model


@dataclass(frozen=True)
class VariantFit:
    """One segmenter variant fitted on a clip and run on its frames (:func:`fit_variant`)."""

    n_model: int  # model frames of the fit
    fit_ms: float  # CPU ms per model frame of fit_video (fit + refits)
    masks: list  # the masks of every frame
    mislabelled_pct: float  # mean over the frames, % of the image
    boundary_px: float  # mean boundary distance
    differing_pct: float  # % of the pixels that differ from the reference masks (0 without one)


def fit_variant(update: dict, imgs, gt, catalog, *, ref=None, cap_model_frames: bool = True) -> VariantFit:
    """The ``recogpose`` segmenter with ``update`` on its params: ``fit_video`` on the clip's
    frames (its first ``n_model_frames`` with ``cap_model_frames``, else all of them), timed
    (process CPU), then the mask of every frame against the true masks ``gt`` (F, H, W) bool
    and against ``ref`` (masks of another variant)."""
    from recogpose_plugins.segmentation import mask_errors
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import load_preset, resolve_config

    cfg = load_preset("recogpose")
    cfg = resolve_config(cfg.model_copy(update={"segmenter": cfg.segmenter.model_copy(update=update)}), catalog)
    seg = build_pipeline(cfg, catalog).segmenter
    model_imgs = imgs[: seg.params.n_model_frames] if cap_model_frames else imgs
    c0 = time.process_time()
    fitted = seg.fit_video(model_imgs)
    fit_ms = 1000 * (time.process_time() - c0) / len(model_imgs)
    masks = [seg.mask_image(fitted, im) for im in imgs]
    errs = [mask_errors(m, g) for m, g in zip(masks, gt)]
    diff = 0.0 if ref is None else 100 * np.mean([(a != b).mean() for a, b in zip(masks, ref)])
    return VariantFit(n_model=len(model_imgs), fit_ms=fit_ms, masks=masks,
                      mislabelled_pct=100 * np.mean([e.mislabelled for e in errs]),
                      boundary_px=np.nanmean([e.boundary_distance for e in errs]), differing_pct=diff)


def refit_table(suite: Path, clips, variants: list[str]) -> str:
    """Accuracy and cost of the refit params of the ``recogpose`` segmenter on suite clips
    without their background video (markdown table).

    For each clip and each variant (``"key=value,key=value"`` of segmenter params; ``""`` =
    the preset as it is): the model fitted on the clip itself (``fit_video``: fit and
    refits, ``fit_workers = 1`` so that the CPU is this process's), the masks of every frame
    against the true masks (mislabelled % of the image, mean boundary distance px), and the
    pixels that differ from the first variant's masks.
    """
    import ast

    from recogpose_core.synth import load_ground_truth
    from recogpose_registry._catalog import load_catalog

    catalog = load_catalog()
    out = ["| clip | variant | model frames | fit + refits, CPU ms per model frame | mislabelled % | "
           "boundary distance px | pixels differing from the first variant | load |",
           "|---|---|---|---|---|---|---|---|"]
    for clip in clips:
        d = suite / clip
        imgs = [f.image for f in read_video(d / "video.mp4")]
        gt = load_ground_truth(d).masks()
        ref = None
        for var in variants:
            upd = {"fit_workers": 1}
            for kv in filter(None, var.split(",")):
                k, v = kv.split("=", 1)
                upd[k.strip()] = ast.literal_eval(v.strip())
            r = fit_variant(upd, imgs, gt, catalog, ref=ref)
            ref = r.masks if ref is None else ref
            out.append(f"| {clip} | {var or 'preset'} | {r.n_model} | {r.fit_ms:.0f} | {r.mislabelled_pct:.3f} | "
                       f"{r.boundary_px:.3f} | {r.differing_pct:.3f} % | {os.getloadavg()[0]:.1f} |")
            print(out[-1], flush=True)
    return "\n".join(out)


def refit_track_table(suite: Path, clips, variants: list[str], cache: Path) -> str:
    """Tracking errors of the ``recogpose`` preset with each variant of the segmenter's
    params (as :func:`refit_table`) on suite clips without their background video (so the
    refits run): mean 3D error (cm) and 2D error (px) of the track against the clip's ground
    truth, the benchmark library of ``bench_speed.py`` (markdown table)."""
    import ast

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_speed import library_config

    from recogpose_core.evaluation import evaluate
    from recogpose_core.io import video_info
    from recogpose_core.pipeline import track_frames
    from recogpose_core.synth import load_ground_truth
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import resolve_config
    from recogpose_registry._library_cache import cached_library

    base, catalog = library_config("recogpose", cache)
    lib, _ = cached_library(base, cache, progress=False, catalog=catalog)
    out = ["| clip | variant | 3D error cm (mean) | 2D error px (mean) | frames tracked | CPU s (tracking process) | load |",
           "|---|---|---|---|---|---|---|"]
    for clip in clips:
        d = suite / clip
        gt = load_ground_truth(d)
        for var in variants:
            upd = {}
            for kv in filter(None, var.split(",")):
                k, v = kv.split("=", 1)
                upd[k.strip()] = ast.literal_eval(v.strip())
            cfg = base.model_copy(update={"segmenter": base.segmenter.model_copy(update=upd)})
            cfg._source = base.source
            cfg = resolve_config(cfg, catalog)
            c0 = time.process_time()
            res = track_frames(read_video(d / "video.mp4"), build_pipeline(cfg, catalog), lib,
                               fps=video_info(d / "video.mp4").fps or 30.0)
            cpu = time.process_time() - c0
            sm = evaluate(res.track, gt).summary()
            out.append(f"| {clip} | {var or 'preset'} | {sm['error_3d_cm_mean']:.2f} | {sm['error_2d_px_mean']:.2f} | "
                       f"{100 * sm['coverage']:.0f} % | {cpu:.0f} | {os.getloadavg()[0]:.1f} |")
            print(out[-1], flush=True)
    return "\n".join(out)


def _timed_maxflow(parts, clock, *, key=None):
    """A stand-in for the ``maxflow`` module whose ``Graph[float]`` times its ``maxflow`` and
    ``add_edges`` into ``parts[key[name]]`` (default: the method's name)."""
    import maxflow

    class Timed:
        def __init__(self, n, m):
            self.g = maxflow.Graph[float](n, m)

        def __getattr__(self, name):
            f = getattr(self.g, name)
            if name not in ("maxflow", "add_edges"):
                return f

            def timed(*a, **kw):
                t = clock()
                r = f(*a, **kw)
                parts[name if key is None else key[name]] += clock() - t
                return r
            return timed

    return type("M", (), {"Graph": {float: Timed}})


def cut_profile(video: Path, n_frames: int, against: Path | None = None, repeats: int = 3) -> str:
    """CPU ms per frame of the ``recogpose`` segmenter's graph cut on one clip, by part (one
    line of text), optionally against another copy of ``_graphcut.py`` (A/B).

    Fits the segmenter (``fit_video``) on the first ``n_frames`` frames, computes their Delta
    once, then times (``process_time``) :func:`graph_cut` on every frame, ``repeats`` times,
    with PyMaxflow's ``maxflow`` and ``add_edges`` and the region cuts timed apart. With
    ``against`` (a ``_graphcut.py`` file, e.g. of ``git archive`` of another commit), that
    module's ``graph_cut`` runs on the same frame right before this one's, alternately, and
    the pixels where their masks differ are counted. A 30 MB block is allocated and freed
    first: in the pipeline the fit's large arrays raise glibc's dynamic mmap threshold so
    that the cut's buffers come from the heap; without it a benchmark measures about 8 ms
    per frame of page faults (kernel time) that the pipeline does not pay.
    """
    import collections
    import importlib.util

    import maxflow

    from recogpose_plugins.segmentation import _graphcut as gc
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    big = np.ones(30 << 20, np.uint8)
    del big
    catalog = load_catalog()
    seg = build_pipeline(resolve_config(load_preset("recogpose"), catalog), catalog).segmenter
    p = seg.params
    imgs = [f.image for f in read_video(video, max_frames=n_frames)]
    fitted = seg.fit_video(imgs)
    codes = [seg.codes(im, grey=fitted.grey) for im in imgs]
    deltas = [seg._deviation_codes(fitted, c) for c in codes]
    mu_v = fitted.model.mean[2]
    other = None
    if against is not None:
        spec = importlib.util.spec_from_file_location("_graphcut_against", against)
        other = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(other)

    def run(mod, k):
        c = codes[k]

        def weights(y0, y1, x0, x1):
            value = c[y0:y1, x0:x1, 2].astype(np.float32) * np.float32(1 / 255)
            return gc.neighbour_weights(value, mu_v[y0:y1, x0:x1], tau=p.tau, edge_c=p.edge_c)

        return mod.graph_cut(deltas[k], weights, delta_fg=p.delta_fg, nu=p.nu, diagonal_c=p.diagonal_c,
                             min_c=min(1.0, p.edge_c), roi_margin=p.roi_margin, seed_window=p.seed_window)

    parts = collections.Counter()
    clock = time.process_time

    cut_region = gc._cut_region

    def timed_region(*a, **kw):
        t = clock()
        r = cut_region(*a, **kw)
        parts["region cuts"] += clock() - t
        return r

    mine = other_s = 0.0
    differing = 0
    for r in range(repeats):
        for k in range(len(codes)):
            if other is not None:
                t = clock()
                ref = run(other, k)
                other_s += clock() - t
            gc.maxflow, gc._cut_region = _timed_maxflow(parts, clock), timed_region
            try:
                t = clock()
                got = run(gc, k)
                mine += clock() - t
            finally:
                gc.maxflow, gc._cut_region = maxflow, cut_region
            if other is not None and r == 0:
                differing += int(np.count_nonzero(got != ref))
    n = repeats * len(codes)
    ms = {"graph cut": mine, **{k: parts[k] for k in ("region cuts", "maxflow", "add_edges")}}
    line = (f"{video.parent.name} {imgs[0].shape[1]}x{imgs[0].shape[0]}, `recogpose`, {len(codes)} frames x {repeats}: "
            + ", ".join(f"{k} {1000 * v / n:.2f}" for k, v in ms.items()) + " ms CPU per frame")
    if other is not None:
        line += (f"; against {against}: {1000 * other_s / n:.2f} ms ({100 * (mine / other_s - 1):+.1f} %), "
                 f"{differing} pixels differ")
    return line + f"; load {os.getloadavg()[0]:.1f}"


def _load_package(path: Path, name: str):
    """Import a copy of ``recogpose_plugins.segmentation`` (e.g. of ``git archive`` of another
    commit) under another name."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path / "__init__.py", submodule_search_locations=[str(path)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def mask_profile(video: Path, n_frames: int, *, n_model: int = 300, against: Path | None = None,
                 repeats: int = 3, steps: bool = True) -> str:
    """CPU ms per frame of the ``recogpose`` segmenter's ``mask_image`` on one clip, by step
    (text), optionally against another copy of the segmentation package (A/B).

    The video is looped to ``n_model`` frames (as ``bench_speed.py`` loops its clips) and
    resized to the preset's working size; the segmenter is fitted on them (``fit_video``), then
    ``mask_image`` runs on the first ``n_frames`` frames ``repeats`` times with its steps
    timed (``process_time``): the HSV codes, eq 1-5, the shadow test (at the pixels over
    Delta_FG, and on the cut's windows), the graph cut with, inside it, the weights, the
    region cuts, PyMaxflow's ``maxflow`` and ``add_edges``, the labelling of the seed regions.
    With ``against`` (a folder holding another ``recogpose_plugins/segmentation``), that
    package's segmenter (fitted on the same frames; the models compared) runs on the same
    frame right before or after this one's, alternately, untimed by steps, and the differing
    mask pixels are counted. With ``steps`` False the steps are not timed, so that both sides
    of the A/B run the same, unpatched code (the step timers cost this side about 2-4 %). A
    30 MB block is allocated and freed first (see :func:`cut_profile`).
    """
    import collections

    from recogpose_core import Frame
    from recogpose_core.io import WorkingScale, working_shape
    from recogpose_plugins.segmentation import _graphcut as gc
    from recogpose_plugins.segmentation import _howe_graphcut as hg
    from recogpose_plugins.segmentation import _shadow as sh
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    big = np.ones(30 << 20, np.uint8)
    del big
    catalog = load_catalog()
    seg = build_pipeline(resolve_config(load_preset("recogpose"), catalog), catalog).segmenter
    raw = [f.image for f in read_video(video)]
    imgs = [raw[i % len(raw)] for i in range(n_model)]
    ws = WorkingScale(imgs[0].shape[:2], working_shape(imgs[0].shape[:2], seg.params.max_pixels))
    imgs = [ws.frame(Frame(index=i, image=im)).image for i, im in enumerate(imgs)]
    clock = time.process_time
    c0 = clock()
    fitted = seg.fit_video(imgs)
    fit_s = clock() - c0
    other = other_fit = None
    if against is not None:
        pkg = _load_package(against, "recogpose_segmentation_against")
        other = pkg.HoweGraphCut(**seg.params.model_dump())
        other_fit = other.fit_video(imgs)
        same = all(np.array_equal(getattr(fitted.model, k), getattr(other_fit.model, k))
                   for k in ("hue_offset", "mean", "sigma"))
    parts = collections.Counter()
    depth = collections.Counter()

    def timed(owner, name, key):
        f = getattr(owner, name)

        def run(*a, **kw):
            depth[key] += 1
            t = clock()
            try:
                return f(*a, **kw)
            finally:
                if depth[key] == 1:
                    parts[key] += clock() - t
                depth[key] -= 1
        return f, run

    def shadow_apply(self, codes, **kw):
        t = clock()
        r = real_apply(self, codes, **kw)
        parts["shadow test at pixels over Delta_FG" if "where" in kw else
              "shadow test on windows" if "box" in kw else "shadow test (whole frame)"] += clock() - t
        return r

    real_apply = sh.ShadowTest.apply
    patches = [(seg, "codes", "HSV codes"), (type(fitted.terms), "apply", "eq 1-5"), (hg, "graph_cut", "graph cut"),
               (gc, "_cut_region", " region cuts"), (gc, "_components", " labelling"),
               (hg, "neighbour_weights", " weights")]
    if hasattr(gc, "_surely_empty"):
        patches.append((gc, "_surely_empty", " regions surely empty (test)"))
    saved = []
    n = repeats * min(n_frames, len(imgs))
    mine = theirs = 0.0
    differing = foreground = 0
    for r in range(repeats):
        for k, im in enumerate(imgs[:n_frames]):
            if other is not None and (r + k) % 2:
                t = clock()
                ref = other.mask_image(other_fit, im)
                theirs += clock() - t
            saved = [(o, a, getattr(o, a)) for o, a, _ in patches] + [(gc, "maxflow", gc.maxflow), (sh.ShadowTest, "apply", real_apply)]
            if steps:
                for o, a, key in patches:
                    setattr(o, a, timed(o, a, key)[1])
                gc.maxflow = _timed_maxflow(parts, clock, key={"maxflow": "  maxflow", "add_edges": "  add_edges"})
                sh.ShadowTest.apply = shadow_apply
            try:
                t = clock()
                got = seg.mask_image(fitted, im)
                mine += clock() - t
            finally:
                for o, a, f in saved:
                    setattr(o, a, f)
            if other is not None and not (r + k) % 2:
                t = clock()
                ref = other.mask_image(other_fit, im)
                theirs += clock() - t
            if other is not None and r == 0:
                differing += int(np.count_nonzero(got != ref))
                foreground += int(ref.sum())
    h, w = imgs[0].shape[:2]
    order = ["HSV codes", "eq 1-5", "shadow test (whole frame)", "shadow test at pixels over Delta_FG", "graph cut",
             " labelling", " regions surely empty (test)", " weights", "shadow test on windows", " region cuts",
             "  add_edges", "  maxflow"]
    line = (f"{video.parent.name} at {w}x{h}, `recogpose`, fit on {len(imgs)} frames ({fit_s:.1f} s CPU), "
            f"{min(n_frames, len(imgs))} frames x {repeats}: mask_image {1000 * mine / n:.2f} ms CPU per frame"
            + "".join(["; "] + [", ".join(f"{k.strip()} {1000 * parts[k] / n:.2f}" for k in order if k in parts)]
                      if parts else []))
    if other is not None:
        line += (f"; against {against} (models {'identical' if same else 'DIFFERENT'}): {1000 * theirs / n:.2f} ms "
                 f"({100 * (mine / theirs - 1):+.1f} %), {differing} of {foreground} foreground pixels differ")
    return line + f"; load {os.getloadavg()[0]:.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=5, help="number of rendered evaluation clips (max 5)")
    ap.add_argument("--fps", type=float, default=30.0, help="frame rate of the rendered clips")
    ap.add_argument("--cache", default=os.environ.get("RECOGPOSE_BENCH_CACHE", "/tmp/recogpose_bench_segmentation"),
                    help="where the rendered clips are kept between runs")
    ap.add_argument("--no-violating", dest="violating", action="store_false",
                    help="skip the clip that breaks the 40 %% coverage assumption")
    ap.add_argument("--roi-check", action="store_true",
                    help="only compare the ROI cut with the full cut at roi_margin 4, 6, 8 (prints, writes nothing)")
    ap.add_argument("--vtest-frames", type=int, default=400, help="frames of vtest.avi (0 = skip)")
    ap.add_argument("--refit", metavar="SUITE",
                    help="only the table of the refit params (--variants) on suite clips (recogpose synth --suite) "
                         "without their background video; written to docs/bench/segmentation_refit.md")
    ap.add_argument("--suite-clips", nargs="*", default=["walk_05_h045", "walk_01_h000", "run_01_h150"])
    ap.add_argument("--variants", nargs="*", default=["refine_scale=1.0", "refine_scale=0.5"],
                    help="segmenter param sets of --refit, 'key=value,key=value' each")
    ap.add_argument("--track", action="store_true",
                    help="with --refit: track the clips (recogpose, bench_speed's library in --cache) and report the "
                         "3D / 2D errors of each variant instead of the masks")
    ap.add_argument("--doc", help="with --refit: write the table here instead of docs/bench/segmentation_refit[_track].md")
    ap.add_argument("--cut-profile", metavar="VIDEO",
                    help="only the graph cut's CPU per frame by part on this video (--cut-frames frames), printed")
    ap.add_argument("--cut-frames", type=int, default=120)
    ap.add_argument("--cut-against", metavar="GRAPHCUT_PY",
                    help="with --cut-profile: time this copy of _graphcut.py alternately on the same frames (A/B)")
    ap.add_argument("--mask-profile", metavar="VIDEO",
                    help="only the recogpose segmenter's mask_image CPU per frame by step on this video (looped to "
                         "--mask-model-frames, fitted on them, --cut-frames frames timed), printed")
    ap.add_argument("--mask-model-frames", type=int, default=300)
    ap.add_argument("--mask-against", metavar="SEGMENTATION_DIR",
                    help="with --mask-profile: time this copy of recogpose_plugins/segmentation alternately (A/B)")
    ap.add_argument("--mask-no-steps", action="store_true",
                    help="with --mask-profile: time mask_image only, not its steps (a fair A/B with --mask-against)")
    args = ap.parse_args(argv)
    if args.mask_profile:
        print(mask_profile(Path(args.mask_profile), args.cut_frames, n_model=args.mask_model_frames,
                           against=Path(args.mask_against) if args.mask_against else None,
                           steps=not args.mask_no_steps))
        return 0
    if args.cut_profile:
        print(cut_profile(Path(args.cut_profile), args.cut_frames,
                          Path(args.cut_against) if args.cut_against else None))
        return 0
    if args.refit:
        cmd = "python benchmarks/bench_segmentation.py " + " ".join(argv if argv is not None else sys.argv[1:])
        load0 = os.getloadavg()
        if args.track:
            table = refit_track_table(Path(args.refit), args.suite_clips, args.variants, Path(args.cache))
        else:
            table = refit_table(Path(args.refit), args.suite_clips, args.variants)
        name = "segmentation_refit_track" if args.track else "segmentation_refit"
        text = "\n".join([
            "# Segmentation: the background refits (recogpose " + ("tracking" if args.track else "segmenter")
            + ", no background video)", "",
            f"Command: `{cmd.strip()}` (load average at the start {load0[0]:.1f} / {load0[1]:.1f} / {load0[2]:.1f}; "
            "CPU = process time of this single-threaded process, `fit_workers = 1`).", "", table, ""])
        write_bytes_atomic(Path(args.doc) if args.doc else ROOT / "docs" / "bench" / f"{name}.md", text.encode("utf-8"))
        return 0
    cmd = "/work/venv/bin/python benchmarks/bench_segmentation.py " + " ".join(argv if argv is not None else sys.argv[1:])
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    (ROOT / "docs" / "img").mkdir(parents=True, exist_ok=True)
    (ROOT / "docs" / "bench").mkdir(parents=True, exist_ok=True)

    rendered = load_clips(CLIP_SPECS[: args.clips], cache, args.fps)
    rendered += load_clips([VIOLATING_SPEC], cache, args.fps) if args.violating else []
    if args.roi_check:
        for margin in (4, 6, 8):
            same, total, diff_px = roi_equality(rendered, margin=margin)
            print(f"roi_margin {margin}: ROI cut == full cut on {same}/{total} frames, {diff_px} differing pixels")
        return 0
    # the model assumes the subject covers no pixel in more than 40 % of the model frames
    clips = [c for c in rendered if c[2].mean(0).max() <= 0.4]
    bad = [c for c in rendered if c[2].mean(0).max() > 0.4]
    n_eval = sum(len(c[1]) for c in clips)
    print(f"{len(clips)} rendered clips, {n_eval} frames of 656x490")
    load0 = os.getloadavg()[0]
    acc = accuracy(clips)
    acc_bad = accuracy(bad) if bad else None
    same, total, diff_px = roi_equality(rendered)
    fgs, r_fg, nus, r_nu, gt_area = sweep(clips[0], ROOT / "docs" / "img" / "segmentation_sweep.png")
    synth_figure(clips[0], ROOT / "docs" / "img" / "segmentation_synth.png")
    vt = None
    if args.vtest_frames and VTEST.exists():
        vt = vtest(args.vtest_frames, ROOT / "docs" / "img" / "segmentation_vtest.png",
                   ROOT / "docs" / "img" / "segmentation_vtest_fraction.png")
    load1 = os.getloadavg()[0]

    lines = ["# Segmentation benchmark (section 2.1)", "", f"Command: `{cmd.strip()}`", ""]
    lines += [
        f"Ground truth: {len(clips)} rendered evaluation clips (`recogpose_core.synth`: clothed actor, real CMU "
        f"motion, pyrender, real vtest background plate, soft shadow, flicker, noise sigma 3, mp4v), "
        f"{n_eval} frames of 656x490 at {args.fps:g} fps: " + ", ".join(c[0] for c in clips) + ". "
        "Every segmenter fits on the same first frames (all of the clip, < 300) and masks every frame. "
        "Clips that satisfy the model's assumption (largest share of frames in which the subject covers "
        "one pixel): "
        + ", ".join(f"{c[0].split('_30')[0]} {100 * c[2].mean(0).max():.0f} %" for c in clips)
        + " (the model assumes <= 40 %).",
        "",
        "| segmenter | mislabelled % of image | boundary length ratio | mean boundary distance px | frames with no mask |",
        "|---|---|---|---|---|",
    ]
    print("\nsegmenter | mislabelled % | length ratio | boundary dist px | wall ms/frame | cpu ms/frame | fit s")
    for label, sc in acc.items():
        lines.append(f"| {label} | {100 * np.mean(sc.mis):.2f} | {np.nanmean(sc.ratio):.2f} | {np.mean(sc.dist):.2f} | {sc.missing} |")
        print(f"{label} | {100 * np.mean(sc.mis):.2f} | {np.nanmean(sc.ratio):.2f} | {np.mean(sc.dist):.2f} | "
              f"{np.median(sc.wall):.1f} | {np.median(sc.cpu):.1f} | {np.mean(sc.fit_s):.1f}")
    if acc_bad is not None:
        lines += [
            "",
            "Assumption broken: " + ", ".join(
                f"{c[0].split('_30')[0]} (covers a pixel in {100 * c[2].mean(0).max():.0f} % of the frames)" for c in bad
            ) + ". The subject walks towards the camera or turns in place, so the trimmed mean learns the "
            "person as background where it lingers:",
            "",
            "| segmenter | mislabelled % of image | boundary length ratio | mean boundary distance px |",
            "|---|---|---|---|",
        ]
        for label, sc in acc_bad.items():
            lines.append(f"| {label} | {100 * np.mean(sc.mis):.2f} | {np.nanmean(sc.ratio):.2f} | {np.mean(sc.dist):.2f} |")
    lines += [
        "",
        "Paper (HumanEva I, mocap rendering as reference): its method 1.2 % / 3.4 px, HumanEva baseline 1.9 % / 7.8 px "
        "(baseline boundaries more than twice as long). Targets here: <= 1.0 % and <= 2 px.",
        "",
        f"ROI cut vs full-frame cut (howe_graphcut, roi_margin 8, every 10th frame of all {len(rendered)} "
        f"rendered clips): identical on {same}/{total} frames ({diff_px} differing pixels in all).",
        "",
        "![synthetic segmentation](../img/segmentation_synth.png)",
        "",
        "## Speed",
        "",
        f"Per frame, model fitting excluded (2 cores, shared with other jobs: load average {load0:.1f} at the start, "
        f"{load1:.1f} at the end; CPU time sums all threads).",
        "",
        "| segmenter | 656x490 wall ms (median) | 656x490 CPU ms | 768x576 wall ms (median) | 768x576 CPU ms | model fit s (656x490) |",
        "|---|---|---|---|---|---|",
    ]
    for label, sc in acc.items():
        big = "n/a"
        bigc = "n/a"
        if vt is not None:
            key = label if label in vt[0] else None
            if key:
                big = f"{np.median(vt[0][key]['wall']):.1f}"
                bigc = f"{np.median(vt[0][key]['cpu']):.1f}"
        lines.append(f"| {label} | {np.median(sc.wall):.1f} | {np.median(sc.cpu):.1f} | {big} | {bigc} | {np.mean(sc.fit_s):.1f} |")
    lines += [
        "",
        "## Parameter sensitivity (section 3.4)",
        "",
        f"howe_graphcut on {clips[0][0]} with the model fitted once (true foreground {gt_area:.2f} % of the image):",
        "",
        "| Delta_FG | " + " | ".join(f"{d:g}" for d in fgs) + " |",
        "|---|" + "---|" * len(fgs),
        "| foreground % | " + " | ".join(f"{r[1]:.2f}" for r in r_fg) + " |",
        "| mislabelled % | " + " | ".join(f"{r[0]:.2f}" for r in r_fg) + " |",
        "",
        "| nu | " + " | ".join(f"{v:g}" for v in nus) + " |",
        "|---|" + "---|" * len(nus),
        "| foreground % | " + " | ".join(f"{r[1]:.2f}" for r in r_nu) + " |",
        "| mislabelled % | " + " | ".join(f"{r[0]:.2f}" for r in r_nu) + " |",
        "",
        "![sweep](../img/segmentation_sweep.png)",
    ]
    if vt is not None:
        out, n, n_model = vt
        lines += [
            "",
            "## Real video: vtest.avi",
            "",
            f"First {n} frames of `../shared/data/video/vtest.avi` (768x576, 10 fps, several pedestrians; "
            f"no ground truth), model from the first {n_model}. Stability: 1-frame blips (pixels whose label "
            "differs from the previous and the next frame while those agree), % of the image per frame; "
            "specks: connected components under 20 px per frame.",
            "",
            "| segmenter | mean foreground % | blips % of image / frame | specks / frame | wall ms/frame |",
            "|---|---|---|---|---|",
        ]
        for label, r in out.items():
            lines.append(f"| {label} | {r['frac'].mean():.2f} | {r['blips'].mean():.3f} | {r['small']:.1f} | {np.median(r['wall']):.1f} |")
        lines += ["", "![vtest masks](../img/segmentation_vtest.png)", "",
                  "![vtest fraction](../img/segmentation_vtest_fraction.png)"]
    text = "\n".join(lines) + "\n"
    dst = ROOT / "docs" / "bench" / "segmentation.md"
    write_bytes_atomic(dst, (text).encode("utf-8"))
    print(f"\nwrote {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
