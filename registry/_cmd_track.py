"""``recogpose track VIDEO --library DIR --out DIR``: the whole pipeline on a video.

Several videos (``track V1 V2 ...``, ``--batch DIR`` or ``--batch LIST.txt``) are tracked as a
batch through an executor (``--executor local|dask``, one task per video, each into
``<out>/<stem>/``, complete outputs skipped; see docs/scale-out.md).
"""

from __future__ import annotations

import argparse

from recogpose_core._library import PoseLibrary
from recogpose_core._outdir import OutputDir, check_output_dir

from ._assemble import add_config_arguments, build_pipeline, config_from_args, sets_library
from ._cmd_library import add_executor_arguments
from ._tracking import run_tracking, summarize_run

__all__ = ["register"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="recover a 3D pose track from a video",
        description="Segment, measure flow, retrieve candidates from a pose library and chain "
        "them over time (section 2). Writes track.json (docs/formats.md), track_raw.json, "
        "diagnostics.csv, track.bvh, overlay.mp4, skeleton_3d.png, view.html (open it in a browser; "
        "`recogpose view`) and the resolved config.",
    )
    p.add_argument("video", nargs="*", help="video file(s) (any container/codec OpenCV reads)")
    p.add_argument("--batch", metavar="DIR|LIST", default=None,
                   help="track every video of a directory, or of a text file listing one path per line")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="batch: parallel videos (local processes, default 1; Dask LocalCluster: CPU count)")
    add_executor_arguments(p)
    p.add_argument("--library", required=True, help="pose library directory (recogpose library build)")
    p.add_argument("--out", required=True, help="output folder (published whole when the run ends; see "
                   "docs/reliability.md)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier recogpose output in --out (never a folder recogpose did not write)")
    p.add_argument("--background", metavar="VIDEO", default=None,
                   help="video of the empty scene (same camera, same size) for the background model; "
                   "use it when the person never leaves part of the view (default: model the video's "
                   "first frames, section 2.1)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    p.add_argument("--no-viewer", action="store_true", help="skip view.html (the page with the video, the 3D "
                   "skeleton and the diagnostics)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--subject-height", type=float, default=None, metavar="CM",
                   help="standing height of the person (cm): joints_3d are written at that height ([output] "
                   "subject_height_cm, docs/formats.md)")
    p.add_argument("--skeleton", metavar="FILE.asf|FILE.bvh", default=None,
                   help="the person's rig: joints_3d (and track.bvh) are written on its bone lengths "
                   "([output] skeleton)")
    add_config_arguments(p)
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    from recogpose_core import ConfigError

    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError(f"--max-frames must be >= 1, got {args.max_frames}")
    h = args.subject_height
    if h is not None and not 50.0 <= h <= 272.0:  # also refuses nan
        raise ConfigError(f"--subject-height must be a standing height in cm between 50 and 272, got {h:g}")
    if args.skeleton is not None:
        from pathlib import Path

        path = Path(args.skeleton)
        if path.suffix.lower() not in (".asf", ".bvh") or not path.is_file():
            raise ConfigError(f"--skeleton must be an existing .asf or .bvh file, got {args.skeleton!r}")
        args.skeleton = str(path.resolve())


def _with_subject(cfg, args: argparse.Namespace):
    """``cfg`` with ``--subject-height`` / ``--skeleton`` in its ``[output]`` table."""
    if args.subject_height is None and args.skeleton is None:
        return cfg
    update = {"bone_lengths": "constant"}
    if args.subject_height is not None:
        update["subject_height_cm"] = float(args.subject_height)
    if args.skeleton is not None:
        update["skeleton"] = args.skeleton
    out = cfg.model_copy(update={"output": cfg.output.model_copy(update=update)})
    out._source, out._resolved = cfg.source, cfg.resolved
    return out


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    if args.batch is not None or len(args.video) != 1:
        return run_batch(args)
    video = args.video[0]
    out = OutputDir(args.out, command="track", inputs=[video, args.config, args.background], library=args.library,
                    overwrite=args.overwrite)
    pipe = build_pipeline(_with_subject(config_from_args(args), args))
    library = PoseLibrary.open(args.library)
    pipe.retriever.check_library(library)  # params the library cannot serve fail before tracking
    with out as stage:
        tracked = run_tracking(
            video, pipe, library, stage,
            max_frames=args.max_frames, overlay=not args.no_overlay, viewer=not args.no_viewer,
            progress=not args.quiet, background=args.background, publish=out,
            warn_library=sets_library(args.config),
        )
    print(summarize_run(tracked.published(out)))
    return 0


def run_batch(args: argparse.Namespace) -> int:
    """Several videos through the executor; prints one line per video."""
    from recogpose_core import ConfigError
    from recogpose_core._executor import make_executor

    from ._assemble import build_stage
    from ._catalog import load_catalog
    from ._batch import batch_videos, track_batch

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    videos = batch_videos(args.video, args.batch)
    check_output_dir(args.out, command="track", inputs=[*videos, args.config, args.background, args.batch],
                     library=args.library, collection=True)
    cfg = _with_subject(config_from_args(args), args)
    # a missing or corrupt library, or one the retriever's params cannot search, fails here, not in every task
    retriever = build_stage(load_catalog(), "retriever", cfg.retriever, where=f"{cfg.source}: [retriever]")
    retriever.check_library(PoseLibrary.open(args.library))
    with make_executor(args.executor, workers=args.workers, scheduler=args.scheduler) as executor:
        if not args.quiet:
            print(f"{len(videos)} videos, executor: {executor.describe()}")
        items = track_batch(videos, config=cfg, library=args.library, out_root=args.out, executor=executor,
                            max_frames=args.max_frames, overlay=not args.no_overlay, viewer=not args.no_viewer,
                            progress=not args.quiet,
                            background=args.background, overwrite=args.overwrite,
                            warn_library=sets_library(args.config))
    for it in items:
        extra = f": {it.n_valid} of {it.n_frames} frames, {it.seconds:.1f} s" if it.status == "tracked" else ""
        print(f"{it.status:8s} {it.video} -> {it.out_dir}{extra}")
    return 0
