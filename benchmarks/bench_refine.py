"""The chainer's additions beyond the paper, measured: frame-rate normalization and leg-side
repair (``momentum_viterbi`` params, docs/chaining.md).

Every clip is run once through the front half of the ``recogpose`` pipeline (segmentation,
flow, features, retrieval) with its leave-one-clip-out library; the candidate pools and what
the chainer keeps per frame (``observe``) are cached, and the chain and the smoother are then
re-run for every variant of the chainer's params (only they differ), so each variant's
chain CPU time is measured alone. Variants:

* ``main``: the ``recogpose`` chainer without this benchmark's additions;
* ``+ rate``: the motion terms at the library's frame spacing (``rate_normalize``);
* ``+ swaps only``: the leg-side repair (``swap_repair``) alone;
* ``recogpose``: both, the preset as shipped.

Clips: the suite entries whose libraries are given (``--only``; default three: a walk at 45
degrees, a walk toward the camera, a run), each synthesized at 60, 30 and 25 fps
(``recogpose synth --suite DIR --fps F``: the same motions, cameras and seeds), and the second
set's clips of the same motions (``bench_additions.valid_entries``) at 60 fps. Libraries,
renderer and metrics are those of ``bench_tracking.py --fast`` (reused through its
:class:`Runner`).

    python benchmarks/bench_refine.py --cache /work/cache-refine [--only walk_05_h045 ...]

Writes ``docs/bench/refine.md``: per variant the pooled mean / median 3D error, the fraction
of frames above 10 cm, 2D error, per-joint 3D errors, frames on mirrored library entries,
and the chain's CPU ms per frame; and the 25 / 30 / 60 fps comparison.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tracking import Runner, config_key, with_library  # noqa: E402

from recogpose_core import HUMANEVA_JOINTS  # noqa: E402
from recogpose_core.evaluation import evaluate  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.pipeline import track_frames  # noqa: E402
from recogpose_core.io import read_video, video_info  # noqa: E402
from recogpose_core.synth import library_clips_for, load_ground_truth  # noqa: E402
from recogpose_core.synth import suite_entry  # noqa: E402
from recogpose_registry._assemble import build_pipeline  # noqa: E402
from recogpose_registry._config import StageTable, load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CLIPS = ("walk_05_h045", "walk_01_h000", "run_01_h150")
RATES = (60, 30, 25)
#: chainer params switched off in each variant (the rest as in the ``recogpose`` preset)
OFF = {"rate_normalize": False, "swap_repair": False}
VARIANTS = {
    "main": dict(OFF),
    "+ rate": {**OFF, "rate_normalize": True},
    "+ swaps only": {**OFF, "swap_repair": True},
    "recogpose": {},
}
CAPTURE_VERSION = "1"  # bump when the chainer's observe() changes what it keeps


@dataclass
class Clip:
    name: str
    directory: Path
    library_clips: tuple
    fps_label: str


class _Recorder:
    """A chainer stand-in that keeps the pools and observations it is given."""

    def __init__(self, chainer):
        self.chainer = chainer
        self.pools = self.kept = None

    def observe(self, observation):
        return self.chainer.observe(observation)

    def chain(self, pools, kept, library, *, fps):
        self.pools, self.kept = list(pools), list(kept)
        return self.chainer.chain(pools, kept, library, fps=fps)


def capture(runner: Runner, cfg, clip: Clip):
    """Pools and kept observations of one clip (cached under ``cache/bench_refine``)."""
    gt = load_ground_truth(clip.directory)
    clip_id = hashlib.sha256((clip.directory / "gt.json").read_bytes()).hexdigest()[:16]
    # the chain's params do not change what is captured, except the grid of observe()
    front = cfg.model_copy(update={"chainer": StageTable(plugin=cfg.chainer.plugin, n_grid=cfg.chainer.params.get("n_grid", 200))})
    key = config_key(front, gt.video_path, extra=f"{clip_id} capture {CAPTURE_VERSION}")
    path = runner.cache / "bench_refine" / f"{key}.pkl"
    lib = runner.library(cfg)
    if path.is_file():
        with path.open("rb") as fh:
            return pickle.load(fh), lib, gt
    pipe = build_pipeline(cfg, runner.catalog)
    stages = pipe
    rec = _Recorder(stages.chainer)
    stages = replace(stages, chainer=rec)
    bg = clip.directory / "background.mp4"
    info = video_info(gt.video_path)
    c0 = time.process_time()
    track_frames(read_video(gt.video_path), stages, lib, fps=info.fps,
                 background=read_video(bg) if bg.is_file() else None)
    data = {"pools": rec.pools, "kept": rec.kept, "fps": float(info.fps), "front_cpu_s": time.process_time() - c0}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, pickle.dumps(data))
    return data, lib, gt


def run_variant(runner: Runner, cfg, data, lib, gt, overrides: dict):
    """Chain + smooth one captured clip with the chainer's params updated; (eval, raw eval, cpu s, mirrored)."""
    chain_params = {**cfg.chainer.params, **overrides}
    cat = runner.catalog
    cls = cat.get("chainer", cfg.chainer.plugin)
    chainer = cls(cls.Params(**chain_params))
    smoother_cls = cat.get("smoother", cfg.smoother.plugin)
    smoother = smoother_cls(smoother_cls.Params(**cfg.smoother.params))
    c0 = time.process_time()
    raw = chainer.chain(data["pools"], data["kept"], lib, fps=data["fps"])
    cpu = time.process_time() - c0
    track = smoother.smooth(raw)
    mir = np.asarray(raw.diagnostics.get("mirrored", np.full(len(raw.valid), np.nan)), float)
    return evaluate(track, gt), evaluate(raw, gt), cpu, mir


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"))
    ap.add_argument("--only", action="append", help="suite entry (repeatable; default: three clips)")
    ap.add_argument("--rates", default=",".join(map(str, RATES)), help="frame rates of the suite copies")
    ap.add_argument("--no-valid", action="store_true", help="skip the second set's clips")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "refine.md")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    t0, c0 = time.time(), time.process_time()
    load0 = os.getloadavg()
    names = tuple(args.only or DEFAULT_CLIPS)
    rates = [int(r) for r in args.rates.split(",")]
    runner = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet)
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    base = resolve_config(load_preset("recogpose"), cat)
    clips: list[Clip] = []
    for r in rates:
        d = args.cache / ("suite" if r == 60 else f"suite{r}")
        missing = [n for n in names if not (d / n / "gt.json").is_file()]
        if missing:
            cmd = [sys.executable, "-m", "recogpose_registry.cli", "synth", "--suite", str(d), "--quiet"]
            cmd += [] if r == 60 else ["--fps", str(r)]
            for n in missing:
                cmd += ["--only", n]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        clips += [Clip(n, d / n, suite_entry(n).library_clips, f"{r}") for n in names]
    if not args.no_valid:  # the second set's clips of the same motions (bench_additions' seeds and lengths)
        from bench_additions import VALID_CLIPS, VALID_SEED

        motions = {suite_entry(n).clip.split(":", 1)[1] for n in names}
        for i, motion in enumerate(VALID_CLIPS):
            if motion not in motions:
                continue
            d = args.cache / "valid" / f"{motion}_s{VALID_SEED + i}"
            if not (d / "gt.json").is_file():
                subprocess.run([sys.executable, "-m", "recogpose_registry.cli", "synth", f"bundled:{motion}", "--out",
                                str(d), "--seed", str(VALID_SEED + i), "--duration",
                                "2" if motion.startswith("walk") else "0", "--quiet"], check=True, stdout=subprocess.DEVNULL)
            clips.append(Clip(d.name, d, library_clips_for(f"bundled:{motion}"), "60 (second set)"))
    results = {}
    for clip in clips:
        from types import SimpleNamespace

        cfg = with_library(base, lib_cfg, SimpleNamespace(library_clips=clip.library_clips), cat)
        data, lib, gt = capture(runner, cfg, clip)
        for v, over in VARIANTS.items():
            results[(clip.name, clip.fps_label, v)] = run_variant(runner, cfg, data, lib, gt, over)
            if not args.quiet:
                e = results[(clip.name, clip.fps_label, v)][0]
                print(f"{clip.name:<16} {clip.fps_label:<16} {v:<10} {np.nanmean(e.error_3d_cm):6.2f} cm", flush=True)
    text = report(clips, results, rates, names, cmd="python benchmarks/bench_refine.py " + " ".join(sys.argv[1:] if argv is None else argv),
                  wall=time.time() - t0, cpu=time.process_time() - c0, load=(load0, os.getloadavg()))
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


def _pool(results, keys, attr="error_3d_cm"):
    v = np.concatenate([getattr(results[k][0], attr) for k in keys])
    return v[np.isfinite(v)]


def report(clips, results, rates, names, *, cmd, wall, cpu, load) -> str:
    variants = list(VARIANTS)
    labels = sorted({c.fps_label for c in clips}, key=lambda s: (not s[:2].isdigit(), -int(s.split()[0])))
    lines = ["# Chainer additions: frame rate and leg sides", "", f"Command: `{cmd}`", "",
             "Front half of the `recogpose` pipeline run once per clip (leave-one-clip-out library, Table 2 I "
             "density, raster); the chain and smoother re-run per variant of the chainer's params "
             "(docs/chaining.md). Errors after smoothing, frames pooled. *mirrored* = frames on mirrored library "
             "entries; *chain ms* = CPU ms per frame of `chain` (one BLAS thread).", ""]
    lines += ["## Per frame rate", "",
              "| frames | variant | clips | frames | 3D mean cm | 3D median cm | > 10 cm | 2D px | mirrored | chain CPU ms/frame |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for lab in labels:
        cl = [c for c in clips if c.fps_label == lab]
        for v in variants:
            keys = [(c.name, c.fps_label, v) for c in cl]
            e3 = _pool(results, keys)
            e2 = _pool(results, keys, "error_2d_px")
            mir = np.concatenate([results[k][3] for k in keys])
            mir = mir[np.isfinite(mir)]
            nfr = sum(len(results[k][3]) for k in keys)
            ms = 1000 * sum(results[k][2] for k in keys) / max(nfr, 1)
            lines.append(f"| {lab} | {v} | {len(cl)} | {e3.size} | {e3.mean():.2f} | {np.median(e3):.2f} | "
                         f"{100 * np.mean(e3 > 10):.1f}% | {e2.mean():.1f} | {100 * mir.mean():.0f}% | {ms:.1f} |")
    lines += ["", "## Per clip (3D mean cm)", "",
              "| clip | frames | " + " | ".join(variants) + " |", "|---|---|" + "---|" * len(variants)]
    for c in clips:
        lines.append(f"| {c.name} | {c.fps_label} | " + " | ".join(
            f"{np.nanmean(results[(c.name, c.fps_label, v)][0].error_3d_cm):.2f}" for v in variants) + " |")
    lines += ["", "## Per joint (3D cm, all clips and rates pooled by frame)", "",
              "| joint | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    pj = {}
    for v in variants:
        rows = []
        for c in clips:
            r = results[(c.name, c.fps_label, v)][0]
            w = int(r.valid.sum())
            rows.append((r.per_joint_3d_cm, w))
        tot = sum(w for _, w in rows)
        pj[v] = sum(p * w for p, w in rows) / max(tot, 1)
    for j, name in enumerate(HUMANEVA_JOINTS):
        lines.append(f"| {name} | " + " | ".join(f"{pj[v][j]:.1f}" for v in variants) + " |")
    lines += ["", "## 25 / 30 / 60 fps (same motions and cameras; suite clips only)", "",
              "| variant | " + " | ".join(f"{r} fps" for r in rates) + " | worst gap to 60 fps |",
              "|---|" + "---|" * (len(rates) + 1)]
    for v in variants:
        m = {r: _pool(results, [(n, str(r), v) for n in names]).mean() for r in rates}
        gap = max(abs(m[r] - m[60]) for r in rates) if 60 in m else float("nan")
        lines.append(f"| {v} | " + " | ".join(f"{m[r]:.2f}" for r in rates) + f" | {gap:.2f} cm |")
    lines += ["", "## Notes", "",
              "- `+ rate` changes nothing at 60 fps (bit for bit: the scale is 1); `+ swaps only` repairs with "
              "Q_mom at the library's spacing too, so it differs from `recogpose` only in the chain itself.",
              "- The leg-side repair fixes runs the chain enters or leaves abruptly (the legs' velocities reverse "
              "there). A *stutter-step* that the chain enters smoothly (the legs drift into the exchanged "
              "phase, little change of momentum) is left: it needs a model of the gait cycle's regularity, "
              "which is not built.",
              "- Limb refinement (per-limb registration against the silhouette) is not in this branch: fitting "
              "the shin, forearm and neck directions to the grid points inside the silhouette moved the "
              "pooled errors by less than 0.05 cm (an exploratory script, not kept); the ankles' and head's errors are dominated by a systematic "
              "vertical 2D offset (the library skeleton's proportions, another part of the same issue).", ""]
    lines += ["", f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {wall / 60:.1f} min wall, "
              f"{cpu / 60:.1f} min CPU (this process; captures cached earlier are reused); load average "
              f"{load[0][0]:.1f} at the start, {load[1][0]:.1f} at the end, on 2 shared cores.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
