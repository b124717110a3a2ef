"""Run the tracking pipeline on one video and write its outputs (track, demo, bench)."""

from __future__ import annotations

import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

from recogpose_core import InputError
from recogpose_core._library import PoseLibrary
from recogpose_core._outdir import OutputDir
from recogpose_core._pipeline import TrackingResult, TrackingStages, track_frames
from recogpose_core._track_outputs import MaskRecorder, TrackOutputs, write_tracking_outputs
from recogpose_core._video import read_video, video_info

from ._assemble import Pipeline, config_for_library, write_resolved_config

__all__ = ["TrackRun", "tracking_stages", "run_tracking", "summarize_run"]


@dataclass(frozen=True)
class TrackRun:
    """One tracked video: the pipeline result, the files written and the wall time."""

    result: TrackingResult
    outputs: TrackOutputs
    seconds: float
    n_frames: int

    def published(self, out: "OutputDir") -> "TrackRun":
        """The same run with its output paths where :class:`OutputDir` ``out`` published them."""
        moved = {f.name: (None if (p := getattr(self.outputs, f.name)) is None else out.path(p))
                 for f in fields(self.outputs)}
        return replace(self, outputs=TrackOutputs(**moved))


def output_step(section, catalog=None):
    """The ``[output]`` step of a config (None for ``bone_lengths = "as_chained"``).

    Reads ``skeleton`` (a .asf/.bvh file) with its motion source; errors are one line.
    """
    from recogpose_core._proportions import OutputProportions, skeleton_from_joints

    if section.bone_lengths != "constant":
        return None
    skeleton = None
    if section.skeleton:
        from ._assemble import motion_source_for

        path = Path(section.skeleton)
        if not path.is_file():
            raise InputError(f"[output] skeleton {section.skeleton!r} does not exist; give a .asf or .bvh file")
        try:
            clip = motion_source_for(path, catalog).read(path)
            skeleton = skeleton_from_joints(clip.canonical, source=f"file:{path.name}")
        except ValueError as exc:
            raise InputError(f"[output] skeleton {section.skeleton!r}: {exc}") from None
    return OutputProportions(skeleton=skeleton, subject_height_cm=section.subject_height_cm or None)


def tracking_stages(pipe: Pipeline) -> TrackingStages:
    """The stages of a built pipeline that the tracker runs."""
    return TrackingStages(
        segmenter=pipe.segmenter,
        flow=pipe.flow,
        features=pipe.features,
        retriever=pipe.retriever,
        chainer=pipe.chainer,
        smoother=pipe.smoother,
        output=output_step(pipe.config.output),
    )


def run_tracking(
    video,
    pipe: Pipeline,
    library: PoseLibrary,
    out_dir,
    *,
    max_frames: int | None = None,
    overlay: bool = True,
    viewer: bool = True,
    progress: bool = True,
    background=None,
    publish: OutputDir | None = None,
    warn_library: bool = False,
    ground_truth=None,
) -> TrackRun:
    """Track ``video`` with ``pipe`` against ``library``; write everything into ``out_dir``.

    ``out_dir`` is written into as it is: commands pass the staging folder of an
    :class:`~recogpose_core._outdir.OutputDir`, which publishes the outputs whole.
    ``background``: optional video of the empty scene from the same camera; the
    segmenter models it instead of the video's first frames. ``publish``: the
    :class:`~recogpose_core._outdir.OutputDir` whose staging folder ``out_dir`` is; the saved
    config's header names the published folder, and a video inside the staging folder (the
    demo's) is recorded where it is published. The saved config records the
    library's ``[library]``; ``warn_library``: warn when it differs from the config's
    (:func:`~recogpose_registry._assemble.config_for_library`). ``overlay``, ``viewer``:
    write ``overlay.mp4``, ``view.html``; ``ground_truth``: the clip's ground truth, drawn
    beside the track in ``skeleton_3d.png`` and charted in the viewer
    (:func:`~recogpose_core._track_outputs.write_tracking_outputs`).
    """
    from tqdm import tqdm

    info = video_info(video)
    if info.n_frames == 0:
        raise InputError(f"{video}: the video has no frames")
    if background is not None:
        bg = video_info(background)
        if bg.shape != info.shape:
            raise InputError(
                f"background video {background} is {bg.width}x{bg.height} but {video} is "
                f"{info.width}x{info.height}; give a video of the empty scene from the same camera at the same size"
            )
    fps = info.fps if info.fps and info.fps > 0 else 30.0
    total = info.n_frames if max_frames is None else min(info.n_frames or max_frames, max_frames)
    config = config_for_library(pipe.config, library, warn=warn_library)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    masks = MaskRecorder() if overlay or viewer else None
    bar = tqdm(total=total or None, desc="tracking", unit="frame", disable=not progress)
    t0 = time.perf_counter()
    try:
        result = track_frames(
            read_video(video, max_frames=max_frames),
            tracking_stages(pipe),
            library,
            fps=fps,
            background=None if background is None else read_video(background),
            on_mask=masks,
            progress=bar.update,
        )
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    recorded = video if publish is None else publish.path(video)  # the demo's video is in the staging folder
    extra = {"source": {"video": str(recorded), "library": str(library.path), "frames": result.n_frames,
                        "background": None if background is None else str(background)}}
    outputs = write_tracking_outputs(
        result,
        out,
        frames=read_video(video, max_frames=max_frames) if overlay or viewer else None,
        masks=masks,
        fps=fps,
        extra=extra,
        overlay=overlay,
        viewer=viewer,
        ground_truth=ground_truth,
    )
    write_resolved_config(config, out, name=None if publish is None else publish.out.name)
    return TrackRun(result=result, outputs=outputs, seconds=seconds, n_frames=result.n_frames)


def summarize_run(run: TrackRun) -> str:
    """A few lines: frames tracked, what could not be tracked, speed and stage shares."""
    r = run.result
    n = r.n_frames
    valid = int(r.track.valid.sum())
    missing = [rep.index for rep in r.reports if rep.status != "ok"]
    lines = [f"tracked {valid} of {n} frames in {run.seconds:.1f} s ({n / max(run.seconds, 1e-9):.1f} frames/s)"]
    if missing:
        spans = _spans(missing)
        lines.append(f"not tracked (no person or lost): frames {spans}")
    total = sum(r.timings.values()) or 1.0
    share = ", ".join(f"{k} {1000 * v / n:.1f} ms ({100 * v / total:.0f}%)" for k, v in sorted(r.timings.items(), key=lambda kv: -kv[1]))
    lines.append(f"per frame: {share}")
    lines.append(f"outputs in {run.outputs.out_dir}")
    return "\n".join(lines)


def _spans(idx: list[int]) -> str:
    out, start, prev = [], idx[0], idx[0]
    for i in idx[1:]:
        if i != prev + 1:
            out.append(f"{start}-{prev}" if prev > start else f"{start}")
            start = i
        prev = i
    out.append(f"{start}-{prev}" if prev > start else f"{start}")
    return ", ".join(out[:20]) + (" ..." if len(out) > 20 else "")
