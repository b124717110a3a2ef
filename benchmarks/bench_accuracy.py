"""Accuracy of the ``recogpose`` preset's back half (chain, refiner, smoother) before and after a
change of its params, per joint, on the suite at 60 / 30 / 25 fps and on the second set.

The front half of each clip (segmentation, flow, features, retrieval) is captured once by
``bench_refine.capture`` (cached under ``cache/bench_refine``, shared with that benchmark); per
variant only the chain, the refiner and the smoother run (:data:`VARIANTS`: params over the
preset's, per stage). Errors after smoothing, frames pooled: mean, median, frames above 10 cm,
2D, per-joint 3D means, the per-clip means, and where the limb joints' error is (``joint_decomposition``:
the chain before the refiner, the image and depth components, the sides, bone-length and 2D-direction
oracles).

    python benchmarks/bench_accuracy.py --cache /work/cache-accuracy [--rates 60,30,25] [--no-valid]

Writes ``docs/bench/accuracy.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_additions import VALID_CLIPS, VALID_SEED, synth_valid_clip  # noqa: E402
from bench_refine import DEFAULT_CLIPS, Clip, capture, joint_errors_2d_of, with_side_vote  # noqa: E402
from bench_tracking import Runner, with_library  # noqa: E402

from recogpose_core import HUMANEVA_JOINTS, HUMANEVA_PARENTS  # noqa: E402
from recogpose_core.body import rotation_y  # noqa: E402
from recogpose_core.evaluation import evaluate, evaluation_rotation_deg  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.synth import library_clips_for, suite_entry  # noqa: E402
from recogpose_registry._config import load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: variant -> {stage table: params over the preset's}
VARIANTS: dict[str, dict[str, dict]] = {
    "no turn prior": {"refiner": {"turn_sigma_deg": None}},
    "turn prior, arms only": {"refiner": {"turn_bones": "arms"}},
    "turn prior 20 deg": {"refiner": {"turn_sigma_deg": 20.0}},
    "recogpose": {},
}
#: the per-joint and per-clip tables compare these two
PAIR = ("no turn prior", "recogpose")
#: ceilings (not params): the ``PAIR[0]`` track after the refiner with each frame's, or each gait
#: half-cycle's, limb sides chosen by the truth (:func:`truth_sides`), then smoothed
CEILINGS = {"truth sides, per frame": "frame", "truth sides, per half-cycle": "half-cycle"}


def clip_sets(cache: Path, rates, *, valid: bool) -> list[Clip]:
    """The suite's three default clips at each rate (already synthesized by bench_refine) and the
    second set's clips of the same motions (synthesized here when missing or older)."""
    clips = []
    for r in rates:
        d = cache / ("suite" if r == 60 else f"suite{r}")
        missing = [n for n in DEFAULT_CLIPS if not (d / n / "gt.json").is_file()]
        if missing:
            raise SystemExit(f"{d}: no clips {missing}; run benchmarks/bench_refine.py --cache {cache} --rates {r} first")
        clips += [Clip(n, d / n, suite_entry(n).library_clips, f"{r}") for n in DEFAULT_CLIPS]
    if valid:
        motions = {suite_entry(n).clip.split(":", 1)[1] for n in DEFAULT_CLIPS}
        for i, motion in enumerate(VALID_CLIPS):
            if motion in motions:
                d = cache / "valid" / f"{motion}_s{VALID_SEED + i}"
                synth_valid_clip(d, motion, VALID_SEED + i, quiet=True)
                clips.append(Clip(d.name, d, library_clips_for(f"bundled:{motion}"), "second set"))
    return clips


def run_clip(runner: Runner, cfg, clip: Clip) -> dict:
    """Every variant on one captured clip: variant -> (EvaluationResult, per-joint 2D (F, 15), CPU s of its
    chain, refiner and smoother)."""
    data, lib, gt = capture(runner, cfg, clip)
    cat = runner.catalog
    chained: dict = {}
    # frames the front left without a pose (on these clips the target rule's partial frames)
    out = {"no pose": sum(p is None or len(p) == 0 for p in data["pools"])}
    for name, over in VARIANTS.items():
        params = {t: {**getattr(cfg, t).params, **over.get(t, {})} for t in ("chainer", "refiner", "smoother")}
        key = repr(sorted((k, v) for k, v in params["chainer"].items() if not k.startswith("side_cue")))
        if key not in chained:  # a chain shared by variants runs once; each variant is charged its CPU
            cls = cat.get("chainer", cfg.chainer.plugin)
            c0 = time.process_time()
            track = cls(cls.Params(**params["chainer"])).chain(data["pools"], data["kept"], lib, fps=data["fps"])
            chained[key] = (track, time.process_time() - c0)
        chain, chain_cpu = chained[key]
        c0 = time.process_time()
        rcls = cat.get("refiner", cfg.refiner.plugin)
        raw = rcls(rcls.Params(**params["refiner"])).refine(chain, data["refine_kept"], lib, fps=data["fps"])
        if name == PAIR[0]:
            out["cue"] = side_cue_truth(raw, gt, data["side_samples"])
            for cname, per in CEILINGS.items():
                c1 = time.process_time()
                scls = cat.get("smoother", cfg.smoother.plugin)
                track = scls(scls.Params(**params["smoother"])).smooth(truth_sides(raw, gt, per=per))
                out[cname] = (evaluate(track, gt), joint_errors_2d_of(track, gt), time.process_time() - c1)
        if params["chainer"].get("side_cue", False):  # the pipeline's side vote, after the refiner
            raw = with_side_vote(raw, params["chainer"], data["side_samples"])
        scls = cat.get("smoother", cfg.smoother.plugin)
        track = scls(scls.Params(**params["smoother"])).smooth(raw)
        out[name] = (evaluate(track, gt), joint_errors_2d_of(track, gt), chain_cpu + time.process_time() - c0)
        if name == PAIR[1]:
            unrefined = scls(scls.Params(**params["smoother"])).smooth(chain)
            out["decomposition"] = {"chain": joint_decomposition(unrefined, gt), "refined": joint_decomposition(track, gt)}
    return out


def joint_decomposition(track, gt) -> dict[str, np.ndarray]:
    """Where each joint's 3D error is, on the track's valid frames.

    Parameters
    ----------
    track : PoseTrack
    gt : GroundTruth

    Returns
    -------
    dict of ndarray, each of shape (F_valid, 15)
        ``error`` the root-relative 3D error (cm, as :func:`evaluate`); ``in_image`` and ``depth``
        its components across and along the track's line of sight (the truth turned into the
        track's camera-aligned axes by the evaluation's rotation); ``px`` the 2D error; ``sides``
        the error with each frame's legs and arms named by the truth (each pair exchanged,
        ``exchange_sides``, where that lowers its summed 3D error); ``bones`` the track's bone
        directions on the truth's bone lengths; ``directions`` the track's bones turned to the
        truth's image-plane directions, keeping their image-plane lengths and depth steps (what a
        perfect 2D fit gives under ``lift = "direction"``).
    """
    from recogpose_plugins.chaining._side_cue import exchange_sides

    ok = np.asarray(track.valid, bool) & np.isfinite(track.joints_3d).all(axis=(1, 2))
    fi = np.asarray(track.frame_index)[ok]
    j3, j2 = np.asarray(track.joints_3d, np.float64)[ok], np.asarray(track.joints_2d, np.float64)[ok]

    def relative(t):
        g = gt.joints_3d[fi] - gt.joints_3d[fi][:, :1]
        g = np.einsum("fji,fkj->fki", rotation_y(evaluation_rotation_deg(gt)[fi]), g)  # the truth in the track's axes
        return t - t[:, :1], g

    t, g = relative(j3)
    e = t - g
    out = {"error": np.linalg.norm(e, axis=-1), "in_image": np.linalg.norm(e[..., :2], axis=-1),
           "depth": np.abs(e[..., 2]), "px": np.linalg.norm(j2 - gt.joints_2d[fi], axis=-1)}
    sides = out["error"].copy()
    for legs in (True, False):
        x3 = exchange_sides(j3, j2, legs=legs, arms=not legs)[0]
        ex = np.linalg.norm(relative(x3)[0] - g, axis=-1)
        cols = [HUMANEVA_JOINTS.index(f"{s_}_{j}") for s_ in "lr"
                for j in (("hip", "knee", "ankle") if legs else ("shoulder", "elbow", "wrist"))]
        better = ex[:, cols].sum(1) < out["error"][:, cols].sum(1)
        sides[np.ix_(better, cols)] = ex[np.ix_(better, cols)]
    out["sides"] = sides
    bones, dirs = np.zeros_like(t), np.zeros_like(t)
    for j, p in enumerate(HUMANEVA_PARENTS):
        if p < 0:
            continue
        st, sg = t[:, j] - t[:, p], g[:, j] - g[:, p]
        unit = st / np.maximum(np.linalg.norm(st, axis=1, keepdims=True), 1e-9)
        bones[:, j] = bones[:, p] + unit * np.linalg.norm(sg, axis=1, keepdims=True)
        planar = np.linalg.norm(st[:, :2], axis=1, keepdims=True)
        turned = st.copy()
        turned[:, :2] = sg[:, :2] / np.maximum(np.linalg.norm(sg[:, :2], axis=1, keepdims=True), 1e-9) * planar
        dirs[:, j] = dirs[:, p] + turned
    out["bones"] = np.linalg.norm(bones - g, axis=-1)
    out["directions"] = np.linalg.norm(dirs - g, axis=-1)
    return out


def truth_sides(track, gt, *, per: str = "frame"):
    """The track with its limb sides (legs and arms together, ``exchange_sides``) chosen by the
    truth: per frame, or per unit of the side vote (the gait half-cycles between the ankles'
    crossings in the image, of each run of valid frames: ``crossing_starts``), the naming with
    the smaller 3D error (summed over the unit). A ceiling of any side cue, not a method.

    Parameters
    ----------
    track : PoseTrack
    gt : GroundTruth
    per : {"frame", "half-cycle"}

    Returns
    -------
    PoseTrack
        With diagnostics ``side_exchanged`` (1 on exchanged frames, NaN on invalid ones).
    """
    from recogpose_plugins.chaining._side_cue import crossing_starts

    if per not in ("frame", "half-cycle"):
        raise ValueError(f"per must be 'frame' or 'half-cycle', got {per!r}")
    ok = np.asarray(track.valid, bool)
    j3, j2 = np.array(track.joints_3d, np.float64), np.array(track.joints_2d, np.float64)
    x3, x2, keep, ex = _exchanged_errors(track, gt)
    keep, ex = np.nan_to_num(keep, nan=0.0), np.nan_to_num(ex, nan=0.0)
    if per == "frame":
        swap = ok & (ex < keep)
    else:
        starts = crossing_starts(j2, ok, np.asarray(track.frame_index))
        bounds = np.concatenate([np.flatnonzero((starts > 0) | ~ok), [len(ok)]])
        swap = np.zeros(len(ok), bool)
        for a, b in zip(bounds[:-1], bounds[1:]):
            swap[a:b] = ok[a:b] & (ex[a:b].sum() < keep[a:b].sum())
    j3[swap], j2[swap] = x3[swap], x2[swap]
    diag = dict(track.diagnostics)
    diag["side_exchanged"] = np.where(ok, swap.astype(np.float64), np.nan)
    return replace(track, joints_3d=j3, joints_2d=j2, diagnostics=diag)


def _exchanged_errors(track, gt):
    """The track's joints with the limb sides of its valid frames exchanged (``exchange_sides``)
    and the 3D error of each row, as named and exchanged: ``(joints_3d, joints_2d, keep, ex)``,
    the errors (rows,) cm, NaN where the track is not valid (a target rule may leave frames out)."""
    from recogpose_plugins.chaining._side_cue import exchange_sides

    ok = np.asarray(track.valid, bool)
    x3, x2 = np.array(track.joints_3d, np.float64), np.array(track.joints_2d, np.float64)
    x3[ok], x2[ok] = exchange_sides(x3[ok], x2[ok])
    fi = np.asarray(track.frame_index)
    keep = evaluate(track, gt).error_3d_cm[fi]
    ex = evaluate(replace(track, joints_3d=x3, joints_2d=x2), gt).error_3d_cm[fi]
    return x3, x2, keep, ex


def side_cue_truth(track, gt, samples, *, margin_cm: float = 2.0) -> tuple[int, int]:
    """The side vote's per-frame cue on the track's own legs against the truth: frames where the
    cue gives a vote and the track or its limbs-exchanged copy (``exchange_sides``) is closer to the
    truth in 3D by more than ``margin_cm``; of them, those whose vote's sign agrees. (judged, agreeing)."""
    from recogpose_plugins.chaining._side_cue import SideCueParams, SideVote

    vote = SideVote(SideCueParams(side_cue=True))
    vote.samples = dict(samples)
    v = vote.votes(track)
    keep, ex = _exchanged_errors(track, gt)[2:]
    right, wrong = keep < ex - margin_cm, ex < keep - margin_cm
    judged = (v != 0) & (right | wrong)
    return int(judged.sum()), int((judged & (((v > 0) & right) | ((v < 0) & wrong))).sum())


def demo_ceilings(folder: Path) -> list[str]:
    """The side ceilings of one ``recogpose demo`` output folder: its track (``track.json``, after
    the smoother) against its clip's truth (``clip/``), as tracked and with the sides chosen by the
    truth (:func:`truth_sides`, here after the smoother). Table rows."""
    from recogpose_core import read_track
    from recogpose_core.synth import load_ground_truth

    track, gt = read_track(folder / "track.json"), load_ground_truth(folder / "clip")
    rows = []
    for name, t in (("as tracked", track), *((c, truth_sides(track, gt, per=p)) for c, p in CEILINGS.items())):
        ev = evaluate(t, gt)
        e3, e2 = ev.error_3d_cm[ev.valid], ev.error_2d_px[ev.valid]
        pj = ev.per_joint_3d_cm
        ank = [pj[HUMANEVA_JOINTS.index(j)] for j in ("l_ankle", "r_ankle")]
        wri = [pj[HUMANEVA_JOINTS.index(j)] for j in ("l_wrist", "r_wrist")]
        n_ex = int(np.nansum(t.diagnostics.get("side_exchanged", np.zeros(1))))
        rows.append(f"| {folder.name} | {name} | {e3.size} | {e3.mean():.2f} | {e2.mean():.1f} | {100 * np.mean(e3 > 10):.1f}% | "
                    f"{min(ank):.1f}-{max(ank):.1f} | {min(wri):.1f}-{max(wri):.1f} | {n_ex} |")
    return rows


def _pooled(results, keys):
    e3 = np.concatenate([results[k][0].error_3d_cm for k in keys])
    e2 = np.concatenate([results[k][0].error_2d_px for k in keys])
    return e3[np.isfinite(e3)], e2[np.isfinite(e2)]


def _per_joint(results, keys) -> np.ndarray:
    """Per-joint 3D means (cm) over the valid frames of ``keys`` pooled, (15,)."""
    w = [int(results[k][0].valid.sum()) for k in keys]
    return sum(results[k][0].per_joint_3d_cm * n for k, n in zip(keys, w)) / max(sum(w), 1)


def decomposition_report(clips, decomp) -> list[str]:
    """The table of :func:`joint_decomposition` per set: the limb joints' pooled means."""
    labels = list(dict.fromkeys(c.fps_label for c in clips))
    lines = ["", f"## Where the limb joints' error is (`{PAIR[1]}`, after the smoother; `joint_decomposition`)", "",
             "3D cm unless said. `chain`: the chained poses smoothed without the refiner; `refined`: the track; "
             "`in image` / `depth`: the refined error's components across / along the line of sight; `px`: 2D "
             "error, chain -> refined; the last three are oracles on the refined track (each needs the truth): "
             "legs and arms named by the truth per frame, the truth's bone lengths, the truth's image-plane "
             "bone directions (a perfect 2D fit).", "",
             "| set | joint | chain | refined | in image | depth | px | truth's sides | truth's bones | truth's directions |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    joints = ("head", "l_elbow", "r_elbow", "l_wrist", "r_wrist", "l_knee", "r_knee", "l_ankle", "r_ankle")
    for lab in labels:
        keys = [(c.name, lab) for c in clips if c.fps_label == lab and (c.name, lab) in decomp]
        if not keys:
            continue

        def pooled(which, what):
            return np.concatenate([decomp[k][which][what] for k in keys]).mean(axis=0)

        cols = {"chain": pooled("chain", "error"), "px0": pooled("chain", "px"),
                **{w: pooled("refined", w) for w in ("error", "in_image", "depth", "px", "sides", "bones", "directions")}}
        for name in joints:
            j = HUMANEVA_JOINTS.index(name)
            lines.append(f"| {lab} | {name} | {cols['chain'][j]:.1f} | {cols['error'][j]:.1f} | {cols['in_image'][j]:.1f} | "
                         f"{cols['depth'][j]:.1f} | {cols['px0'][j]:.1f} -> {cols['px'][j]:.1f} | {cols['sides'][j]:.1f} | "
                         f"{cols['bones'][j]:.1f} | {cols['directions'][j]:.1f} |")
    return lines


def report(clips, results, *, cue=None, missing=None, decomp=None, cmd: str, wall: float, cpu: float, load) -> str:
    labels = list(dict.fromkeys(c.fps_label for c in clips))
    lines = ["# Accuracy: the recogpose preset's back half before and after", "", f"Command: `{cmd}`", "",
             "Front half of `recogpose` captured once per clip (`bench_refine.capture`, leave-one-clip-out "
             "library of the ten BVH clips, Table 2 I density, raster); per variant the chain, the refiner and "
             "the smoother re-run. Errors after smoothing, frames pooled. Variants: "
             + "; ".join(f"`{v}` = " + (", ".join(f"[{t}] " + ", ".join(f"{k} = " + (f'"{x}"' if isinstance(x, str) else "none" if x is None else f"{x:g}") for k, x in p.items())
                                                   for t, p in over.items()) or "the preset as shipped")
                         for v, over in VARIANTS.items()) + ".", "",
             "## Pooled", "",
             "| set | variant | frames | 3D mean cm | 3D median cm | > 10 cm | 2D px | joints > 8 cm | back-half CPU ms/frame |",
             "|---|---|---|---|---|---|---|---|---|"]
    for lab in labels:
        cl = [c for c in clips if c.fps_label == lab]
        for v in [*VARIANTS, *CEILINGS]:
            keys = [(c.name, lab, v) for c in cl]
            e3, e2 = _pooled(results, keys)
            nfr = sum(results[k][0].n_frames for k in keys)
            ms = 1000 * sum(results[k][2] for k in keys) / max(nfr, 1)
            lines.append(f"| {lab} | {v} | {e3.size} | {e3.mean():.2f} | {np.median(e3):.2f} | "
                         f"{100 * np.mean(e3 > 10):.1f}% | {e2.mean():.1f} | {int(np.sum(_per_joint(results, keys) > 8))} | "
                         f"{ms:.0f} |")
    if missing:
        lines += ["", "Frames without a pose from the front half (the target rule's `partial` frames on these clips; "
                  "not counted above): " + "; ".join(
                      f"{lab} {sum(n for k, n in missing.items() if k[1] == lab)} ("
                      + ", ".join(f"{k[0]} {n}" for k, n in missing.items() if k[1] == lab and n) + ")" for lab in labels) + "."]
    if cue:
        lines += ["", "The side vote's per-frame cue on the track's own legs (`side_cue_truth`: frames where it votes and "
                  "the track or its limbs-exchanged copy is closer to the truth in 3D by more than 2 cm; on the "
                  f"`{PAIR[0]}` tracks): " + "; ".join(
                      f"{lab} {sum(cue[k][1] for k in cue if k[1] == lab)} of {sum(cue[k][0] for k in cue if k[1] == lab)}"
                      for lab in labels) + " agree ("
                  + ", ".join(f"{k[0]} {lab_a}/{lab_n}" for k, (lab_n, lab_a) in cue.items() if k[1] == labels[0]) + f" at {labels[0]})."]
    lines += ["", f"## Side ceilings (the `{PAIR[0]}` track with its limb sides chosen by the truth, `truth_sides`)", "",
              "| set | track | 3D mean cm | 2D px | > 10 cm | ankles cm | wrists cm |", "|---|---|---|---|---|---|---|"]
    ends = [[HUMANEVA_JOINTS.index(f"{s}_{j}") for s in "lr"] for j in ("ankle", "wrist")]
    for lab in labels:
        cl = [c for c in clips if c.fps_label == lab]
        for v in (PAIR[0], *CEILINGS):
            keys = [(c.name, lab, v) for c in cl]
            e3, e2 = _pooled(results, keys)
            pj = _per_joint(results, keys)
            lines.append(f"| {lab} | {v} | {e3.mean():.2f} | {e2.mean():.1f} | {100 * np.mean(e3 > 10):.1f}% | "
                         + " | ".join(f"{pj[j].min():.1f}-{pj[j].max():.1f}" for j in ends) + " |")
    a, b = PAIR
    lines += ["", f"## Per joint (3D cm, `{a}` -> `{b}`; above the 8 cm target in bold)", "",
              "| joint | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    pj = {lab: [_per_joint(results, [(c.name, lab, v) for c in clips if c.fps_label == lab]) for v in PAIR]
          for lab in labels}

    def cell(x):
        return f"**{x:.1f}**" if x > 8 else f"{x:.1f}"

    for j, name in enumerate(HUMANEVA_JOINTS):
        lines.append(f"| {name} | " + " | ".join(f"{cell(pj[lab][0][j])} -> {cell(pj[lab][1][j])}" for lab in labels) + " |")
    if decomp:
        lines += decomposition_report(clips, decomp)
    lines += ["", "## Per clip (3D mean / median cm, > 10 cm, 2D px)", "",
              "| clip | set | " + " | ".join(VARIANTS) + " |", "|---|---|" + "---|" * len(VARIANTS)]
    for c in clips:
        cells = []
        for v in VARIANTS:
            e3, e2 = _pooled(results, [(c.name, c.fps_label, v)])
            cells.append(f"{e3.mean():.2f} / {np.median(e3):.2f} / {100 * np.mean(e3 > 10):.0f}% / {e2.mean():.1f}")
        lines.append(f"| {c.name} | {c.fps_label} | " + " | ".join(cells) + " |")
    lines += ["", f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {wall / 60:.1f} min wall, "
              f"{cpu / 60:.1f} min CPU (this process); load average {load[0][0]:.1f} at the start, "
              f"{load[1][0]:.1f} at the end, on 2 shared cores.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"))
    ap.add_argument("--rates", default="60,30,25", help="frame rates of the suite copies, comma-separated")
    ap.add_argument("--no-valid", action="store_true", help="skip the second set's clips")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "accuracy.md")
    ap.add_argument("--demo", type=Path, nargs="+", default=None, metavar="DIR",
                    help="only the side ceilings of these `recogpose demo` output folders (demo_ceilings), printed")
    ap.add_argument("--target-param", action="append", default=[], metavar="KEY=VALUE",
                    help="a [segmenter.target] param over the preset's (the front half: captured again), repeatable")
    ap.add_argument("--variants", default=None, metavar="A,B",
                    help=f"only these variants (comma-separated; {', '.join(PAIR)} always), default all")
    args = ap.parse_args(argv)
    if args.variants:
        keep = {v.strip() for v in args.variants.split(",")} | set(PAIR)
        unknown = keep - set(VARIANTS)
        if unknown:
            raise SystemExit(f"--variants: unknown {sorted(unknown)}; known: {', '.join(VARIANTS)}")
        for v in [v for v in VARIANTS if v not in keep]:
            del VARIANTS[v]
    if args.demo:
        print("| output | track | frames | 3D mean cm | 2D px | > 10 cm | ankles cm | wrists cm | frames exchanged |")
        print("|---|---|---|---|---|---|---|---|---|")
        for d in args.demo:
            print("\n".join(demo_ceilings(d)))
        return 0
    t0, c0, load0 = time.time(), time.process_time(), os.getloadavg()
    rates = [int(r) for r in args.rates.split(",") if r.strip()]
    runner = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=False)
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    preset = load_preset("recogpose")
    if args.target_param:  # the target rule's params over the preset's (e.g. max_split_gap=0.1), before resolving
        from recogpose_registry._config import StageTable
        over = {}
        for kv in args.target_param:
            k, sep, v = kv.partition("=")
            if not sep:
                raise SystemExit(f"--target-param: expected KEY=VALUE, got {kv!r}")
            over[k.strip()] = float(v)
        seg = preset.segmenter
        preset = preset.model_copy(update={"segmenter": StageTable(
            plugin=seg.plugin, **{**seg.params, "target": {**seg.params.get("target", {}), **over}})})
    base = resolve_config(preset, cat)
    clips = clip_sets(args.cache, rates, valid=not args.no_valid)
    results, cue, missing, decomp = {}, {}, {}, {}
    for clip in clips:
        cfg = with_library(base, lib_cfg, SimpleNamespace(library_clips=clip.library_clips), cat)
        for v, r in run_clip(runner, cfg, clip).items():
            if v == "cue":
                cue[(clip.name, clip.fps_label)] = r
                continue
            if v == "no pose":
                missing[(clip.name, clip.fps_label)] = r
                continue
            if v == "decomposition":
                decomp[(clip.name, clip.fps_label)] = r
                continue
            results[(clip.name, clip.fps_label, v)] = r
        print(clip.name, clip.fps_label, " ".join(f"{v} {np.nanmean(results[(clip.name, clip.fps_label, v)][0].error_3d_cm):.2f}"
                                                  for v in VARIANTS), flush=True)
    text = report(clips, results, cue=cue, missing=missing, decomp=decomp, cmd="python benchmarks/bench_accuracy.py " + " ".join(sys.argv[1:] if argv is None else argv),
                  wall=time.time() - t0, cpu=time.process_time() - c0, load=(load0, os.getloadavg()))
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
