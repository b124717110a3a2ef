"""The additions after retrieval, measured: the chainer's frame-rate normalization and leg-side
repair (``momentum_viterbi`` params, docs/chaining.md) and the limb refinement (the ``[refiner]``
stage ``silhouette_fit``, docs/refinement.md).

Every clip is run once through the front half of the ``recogpose`` pipeline (segmentation,
flow, features, retrieval) with its leave-one-clip-out library; the candidate pools and what
the chainer and the refiner keep per frame (their ``observe``) are cached, and the chain, the
refiner and the smoother are then re-run for every variant (only they differ), so each
variant's chain and refinement CPU times are measured alone. Variants:

* ``main``: the ``recogpose`` chainer without this benchmark's additions;
* ``+ rate``: the motion terms at the library's frame spacing (``rate_normalize``);
* ``+ swaps only``: the leg-side repair (``swap_repair``) alone;
* ``chained``: both, without candidate blending and the refiner (``[refiner] plugin = "none"``);
* ``no blend``: the preset without candidate blending (``blend_temperature = 0``);
* ``blend, no refiner``: the preset's chain (both, and candidate blending), no refiner;
* ``recogpose``: the preset as shipped (both, candidate blending and ``silhouette_fit``);
* ``blend T.. r..``: the preset with another blending temperature / radius;
* ``no velocity``: the preset without the library-velocity term (``velocity_weight = 0``); ``no velocity, power 4``:
  also with Q_mom's rate factor r^4 instead of r^3 (``rate_momentum_power``; the preset before both);
  ``velocity ..``: the preset with another velocity weight;

(The refiner's ``lift = "shift"`` and the leg-order flow cue's variants were measured by earlier runs of
this script; their figures are kept in the notes of docs/bench/refine.md.)

It also measures the ceiling of side swaps on the ``recogpose`` tracks (:func:`swap_ceiling`): per
frame, whether the output with its legs', arms' or whole body's sides exchanged is closer to the
truth, and the error of an oracle that picks the best per frame.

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

from bench_additions import VALID_CLIPS, VALID_SEED, clip_is_current, synth_valid_clip  # noqa: E402
from bench_tracking import Runner, config_key, with_library  # noqa: E402

from recogpose_core import HUMANEVA_JOINTS  # noqa: E402
from recogpose_core.evaluation import evaluate, joint_errors_2d  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.pipeline import track_frames  # noqa: E402
from recogpose_core.io import read_video, video_info  # noqa: E402
from recogpose_core.synth import library_clips_for, load_ground_truth  # noqa: E402
from recogpose_core.synth import suite_entry  # noqa: E402
from recogpose_registry._assemble import build_pipeline  # noqa: E402
from recogpose_registry._tracking import target_selector  # noqa: E402
from recogpose_registry._config import StageTable, load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CLIPS = ("walk_05_h045", "walk_01_h000", "run_01_h150")
RATES = (60, 30, 25)
#: chainer params switched off in each variant (the rest as in the ``recogpose`` preset)
OFF = {"rate_normalize": False, "swap_repair": False, "blend_temperature": 0.0, "velocity_weight": 0.0}
NONE = ("none", {})
NO_BLEND = {"blend_temperature": 0.0}
#: variant -> (chainer param overrides, (refiner plugin, refiner params))
VARIANTS = {
    "main": (dict(OFF), NONE),
    "+ rate": ({**OFF, "rate_normalize": True}, NONE),
    "+ swaps only": ({**OFF, "swap_repair": True}, NONE),
    "chained": (dict(NO_BLEND), NONE),
    "no blend": (dict(NO_BLEND), None),  # the preset without candidate blending (the preset before it)
    "blend, no refiner": ({}, NONE),
    "recogpose": ({}, None),  # None: the preset's [refiner] table
    # the library-velocity term off, and also Q_mom's rate factor r^4 instead of r^3 (the preset before both)
    "no velocity": ({"velocity_weight": 0.0}, None),
    "no velocity, power 4": ({"velocity_weight": 0.0, "rate_momentum_power": 4.0}, None),
    "velocity 0.03": ({"velocity_weight": 0.03}, None),
    "velocity 0.3": ({"velocity_weight": 0.3}, None),
    # candidate blending's temperature and radius around the preset's (T 1000, 12 cm): not a knife edge
    "blend T100 r12": ({"blend_temperature": 100.0}, None),
    "blend T1e6 r12": ({"blend_temperature": 1e6}, None),
    "blend T1000 r8": ({"blend_radius_cm": 8.0}, None),
    "blend T1000 r20": ({"blend_radius_cm": 20.0}, None),
}
#: the variant whose tracks the swap ceiling is measured on
CEILING_OF = "recogpose"
CAPTURE_VERSION = "4"  # bump when the chainer's or the refiner's observe() changes what it keeps (4: the run's target rule)


@dataclass
class Clip:
    name: str
    directory: Path
    library_clips: tuple
    fps_label: str


class _Recorder:
    """A chainer stand-in that keeps the pools and observations it is given (and the side vote's samples)."""

    def __init__(self, chainer):
        self.chainer = chainer
        self.pools = self.kept = self.side = None

    def observe(self, observation):
        return self.chainer.observe(observation)

    def stream(self, library, *, fps, lag_frames=None):
        return None  # no stream: the pipeline hands chain() every pool at the end

    def side_vote(self):
        """The side vote's recorder: the edge samples of every person frame (the vote is applied per variant)."""
        from recogpose_plugins.chaining._side_cue import SideCueParams, SideVote

        self.side = SideVote(SideCueParams(side_cue=True))
        self.side.apply = lambda track, **kw: track
        return self.side

    def chain(self, pools, kept, library, *, fps):
        self.pools, self.kept = list(pools), list(kept)
        return self.chainer.chain(pools, kept, library, fps=fps)


class _RefineRecorder:
    """A refiner stand-in that keeps the samples its refiner's ``observe`` returns."""

    def __init__(self, refiner):
        self.refiner = refiner
        self.kept = None

    def observe(self, observation):
        return self.refiner.observe(observation)

    def refine(self, track, samples, library, *, fps):
        self.kept = list(samples)
        return track


def capture(runner: Runner, cfg, clip: Clip):
    """Pools and kept observations of one clip (cached under ``cache/bench_refine``)."""
    gt = load_ground_truth(clip.directory)
    clip_id = hashlib.sha256((clip.directory / "gt.json").read_bytes()).hexdigest()[:16]
    # the chain's params do not change what is captured, except the grid of observe(); the smoother's not at all
    smoother = runner.catalog.get("smoother", cfg.smoother.plugin)
    front = cfg.model_copy(update={"chainer": StageTable(plugin=cfg.chainer.plugin, n_grid=cfg.chainer.params.get("n_grid", 200)),
                                   "refiner": StageTable(plugin="silhouette_fit", grid_rows=cfg.refiner.params.get("grid_rows", 96)),
                                   "smoother": StageTable(plugin=cfg.smoother.plugin, **smoother.Params().model_dump())})
    key = config_key(front, gt.video_path, extra=f"{clip_id} capture {CAPTURE_VERSION}")
    path = runner.cache / "bench_refine" / f"{key}.pkl"
    lib = runner.library(cfg)
    if path.is_file():
        with path.open("rb") as fh:
            return pickle.load(fh), lib, gt
    pipe = build_pipeline(cfg, runner.catalog)
    stages = pipe
    rec = _Recorder(stages.chainer)
    fit = runner.catalog.get("refiner", "silhouette_fit")
    rrec = _RefineRecorder(fit(fit.Params(grid_rows=cfg.refiner.params.get("grid_rows", 96))))
    stages = replace(stages, chainer=rec, refiner=rrec)
    bg = clip.directory / "background.mp4"
    info = video_info(gt.video_path)
    c0 = time.process_time()
    # the segmenter's target rule, as `recogpose track` applies it (None: the paper's whole mask)
    track_frames(read_video(gt.video_path), stages, lib, fps=info.fps,
                 background=read_video(bg) if bg.is_file() else None, target=target_selector(pipe, fps=info.fps))
    data = {"pools": rec.pools, "kept": rec.kept, "refine_kept": rrec.kept, "fps": float(info.fps),
            "side_samples": dict(rec.side.samples),
            "front_cpu_s": time.process_time() - c0}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, pickle.dumps(data))
    return data, lib, gt


def with_side_vote(track, params: dict, samples: dict):
    """The track after the side vote of the chainer ``params`` (unchanged when ``side_cue`` is off)."""
    from recogpose_plugins.chaining._side_cue import SideCueParams, SideVote

    vote = SideVote.of(SideCueParams(**{k: v for k, v in params.items() if k in SideCueParams.model_fields}))
    if vote is None:
        return track
    vote.samples = dict(samples)
    return vote.apply(track)


@dataclass
class Outcome:
    """One variant on one clip."""

    ev: object          # EvaluationResult of the smoothed track
    raw: object         # EvaluationResult of the track before smoothing
    chain_cpu: float    # s
    mirrored: np.ndarray
    refine_cpu: float   # s
    refine_px: np.ndarray  # per frame mean joint shift of the refiner (NaN where none)
    per_joint_2d: np.ndarray  # (F_valid, 15) px
    track: object = None   # the smoothed track
    gt: object = None      # the clip's ground truth
    raw_track: object = None  # the chained track (before the refiner and the smoother)


def joint_errors_2d_of(track, gt) -> np.ndarray:
    """Per-joint 2D errors (px) of the track's valid frames, (F_valid, 15)."""
    ok = np.asarray(track.valid) & np.isfinite(track.joints_2d).all(axis=(1, 2))
    fi = np.asarray(track.frame_index)[ok]
    return joint_errors_2d(track.joints_2d[ok], gt.joints_2d[fi])


def run_variant(runner: Runner, cfg, data, lib, gt, overrides: dict, refiner, chained: dict) -> Outcome:
    """Chain (reused from ``chained`` when an earlier variant had the same chainer params), refine
    and smooth one captured clip."""
    chain_params = {**cfg.chainer.params, **overrides}
    cat = runner.catalog
    key = repr(sorted(chain_params.items()))
    if key not in chained:
        cls = cat.get("chainer", cfg.chainer.plugin)
        chainer = cls(cls.Params(**chain_params))
        c0 = time.process_time()
        chained[key] = (chainer.chain(data["pools"], data["kept"], lib, fps=data["fps"]), time.process_time() - c0)
    raw, cpu = chained[key]
    chain_track = raw
    plugin, params = (cfg.refiner.plugin, dict(cfg.refiner.params)) if refiner is None else refiner
    rcls = cat.get("refiner", plugin)
    c0 = time.process_time()
    raw = rcls(rcls.Params(**params)).refine(raw, data["refine_kept"], lib, fps=data["fps"])
    rcpu = time.process_time() - c0
    smoother_cls = cat.get("smoother", cfg.smoother.plugin)
    smoother = smoother_cls(smoother_cls.Params(**cfg.smoother.params))
    track = smoother.smooth(raw)
    mir = np.asarray(raw.diagnostics.get("mirrored", np.full(len(raw.valid), np.nan)), float)
    shift = np.asarray(raw.diagnostics.get("refine_px", np.full(len(raw.valid), np.nan)), float)
    return Outcome(evaluate(track, gt), evaluate(raw, gt), cpu, mir, rcpu, shift, joint_errors_2d_of(track, gt), track, gt, chain_track)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"))
    ap.add_argument("--only", action="append", help="suite entry (repeatable; default: three clips)")
    ap.add_argument("--rates", action="append",
                    help="frame rates of the suite copies, comma-separated or repeated (default: 60,30,25)")
    ap.add_argument("--no-valid", action="store_true", help="skip the second set's clips")
    ap.add_argument("--variant", action="append", metavar="NAME",
                    help=f"run only this variant (repeatable; {CUE_OF!r} and {CEILING_OF!r} always run: the cue "
                    "and the swap ceiling are measured on them); default: all")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "refine.md")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    t0, c0 = time.time(), time.process_time()
    load0 = os.getloadavg()
    names = tuple(args.only or DEFAULT_CLIPS)
    unknown = sorted(set(args.variant or ()) - set(VARIANTS))
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    variants = [v for v in VARIANTS if not args.variant or v in {*args.variant, CUE_OF, CEILING_OF}]
    rates = list(dict.fromkeys(int(r) for arg in (args.rates or [",".join(map(str, RATES))]) for r in arg.split(",") if r.strip()))
    runner = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet)
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    base = resolve_config(load_preset("recogpose"), cat)
    clips: list[Clip] = []
    for r in rates:
        d = args.cache / ("suite" if r == 60 else f"suite{r}")
        missing = [n for n in names if not clip_is_current(d / n)]  # synth --suite re-renders older revisions
        if missing:
            cmd = [sys.executable, "-m", "recogpose_registry.cli", "synth", "--suite", str(d), "--quiet"]
            cmd += [] if r == 60 else ["--fps", str(r)]
            for n in missing:
                cmd += ["--only", n]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        clips += [Clip(n, d / n, suite_entry(n).library_clips, f"{r}") for n in names]
    if not args.no_valid:  # the second set's clips of the same motions (bench_additions' seeds and lengths)
        motions = {suite_entry(n).clip.split(":", 1)[1] for n in names}
        for i, motion in enumerate(VALID_CLIPS):
            if motion not in motions:
                continue
            d = args.cache / "valid" / f"{motion}_s{VALID_SEED + i}"
            synth_valid_clip(d, motion, VALID_SEED + i, quiet=True)
            clips.append(Clip(d.name, d, library_clips_for(f"bundled:{motion}"), "60 (second set)"))
    results, agreement = {}, {}
    for clip in clips:
        from types import SimpleNamespace

        cfg = with_library(base, lib_cfg, SimpleNamespace(library_clips=clip.library_clips), cat)
        data, lib, gt = capture(runner, cfg, clip)
        chained: dict = {}
        for v in variants:
            over, refiner = VARIANTS[v]
            results[(clip.name, clip.fps_label, v)] = run_variant(runner, cfg, data, lib, gt, over, refiner, chained)
            if not args.quiet:
                e = results[(clip.name, clip.fps_label, v)].ev
                print(f"{clip.name:<16} {clip.fps_label:<16} {v:<10} {np.nanmean(e.error_3d_cm):6.2f} cm", flush=True)
        for r, m in CUE_RADII:
            agreement[(clip.name, clip.fps_label, (r, m))] = order_cue_agreement(
                data, lib, results[(clip.name, clip.fps_label, CUE_OF)].raw_track, gt, radius=r, min_contrast=m)
    text = report(clips, results, rates, names, variants=variants, cmd="python benchmarks/bench_refine.py " + " ".join(sys.argv[1:] if argv is None else argv),
                  wall=time.time() - t0, cpu=time.process_time() - c0, load=(load0, os.getloadavg()),
                  agreement=agreement)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


def _pool(results, keys, attr="error_3d_cm"):
    v = np.concatenate([getattr(results[k].ev, attr) for k in keys])
    return v[np.isfinite(v)]


def _per_joint(results, keys):
    """Per-joint 3D (cm) and 2D (px) means over the frames of ``keys`` pooled, (15,) each."""
    w3 = [(results[k].ev.per_joint_3d_cm, int(results[k].ev.valid.sum())) for k in keys]
    j3 = sum(p * w for p, w in w3) / max(sum(w for _, w in w3), 1)
    j2 = np.concatenate([results[k].per_joint_2d for k in keys]).mean(axis=0)
    return j3, j2


def report(clips, results, rates, names, *, variants, cmd, wall, cpu, load, agreement) -> str:
    labels = sorted({c.fps_label for c in clips}, key=lambda s: (not s[:2].isdigit(), -int(s.split()[0])))
    lines = ["# After retrieval: frame rate, leg sides, candidate blending and limb refinement", "", f"Command: `{cmd}`", "",
             "Front half of the `recogpose` pipeline run once per clip (leave-one-clip-out library of the ten BVH "
             "clips, Table 2 I density, raster); the chain, the refiner and the smoother re-run per variant "
             "(docs/chaining.md, docs/refinement.md). Errors after smoothing, frames pooled. *mirrored* = frames on "
             "mirrored library entries; *chain ms* / *refine ms* = CPU ms per frame of `chain` (one BLAS thread) "
             "and of the refiner; *shift* = the refiner's mean joint displacement (px).", "",
             "Variants: `main` = the `recogpose` chainer without `rate_normalize`, `swap_repair` and candidate "
             "blending; `+ rate`, `+ swaps only` = one of them; `chained` = both, no blending, no refiner; "
             "`no blend` = the preset without candidate blending (`blend_temperature = 0`: the preset before it); "
             "`blend, no refiner` = the preset's chain with blending, no refiner; `recogpose` = the preset as shipped "
             "(both, blending at T 1000 / 12 cm, and `[refiner] plugin = \"silhouette_fit\"` with its defaults); "
             "`blend T.. r..` = the preset with that blending temperature / radius (cm) (docs/chaining.md, "
             "\"Candidate blending\"); `no velocity` = the preset without the library-velocity term, `no velocity, "
             "power 4` also with Q_mom's rate factor r^4 (the preset before both), `velocity ..` = another velocity "
             "weight (docs/chaining.md, \"Library-velocity term\"). The refiner's `lift = \"shift\"` and the leg-order cue's rows are in the "
             "notes below (earlier runs).", ""]
    lines += ["## Per frame rate", "",
              "| frames | variant | clips | frames | 3D mean cm | 3D median cm | > 10 cm | 2D px | 2D median px | mirrored | "
              "chain CPU ms/frame | refine CPU ms/frame | shift px |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lab in labels:
        cl = [c for c in clips if c.fps_label == lab]
        for v in variants:
            keys = [(c.name, c.fps_label, v) for c in cl]
            e3 = _pool(results, keys)
            e2 = _pool(results, keys, "error_2d_px")
            mir = np.concatenate([results[k].mirrored for k in keys])
            mir = mir[np.isfinite(mir)]
            nfr = sum(len(results[k].mirrored) for k in keys)
            ms = 1000 * sum(results[k].chain_cpu for k in keys) / max(nfr, 1)
            rms = 1000 * sum(results[k].refine_cpu for k in keys) / max(nfr, 1)
            sh = np.concatenate([results[k].refine_px for k in keys])
            sh = f"{np.nanmean(sh):.1f}" if np.isfinite(sh).any() else "-"
            lines.append(f"| {lab} | {v} | {len(cl)} | {e3.size} | {e3.mean():.2f} | {np.median(e3):.2f} | "
                         f"{100 * np.mean(e3 > 10):.1f}% | {e2.mean():.1f} | {np.median(e2):.1f} | {100 * mir.mean():.0f}% | "
                         f"{ms:.1f} | {rms:.1f} | {sh} |")
    lines += ["", "## Per clip (3D mean cm / 2D px)", "",
              "| clip | frames | " + " | ".join(variants) + " |", "|---|---|" + "---|" * len(variants)]
    for c in clips:
        lines.append(f"| {c.name} | {c.fps_label} | " + " | ".join(
            f"{np.nanmean(results[(c.name, c.fps_label, v)].ev.error_3d_cm):.2f} / "
            f"{np.nanmean(results[(c.name, c.fps_label, v)].ev.error_2d_px):.1f}" for v in variants) + " |")
    for title, sel in (("suite clips, all rates", lambda c: not c.fps_label.endswith("(second set)")),
                       ("second set", lambda c: c.fps_label.endswith("(second set)"))):
        cl = [c for c in clips if sel(c)]
        if not cl:
            continue
        pj = {v: _per_joint(results, [(c.name, c.fps_label, v) for c in cl]) for v in variants}
        lines += ["", f"## Per joint, {title} (3D cm / 2D px, frames pooled; 3D above the 8 cm target in bold)", "",
                  "| joint | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
        for j, name in enumerate(HUMANEVA_JOINTS):
            cells = []
            for v in variants:
                a, b = pj[v][0][j], pj[v][1][j]
                cells.append((f"**{a:.1f}**" if a > 8 else f"{a:.1f}") + f" / {b:.1f}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("| **joints above 8 cm** | " + " | ".join(str(int(np.sum(pj[v][0] > 8))) for v in variants) + " |")
    lines += ["", "## 25 / 30 / 60 fps (same motions and cameras; suite clips only)", "",
              "| variant | " + " | ".join(f"{r} fps" for r in rates) + " | worst gap to 60 fps |",
              "|---|" + "---|" * (len(rates) + 1)]
    for v in variants:
        m = {r: _pool(results, [(n, str(r), v) for n in names]).mean() for r in rates}
        gap = max(abs(m[r] - m[60]) for r in rates) if 60 in m else float("nan")
        lines.append(f"| {v} | " + " | ".join(f"{m[r]:.2f}" for r in rates) + f" | {gap:.2f} cm |")
    lines += ceiling_report(clips, results)
    lines += cue_report(clips, results, agreement)
    lines += ["", "## Notes", "",
              "- `+ rate` changes nothing at 60 fps (bit for bit: the scale is 1); `+ swaps only` repairs with "
              "Q_mom at the library's spacing too, so it differs from `chained` only in the chain itself.",
              "- The leg-side repair fixes runs the chain enters or leaves abruptly (the legs' velocities reverse "
              "there). A *stutter-step* that the chain enters smoothly (the legs drift into the exchanged "
              "phase, little change of momentum) is left: it needs a model of the gait cycle's regularity, "
              "which is not built.", ""]
    lines += NOTES
    lines += ["", f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {wall / 60:.1f} min wall, "
              f"{cpu / 60:.1f} min CPU (this process; captures cached earlier are reused); load average "
              f"{load[0][0]:.1f} at the start, {load[1][0]:.1f} at the end, on 2 shared cores.", ""]
    return "\n".join(lines)


#: notes on the refiner's figures
NOTES: list[str] = [
    "- The refiner (`no blend` against `chained`, and `recogpose` against `blend, no refiner`: the same chains) moves the limb joints in the image plane "
    "only (docs/refinement.md); the per-joint tables show where it helps in 2D and what that does to the "
    "root-relative 3D error. Its defaults (`boundary_sigma = 0.005`, `prior_sigma = 0.08`, `lift = \"direction\"`) "
    "were chosen on clips of the second set (walk_01_s7000, run_01_s7005, walk_05_s7004), never on the suite, "
    "so the second set is not held out for these three choices; the other params are as first set.",
    "- (earlier run, before candidate blending) `refine (shift)` moves the 3D joints by the 2D displacements (over the image scale): the fitted 2D lengths "
    "carry the clothing and the registration's scale, which are not the skeleton's. On the second set it loses "
    "0.3 cm in 3D to the default `lift = \"direction\"` (bones turned to the fitted directions, lengths kept); on "
    "the suite it is 0.0-0.1 cm better; the 2D is the same. `lift = \"bone_length\"` (image-plane length turned "
    "into depth) measured 0.8-1.0 cm worse than `shift` in a first run.",
]


# ----------------------------------------------------------------- the ceiling of side swaps
_HE = {n: i for i, n in enumerate(HUMANEVA_JOINTS)}
#: swap hypotheses of a track's 15 joints measured against the truth (the ceiling of swap repair)
HYPOTHESES = ("legs", "arms", "legs + arms", "mirror")


def _mirror(j3, j2):
    """The mirror line-of-sight inverse: depth negated and the sides' labels exchanged (same image)."""
    perm = [_HE[n.replace("l_", "#").replace("r_", "l_").replace("#", "r_")] for n in HUMANEVA_JOINTS]
    out3 = j3[:, perm].copy()
    out3[..., 2] *= -1.0
    return out3, j2[:, perm]


def swap_hypotheses(track) -> dict:
    """Track copies with the sides exchanged per :data:`HYPOTHESES` (every valid frame)."""
    j3, j2 = np.nan_to_num(track.joints_3d), np.nan_to_num(track.joints_2d)
    from recogpose_plugins.chaining._side_cue import exchange_sides

    legs = exchange_sides(j3, j2, arms=False)
    arms = exchange_sides(j3, j2, legs=False)
    both = exchange_sides(j3, j2)
    out = {}
    for name, (a, b) in zip(HYPOTHESES, (legs, arms, both, _mirror(j3, j2))):
        ok = np.asarray(track.valid)[:, None, None]
        out[name] = replace(track, joints_3d=np.where(ok, a, track.joints_3d), joints_2d=np.where(ok, b, track.joints_2d))
    return out


@dataclass
class Ceiling:
    """How much per-frame side swaps could recover on one clip (against the truth)."""

    closer: dict          # hypothesis -> fraction of valid frames where it is closer in 3D than the output
    oracle: object        # EvaluationResult of the per-frame best of output / legs / arms / legs + arms / mirror
    oracle_legs: object   # EvaluationResult of the per-frame best of output / legs
    oracle_2d: np.ndarray  # (F_valid, 15) px of the oracle


#: the variant whose chain (without the leg-side repair) the leg-order cue is judged on
CUE_OF = "+ rate"
#: (radius, min_contrast) settings of the cue judged
CUE_RADII = ((0.03, 0.0), (0.06, 0.0), (0.04, 0.02))


def order_cue_agreement(data, lib, track, gt, *, radius: float, min_contrast: float = 0.0) -> tuple[int, int, int, int]:
    """How often the leg-order cue's verdict on the chained poses agrees with the truth.

    Per frame (after a chained frame), the cue's verdict is the sign of
    ``Q_order(exchanged, exchanged) - Q_order(kept, kept)`` (plugins/chaining/_leg_order.py) and the
    truth's the sign of the 3D error of the legs-exchanged output minus the output's. Counted where
    the cue says something (``|difference| > 1e-4`` body heights) and the truth differs by more than
    2 cm. Returns ``(frames counted, frames agreeing, of them frames where the exchanged legs are closer,
    frames where the cue says so too)``.
    """
    from recogpose_plugins.chaining._leg_order import leg_order_cost
    from recogpose_plugins.chaining._swaps import leg_swap

    fi = np.asarray(track.frame_index)
    e0 = evaluate(track, gt).error_3d_cm[fi]
    e1 = evaluate(swap_hypotheses(track)["legs"], gt).error_3d_cm[fi]
    ent, mir = track.diagnostics["entry"], track.diagnostics["mirrored"]
    n = agree = n_swap = hit = 0
    prev = None
    for f, pool in enumerate(data["pools"]):
        if not track.valid[f] or pool is None:
            prev = None
            continue
        c = int(np.flatnonzero((pool.entries == ent[f]) & (pool.mirrored == bool(mir[f])))[0])
        j = lib.joints_camera(pool.entries[c:c + 1], pool.mirrored[c:c + 1])
        hyp, reg = np.concatenate([j, leg_swap(j)]), pool.registration[c]
        smp = data["kept"][f]
        if prev is not None:
            q = leg_order_cost(smp.points, smp.flow, smp.height, joints_prev=prev[0], reg_prev=prev[1], joints_cur=hyp,
                               reg_cur=reg, radius=radius, min_contrast=min_contrast)
            dq, de = q[1, 1] - q[0, 0], e1[f] - e0[f]
            if abs(dq) > 1e-4 and abs(de) > 2.0:
                n += 1
                agree += int(np.sign(dq) == np.sign(de))
                n_swap += int(de < 0)
                hit += int(de < 0 and dq < 0)
        prev = (hyp, reg)
    return n, agree, n_swap, hit


def cue_report(clips, results, agreement) -> list[str]:
    lines = ["", f"## The leg-order cue's verdict against the truth (chain of `{CUE_OF}`, before any repair)", "",
             "Frames where the cue says something and the truth differs by more than 2 cm "
             "(`order_cue_agreement`), per setting (radius, min_contrast): *agree / frames*, and in brackets the "
             "frames where the exchanged legs are closer (the ones a repair must find) on which the cue says so too. "
             "A cue to repair the sides needs well above 0.5 on both.", "",
             "| clip | " + " | ".join(f"radius {r}, contrast {m}" for r, m in CUE_RADII) + " |",
             "|---|" + "---|" * len(CUE_RADII)]
    tot = {r: np.zeros(4, np.int64) for r in CUE_RADII}

    def cell(v):
        return f"{v[1]} / {v[0]} ({v[1] / max(v[0], 1):.2f}) [{v[3]} of {v[2]}]"

    for c in clips:
        cells = []
        for r in CUE_RADII:
            v = np.array(agreement[(c.name, c.fps_label, r)])
            tot[r] += v
            cells.append(cell(v))
        lines.append(f"| {c.name} ({c.fps_label}) | " + " | ".join(cells) + " |")
    lines.append("| **all** | " + " | ".join(cell(tot[r]) for r in CUE_RADII) + " |")
    return lines


def ceiling_report(clips, results) -> list[str]:
    """The swap ceiling section: per clip, and per joint pooled (suite / second set)."""
    ceil = {(c.name, c.fps_label): swap_ceiling(results[(c.name, c.fps_label, CEILING_OF)].track,
                                                 results[(c.name, c.fps_label, CEILING_OF)].gt) for c in clips}
    lines = ["", f"## The ceiling of side swaps (on the `{CEILING_OF}` tracks, against the truth)", "",
             "Per frame, the output with its legs' sides exchanged (each leg mirrored through the sagittal plane onto "
             "the other hip, as the repair's hypothesis), the arms' (through the shoulders' plane), both, and the whole "
             "body's mirror line-of-sight inverse (depth negated, sides renamed): the fraction of frames where each is "
             "closer to the truth in 3D than the output, and the error of an oracle that picks per frame the best of "
             "the output and its legs-exchanged copy (*legs oracle*) or of all five (*oracle*). It bounds what any "
             "swap repair can recover.", "",
             "| clip | frames | output cm | > 10 cm | legs closer | arms closer | legs + arms closer | mirror closer | "
             "legs oracle cm | > 10 cm | oracle cm | oracle median | > 10 cm | output px | oracle px |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def row(label, keys):
        e0 = np.concatenate([results[(*k, CEILING_OF)].ev.error_3d_cm for k in keys])
        el = np.concatenate([ceil[k].oracle_legs.error_3d_cm for k in keys])
        eo = np.concatenate([ceil[k].oracle.error_3d_cm for k in keys])
        p0 = np.concatenate([results[(*k, CEILING_OF)].ev.error_2d_px for k in keys])
        po = np.concatenate([ceil[k].oracle.error_2d_px for k in keys])
        e0, el, eo, p0, po = (v[np.isfinite(v)] for v in (e0, el, eo, p0, po))
        nv = [int(np.isfinite(results[(*k, CEILING_OF)].ev.error_3d_cm).sum()) for k in keys]
        closer = {h: sum(ceil[k].closer[h] * n for k, n in zip(keys, nv)) / max(sum(nv), 1) for h in HYPOTHESES}
        return (f"| {label} | {e0.size} | {e0.mean():.2f} | {100 * np.mean(e0 > 10):.1f}% | "
                + " | ".join(f"{100 * closer[h]:.0f}%" for h in HYPOTHESES)
                + f" | {el.mean():.2f} | {100 * np.mean(el > 10):.1f}% | {eo.mean():.2f} | {np.median(eo):.2f} | "
                f"{100 * np.mean(eo > 10):.1f}% | {p0.mean():.1f} | {po.mean():.1f} |")

    for c in clips:
        lines.append(row(f"{c.name} ({c.fps_label})", [(c.name, c.fps_label)]))
    groups = [(lab, [(c.name, c.fps_label) for c in clips if c.fps_label == lab])
              for lab in dict.fromkeys(c.fps_label for c in clips)]
    for lab, keys in groups:
        lines.append(row(f"**all {lab}**", keys))
    lines += ["", "Per joint, output -> oracle (3D cm / 2D px, frames pooled):", "",
              "| joint | " + " | ".join(lab for lab, _ in groups) + " |", "|---|" + "---|" * len(groups)]
    pj = {}
    for lab, keys in groups:
        w = [int(ceil[k].oracle.valid.sum()) for k in keys]
        o3 = sum(ceil[k].oracle.per_joint_3d_cm * n for k, n in zip(keys, w)) / max(sum(w), 1)
        o2 = np.concatenate([ceil[k].oracle_2d for k in keys]).mean(axis=0)
        pj[lab] = (_per_joint(results, [(*k, CEILING_OF) for k in keys]), (o3, o2))
    for j, name in enumerate(HUMANEVA_JOINTS):
        lines.append(f"| {name} | " + " | ".join(
            f"{pj[lab][0][0][j]:.1f} -> {pj[lab][1][0][j]:.1f} / {pj[lab][0][1][j]:.1f} -> {pj[lab][1][1][j]:.1f}"
            for lab, _ in groups) + " |")
    return lines


def swap_ceiling(track, gt) -> Ceiling:
    base = evaluate(track, gt)
    hyp = swap_hypotheses(track)
    evs = {k: evaluate(t, gt) for k, t in hyp.items()}
    fi = np.asarray(track.frame_index)
    ok = base.valid[fi]
    e0 = base.error_3d_cm[fi]
    closer = {k: float(np.mean(evs[k].error_3d_cm[fi][ok] < e0[ok])) if ok.any() else float("nan") for k in hyp}

    def best(names):
        errs = np.stack([e0] + [evs[k].error_3d_cm[fi] for k in names])
        pick = np.argmin(np.where(np.isfinite(errs), errs, np.inf), axis=0)
        tracks = [track] + [hyp[k] for k in names]
        j3 = np.stack([t.joints_3d for t in tracks])[pick, np.arange(len(fi))]
        j2 = np.stack([t.joints_2d for t in tracks])[pick, np.arange(len(fi))]
        return replace(track, joints_3d=j3, joints_2d=j2)

    full = best(HYPOTHESES)
    return Ceiling(closer, evaluate(full, gt), evaluate(best(("legs",)), gt), joint_errors_2d_of(full, gt))


if __name__ == "__main__":
    raise SystemExit(main())
