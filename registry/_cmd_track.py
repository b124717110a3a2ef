"""``recogpose track VIDEO --library DIR --out DIR``: the whole pipeline on a video.

Several videos (``track V1 V2 ...``, ``--batch DIR`` or ``--batch LIST.txt``) are tracked as a
batch through an executor (``--executor local|dask``, one task per video, each into
``<out>/<stem>/``, complete outputs skipped; see docs/scale-out.md).
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from recogpose_core.library import PoseLibrary
from recogpose_core.io import OutputDir, check_output_dir

from ._assemble import add_config_arguments, build_pipeline, config_from_args, sets_library
from ._cmd_library import add_executor_arguments
from recogpose_core.io import is_live_source

from ._tracking import checkpoint_folder, run_people, run_tracking, summarize_run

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
    p.add_argument("video", nargs="*", help="video file(s) (any container/codec OpenCV reads), an image "
                   "sequence pattern (dir/%%04d.png), or one stream URL (scheme://...)")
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
    who = p.add_mutually_exclusive_group()
    who.add_argument("--target", metavar="X,Y[@FRAME]", default=None,
                     help="follow the person under this pixel in frame FRAME (default 0) instead of the default "
                     "rule (the person present longest and largest; README, section track)")
    who.add_argument("--target-box", metavar="X,Y,W,H[@FRAME]", default=None,
                     help="follow the person overlapping this box (pixels) most in frame FRAME (default 0)")
    who.add_argument("--all-people", action="store_true",
                     help="track every person, one track each, into OUT/person_1/, OUT/person_2/ ... "
                     "(docs/formats.md)")
    p.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    p.add_argument("--no-viewer", action="store_true", help="skip view.html (the page with the video, the 3D "
                   "skeleton and the diagnostics)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    # streaming and resume (docs/formats.md, "Streaming")
    p.add_argument("--jsonl", metavar="PATH", default=None,
                   help="stream: write each frame's raw result as one JSON line (a track.json frame) as soon as "
                   "it is decided; '-' for stdout (the summary then goes to stderr)")
    p.add_argument("--lag", type=float, default=None, metavar="SECONDS",
                   help="stream: a frame waits at most this long (seconds of video) for its decision (fixed-lag "
                   "Viterbi); default: exact decisions only (the offline track, after the chain's decision horizon)")
    p.add_argument("--camera", type=int, default=None, metavar="INDEX",
                   help="track a live camera (OpenCV index) instead of a file; a stream URL can be given as VIDEO")
    p.add_argument("--realtime", action="store_true",
                   help="read the video file at its own frame rate, as a live source would deliver it")
    p.add_argument("--checkpoint-every", type=int, default=300, metavar="FRAMES",
                   help="single video: keep a checkpoint every FRAMES frames in .OUT.checkpoint beside --out; a "
                   "killed run started again with the same inputs continues from it (default 300)")
    p.add_argument("--no-resume", action="store_true", help="start from frame 0 even if a checkpoint exists")
    p.add_argument("--front", choices=["process", "thread", "off"], default="process",
                   help="where the front half (segmentation, flow) runs beside features, retrieval and chain: a "
                   "worker process (default; both cores), a second thread, or in line; the results are the same")
    g = p.add_argument_group("camera (for the path on the ground: track.json root_world, track.bvh; each one "
                             "not given is estimated from the person's feet and size over time)")
    g.add_argument("--camera-height-cm", type=float, default=None, metavar="CM",
                   help="height of the camera above the ground, cm (> 0)")
    g.add_argument("--camera-tilt-deg", type=float, default=None, metavar="DEG",
                   help="downward tilt of the camera, degrees (-89 to 89; 0 = level)")
    g.add_argument("--camera-focal-px", type=float, default=None, metavar="PX",
                   help="focal length of the camera in pixels of the video (> 0)")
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
    if args.lag is not None and not 0 <= args.lag <= 3600:
        raise ConfigError(f"--lag must be between 0 and 3600 seconds, got {args.lag}")
    if not 1 <= args.checkpoint_every <= 10_000_000:
        raise ConfigError(f"--checkpoint-every must be >= 1 frame, got {args.checkpoint_every}")
    if args.camera is not None:
        if args.camera < 0:
            raise ConfigError(f"--camera must be a camera index >= 0, got {args.camera}")
        if args.video or args.batch is not None:
            raise ConfigError("--camera tracks one live camera: give no VIDEO and no --batch")
    streamed = args.jsonl is not None or args.lag is not None or args.camera is not None or args.realtime
    if streamed and (args.batch is not None or len(args.video) > 1):
        raise ConfigError("--jsonl, --lag, --camera and --realtime track one video, not a batch")
    if args.jsonl not in (None, "-"):
        from pathlib import Path

        j = Path(args.jsonl)
        if j.exists() and not args.overwrite:
            raise ConfigError(f"--jsonl {args.jsonl} exists; remove it or pass --overwrite")
        if j.exists() and not j.is_file():
            raise ConfigError(f"--jsonl {args.jsonl} is not a regular file")
        out = Path(args.out).resolve()
        if j.resolve() == out or out in j.resolve().parents:
            raise ConfigError(f"--jsonl {args.jsonl} is inside --out, which is published whole at the end; put it elsewhere")
        if any(j.resolve() == Path(v).resolve() for v in args.video if not is_live_source(v)):
            raise ConfigError(f"--jsonl {args.jsonl} is an input video")
    args.target_choice = _target_choice(args)
    if (args.target_choice is not None or args.all_people) and (args.batch is not None or len(args.video) != 1):
        raise ConfigError("--target, --target-box and --all-people take one video, not a batch")
    if args.all_people and streamed:
        raise ConfigError("--all-people tracks a whole video file, once per person: it does not stream "
                          "(no --jsonl, --lag, --camera or --realtime)")
    camera_hints(args)
    h = args.subject_height
    if h is not None and not 50.0 <= h <= 272.0:  # also refuses nan
        raise ConfigError(f"--subject-height must be a standing height in cm between 50 and 272, got {h:g}")
    if args.skeleton is not None:
        from pathlib import Path

        path = Path(args.skeleton)
        if path.suffix.lower() not in (".asf", ".bvh") or not path.is_file():
            raise ConfigError(f"--skeleton must be an existing .asf or .bvh file, got {args.skeleton!r}")
        args.skeleton = str(path.resolve())


def _target_choice(args: argparse.Namespace):
    """The :class:`~recogpose_core._target.TargetChoice` of ``--target`` / ``--target-box`` (None: neither)."""
    from recogpose_core import ConfigError
    from recogpose_core.silhouette import parse_target_box, parse_target_point

    try:
        if getattr(args, "target", None) is not None:
            return parse_target_point(args.target)
        if getattr(args, "target_box", None) is not None:
            return parse_target_box(args.target_box)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return None


def camera_hints(args: argparse.Namespace):
    """The ``--camera-*`` options as :class:`~recogpose_core._trajectory.CameraHints` (ConfigError if bad)."""
    from recogpose_core import ConfigError
    from recogpose_core.pipeline import CameraHints

    given = {k: getattr(args, f"camera_{k}", None) for k in ("height_cm", "tilt_deg", "focal_px")}
    try:
        return CameraHints(**given)
    except ValueError as exc:
        name = str(exc).split()[1]
        raise ConfigError(f"--camera-{name.replace('_', '-')}: {exc}") from None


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
    if args.camera is None and (args.batch is not None or len(args.video) != 1):
        return run_batch(args)
    video = args.camera if args.camera is not None else args.video[0]
    live = is_live_source(video)
    out = OutputDir(args.out, command="track", inputs=[None if live else video, args.config, args.background],
                    library=args.library, overwrite=args.overwrite)
    pipe = build_pipeline(_with_subject(config_from_args(args), args))
    library = PoseLibrary.open(args.library)
    pipe.retriever.check_library(library, features=pipe.features)  # what the library cannot serve fails here
    if args.all_people:
        with out as stage:
            runs = run_people(video, pipe, library, stage, max_frames=args.max_frames, overlay=not args.no_overlay,
                              viewer=not args.no_viewer, progress=not args.quiet, background=args.background,
                              publish=out, warn_library=sets_library(args.config), camera=camera_hints(args))
        print(f"{len(runs)} people")
        for tracked in runs:
            print(summarize_run(tracked.published(out)))
        return 0
    ckpt = None if live else checkpoint_folder(args.out)
    tracked = _track_one(args, video, out, pipe, library, ckpt)
    if tracked.checkpointer is not None:
        tracked.checkpointer.remove()  # published: the checkpoints go
    print(summarize_run(tracked.published(out)), file=sys.stderr if args.jsonl == "-" else sys.stdout)
    return 0


def _track_one(args, video, out, pipe, library, ckpt):
    """One video (or live source) into ``out``, with the streaming and resume options."""
    with contextlib.ExitStack() as stack:
        jsonl = None
        if args.jsonl == "-":
            jsonl = sys.stdout
        elif args.jsonl is not None:
            jsonl = stack.enter_context(open(args.jsonl, "w", encoding="utf-8"))
        with out as stage:
            tracked = run_tracking(
                video, pipe, library, stage,
                max_frames=args.max_frames, overlay=not args.no_overlay, viewer=not args.no_viewer,
                progress=not args.quiet, background=args.background, publish=out,
                warn_library=sets_library(args.config),
                jsonl=jsonl, lag_s=args.lag, checkpoint_dir=ckpt, checkpoint_every=args.checkpoint_every,
                realtime=args.realtime, resume=not args.no_resume, target=args.target_choice,
                camera=camera_hints(args), front=args.front,
            )
    return tracked


def run_batch(args: argparse.Namespace) -> int:
    """Several videos through the executor; prints one line per video."""
    from recogpose_core import ConfigError
    from recogpose_core.parallel import make_executor

    from ._assemble import build_stage
    from ._catalog import load_catalog
    from ._batch import batch_videos, track_batch

    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if any(getattr(args, f"camera_{k}") is not None for k in ("height_cm", "tilt_deg", "focal_px")):
        raise ConfigError("--camera-height-cm, --camera-tilt-deg and --camera-focal-px apply to one video; "
                          "track the videos of a batch without them (each camera is then estimated)")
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
