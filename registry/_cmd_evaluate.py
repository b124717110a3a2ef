"""``recogpose evaluate TRACK GT_DIR``: the error measures of section 3.1.

Prints the summary table (2D joint error in px, 3D relative error in cm with the Figure 3
rotation correction, PA-MPJPE, facing error, coverage) and writes ``errors.csv`` (per frame),
``errors.png`` (per-frame plot) and ``summary.json`` into ``--out`` (default: the track's
folder).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from recogpose_core import read_track
from recogpose_core._metrics import evaluate, plot_evaluation, write_evaluation_csv
from recogpose_core._skeleton import HUMANEVA_JOINTS
from recogpose_core._trackio import write_bytes_atomic
from recogpose_core.synth import load_ground_truth

__all__ = ["register", "run"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="compare a track with ground truth (section 3.1 errors)",
        description="Score a track file (JSON) against a synthetic clip's ground truth (gt.json + gt.npz): "
        "2D joint error (px), 3D root-relative error (cm) after the Figure 3 vertical-axis rotation, "
        "PA-MPJPE (cm), facing error. Writes errors.csv, errors.png and summary.json.",
    )
    p.add_argument("track", metavar="TRACK", help="track file written by `recogpose track`")
    p.add_argument("gt", metavar="GT_DIR", help="folder of the clip (from `recogpose synth`)")
    p.add_argument("--out", metavar="DIR", default=None, help="where to write the CSV, plot and summary "
                   "(default: the track's folder)")
    p.add_argument("--correction", choices=("figure3", "camera_yaw", "none"), default="figure3",
                   help="vertical-axis rotation of the track before the 3D error (default figure3)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    track = read_track(args.track)
    gt = load_ground_truth(args.gt)
    result = evaluate(track, gt, correction=args.correction)
    out = Path(args.out) if args.out else Path(args.track).resolve().parent
    out.mkdir(parents=True, exist_ok=True)
    print(result.table())
    worst = np.argsort(-np.nan_to_num(result.per_joint_3d_cm, nan=-1.0))[:3]
    print("worst joints (3D, cm): " + ", ".join(f"{HUMANEVA_JOINTS[j]} {result.per_joint_3d_cm[j]:.1f}" for j in worst))
    write_evaluation_csv(result, out / "errors.csv")
    plot_evaluation(result, out / "errors.png", fps=gt.fps)
    summary = {"track": str(args.track), "ground_truth": str(args.gt), "correction": args.correction,
               **{k: (None if not np.isfinite(v) else v) for k, v in result.summary().items()},
               "per_joint_3d_cm": {n: (None if not np.isfinite(v) else float(v))
                                   for n, v in zip(HUMANEVA_JOINTS, result.per_joint_3d_cm)}}
    write_bytes_atomic(out / "summary.json", json.dumps(summary, indent=1).encode("utf-8"))
    print(f"wrote {out / 'errors.csv'}, {out / 'errors.png'}, {out / 'summary.json'}")
    return 0
