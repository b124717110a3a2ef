"""Batch tracking: many videos through an executor, one task per video.

Each video is tracked by :func:`~recogpose_registry._tracking.run_tracking` in its own
output directory ``<out>/<video stem>/`` (stems made unique with ``-2``, ``-3``, ... in the
order given). A task writes into a hidden staging directory ``<out>/.<name>.partial-<id>``
and renames it to ``<out>/<name>`` when every file is written, so an output directory that
exists is complete: a rerun skips those videos (resumable) and a task lost with a killed
worker leaves at most a staging directory, removed by the rerun. The worker builds the
pipeline from the resolved config (TOML text, so every worker runs exactly the same stages)
and opens the library once per process.
"""

from __future__ import annotations

import socket
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from recogpose_core import InputError
from recogpose_core.parallel import Executor

__all__ = ["BatchItem", "batch_videos", "plan_batch", "track_batch"]

VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm")

_LIBRARIES: dict[str, object] = {}  # library path -> PoseLibrary, once per worker process


@dataclass(frozen=True)
class BatchItem:
    """One video of a batch and what happened to it.

    Attributes
    ----------
    video : str
    out_dir : str
        Its output directory (complete when it exists).
    status : str
        ``"tracked"``, ``"skipped"`` (complete output found) or ``"planned"``.
    n_frames, n_valid : int
        Frames read and frames with a pose (0 when skipped).
    seconds : float
        Wall time of the task.
    """

    video: str
    out_dir: str
    status: str
    n_frames: int = 0
    n_valid: int = 0
    seconds: float = 0.0


def batch_videos(videos: Sequence[str] = (), batch: str | None = None) -> list[Path]:
    """The videos of a batch: the given files, plus those of ``batch``.

    Parameters
    ----------
    videos : sequence of str
        Video files.
    batch : str, optional
        A directory (its files with a video suffix, sorted) or a text file with one video path
        per line (blank lines and ``#`` comments ignored; relative paths are relative to it).

    Returns
    -------
    list of Path
    """
    out = [Path(v) for v in videos]
    if batch is not None:
        b = Path(batch)
        if b.is_dir():
            out += sorted(p for p in b.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file())
        elif b.is_file():
            for line in b.read_text().splitlines():
                line = line.split("#", 1)[0].strip()
                if line:
                    p = Path(line)
                    out.append(p if p.is_absolute() else b.parent / p)
        else:
            raise InputError(f"--batch {batch}: no such directory or list file")
    missing = [str(p) for p in out if not p.is_file()]
    if missing:
        raise InputError(f"video(s) not found: {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    if not out:
        raise InputError("no video to track: give video files, or --batch DIR / --batch LIST.txt")
    return out


def plan_batch(videos: Sequence[Path], out_root) -> list[tuple[Path, Path]]:
    """(video, output directory) pairs; directory names are the stems, made unique in order."""
    root = Path(out_root)
    seen: dict[str, int] = {}
    plan = []
    for v in videos:
        stem = Path(v).stem
        seen[stem] = seen.get(stem, 0) + 1
        name = stem if seen[stem] == 1 else f"{stem}-{seen[stem]}"
        plan.append((Path(v), root / name))
    return plan


def _library(path: str):
    from recogpose_core.library import PoseLibrary

    lib = _LIBRARIES.get(path)
    if lib is None:
        lib = _LIBRARIES[path] = PoseLibrary.open(path)
    return lib


def _check_visible(task: dict, out: Path) -> None:
    """The worker sees the task's video, library, background and output root (a shared file system)."""
    need = [("video", Path(task["video"]), Path.is_file), ("library", Path(task["library"]), Path.is_dir),
            ("output directory", out.parent, Path.is_dir)]
    if task.get("background"):
        need.append(("background video", Path(task["background"]), Path.is_file))
    missing = [f"{what} {p}" for what, p, ok in need if not ok(p)]
    if missing:
        raise InputError(
            f"worker on host {socket.gethostname()!r} cannot see the {', '.join(missing)}; every worker must "
            "see the videos, the library and --out at the same paths (a shared file system, see "
            "docs/scale-out.md)"
        )


def _track_job(task: dict) -> BatchItem:
    """Executor job: track one video into its output folder, published whole (OutputDir)."""
    from recogpose_core import ConfigError
    from recogpose_core.io import OutputDir, read_output_marker

    from ._assemble import build_pipeline
    from ._config import parse_config
    from ._tracking import run_tracking

    out = Path(task["out_dir"])
    if read_output_marker(out) is not None and not task.get("overwrite"):  # done by an earlier task
        return BatchItem(task["video"], str(out), "skipped")
    _check_visible(task, out)
    t0 = time.perf_counter()
    cfg = parse_config(tomllib.loads(task["config_toml"]), source=task["config_source"])
    pipe = build_pipeline(cfg)
    try:
        outdir = OutputDir(out, command="track", inputs=[task["video"], task.get("background")],
                           library=task["library"], overwrite=bool(task.get("overwrite")))
        with outdir as stage:
            run = run_tracking(task["video"], pipe, _library(task["library"]), stage,
                               max_frames=task["max_frames"], overlay=task["overlay"],
                               viewer=task.get("viewer", True), progress=False,
                               background=task.get("background"), publish=outdir,
                               warn_library=bool(task.get("warn_library")))
    except ConfigError:
        if read_output_marker(out) is not None:  # another attempt of this task finished first
            return BatchItem(task["video"], str(out), "skipped")
        raise
    track = run.result.track
    return BatchItem(task["video"], str(out), "tracked", int(run.n_frames), int(track.valid.sum()),
                     time.perf_counter() - t0)


def track_batch(videos: Sequence[Path], *, config, library, out_root, executor: Executor,
                max_frames: int | None = None, overlay: bool = True, viewer: bool = True, progress: bool = True,
                background=None, overwrite: bool = False, warn_library: bool = False) -> list[BatchItem]:
    """Track every video through ``executor``, skipping those whose output is complete.

    Parameters
    ----------
    videos : sequence of path
    config : PipelineConfig, keyword-only
        The resolved pipeline config (sent to the workers as TOML).
    library : path, keyword-only
        Pose library directory (on a file system every worker sees).
    out_root : path, keyword-only
        Parent of the per-video output directories.
    executor : Executor, keyword-only
    max_frames : int, optional
    overlay : bool
        Write each video's overlay.
    viewer : bool
        Write each video's view.html.
    progress : bool
        A tqdm bar over videos.
    background : path, optional
        Video of the empty scene for every video's background model (same camera and size).
    overwrite : bool
        Track again the videos whose output is complete (replacing it) instead of skipping them.
    warn_library : bool
        Warn when the config's ``[library]`` differs from the library's (see :func:`run_tracking`).

    Returns
    -------
    list of BatchItem
        In the order of ``videos``.
    """
    from tqdm import tqdm

    from recogpose_core.io import read_output_marker

    from ._config import dumps_config

    root = Path(out_root)
    root.mkdir(parents=True, exist_ok=True)
    plan = plan_batch(videos, root)
    toml_text = dumps_config(config)
    done = {} if overwrite else {str(o): BatchItem(str(v), str(o), "skipped") for v, o in plan
                                 if read_output_marker(o) is not None}
    tasks = [{"video": str(Path(v).resolve()), "out_dir": str(o.resolve()), "config_toml": toml_text,
              "config_source": config.source, "library": str(Path(library).resolve()), "max_frames": max_frames,
              "overlay": bool(overlay), "viewer": bool(viewer),
              "background": None if background is None else str(Path(background).resolve()),
              "overwrite": bool(overwrite), "warn_library": bool(warn_library)}
             for v, o in plan if str(o) not in done]
    results = {str(Path(o).resolve()): item for o, item in done.items()}
    with tqdm(total=len(plan), initial=len(done), desc="videos", unit="video", disable=not progress) as bar:
        for item in executor.map(_track_job, tasks):
            results[item.out_dir] = item
            bar.update(1)
    return [results[str(o.resolve())] for _, o in plan]
