"""``recogpose synth``: synthetic evaluation clips with ground truth (section 3).

``recogpose synth CLIP --out DIR`` renders one mocap file (or ``bundled:<name>``);
``recogpose synth --suite OUT`` regenerates the benchmark suite
(:data:`recogpose_core.synth.SUITE`), one folder per clip plus ``suite.json`` and a
leave-one-clip-out ``library.toml`` per clip; ``--list`` prints the suite.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from recogpose_core import InputError, bundled_clip_path
from recogpose_core.io import OutputDir, write_bytes_atomic, write_figure_atomic
from recogpose_core.synth import (
    ACTOR_REVISION, SUITE, SynthResult, SynthSpec, load_ground_truth, synthesize_background, synthesize_clip,
)
from recogpose_core.synth import suite_entry, write_suite_manifest

from ._assemble import motion_source_for

__all__ = ["register", "read_motion", "contact_sheet"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "synth",
        help="make synthetic evaluation clips with ground truth",
        description="Render mocap as an evaluation video (clothed actor over the real vtest plate, shadow, "
        "flicker, noise, mp4v) with exact ground truth: joints (world cm, 2D), camera, masks, flow "
        "(docs/formats.md). Either one CLIP with --out, or --suite OUT for the whole benchmark suite.",
    )
    p.add_argument("clip", nargs="?", metavar="CLIP", help="mocap file (.bvh, ...) or bundled:<name>")
    p.add_argument("--out", metavar="DIR", help="output folder for one clip (published whole when done)")
    p.add_argument("--overwrite", action="store_true",
                   help="one clip: replace an earlier recogpose output in --out")
    p.add_argument("--suite", metavar="OUT_DIR", help="regenerate the benchmark suite into OUT_DIR")
    p.add_argument("--only", metavar="NAME", action="append", help="with --suite: only this entry (repeatable)")
    p.add_argument("--list", action="store_true", help="print the suite entries and exit")
    p.add_argument("--force", action="store_true", help="with --suite: re-render clips that are already complete")
    p.add_argument("--fps", type=float, default=None, metavar="HZ",
                   help="frame rate of the video (the mocap is resampled to it; default 60): for one clip, "
                   "and with --suite for every entry (same motions, cameras and seeds)")
    p.add_argument("--sheet", metavar="PNG", help="with --suite: also draw a contact sheet (frames, ground-truth "
                   "masks, and the library body model's silhouette of the same pose)")
    g = p.add_argument_group("one clip (unset options are drawn from --seed, see docs/evaluation.md)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--start", type=float, default=0.0, metavar="S", help="start time in the mocap (s)")
    g.add_argument("--duration", type=float, default=3.0, metavar="S", help="length (s); 0 = to the end")
    g.add_argument("--heading", type=float, metavar="DEG", help="initial walking direction relative to the camera")
    g.add_argument("--yaw", type=float, metavar="DEG", help="world bearing of the camera")
    g.add_argument("--distance", type=float, metavar="M", help="camera distance, 3-6 m")
    g.add_argument("--pitch", type=float, metavar="DEG", help="camera pitch down")
    g.add_argument("--pan", type=float, metavar="DEG", help="camera pan (subject right of centre for > 0)")
    g.add_argument("--scale", type=float, metavar="S", help="subject scale (0.8-1.25; default drawn from 0.93-1.07)")
    g.add_argument("--radius", type=float, default=2.5, metavar="M", help="circle radius of the path (default 2.5)")
    g.add_argument("--straight", action="store_true", help="keep the mocap path straight")
    g.add_argument("--turn", choices=("left", "right"), default="left")
    g.add_argument("--size", default="656x490", metavar="WxH", help="image size (default 656x490)")
    g.add_argument("--codec", choices=("mp4v", "MJPG"), default="mp4v")
    p.add_argument("--background-seconds", type=float, default=2.0, metavar="S",
                   help="also write background.mp4, S seconds of the empty scene from the same camera "
                   "(for `recogpose track --background`); 0 = none (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def read_motion(clip: str):
    """Read ``clip`` (a file path or ``bundled:<name>``) with the matching MotionSource plugin."""
    path = bundled_clip_path(clip) if clip.startswith("bundled:") else Path(clip)
    if not path.is_file():
        raise InputError(f"motion file {clip!r} does not exist; give a .bvh path or bundled:<name> "
                         f"(e.g. bundled:walk_01)")
    return motion_source_for(path).read(path)


def _print_suite() -> None:
    print(f"{'name':<14}{'motion':<17}{'frames':>7}{'heading':>9}{'yaw':>7}{'dist m':>8}{'scale':>7}{'path':>14}  library")
    for e in SUITE:
        s = e.spec.resolved()
        dur = "all" if s.duration_s is None else f"{round(s.duration_s * s.fps)}"
        path = "straight" if s.turn_radius_m is None else f"R{s.turn_radius_m:g} {s.turn}"
        lib = "all bundled but " + e.clip.split(":")[1]
        print(f"{e.name:<14}{e.clip:<17}{dur:>7}{s.heading_deg:>9.0f}{s.camera_yaw_deg:>7.0f}{s.distance_m:>8.1f}"
              f"{s.subject_scale:>7.3f}{path:>14}  {lib}")


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must look like 656x490, got {text!r}") from None
    return w, h


def _spec_from_args(args) -> SynthSpec:
    import pydantic

    from recogpose_core import ConfigError, format_validation_error

    values = dict(seed=args.seed, start_s=args.start, duration_s=None if args.duration == 0 else args.duration,
                  heading_deg=args.heading, camera_yaw_deg=args.yaw, distance_m=args.distance, pitch_deg=args.pitch,
                  pan_deg=args.pan, subject_scale=args.scale,
                  turn_radius_m=None if args.straight else args.radius, turn=args.turn,
                  image_size=_parse_size(args.size), codec=args.codec)
    if args.fps is not None:
        values["fps"] = args.fps
    try:
        return SynthSpec(**values)
    except pydantic.ValidationError as exc:
        raise ConfigError(format_validation_error("recogpose synth", exc, SynthSpec)) from None


def run(args: argparse.Namespace) -> int:
    if args.list:
        _print_suite()
        return 0
    if args.fps is not None and not 1.0 <= args.fps <= 240.0:
        raise InputError(f"--fps must be between 1 and 240 Hz, got {args.fps:g}")
    if args.suite:
        if args.clip or args.out:
            raise InputError("give either --suite OUT_DIR or CLIP --out DIR, not both")
        return _run_suite(Path(args.suite), args.only, quiet=args.quiet, force=args.force, sheet=args.sheet,
                          background_seconds=args.background_seconds, fps=args.fps)
    if not args.clip or args.out is None:
        raise InputError("recogpose synth needs CLIP and --out DIR (or --suite OUT_DIR); see --help")
    spec = _spec_from_args(args)
    clip_path = None if str(args.clip).startswith("bundled:") else args.clip
    outdir = OutputDir(args.out, command="synth", inputs=[clip_path], overwrite=args.overwrite)
    clip = read_motion(args.clip)
    with outdir as stage:
        res = synthesize_clip(clip, stage, spec=spec, progress=not args.quiet)
        background = None
        if args.background_seconds > 0:
            background = synthesize_background(stage, spec=res.spec, seconds=args.background_seconds)
    print(f"{res.n_frames} frames -> {outdir.path(res.video_path)} (+ gt.json, gt.npz); "
          f"{res.n_frames_clipped} frames touch the image border")
    if background is not None:
        print(f"empty scene -> {outdir.path(background)}")
    return 0


def _run_suite(out: Path, only, *, quiet: bool, force: bool = False, sheet=None, background_seconds: float = 2.0,
               fps: float | None = None) -> int:
    from tqdm import tqdm

    try:
        entries = list(SUITE) if not only else [suite_entry(n) for n in only]
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if fps is not None:  # the same entries (motions, cameras, seeds) at another frame rate
        entries = [dataclasses.replace(e, spec=e.spec.model_copy(update={"fps": float(fps)})) for e in entries]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {str(out)!r} ({exc.strerror})") from None
    results, reused = [], 0
    for e in tqdm(entries, desc="suite", unit="clip", disable=quiet):
        res = None if force else _complete_clip(out / e.name, e)
        if res is None:
            res = synthesize_clip(read_motion(e.clip), out / e.name, spec=e.spec, name=e.name, progress=not quiet)
        else:
            reused += 1
        write_bytes_atomic(out / e.name / "library.toml", e.library_config_toml().encode("utf-8"))
        if background_seconds > 0 and not (out / e.name / "background.mp4").is_file():
            synthesize_background(out / e.name, spec=res.spec, seconds=background_seconds)
        results.append(res)
    manifest = write_suite_manifest(out, entries, results)
    for e, r in zip(entries, results):
        warn = f"  ({r.n_frames_clipped} frames touch the border)" if r.n_frames_clipped else ""
        print(f"{e.name:<14} {r.n_frames:4d} frames  {r.video_path}{warn}")
    if reused:
        print(f"{reused} clip(s) were already complete with the same spec and were kept (--force re-renders)")
    print(f"suite manifest: {manifest}")
    if sheet:
        contact_sheet(out, entries, sheet)
        print(f"contact sheet: {sheet}")
    return 0


def _complete_clip(directory: Path, entry):
    """The SynthResult of an existing clip rendered from the same resolved spec, else None."""
    try:
        gt = load_ground_truth(directory)
    except InputError:
        return None
    spec = entry.spec.resolved()
    if (gt.meta.get("spec") != spec.model_dump(mode="json") or not gt.video_path.is_file()
            or gt.meta.get("actor_revision") != ACTOR_REVISION):
        return None
    return SynthResult(directory=directory, video_path=gt.video_path, n_frames=len(gt), spec=spec,
                       n_frames_clipped=int(gt.meta.get("n_frames_clipped", 0)))


def _library_silhouette(renderer, gt, i: int) -> np.ndarray:
    """The library body model's silhouette of ground-truth frame ``i``'s pose, as the track sees it."""
    from recogpose_core import normalize_pose
    from recogpose_core.evaluation import evaluation_rotation_deg

    body, facing = normalize_pose(gt.canonical_3d[i])
    az = float(facing) - float(evaluation_rotation_deg(gt)[i])
    return renderer.render(body, azimuth_deg=az).silhouette


def contact_sheet(suite_dir: Path, entries, path, *, frame_fraction: float = 0.45) -> None:
    """Contact sheet of a suite: per clip a video frame, its exact mask, the library silhouette.

    The library silhouette is the same ground-truth pose rendered by the ``pyrender`` library
    renderer (the library body model), at the azimuth the track would report: it shows how
    the clothed actor differs from the library's body.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recogpose_core.io import read_video

    from ._catalog import load_catalog

    renderer = load_catalog().get("library_renderer", "pyrender")(size=256, scale=0.85)
    n = len(entries)
    cols = 4
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols * 3, figsize=(cols * 3 * 1.45, rows * 2.6),
                             gridspec_kw={"width_ratios": [1.0, 1.0, 0.9] * cols})
    axes = np.atleast_2d(axes)
    for ax in axes.ravel():
        ax.axis("off")
    for k, e in enumerate(entries):
        gt = load_ground_truth(Path(suite_dir) / e.name)
        i = int(frame_fraction * (len(gt) - 1))
        frame = next(iter(read_video(gt.video_path, start=i, max_frames=1))).image
        m = gt.mask(i).mask
        ys, xs = np.nonzero(m)
        pad = 15
        y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, m.shape[0])
        half = max((y1 - y0) * 0.42, (xs.max() - xs.min()) / 2 + pad)
        cx = (xs.min() + xs.max()) / 2
        x0, x1 = int(max(cx - half, 0)), int(min(cx + half, m.shape[1]))
        r, c = divmod(k, cols)
        a_img, a_mask, a_lib = axes[r, 3 * c], axes[r, 3 * c + 1], axes[r, 3 * c + 2]
        a_img.imshow(frame[y0:y1, x0:x1, ::-1])
        a_img.set_title(f"{e.name} f{i}", fontsize=7)
        a_mask.imshow(m[y0:y1, x0:x1], cmap="gray")
        a_mask.set_title("GT mask", fontsize=7)
        sil = _library_silhouette(renderer, gt, i)
        sy, sx = np.nonzero(sil)
        a_lib.imshow(sil[max(sy.min() - 6, 0):sy.max() + 7, max(sx.min() - 20, 0):sx.max() + 21], cmap="gray")
        a_lib.set_title("library model", fontsize=7)
    renderer.close()
    fig.suptitle("recogpose synthetic suite: video frame | exact ground-truth mask | library body model, same pose",
                 fontsize=9)
    fig.tight_layout()
    write_figure_atomic(fig, path, dpi=120)
