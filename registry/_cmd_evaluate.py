"""``recogpose evaluate TRACK GT_DIR``: the error measures of section 3.1.

Prints the summary table (2D joint error in px, 3D relative error in cm with the Figure 3
rotation correction, PA-MPJPE, facing error, coverage) and writes ``errors.csv`` (per frame),
``errors.png`` (per-frame plot) and ``summary.json`` into ``--out`` (default: ``eval/`` in the track's
folder; the folder is published whole, docs/reliability.md).

Suite mode: when ``GT_DIR`` holds a ``suite.json`` (``recogpose synth --suite``) and ``TRACK``
is a folder, every ``TRACK/<clip>/track.json`` is scored against ``GT_DIR/<clip>``; the
per-clip rows and the frames pooled over all clips (the paper's Table 1 convention: mean and
median by frame) are printed and written to ``<out>/suite_summary.json`` (default ``TRACK/eval/``), with
each clip's CSV and plot in ``<out>/<clip>/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from recogpose_core import InputError, read_track
from recogpose_core.evaluation import evaluate, plot_evaluation, pooled_summary, write_evaluation_csv
from recogpose_core.io import OutputDir, write_bytes_atomic
from recogpose_core.body import HUMANEVA_JOINTS
from recogpose_core.synth import load_ground_truth
from recogpose_core.synth import SUITE_MANIFEST

__all__ = ["register", "run"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="compare a track with ground truth (section 3.1 errors)",
        description="Score a track file (JSON) against a synthetic clip's ground truth (gt.json + gt.npz): "
        "2D joint error (px), 3D root-relative error (cm) after the Figure 3 vertical-axis rotation, "
        "PA-MPJPE (cm), facing error. Writes errors.csv, errors.png and summary.json.",
    )
    p.add_argument("track", metavar="TRACK", help="track file written by `recogpose track` (suite mode: a folder "
                   "with <clip>/track.json)")
    p.add_argument("gt", metavar="GT_DIR", help="folder of the clip (from `recogpose synth`), or of a suite")
    p.add_argument("--out", metavar="DIR", default=None, help="folder for the CSV, plot and summary, published "
                   "whole (default: eval/ in the track's folder)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier recogpose output in --out")
    p.add_argument("--correction", choices=("figure3", "camera_yaw", "none"), default="figure3",
                   help="vertical-axis rotation of the track before the 3D error (default figure3)")
    p.set_defaults(func=run)


def _clean(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def _write_outputs(result, gt, out: Path, extra: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_evaluation_csv(result, out / "errors.csv")
    plot_evaluation(result, out / "errors.png", fps=gt.fps)
    summary = {**extra, "correction": result.correction, **_clean(result.summary()),
               "per_joint_3d_cm": _clean(dict(zip(HUMANEVA_JOINTS, map(float, result.per_joint_3d_cm))))}
    write_bytes_atomic(out / "summary.json", json.dumps(summary, indent=1).encode("utf-8"))


def run(args: argparse.Namespace) -> int:
    if (Path(args.gt) / SUITE_MANIFEST).is_file():
        return _run_suite(args)
    outdir = _output_dir(args, Path(args.track).resolve().parent)
    track = read_track(args.track)
    gt = load_ground_truth(args.gt)
    result = evaluate(track, gt, correction=args.correction)
    print(result.table())
    worst = np.argsort(-np.nan_to_num(result.per_joint_3d_cm, nan=-1.0))[:3]
    print("worst joints (3D, cm): " + ", ".join(f"{HUMANEVA_JOINTS[j]} {result.per_joint_3d_cm[j]:.1f}" for j in worst))
    with outdir as stage:
        _write_outputs(result, gt, stage, {"track": str(args.track), "ground_truth": str(args.gt)})
    out = outdir.out
    print(f"wrote {out / 'errors.csv'}, {out / 'errors.png'}, {out / 'summary.json'}")
    return 0


def _output_dir(args, track_folder: Path) -> OutputDir:
    """``--out``, or ``eval/`` beside the track(s); an earlier evaluation there is replaced."""
    if args.out is not None:
        return OutputDir(args.out, command="evaluate", inputs=[args.track, args.gt], overwrite=args.overwrite)
    return OutputDir(track_folder / "eval", command="evaluate", inputs=[args.track, args.gt], replace_own=True,
                     overwrite=args.overwrite)


def _run_suite(args) -> int:
    suite = Path(args.gt)
    tracks = Path(args.track)
    if not tracks.is_dir():
        raise InputError(f"{str(suite)!r} is a suite: TRACK must be a folder with <clip>/track.json for its clips, "
                         f"got {str(tracks)!r}")
    try:
        entries = json.loads((suite / SUITE_MANIFEST).read_text())["entries"]
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{str(suite / SUITE_MANIFEST)!r} is unreadable ({exc}); regenerate the suite") from None
    outdir = _output_dir(args, tracks)
    with outdir as stage:
        rows, pooled = _score_suite(args, suite, tracks, entries, stage)
    out = outdir.out
    head = f"{'clip':<14}{'frames':>7}{'cover':>7}{'2D px':>8}{'3D cm':>8}{'3D med':>8}{'PA cm':>8}{'facing':>8}"
    print(f"rotation correction: {args.correction}")
    print(head)
    for name, n, s in rows + [("all (pooled)", int(pooled["n_frames"]), pooled)]:
        print(f"{name:<14}{n:>7}{100 * s['coverage']:>6.0f}%{s['error_2d_px_mean']:>8.2f}{s['error_3d_cm_mean']:>8.2f}"
              f"{s['error_3d_cm_median']:>8.2f}{s['pa_mpjpe_cm_mean']:>8.2f}{s['facing_error_deg_mean']:>8.1f}")
    print(f"wrote {out / 'suite_summary.json'} and per-clip errors.csv / errors.png / summary.json")
    return 0


def _score_suite(args, suite: Path, tracks: Path, entries, out: Path):
    """Score every clip's track into ``out/<clip>/`` and the pooled summary; (rows, pooled)."""
    results, rows = [], []
    for e in entries:
        tp = tracks / e["name"] / "track.json"
        if not tp.is_file():
            print(f"{e['name']:<14} no track ({tp} missing): skipped")
            continue
        gt = load_ground_truth(suite / e["directory"])
        r = evaluate(read_track(tp), gt, correction=args.correction)
        _write_outputs(r, gt, out / e["name"], {"track": str(tp), "ground_truth": str(suite / e["directory"])})
        results.append(r)
        s = r.summary()
        rows.append((e["name"], r.n_frames, s))
    if not results:
        raise InputError(f"no <clip>/track.json under {str(tracks)!r} for the clips of {str(suite)!r}")
    pooled = pooled_summary(results)
    doc = {"suite": str(suite), "tracks": str(tracks), "correction": args.correction, "pooled": _clean(pooled),
           "clips": {name: _clean(s) for name, _, s in rows}}
    write_bytes_atomic(out / "suite_summary.json", json.dumps(doc, indent=1).encode("utf-8"))
    return rows, pooled
