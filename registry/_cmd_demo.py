"""``recogpose demo``: the whole pipeline on the built-in example, with no arguments.

1. builds (or reuses from the cache) a small pose library from the bundled CMU clips,
   holding one walking clip out;
2. synthesizes a short evaluation clip of the held-out motion with exact ground truth;
3. tracks it, prints the section 3.1 errors and writes the overlay video, the plots (the 3D
   track beside the ground truth) and the viewer page.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from recogpose_core import ConfigError
from recogpose_core.io import OutputDir

from ._catalog import load_catalog
from ._config import load_config_file, load_preset, resolve_config
from ._library_cache import cached_library
from ._tracking import run_tracking, summarize_run

__all__ = ["register", "DEMO_PRESET", "DEMO_CLIP"]

DEMO_PRESET = "demo"
DEMO_CLIP = "cmu_07_02"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the whole pipeline on the built-in example",
        description="Build (or reuse) a small library from the bundled clips, synthesize a "
        f"held-out clip ({DEMO_CLIP}), track it and print its errors.",
    )
    p.add_argument("--out", default="recogpose-demo", help="output folder (default: ./recogpose-demo; an earlier "
                   "demo output there is replaced)")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier recogpose output of another command")
    p.add_argument("--cache", default=str(Path.home() / ".cache" / "recogpose"),
                   help="where built libraries are kept between runs (default: ~/.cache/recogpose)")
    p.add_argument("--seconds", type=float, default=2.0, help="length of the synthesized clip (default 2 s)")
    p.add_argument("--seed", type=int, default=2026, help="seed of the synthetic clip (camera, clothing, noise)")
    p.add_argument("--workers", type=int, default=2, help="processes for the library build")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--config", metavar="FILE", help="pipeline config instead of the demo preset")
    g.add_argument("--preset", metavar="NAME", default=None, help=f"preset (default: {DEMO_PRESET})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from recogpose_core.library import bundled_clip_path
    from recogpose_core.evaluation import evaluate, plot_evaluation, write_evaluation_csv
    from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_clip

    from ._assemble import build_pipeline, motion_source_for

    if args.seconds <= 0:
        raise ConfigError(f"--seconds must be positive, got {args.seconds}")
    catalog = load_catalog()
    cfg = load_config_file(args.config) if args.config else load_preset(args.preset or DEMO_PRESET)
    cfg = resolve_config(cfg, catalog)
    held_out = f"bundled:{DEMO_CLIP}"
    if held_out in cfg.library.clips:
        print(f"note: {DEMO_CLIP} is in the library clips of this config; the demo is then not held out")
    outdir = OutputDir(args.out, command="demo", inputs=[args.config], overwrite=args.overwrite, replace_own=True)
    verbose = not args.quiet

    if verbose:
        print(f"[1/3] pose library ({len(cfg.library.clips)} bundled clips, d_l = {cfg.library.d_l:g}, "
              f"{cfg.library.n_views} views, renderer {cfg.library.renderer.plugin})")
    library, reused = cached_library(cfg, args.cache, workers=args.workers, progress=verbose, catalog=catalog)
    if verbose:
        print(f"      {'reused' if reused else 'built'} {library.path}: {library.n_poses} poses x "
              f"{library.n_views} views = {library.n_entries} entries")

    clip_path = bundled_clip_path(DEMO_CLIP)
    clip = motion_source_for(clip_path, catalog).read(clip_path)
    pipe = build_pipeline(cfg, catalog)
    with outdir as out:
        clip_dir = out / "clip"
        if verbose:
            print(f"[2/3] synthesizing {args.seconds:g} s of {DEMO_CLIP} (seed {args.seed}) into "
                  f"{outdir.path(clip_dir)}")
        synth = synthesize_clip(clip, clip_dir, spec=SynthSpec(seed=args.seed, duration_s=args.seconds),
                                progress=verbose)
        gt = load_ground_truth(clip_dir)
        if verbose:
            print(f"[3/3] tracking {outdir.path(synth.video_path)}")
        tracked = run_tracking(synth.video_path, pipe, library, out, progress=verbose, publish=outdir,
                               ground_truth=gt)
        results = {name: evaluate(track, gt) for name, track in
                   (("smoothed", tracked.result.track), ("before smoothing", tracked.result.raw_track))}
        write_evaluation_csv(results["smoothed"], out / "errors.csv")
        plot_evaluation(results["smoothed"], out / "errors.png", fps=gt.fps)
    tracked = tracked.published(outdir)
    print(summarize_run(tracked))
    for name, res in results.items():
        print(f"\nerrors ({name}):")
        print(res.table())
    print(f"\noverlay video: {tracked.outputs.overlay}\nerror plot: {outdir.out / 'errors.png'}\n"
          f"viewer (open in a browser): {tracked.outputs.viewer}")
    return 0
