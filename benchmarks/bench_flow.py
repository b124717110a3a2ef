"""Benchmark of the flow plugins: end-point error against exact ground-truth flow, and speed.

Scenes with *exact* flow (no estimated reference):

* ``articulated`` (always): a 2D articulated "person" (torso, head, upper/lower arms and legs,
  each a rigid part with its own random clothing-like texture) walks over the real
  background plate ``recogpose_core/data/background/vtest_median.png`` (656x490, a median of
  vtest.avi) with Gaussian sensor noise (sigma 3 grey levels) and 8-bit quantization. Every
  part moves by a known 2D affine map, so the flow of each visible pixel of the later frame
  is exact (``x - A_prev A_cur^-1 x``, the ``Flow`` convention). Two frame rates of the same
  gait: 60 fps (HumanEva-like, 1-6 px/frame) and 15 fps (4x larger motion, up to ~20 px).
* ``synth`` (when ``--synth`` is given and ``recogpose_core.synth`` can render): a rendered
  evaluation clip (3D clothed actor, real CMU motion, perspective camera, shadow, flicker,
  noise, lossy codec) whose ground truth stores the exact per-pixel flow.

EPE (end-point error, px) is measured inside the exact silhouette of the later frame; each
estimator gets that silhouette as its ROI, as the pipeline passes the segmented mask. Time is
the wall-clock of ``estimate`` per frame pair at 656x490 with the ROI (and, for reference,
without it: the whole frame).

Run from the repository root::

    /work/venv/bin/python benchmarks/bench_flow.py [--pairs 40] [--synth]

Prints a table and writes ``docs/bench/flow.md`` and ``docs/bench/flow.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from recogpose_core import Frame, Mask
from recogpose_plugins.flow import DISFlow, FarnebackFlow, KrauseFlow

ROOT = Path(__file__).resolve().parents[1]
PLATE = ROOT / "recogpose_core" / "data" / "background" / "vtest_median.png"
W, H = 656, 490
REPEATS = 3

ESTIMATORS = [
    ("krause", lambda: KrauseFlow()),
    ("dis ultrafast", lambda: DISFlow(preset="ultrafast")),
    ("dis fast", lambda: DISFlow(preset="fast")),
    ("dis medium", lambda: DISFlow(preset="medium")),
    ("farneback", lambda: FarnebackFlow()),
]

# ------------------------------------------------------------------ articulated scene

# part: (parent, joint offset in the parent's frame (px), half axes (rx, ry) of the
# ellipse, centre of the ellipse relative to the part's joint, depth (larger = in front))
PARTS = {
    "torso": (None, (0, 0), (34, 70), (0, -70), 2),
    "head": ("torso", (0, -140), (20, 24), (0, -24), 2),
    "l_thigh": ("torso", (12, 0), (14, 50), (0, 46), 1),
    "l_shin": ("l_thigh", (0, 92), (11, 48), (0, 46), 1),
    "r_thigh": ("torso", (-12, 0), (14, 50), (0, 46), 3),
    "r_shin": ("r_thigh", (0, 92), (11, 48), (0, 46), 3),
    "l_arm": ("torso", (24, -126), (9, 38), (0, 36), 0),
    "l_forearm": ("l_arm", (0, 72), (8, 36), (0, 34), 0),
    "r_arm": ("torso", (-24, -126), (9, 38), (0, 36), 4),
    "r_forearm": ("r_arm", (0, 72), (8, 36), (0, 34), 4),
}


def _texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Clothing-like BGR texture: a base colour, soft blotches, fine weave, a few stripes."""
    base = rng.uniform(40, 200, 3)
    blotch = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), 6)
    weave = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), 1.0)
    yy = np.arange(size, dtype=np.float32)[:, None]
    stripes = (np.sin(yy / rng.uniform(5, 14)) > 0.6).astype(np.float32) * rng.uniform(0, 30)
    lum = 25 * blotch / (blotch.std() + 1e-6) + 8 * weave / (weave.std() + 1e-6) + stripes
    tex = base[None, None, :] * (1 + lum[..., None] / 255.0 * 2) + lum[..., None] * 0.3
    return np.clip(tex, 0, 255).astype(np.float32)


def _affine(angle_rad: float, tx: float, ty: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, tx], [s, c, ty], [0, 0, 1.0]])


def _pose_transforms(t: float, x0: float) -> dict[str, np.ndarray]:
    """Part -> 3x3 map from part coordinates to image pixels at time ``t`` (s)."""
    ph = 2 * np.pi * 1.0 * t  # 1 Hz gait
    ang = {
        "torso": 0.04 * np.sin(2 * ph),
        "head": 0.08 * np.sin(ph + 0.5),
        "l_thigh": 0.45 * np.sin(ph), "r_thigh": -0.45 * np.sin(ph),
        "l_shin": 0.35 * (1 - np.cos(ph)) / 2 + 0.1, "r_shin": 0.35 * (1 + np.cos(ph)) / 2 + 0.1,
        "l_arm": -0.35 * np.sin(ph), "r_arm": 0.35 * np.sin(ph),
        "l_forearm": -0.3 - 0.15 * np.sin(ph), "r_forearm": -0.3 + 0.15 * np.sin(ph),
    }
    # screen motion: walks right at 110 px/s, bobs, and grows slightly (approaching)
    root = np.array([x0 + 110.0 * t, 300.0 + 5.0 * np.sin(2 * ph)])
    scale = 1.0 + 0.04 * t
    out = {}
    for name, (parent, off, _, _, _) in PARTS.items():
        if parent is None:
            s = np.diag([scale, scale, 1.0])
            out[name] = _affine(0.0, *root) @ s @ _affine(ang[name], 0, 0)
        else:
            out[name] = out[parent] @ _affine(ang[name], *off)
    return out


@dataclass
class Pair:
    previous: Frame
    current: Frame
    mask: np.ndarray  # (H, W) bool, exact silhouette of the later frame
    flow: np.ndarray  # (H, W, 2) float32 exact flow (Flow convention), valid on mask


class ArticulatedScene:
    """Renders frames of the articulated person over the plate with exact flow."""

    def __init__(self, seed: int = 0, noise: float = 3.0):
        self.rng = np.random.default_rng(seed)
        plate = cv2.imread(str(PLATE), cv2.IMREAD_COLOR)
        if plate is None:
            raise SystemExit(f"background plate {PLATE} is missing")
        self.plate = cv2.resize(plate, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32)
        self.tex = {n: _texture(self.rng) for n in PARTS}
        self.noise = noise
        self.order = sorted(PARTS, key=lambda n: PARTS[n][4])  # back to front
        yy, xx = np.mgrid[:H, :W].astype(np.float64)
        self.pix = np.stack([xx, yy, np.ones_like(xx)], -1)

    def _render(self, tf):
        img = self.plate.copy()
        owner = np.full((H, W), -1, np.int16)
        for k, name in enumerate(self.order):
            _, _, (rx, ry), (cx, cy), _ = PARTS[name]
            # texture/ellipse coordinates: part coords shifted so the texture's centre is the
            # ellipse centre; A maps texture pixel (u, v) to the image
            A = tf[name] @ _affine(0.0, cx - 128, cy - 128)
            tex = cv2.warpAffine(self.tex[name], A[:2], (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            yy, xx = np.mgrid[:256, :256]
            ell = ((((xx - 128) / rx) ** 2 + ((yy - 128) / ry) ** 2) < 1).astype(np.float32)
            cov = cv2.warpAffine(ell, A[:2], (W, H), flags=cv2.INTER_LINEAR) > 0.5
            img[cov] = tex[cov]
            owner[cov] = k
        return img, owner

    def _frame(self, img, index):
        noisy = img + self.rng.normal(0, self.noise, img.shape)
        return Frame(index=index, image=np.clip(np.round(noisy), 0, 255).astype(np.uint8))

    def pair(self, t: float, dt: float, index: int) -> Pair:
        x0 = 180.0
        tf_prev, tf_cur = _pose_transforms(t - dt, x0), _pose_transforms(t, x0)
        img_prev, _ = self._render(tf_prev)
        img_cur, owner = self._render(tf_cur)
        flow = np.zeros((H, W, 2), np.float64)
        for k, name in enumerate(self.order):
            sel = owner == k
            back = tf_prev[name] @ np.linalg.inv(tf_cur[name])  # current pixel -> previous pixel
            p = self.pix[sel] @ back.T
            flow[sel] = self.pix[sel][:, :2] - p[:, :2]
        return Pair(self._frame(img_prev, index - 1), self._frame(img_cur, index), owner >= 0, flow.astype(np.float32))


def articulated_pairs(n: int, fps: float, seed: int) -> list[Pair]:
    scene = ArticulatedScene(seed=seed)
    times = 0.3 + np.arange(n) * (2.4 / n)  # spread over 2.4 s of gait
    return [scene.pair(float(t), 1.0 / fps, i + 1) for i, t in enumerate(times)]


# ------------------------------------------------------------------ rendered synth clip


def synth_pairs(n: int) -> list[Pair] | None:
    """Pairs from a rendered evaluation clip with exact GT flow, or None if unavailable."""
    try:
        from recogpose_core.library import bundled_clip_path
        from recogpose_core.io import read_video
        from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_clip
        from recogpose_plugins.motion import BvhSource
    except ImportError as exc:  # the synthetic clips are another engineer's module
        print(f"[synth] skipped: {exc}", file=sys.stderr)
        return None
    tmp = Path(tempfile.mkdtemp(prefix="bench_flow_synth_"))
    clip = BvhSource().read(bundled_clip_path("walk_01"))
    spec = SynthSpec(seed=3, duration_s=(n + 1) / 60.0, heading_deg=70.0)
    res = synthesize_clip(clip, tmp, spec=spec, progress=True)
    gt = load_ground_truth(res.directory)
    frames = list(read_video(gt.video_path))
    pairs = []
    for i in range(1, min(len(frames), len(gt))):
        f = gt.flow(i)
        if f is not None:
            pairs.append(Pair(frames[i - 1], frames[i], gt.mask(i).mask, np.asarray(f.field)))
    return pairs


# ------------------------------------------------------------------ measuring


def measure(pairs: list[Pair], label: str, full_frame: bool):
    rows = []
    for name, make in ESTIMATORS:
        est = make()
        est.estimate(pairs[0].previous, pairs[0].current, roi=Mask(index=0, mask=pairs[0].mask))  # warm up
        errs, ms, cpu, ms_full = [], [], [], []
        for p in tqdm(pairs, desc=f"{label}: {name}", leave=False):
            roi = Mask(index=p.current.index, mask=p.mask)
            best, best_cpu = np.inf, np.inf
            for _ in range(REPEATS):  # best of REPEATS: other processes share the 2 cores
                t0, c0 = time.perf_counter(), time.process_time()
                flow = est.estimate(p.previous, p.current, roi=roi)
                best = min(best, time.perf_counter() - t0)
                best_cpu = min(best_cpu, time.process_time() - c0)
            ms.append(best * 1e3)
            cpu.append(best_cpu * 1e3)
            errs.append(np.linalg.norm(flow.field[p.mask] - p.flow[p.mask], axis=-1))
        if full_frame:
            for p in pairs[: max(3, len(pairs) // 8)]:
                best = np.inf
                for _ in range(REPEATS):
                    t0 = time.perf_counter()
                    est.estimate(p.previous, p.current)
                    best = min(best, time.perf_counter() - t0)
                ms_full.append(best * 1e3)
        e = np.concatenate(errs)
        gt_mag = np.concatenate([np.linalg.norm(p.flow[p.mask], axis=-1) for p in pairs])
        rows.append(dict(
            scene=label, plugin=name, epe=float(e.mean()), epe_med=float(np.median(e)),
            out1=float((e > 1.0).mean() * 100), ms=float(np.median(ms)), cpu=float(np.median(cpu)),
            ms_full=float(np.median(ms_full)) if ms_full else float("nan"),
            gt_mean=float(gt_mag.mean()), gt_max=float(gt_mag.max()),
            height=float(np.median([np.ptp(np.nonzero(p.mask)[0]) + 1 for p in pairs])),
        ))
    return rows


def _flow_rgb(f, mask, vmax):
    mag, ang = cv2.cartToPolar(f[..., 0].astype(np.float32), f[..., 1].astype(np.float32))
    hsv = np.zeros(f.shape[:2] + (3,), np.uint8)
    hsv[..., 0] = (ang * 90 / np.pi).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = np.clip(mag / vmax * 255, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    rgb[~mask] = 255
    return rgb


def plot(rows: list[tuple[Pair, str]], path: Path):
    """One row per (pair, title): the frame, the exact flow and each plugin's flow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_cols = 2 + len(ESTIMATORS)
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(1.9 * n_cols, 4.4 * len(rows)), squeeze=False)
    for r, (pair, title) in enumerate(rows):
        ys, xs = np.nonzero(pair.mask)
        y0, y1 = max(0, ys.min() - 10), min(H, ys.max() + 10)
        x0, x1 = max(0, xs.min() - 10), min(W, xs.max() + 10)
        vmax = float(np.percentile(np.linalg.norm(pair.flow[pair.mask], axis=-1), 99))
        panels = [(f"{title}\nframe", cv2.cvtColor(pair.current.image, cv2.COLOR_BGR2RGB)),
                  (f"exact flow\n(max {vmax:.1f} px)", _flow_rgb(pair.flow, pair.mask, vmax))]
        for name, make in ESTIMATORS:
            f = make().estimate(pair.previous, pair.current, roi=Mask(index=1, mask=pair.mask)).field
            e = np.linalg.norm(f - pair.flow, axis=-1)[pair.mask].mean()
            panels.append((f"{name}\nEPE {e:.2f} px", _flow_rgb(f, pair.mask, vmax)))
        for ax, (t, img) in zip(axes[r], panels):
            ax.imshow(img[y0:y1, x0:x1])
            ax.set_title(t, fontsize=8)
            ax.axis("off")
    fig.suptitle("flow inside the silhouette: hue = direction, brightness = speed", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=40, help="frame pairs per scene")
    ap.add_argument("--synth", action="store_true", help="also render a synthetic evaluation clip (pyrender)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "flow.md"))
    args = ap.parse_args(argv)
    cv2.setNumThreads(2)
    load = os.getloadavg()[0]

    rows = []
    scenes = [("articulated 60 fps", articulated_pairs(args.pairs, 60.0, seed=1)),
              ("articulated 15 fps", articulated_pairs(args.pairs, 15.0, seed=2))]
    if args.synth:
        sp = synth_pairs(args.pairs)
        if sp:
            scenes.append(("rendered synth clip", sp))
    for k, (label, pairs) in enumerate(scenes):
        rows += measure(pairs, label, full_frame=(k == 0))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot([(pairs[len(pairs) // 2], label) for label, pairs in scenes], out.with_suffix(".png"))

    cmd = "/work/venv/bin/python benchmarks/bench_flow.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "## Optical flow",
        "",
        f"Command: `{cmd.strip()}` (2 cores, OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads; "
        f"load average {load:.1f} at the start: other processes shared the cores).",
        "",
        "End-point error (px) against exact ground-truth flow inside the later frame's silhouette;",
        "each estimator computes only the box around that silhouette (its ROI). Time: median",
        "wall-clock ms per 656x490 frame pair (best of 3 runs of each pair, median over pairs) with",
        "the ROI; `CPU` = process CPU time of the same calls (all threads; robust to other load);",
        "`full` = the whole frame, no ROI (first scene only).",
        "Scenes: a textured articulated person (10 rigid parts, exact affine motion) over the real",
        "vtest.avi background plate with sensor noise (sigma 3) at 60 and 15 fps"
        + ("; a rendered evaluation clip (recogpose_core.synth)." if len(scenes) > 2 else "."),
        "",
        "| scene | plugin | mean EPE | median EPE | EPE > 1 px | ms/frame (ROI) | CPU ms/frame (ROI) | ms/frame (full) | GT mean / max px | person height px |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        full = "" if np.isnan(r["ms_full"]) else f"{r['ms_full']:.1f}"
        lines.append(
            f"| {r['scene']} | {r['plugin']} | {r['epe']:.3f} | {r['epe_med']:.3f} | {r['out1']:.1f} % | "
            f"{r['ms']:.2f} | {r['cpu']:.2f} | {full} | {r['gt_mean']:.1f} / {r['gt_max']:.1f} | {r['height']:.0f} |"
        )
    lines += ["", f"![flow fields]({out.with_suffix('.png').name})", ""]
    text = "\n".join(lines)
    tmp = out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(out)
    print(text)


if __name__ == "__main__":
    main()
