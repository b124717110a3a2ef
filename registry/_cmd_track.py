"""``recogpose track VIDEO --library DIR --out DIR``: the whole pipeline on a video."""

from __future__ import annotations

import argparse

from recogpose_core._library import PoseLibrary

from ._assemble import add_config_arguments, pipeline_from_args
from ._tracking import run_tracking, summarize_run

__all__ = ["register"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="recover a 3D pose track from a video",
        description="Segment, measure flow, retrieve candidates from a pose library and chain "
        "them over time (section 2). Writes track.json (docs/formats.md), track_raw.json, "
        "diagnostics.csv, track.bvh, overlay.mp4, skeleton_3d.png and the resolved config.",
    )
    p.add_argument("video", help="video file (any container/codec OpenCV reads)")
    p.add_argument("--library", required=True, help="pose library directory (recogpose library build)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    pipe = pipeline_from_args(args)
    library = PoseLibrary.open(args.library)
    tracked = run_tracking(
        args.video, pipe, library, args.out,
        max_frames=args.max_frames, overlay=not args.no_overlay, progress=not args.quiet,
    )
    print(summarize_run(tracked))
    return 0
