"""Run the tracking pipeline on one video and write its outputs (track, demo, bench)."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import time
import warnings
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from recogpose_core import InputError, RecogposeError, RecogposeWarning
from recogpose_core.library import PoseLibrary
from recogpose_core.io import OutputDir
from recogpose_core.io import write_bytes_atomic
from recogpose_core.pipeline import TIMED_STAGES, Checkpoint, TrackingResult, track_frames
from recogpose_core.pipeline import MaskRecorder, TrackOutputs, write_tracking_outputs
from recogpose_core.pipeline import frame_record
from recogpose_core.io import is_live_source, paced, read_live, read_video, video_info

from ._assemble import Pipeline, config_for_library, write_resolved_config

__all__ = ["TrackRun", "Checkpointer", "checkpoint_folder", "run_tracking", "run_people",
           "target_selector", "summarize_run"]


@dataclass(frozen=True)
class TrackRun:
    """One tracked video: the pipeline result, the files written and the wall time."""

    result: TrackingResult
    outputs: TrackOutputs
    seconds: float
    n_frames: int
    checkpointer: "Checkpointer | None" = None

    def published(self, out: "OutputDir") -> "TrackRun":
        """The same run with its output paths where :class:`OutputDir` ``out`` published them."""
        moved = {f.name: (None if (p := getattr(self.outputs, f.name)) is None else out.path(p))
                 for f in fields(self.outputs)}
        return replace(self, outputs=TrackOutputs(**moved))


def output_step(section, catalog=None):
    """The ``[output]`` step of a config (None for ``bone_lengths = "as_chained"``).

    Reads ``skeleton`` (a .asf/.bvh file) with its motion source; errors are one line.
    """
    from recogpose_core.body import OutputProportions, skeleton_from_joints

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
    jsonl=None,
    lag_s: float | None = None,
    checkpoint_dir=None,
    checkpoint_every: int = 300,
    realtime: bool = False,
    resume: bool = True,
    target=None,
    recorded=None,
    camera=None,
    front: str = "process",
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
    (:func:`~recogpose_core._track_outputs.write_tracking_outputs`); ``camera``: a
    :class:`~recogpose_core._trajectory.CameraHints` of what is known of the camera for the
    track's path on the ground.

    Streaming (docs/formats.md, "Streaming"): ``jsonl``, a text stream, gets each frame's
    raw result as one JSON line as soon as it is decided; ``lag_s`` bounds the wait (seconds
    of video); ``checkpoint_dir`` keeps a checkpoint every ``checkpoint_every`` frames and
    continues from one left there by a killed run with the same inputs
    (:class:`Checkpointer`; ``resume=False``: start from frame 0). ``video`` may be a live source (a camera index or a stream URL,
    :func:`~recogpose_core._video.is_live_source`): read once, so without overlay or viewer
    images. ``realtime``: read a file at its own frame rate, as a live source delivers it.
    ``target``: a
    :class:`~recogpose_core._target.TargetChoice` (``--target``, ``--target-box``; default:
    the segmenter's ``target`` rule, when set, see :func:`target_selector`); ``recorded``: a
    :class:`~recogpose_core._target.RecordedTarget` to track instead (``--all-people``).
    ``front``: where the front half runs (``--front``; :func:`~recogpose_core._pipeline.track_frames`).
    """
    from tqdm import tqdm

    live = is_live_source(video)
    if live:
        fps, frames = read_live(video, max_frames=max_frames)  # opened once: a camera may not open twice
        frames, size = _noting_size(frames)
        total = max_frames
        overlay, viewer = False, viewer  # the source cannot be read a second time
    else:
        info = video_info(video)
        if info.n_frames == 0:
            raise InputError(f"{video}: the video has no frames")
        fps = info.fps if info.fps and info.fps > 0 else 30.0
        total = info.n_frames if max_frames is None else min(info.n_frames or max_frames, max_frames)
        size = {"width": info.width, "height": info.height}
    if background is not None:
        bg = video_info(background)
        if not live and bg.shape != info.shape:
            raise InputError(
                f"background video {background} is {bg.width}x{bg.height} but {video} is "
                f"{info.width}x{info.height}; give a video of the empty scene from the same camera at the same size"
            )
    config = config_for_library(pipe.config, library, warn=warn_library)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lag_frames = None if lag_s is None else int(round(lag_s * fps))
    stream = jsonl is not None or lag_s is not None or checkpoint_dir is not None or live
    if stream and pipe.chainer.stream(library, fps=fps, lag_frames=lag_frames) is None:
        if jsonl is not None or lag_s is not None:
            raise InputError(f"chainer {pipe.chainer.name!r} cannot stream its decisions; track without --jsonl/--lag")
        stream = False
    ckpt = None
    if stream and checkpoint_dir is not None and not live:
        key = {"video": _file_key(video), "background": _file_key(background), "max_frames": max_frames,
               "library": str(Path(library.path).resolve()), "config": config.model_dump(mode="json"),
               "every": checkpoint_every, "masks": bool(overlay or viewer),
               "target": None if target is None else repr(target), "lag_s": lag_s}
        try:
            ckpt = Checkpointer(checkpoint_dir, key=key, every=checkpoint_every, fresh=not resume)
        except CheckpointBusy:  # another run into the same --out: this one keeps none (and cannot be resumed)
            ckpt = None
    spool = None if ckpt is None else ckpt.folder / "masks.bin"
    masks = None
    if overlay or viewer:
        masks = MaskRecorder(spool, keep=ckpt.resumed_frames if ckpt is not None else 0,
                             on_spool_error=None if ckpt is None else ckpt.disable)
    if ckpt is not None and masks is not None:
        ckpt.before_save = masks.sync
    on_row = None
    if jsonl is not None:
        def on_row(row):
            jsonl.write(json.dumps(frame_record(row, 0)) + "\n")
            jsonl.flush()
    elif stream:
        def on_row(row):
            return None
    if not live:
        frames = read_video(video, max_frames=max_frames)
        if realtime:
            frames = paced(frames, fps)
    bar = tqdm(total=total or None, desc="tracking", unit="frame", disable=not progress)
    if ckpt is not None and ckpt.resumed_frames:
        import sys

        print(f"resuming after frame {ckpt.resumed_frames} from the checkpoint in {ckpt.folder}", file=sys.stderr)
        bar.update(ckpt.resumed_frames)
        bar.set_description(f"tracking (resumed after frame {ckpt.resumed_frames})")
    if recorded is not None:  # --all-people: the recorded masks and choices of one person
        selector, stages = recorded, replace(pipe, segmenter=recorded.segmenter())
    else:
        selector, stages = target_selector(pipe, fps=fps, choice=target, lag_s=lag_s), pipe
    t0 = time.perf_counter()
    try:
        result = track_frames(
            frames,
            stages,
            library,
            fps=fps,
            background=None if background is None or recorded is not None else read_video(background),
            on_mask=masks,
            progress=bar.update,
            on_row=on_row,
            lag_frames=lag_frames,
            checkpoint=None if ckpt is None else ckpt.checkpoint(),
            target=selector,
            front=front,
        )
    except RecogposeError:
        if ckpt is not None:  # bad input or config: a rerun would fail the same way
            ckpt.remove()
        raise
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    recorded_video = video if publish is None else publish.path(video)  # the demo's video is in the staging folder
    extra = {"source": {"video": str(recorded_video), "library": str(library.path), "frames": result.n_frames,
                        "background": None if background is None else str(background)}}
    if result.target is not None:
        extra["target"] = result.target
    outputs = write_tracking_outputs(
        result,
        out,
        frames=read_video(video, max_frames=max_frames) if (overlay or viewer) and not live else None,
        masks=masks,
        fps=fps,
        extra=extra,
        overlay=overlay,
        viewer=viewer,
        ground_truth=ground_truth,
        image_size=(size.get("width", 0), size.get("height", 0)),
        camera=camera,
    )
    write_resolved_config(config, out, name=None if publish is None else publish.out.name)
    return TrackRun(result=result, outputs=outputs, seconds=seconds, n_frames=result.n_frames, checkpointer=ckpt)


def _noting_size(frames):
    """``frames`` as they are, and a dict that gets the image's width and height at the first frame."""
    size: dict[str, int] = {}

    def gen():
        for fr in frames:
            if not size:
                size["height"], size["width"] = fr.image.shape[:2]
            yield fr

    return gen(), size


def checkpoint_folder(out) -> Path:
    """Where ``recogpose track --out OUT`` keeps its checkpoints: ``.OUT.checkpoint`` beside it."""
    out = Path(out).resolve()
    return out.parent / f".{out.name}.checkpoint"


def _file_key(path) -> dict | None:
    if path is None:
        return None
    try:
        st = os.stat(path)
    except OSError:  # an image-sequence pattern
        return {"path": str(Path(path).resolve())}
    return {"path": str(Path(path).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


class CheckpointBusy(RuntimeError):
    """Another live run holds the checkpoint folder."""


class Checkpointer:
    """A run's checkpoints in one folder (``key.json``, ``state.pkl``, ``done-NNNNNN.pkl``, ``masks.bin``).

    ``key`` (plain JSON) names the inputs: a folder holding another key is cleared and the
    run starts from frame 0; one with the same key and a state resumes from it. Each save
    writes what was done since the last one into a new ``done`` file, then the state
    (atomically: a killed save leaves the previous state, which ignores the newer file).
    The files are pickles this command wrote; delete the folder to start over. One run at a
    time holds the folder (an exclusive lock on ``FOLDER.lock`` beside it; another run raises
    :class:`CheckpointBusy` and keeps no checkpoints). Checkpoints are a convenience: a save
    that fails (a full disk) removes the folder, warns once, and the run goes on without.
    """

    def __init__(self, folder, *, key: dict, every: int, fresh: bool = False):
        import fcntl

        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.folder, self.every = Path(folder), int(every)
        self.before_save = None
        self.state, self.done = None, []
        self.disabled = False
        self._lock_path = self.folder.with_name(self.folder.name + ".lock")
        self._lock = open(self._lock_path, "a+")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise CheckpointBusy(f"another run is keeping checkpoints in {self.folder}; this one keeps none "
                                 "(it cannot be resumed)") from None
        key_text = json.dumps(key, sort_keys=True, default=str)
        kfile = self.folder / "key.json"
        same = not fresh and kfile.exists() and kfile.read_text() == key_text
        if same and (self.folder / "state.pkl").exists():
            with open(self.folder / "state.pkl", "rb") as fh:
                self.state = pickle.load(fh)
            for k in range(self.state["n_done"]):
                with open(self.folder / f"done-{k:06d}.pkl", "rb") as fh:
                    self.done.append(pickle.load(fh))
        else:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder.mkdir(parents=True)
            write_bytes_atomic(kfile, key_text.encode())

    @property
    def resumed_frames(self) -> int:
        return 0 if self.state is None else int(self.state["consumed"])

    def checkpoint(self) -> Checkpoint:
        return Checkpoint(save=self._save, every=self.every, state=self.state, done=self.done)

    def _save(self, state: dict, done: dict) -> None:
        if self.disabled:
            return
        n = len(self.done)
        try:
            write_bytes_atomic(self.folder / f"done-{n:06d}.pkl", pickle.dumps(done, protocol=pickle.HIGHEST_PROTOCOL))
            self.done.append(None)  # only the count is needed from here on
            if self.before_save is not None:
                self.before_save()
            write_bytes_atomic(self.folder / "state.pkl", pickle.dumps({**state, "n_done": n + 1},
                                                                       protocol=pickle.HIGHEST_PROTOCOL))
        except (OSError, RecogposeError) as exc:
            self.disable(exc)

    def disable(self, reason) -> None:
        """Keep no more checkpoints (and free their disk space)."""
        if not self.disabled:
            self.disabled = True
            shutil.rmtree(self.folder, ignore_errors=True)
            warnings.warn(f"checkpoints stopped ({reason}); this run cannot be resumed", RecogposeWarning, stacklevel=2)

    def remove(self) -> None:
        """The run is published (or failed for good): its checkpoints and lock go."""
        shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self._lock_path.unlink()
        except OSError:
            pass
        self._lock.close()


def target_selector(pipe: Pipeline, *, fps: float, choice=None, lag_s: float | None = None):
    """The target selector of a run: the segmenter's ``target`` params (None: the paper's
    whole mask) or, with a ``choice`` (``--target``), those params or their defaults.
    ``lag_s`` (``--lag``): the default rule's look-ahead is at most this, so that no frame
    waits longer for its person than the lag allows."""
    from recogpose_core.silhouette import TargetParams, TargetSelector

    params = getattr(pipe.segmenter.params, "target", None)
    if params is None and choice is None:
        return None
    params = params or TargetParams()
    if lag_s is not None and lag_s < params.lookahead_s:
        params = params.model_copy(update={"lookahead_s": float(lag_s)})
    return TargetSelector(params, fps=fps, choice=choice)


def run_people(video, pipe: Pipeline, library: PoseLibrary, out_dir, *, max_frames: int | None = None,
               progress: bool = True, background=None, publish: OutputDir | None = None, **kwargs) -> list[TrackRun]:
    """``--all-people``: link the whole video once, then track every person into ``out_dir/person_K/``.

    People are numbered by first appearance (``person_1`` ...); ``people.csv`` lists them
    (docs/formats.md). Other keywords as :func:`run_tracking`.

    Raises
    ------
    InputError
        No person in the video.
    """
    from recogpose_core.io import write_bytes_atomic
    from recogpose_core.silhouette import RecordedTarget, TargetParams, link_people

    info = video_info(video)
    if info.n_frames == 0:
        raise InputError(f"{video}: the video has no frames")
    fps = info.fps if info.fps and info.fps > 0 else 30.0
    params = getattr(pipe.segmenter.params, "target", None) or TargetParams()

    def pairs():
        buffered = []

        def tee():
            for fr in read_video(video, max_frames=max_frames):
                buffered.append(fr)
                yield fr

        bg = None if background is None else read_video(background)
        masks = pipe.segmenter.segment(tee()) if bg is None else pipe.segmenter.segment(tee(), background=bg)
        for m in masks:
            yield buffered.pop(0), m

    people = link_people(pairs(), fps=fps, params=params)
    if not people.persons:
        raise InputError(f"{video}: no person found (nobody in view for {params.min_presence_s:g} s or more)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs, rows = [], ["person,tracklet,first_frame,last_frame,frames_ok,score"]
    for k, pid in enumerate(people.persons, start=1):
        tfs = people.frames[pid]
        ok = [tf.index for tf in tfs if tf.ok]
        sub = out / f"person_{k}"
        rec = RecordedTarget(tfs, label=f"person {k}")
        runs.append(run_tracking(video, pipe, library, sub, max_frames=max_frames, progress=progress,
                                 background=background, publish=publish, recorded=rec, **kwargs))
        seen = [tf.index for tf in tfs if tf.status != "absent"]
        rows.append(f"{k},{pid},{seen[0]},{seen[-1]},{len(ok)},{people.scores[pid]:.6g}")
    write_bytes_atomic(out / "people.csv", ("\n".join(rows) + "\n").encode("utf-8"))
    return runs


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
    if r.target is not None:
        lines.append(f"target: {r.target}")
    stage = {k: r.timings[k] for k in TIMED_STAGES if k in r.timings}  # not the waits and counts
    total = sum(stage.values()) or 1.0
    share = ", ".join(f"{k} {1000 * v / n:.1f} ms ({100 * v / total:.0f}%)" for k, v in sorted(stage.items(), key=lambda kv: -kv[1]))
    lines.append(f"per frame: {share}")
    st = r.stream
    if st is not None and st.latency_s.size:
        lag = "exact decisions only" if st.lag_frames is None else f"lag {st.lag_frames} frames"
        lines.append(f"streamed ({lag}): {st.n_exact} frames decided exactly, {st.n_lagged} by the lag; latency "
                     f"p50 {np.percentile(st.latency_s, 50):.2f} s, p95 {np.percentile(st.latency_s, 95):.2f} s")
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
