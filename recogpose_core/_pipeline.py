"""The tracking pipeline: runs built stages over a video (Figure 1 of the paper).

It takes *built* stage instances (the registry assembles them from a config) and knows
nothing of plugins or configs itself.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import itertools
import multiprocessing
import os
import queue
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field, make_dataclass, replace
from typing import Any, Callable, Iterable, Iterator, Mapping, Optional

import numpy as np

from ._boundary import extract_boundary
from ._stages import STAGE_BASES, STAGE_SLOTS
from ._types import CandidatePool, Flow, Frame, Mask, Observation, PoseTrack
from ._video import WorkingScale, working_shape
from .parallel._fork import can_fork
from .parallel._contention import RunQueueShare
from .parallel._slots import ByteSlots, FrameSlots

__all__ = ["Pipeline", "TrackingResult", "TIMED_STAGES", "FrameReport", "StreamStats", "Checkpoint", "track_frames", "concat_rows", "track_row", "run_ahead",
           "run_ahead_process", "FRONT_WORKERS", "RETRIEVAL_SIDES"]

FRONT_DEPTH = 8
"""Frames in flight each way between the tracking process and its front process."""

FRONT_WORKERS: tuple[str, ...] = ("process", "thread", "off")
"""Where :func:`track_frames` runs its front half (``front=``, ``recogpose track --front``):
a forked process, a second thread, or in line with the back half."""

TIMED_STAGES: tuple[str, ...] = ("segment", "flow", "features", "retrieve", "chain", "refine", "smooth")
"""The stages whose seconds :attr:`TrackingResult.timings` holds (its other keys are waits and counts)."""

RETRIEVAL_SIDES: tuple[str, ...] = ("balance", "front", "main")
"""Where a front process's person frames are described and retrieved (``retrieval=`` of
:func:`track_frames`): frame by frame in whichever process is free (``"balance"``), in the front
process, or in the tracking process."""


def _pipeline_class() -> type:
    fields = [(slot.name, Mapping[str, STAGE_BASES[slot.kind]] if slot.keyed else STAGE_BASES[slot.kind])
              for slot in STAGE_SLOTS]
    fields += [("output", Optional[Callable[[PoseTrack, Any], PoseTrack]], field(default=None)),
               ("config", Any, field(default=None))]
    cls = make_dataclass("Pipeline", fields, frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = """Built stages of a pipeline: one attribute per slot of :data:`~recogpose_core.STAGE_SLOTS`.

    ``pipe.segmenter``, ``pipe.flow``, ...; ``pipe.renderer`` for ``[library.renderer]``; a keyed
    slot such as ``pipe.features`` maps each config key to its instance, in config order.
    ``output``: the step run on the smoothed track with the library (the ``[output]`` table's
    subject proportions, :class:`~recogpose_core._proportions.OutputProportions`), or None.
    ``config``: the resolved config the stages were built from (the registry's
    ``build_pipeline`` sets it; ``pipe.library`` is its ``[library]`` table), or None.
    :func:`track_frames` runs the slots whose ``tracking`` is true.
    """
    cls.library = property(lambda self: None if self.config is None else self.config.library,
                           doc="The config's ``[library]`` table (None without a config).")
    return cls


Pipeline = _pipeline_class()


@dataclass(frozen=True)
class FrameReport:
    """Per-frame diagnostics of the front half of the pipeline.

    Attributes
    ----------
    index : int
    status : str
        ``"ok"``, ``"no_person"`` (empty or too small mask) or ``"lost"``; with a target
        selector, also its statuses (``"absent"``, ``"hidden"``, ``"occluded"``,
        ``"partial"``; :mod:`recogpose_core._target`).
    mask_area : int
    pool_size : int
    n_scored : int
        Library entries scored by retrieval.
    reason : str
        Why the frame is not tracked, from the target selector ("" otherwise).
    """

    index: int
    status: str
    mask_area: int
    pool_size: int
    n_scored: int
    reason: str = ""


@dataclass(frozen=True)
class StreamStats:
    """How a streamed run decided its frames (:func:`track_frames` with ``on_row``).

    Attributes
    ----------
    lag_frames : int or None
        The lag bound (None: exact decisions only).
    n_exact, n_lagged : int
        Frames decided exactly (all surviving paths agreed, or their run ended) and by the lag.
    horizon : int
        Longest wait (frames) of an exact decision: a lag of at least this plus the travel
        prior's look-ahead streams the offline path.
    latency_s : ndarray of shape (F,), float32
        Per frame, seconds from reading the frame to ``on_row`` returning (its line written).
    """

    lag_frames: int | None
    n_exact: int
    n_lagged: int
    horizon: int
    latency_s: np.ndarray


@dataclass
class Checkpoint:
    """Where a streamed run keeps its checkpoints, and what it resumes from.

    ``save(state, done)`` is called every ``every`` frames with the pipeline's state (a
    picklable dict, bounded in size) and what was done since the previous call (a dict:
    ``rows``, a PoseTrack of the decided rows or None, ``reports`` and ``latency``, lists),
    so that the saves add up to the run. To resume, ``state`` is the last saved state and
    ``done`` every ``done`` saved until then, in order.
    """

    save: Callable[[dict, dict], None]
    every: int = 300
    state: dict | None = None
    done: list = field(default_factory=list)


@dataclass(frozen=True)
class TrackingResult:
    """Output of :func:`track_frames`.

    Attributes
    ----------
    track : PoseTrack
        Smoothed track.
    raw_track : PoseTrack
        Track before smoothing (the chained library poses, refined by the ``[refiner]`` stage).
    pools : list of CandidatePool or None
        Per frame (empty when streamed: a stream keeps only the undecided frames' pools).
    reports : list of FrameReport
    timings : dict of str to float
        Total seconds spent per stage (the keys of ``TIMED_STAGES``); with a front process also
        the wall seconds each half spent blocked (``wait_front``, ``front_wait_input``,
        ``front_wait_output``, ``front_wait_pool``) and, with ``retrieval="balance"``, the person
        frames its contention guard kept in the front (``balance_guarded``).
    stream : StreamStats or None
        How a streamed run decided its frames.
    target : str or None
        The person followed (``"person N"``) when a target selector ran, else None.
    retrieved : tuple of int
        Person frames described and retrieved in the front process and in this one.
    """

    track: PoseTrack
    raw_track: PoseTrack
    pools: list
    reports: list
    timings: dict = field(default_factory=dict)
    stream: StreamStats | None = None
    target: str | None = None
    retrieved: tuple[int, int] = (0, 0)

    @property
    def n_frames(self) -> int:
        return len(self.reports)


def track_frames(
    frames: Iterable[Frame],
    stages: Pipeline,
    library,
    *,
    fps: float,
    min_area_fraction: float = 0.0005,
    background: Iterable[Frame] | None = None,
    on_mask: Callable[[Frame, Mask], None] | None = None,
    progress: Callable[[int], None] | None = None,
    on_row: Callable[[PoseTrack], None] | None = None,
    lag_frames: int | None = None,
    checkpoint: Checkpoint | None = None,
    front: str = "process",
    target=None,
    retrieval: str = "balance",
) -> TrackingResult:
    """Track one video.

    Parameters
    ----------
    frames : iterable of Frame
        The video, in order (streamed; only the previous frame is kept).
    stages : Pipeline
        The built stages (the renderer is not used).
    library : PoseLibrary
    fps : float
        Frame rate of the video (for the track and the smoother). Observed flow is rescaled
        by ``library fps / fps`` before the features describe it (library flow spans one
        library frame); the chainer's flow term (eq 15) compares successive video frames and
        gets the flow as measured.
    min_area_fraction : float, keyword-only
        Masks smaller than this fraction of the image count as "no person".
    background : iterable of Frame, optional
        Frames of the empty scene for the segmenter's background model (see
        :meth:`Segmenter.segment`); by default it models the video's first frames.
    on_mask : callable, optional
        Called with every frame and its mask (for overlays) as they stream by.
    progress : callable, optional
        Called with 1 after every frame.
    on_row : callable, optional, keyword-only
        Stream the chain (:meth:`Chainer.stream`): called with each frame's one-frame raw
        track, in frame order, as soon as the frame is decided. Without it the chain still
        runs frame by frame through the chainer's exact stream when it has one (the same
        track as :meth:`Chainer.chain` over all pools, which a chainer without a stream gets
        after the last frame), and the refiner and smoother run once at the end.
    lag_frames : int, optional, keyword-only
        Streamed: the most newer frames a frame may wait for its decision (None: exact
        decisions only, the offline path).
    checkpoint : Checkpoint, optional, keyword-only
        Streamed: save the state every ``checkpoint.every`` frames; with ``checkpoint.state``
        continue from it (the frames before it are read again, and segmented again for the
        segmenter's model and state, but not otherwise processed).
    front : {"process", "thread", "off"}, keyword-only
        Where the front half (segmentation with its background fit, target
        selection, boundary, flow) runs, frames ahead of features, retrieval and chain
        (:data:`FRONT_DEPTH` with a process, 2 with a thread): ``"process"`` (default) a forked worker process (:func:`run_ahead_process`; the
        graph cut and much of the segmenter hold the GIL, so a thread does not give the back
        half a core of its own), which also describes and retrieves each person frame (the
        features and the retriever need only its observation and the previous pool; the pool
        comes back with the mask), so that this process has only the chain, the refiner and the
        outputs left, ``"thread"`` a second thread (:func:`run_ahead`), ``"off"`` in
        line. Masks and pools are the same bits in all three; with a refiner the refined track's
        last bits (about 1e-7 cm) can differ between modes and runs (cause not located).
        ``frames`` are read (decoded and
        resized to the working size) in this process, in a thread, and sent to the worker;
        ``background`` is read here before the fork (its first ``n_model_frames``). Side effects
        of the stages (the segmenter's, the target selector's) stay in the worker; what the
        result needs of them (timings, the target's description) comes back. Outside Linux and
        in a daemonic process (a Dask worker), ``"process"`` runs as ``"thread"``
        (:func:`~recogpose_core.parallel.can_fork`).
    target : TargetSelector, optional, keyword-only
        Which person to follow (:class:`recogpose_core._target.TargetSelector`): the mask
        becomes that person's alone, frames without them are not tracked (their status and
        reason in the reports). None: the whole mask (its largest component), the paper's.
    retrieval : {"balance", "front", "main"}, keyword-only
        With ``front="process"``: where features and retrieval run. ``"balance"`` (default)
        decides frame by frame: the front process hands a person frame's features and retrieval
        to this process when this process is waiting for its next item (idle) while the front
        has the next frame already read (else this process's reader, the supply of both, is what
        they wait for, and more work here would slow it) and the cores are not contended (the
        contention guard of :class:`_Balance`: on busy cores a frame handed over comes back late),
        and does them itself otherwise (the pools this process makes go back to the front
        process for its next local search; retrieval depends only on the frame and the previous
        pool, so where it runs changes no bit); ``"front"`` keeps them all in the front process;
        ``"main"`` runs them all here. Pools and paths are the same in all three; the refiner's last bits may not be
        (it depends on where its inputs were allocated: so do ``front="process"`` and
        ``"thread"``). Other fronts run them here.

    Returns
    -------
    TrackingResult
        Streamed, the raw track is the rows passed to ``on_row``.

    Notes
    -----
    Working resolution: a segmenter whose params have ``max_pixels`` (``howe_graphcut``,
    ``threshold``) gets every frame larger than that resized (:meth:`WorkingScale.frame`, the same
    factor on both axes, :func:`~recogpose_core._video.working_shape`); segmentation,
    boundary, flow, features, retrieval and chain all work on the smaller frame, and the
    results come back in the original pixels: ``joints_2d`` of every row and track, and the
    masks handed to ``on_mask`` (nearest neighbour). Pixel-valued params of the front half
    (the target selector's ``min_height_px``, ``min_area_px``) are in working pixels.
    """
    if front not in FRONT_WORKERS:
        raise ValueError(f"front must be one of {FRONT_WORKERS}, got {front!r}")
    if retrieval not in RETRIEVAL_SIDES:
        raise ValueError(f"retrieval must be one of {RETRIEVAL_SIDES}, got {retrieval!r}")
    if front == "process" and not can_fork():
        front = "thread"  # a daemonic worker (Dask) may not start processes; no fork: no process either
    timings: dict[str, float] = defaultdict(float)
    n_points = library.n_points
    rate = fps / library.fps  # observed flow per video frame -> per library frame
    streaming = on_row is not None or checkpoint is not None
    if lag_frames is not None and lag_frames < 0:
        raise ValueError(f"lag_frames must be >= 0 or None, got {lag_frames}")
    pools: list[CandidatePool | None] = []
    kept: list[Any] = []
    reports: list[FrameReport] = []
    rows: list[PoseTrack] = []       # decided one-frame rows not yet in a chunk (streamed, or offline_stream)
    chunks: list[PoseTrack] = []     # the decided rows, in compact chunks
    latency: list[float] = []
    n_reports = n_chunks = n_latency = 0  # how much the checkpoints hold
    read_at: dict[int, float] = {}
    prev_frame: Frame | None = None
    prev_pool: CandidatePool | None = None
    chain_stream = None
    offline_stream = None            # offline: the chainer's exact stream, when it has one
    refine_stream = None             # chained frame by frame: the refiner's state
    refine_kept: list[Any] = []      # chained once at the end: the refiner's sample of every frame
    refine_wait: dict[int, Any] = {} # chained frame by frame: samples of the frames the chain has not decided
    skip = 0                         # frames done before a resumed run
    if streaming:
        chain_stream = stages.chainer.stream(library, fps=fps, lag_frames=lag_frames)
        if chain_stream is None:
            from ._errors import ConfigError

            raise ConfigError(f"chainer {stages.chainer.name!r} cannot stream its decisions; "
                              "track without --jsonl / --lag, or use momentum_viterbi")
        refine_stream = stages.refiner.start(library, fps=fps)
        if checkpoint is not None and checkpoint.state is not None:
            st = checkpoint.state
            chain_stream = st["chain"]
            chain_stream.attach(library)
            refine_stream, refine_wait = st["refine"], dict(st["refine_wait"])
            if hasattr(refine_stream, "attach"):  # a refiner's state drops the library from its checkpoint
                refine_stream.attach(library)
            prev_pool, skip, prev_frame = st["prev_pool"], int(st["consumed"]), st["prev_frame"]
            for d in checkpoint.done:
                if d["rows"] is not None:
                    chunks.append(PoseTrack(**d["rows"]))
                reports.extend(d["reports"])
                latency.extend(d["latency"])
            n_reports, n_chunks, n_latency = len(reports), len(chunks), len(latency)
    else:
        # offline, the chain still runs frame by frame when the chainer can stream: its exact
        # decisions are the offline track (Chainer.stream), and its work then overlaps the front
        # half's instead of all coming after the last frame; so does the refiner's, row by row as
        # the chain decides them (Refiner.refine is its stream's rows, bit for bit)
        offline_stream = stages.chainer.stream(library, fps=fps, lag_frames=None)
        if offline_stream is not None:
            refine_stream = stages.refiner.start(library, fps=fps)
    # a stream that coasts across short gaps (momentum_viterbi's coast_gap_s) is told the target's status
    coasting = bool(getattr(chain_stream or offline_stream, "coasts", False))
    frame_iter = iter(frames)
    buffered: list[Frame] = []
    max_pixels = getattr(getattr(stages.segmenter, "params", None), "max_pixels", None)
    scale: list[WorkingScale] = []   # of the video's first frame: working -> original pixels

    def working(fr: Frame) -> Frame:
        return WorkingScale(fr.shape, working_shape(fr.shape, max_pixels)).frame(fr)

    def to_working():
        """The map of joints_2d from the original pixels back to the working ones (None: the same)."""
        return None if not scale or scale[0].identity else scale[0].to_working

    def to_original(track: PoseTrack) -> PoseTrack:
        if not scale or scale[0].identity:
            return track
        return replace(track, joints_2d=scale[0].points(track.joints_2d))

    if max_pixels is not None and background is not None:
        background = (working(fr) for fr in background)

    def scaled(src):
        """The video at the working size, with the time each frame was read:
        ``(frame, scale, read_at)`` (a front process gets these from this process)."""
        for fr in src:
            if not scale:
                scale.append(WorkingScale(fr.shape, working_shape(fr.shape, max_pixels)))
            yield scale[0].frame(fr), scale[0], time.perf_counter()

    started: list[bool] = []

    def tee(src):
        for fr, sc, t in src:
            if not scale:  # a front process: the scale found by the reading process
                scale.append(sc)
            if not started:
                started.append(True)
                if target is not None:  # a --target point or box is in the video's pixels
                    target.use_scale(sc)
            buffered.append(fr)
            if balance is not None:
                balance.received += 1
            if streaming:
                read_at[fr.index] = t
            yield fr

    def emit(new_rows):
        t = time.perf_counter()
        new_rows = [refine_stream.push(row, refine_wait.pop(int(row.frame_index[0]), None)) for row in new_rows]
        timings["refine"] += time.perf_counter() - t
        new_rows = [to_original(row) for row in new_rows]
        if side is not None:  # each decided row's vote, and its edge sample dropped: memory flat in the video's length
            for row in new_rows:
                side.vote_row(row, to_working=to_working())
        if streaming:
            for row in new_rows:
                on_row(row) if on_row is not None else None
                latency.append(time.perf_counter() - read_at.pop(int(row.frame_index[0]), time.perf_counter()))
        keep(new_rows)

    def keep(new_rows):
        """The decided rows, kept in compact chunks."""
        rows.extend(new_rows)
        if len(rows) >= 256:
            chunks.append(concat_rows(rows, fps=fps))
            rows.clear()

    def describe_retrieve(mask, boundary, flow, previous):
        """Features and retrieval of a person frame: ``(descriptors, pool)``."""
        t = time.perf_counter()
        # library flows span one library frame (1 / library fps): describe the observed
        # flow at that rate so the flow features compare like with like
        lib_flow = flow
        if flow is not None and abs(rate - 1.0) > 1e-9:
            lib_flow = Flow(index=flow.index, field=flow.field * np.float32(rate), valid=flow.valid)
        base = Observation(index=mask.index, mask=mask, boundary=boundary, flow=lib_flow)
        desc = {name: feat.describe(base) for name, feat in stages.features.items()}
        obs = Observation(index=mask.index, mask=mask, boundary=boundary, flow=flow, descriptors=desc)
        timings["features"] += time.perf_counter() - t
        t = time.perf_counter()
        pool = stages.retriever.retrieve(obs, library, features=stages.features, previous=previous)
        timings["retrieve"] += time.perf_counter() - t
        return desc, pool

    seen = [0]  # frames the segmenter has handed out
    side = getattr(stages.chainer, "side_vote", lambda: None)()  # the depth-order side vote (side_cue)
    keep_frames = front != "process" or on_mask is not None or checkpoint is not None
    pack = _pack_planes if front == "process" else (lambda x, **kw: x)
    flow_slots = None  # front process: the shared slots its flow fields' boxes come back in (ByteSlots)
    # with a front process, features and retrieval run there too (they need only the frame's
    # observation and the previous pool)
    retrieve_ahead = front == "process" and retrieval != "main"
    retrieved = [0, 0]  # person frames retrieved in the front process, in this one
    balance = _Balance() if front == "process" and retrieval == "balance" else None

    def front_items(src):
        """Segment, select the target, then (person frames) boundary and flow, of the frames
        of :func:`scaled`: ``(consumed, frame, mask, boundary, flow, chosen, scale, read_at, back)``,
        ``back`` the ``(descriptors, pool)`` of a person frame when ``retrieve_ahead`` (else None)."""
        prev = prev_frame
        previous = prev_pool  # retrieve_ahead: the pool of the last person frame (the checkpoint's on resume)
        awaited = None  # balance: the last person frame, retrieved by the tracking process (its pool not here yet)
        t0 = time.perf_counter()
        if background is None:
            masks = stages.segmenter.segment(tee(src))
        else:
            masks = stages.segmenter.segment(tee(src), background=background)
        def paired():
            for mask in masks:
                frame = buffered.pop(0)
                if frame.index != mask.index:
                    raise RuntimeError(f"segmenter returned mask {mask.index} for frame {frame.index}")
                seen[0] += 1
                yield frame, mask

        # the per-frame mask filter: the target person's own mask and status (None: the whole
        # mask, the paper's). A resumed run feeds it the frames before the checkpoint again, so
        # that its tracklets are those of the uninterrupted run.
        selected = ((f, m, None) for f, m in paired()) if target is None else target.select(paired())
        consumed = 0
        for frame, mask, chosen in selected:
            timings["segment"] += time.perf_counter() - t0
            consumed += 1
            if consumed <= skip:  # resumed: done before the checkpoint (segmented again for the model)
                read_at.pop(frame.index, None)
                t0 = time.perf_counter()
                continue
            h, w = mask.mask.shape
            boundary = None
            if (mask.area >= min_area_fraction * h * w) if chosen is None else chosen.ok:
                boundary = extract_boundary(mask.mask, n_points=n_points)
            flow = None
            if boundary is not None and prev is not None:
                t = time.perf_counter()
                flow = stages.flow.estimate(prev, frame, roi=mask)
                timings["flow"] += time.perf_counter() - t
            back = None  # retrieve_ahead: (descriptors, pool) of a person frame
            if retrieve_ahead:
                if boundary is None:
                    previous, awaited = None, None  # recovery: global search on the next person frame
                elif balance is not None and balance.hand_over():
                    awaited = mask.index  # the tracking process waits: it describes and retrieves this frame
                else:
                    if awaited is not None:
                        previous, awaited = balance.pool_of(awaited), None
                    back = describe_retrieve(mask, boundary, flow, previous)
                    previous = back[1] if len(back[1]) > 0 else None
            # a front process sends the frame's image back only when it is used here, and the
            # mask and flow as the boxes of their nonzero bytes (exact, a few % of the bytes)
            # the side vote's edge sample is cut here, where the image is (not sent back to the tracking process)
            edges = side.sample(frame.image, mask.mask) if side is not None and boundary is not None else None
            # (consumed goes up by one per item: its flow's slot)
            yield (consumed, frame if keep_frames else None, pack(mask), boundary, pack(flow, slots=flow_slots, k=consumed),
                   chosen, scale[0], read_at.pop(frame.index, None), back, edges)
            prev = frame
            t0 = time.perf_counter()

    def front_state() -> dict:
        """What the front half leaves behind (sent back by a front process when it ends)."""
        return {"segment": timings["segment"], "flow": timings["flow"], "features": timings["features"],
                "retrieve": timings["retrieve"], "seen": seen[0], "target": None if target is None else target.describe(),
                "front_wait_pool": 0.0 if balance is None else balance.wait_s,
                "balance_guarded": 0 if balance is None else balance.guarded}

    consumed = skip
    front_end: dict = {}
    if front == "process":
        if background is not None:  # read here (a video opened in this process cannot be decoded in a fork)
            n_bg = getattr(getattr(stages.segmenter, "params", None), "n_model_frames", None)
            background = list(background if n_bg is None else itertools.islice(background, n_bg))
        # 8 frames each way (about 40 MB at 656x490): the hand-offs between the processes then
        # ride out the scheduling delays of a busy machine instead of stalling both halves
        source = scaled(frame_iter)
        first = next(source, None)  # its size sets the shared slots the frames travel in
        send = receive = None
        if first is not None:
            source = itertools.chain([first], source)
            send, receive = _frame_transfer(FrameSlots(first[0].image.shape, first[0].image.dtype, depth=FRONT_DEPTH))
            # a flow field's box comes back in shared slots too (a whole (H, W, 2) float32 field fits; the
            # queue bound is the same)
            fh, fw = first[0].image.shape[:2]
            flow_slots = ByteSlots(fh * fw * 2 * np.dtype(np.float32).itemsize, depth=FRONT_DEPTH)
        if balance is not None:
            source = balance.counted(source)
        items = run_ahead_process(front_items, source, depth=FRONT_DEPTH, finish=front_state, into=front_end,
                                  send=send, receive=receive, waiting=None if balance is None else balance.waiting)
    elif front == "thread":
        items = run_ahead(front_items(scaled(frame_iter)))
    else:
        items = front_items(scaled(frame_iter))
    with contextlib.closing(items):  # a stop anywhere here also stops a front process or thread
        if front == "process":
            background = None  # the process has its copy
            _prepare_in_background(stages.smoother)  # while the front process fits, this one waits
        for consumed, frame, mask, boundary, flow, chosen, working_scale, t_read, back, edges in items:
            if balance is not None:
                balance.measure_tracking()
            if front == "process":
                mask, flow = _unpack_planes(mask), _unpack_planes(flow, slots=flow_slots, k=consumed)
            if not scale:  # a front process found it
                scale.append(working_scale)
            if t_read is not None:
                read_at[mask.index] = t_read
            if on_mask is not None:
                on_mask(frame, mask if scale[0].identity else Mask(index=mask.index, mask=scale[0].mask(mask.mask)))
            area = mask.area
            if boundary is None:
                obs = Observation(index=mask.index, mask=mask)
                pool = None
                t = time.perf_counter()
                sample = stages.chainer.observe(obs)
                refined = stages.refiner.observe(obs)
                status = "no_person" if chosen is None or chosen.ok else chosen.status
                reports.append(FrameReport(mask.index, status, area, 0, 0, "" if chosen is None else chosen.reason))
                prev_pool = None  # recovery: global search on the next person frame
            else:
                if back is not None:
                    desc, pool = back
                    retrieved[0] += 1
                else:
                    desc, pool = describe_retrieve(mask, boundary, flow, prev_pool)
                    retrieved[1] += 1
                    if balance is not None:  # for the front process's next local search
                        balance.send(mask.index, pool)
                obs = Observation(index=mask.index, mask=mask, boundary=boundary, flow=flow, descriptors=desc)
                if edges is not None:
                    side.add(mask.index, edges)
                t = time.perf_counter()
                refined = stages.refiner.observe(obs)
                timings["refine"] += time.perf_counter() - t
                t = time.perf_counter()
                sample = stages.chainer.observe(obs)
                ok = len(pool) > 0
                reports.append(FrameReport(mask.index, "ok" if ok else "lost", area, len(pool), int(pool.n_scored)))
                prev_pool = pool if ok else None
            gap = {"status": chosen.status} if coasting and chosen is not None else {}
            if chain_stream is not None:
                refine_wait[mask.index] = refined
                emit(chain_stream.push(pool, sample, index=mask.index, **gap))
            else:
                pools.append(pool)
                if offline_stream is not None:
                    refine_wait[mask.index] = refined
                    emit(offline_stream.push(pool, sample, index=mask.index, **gap))
                else:
                    refine_kept.append(refined)
                    kept.append(sample)
            timings["chain"] += time.perf_counter() - t
            prev_frame = frame
            if progress is not None:
                progress(1)
            if checkpoint is not None and consumed % checkpoint.every == 0:
                if rows:
                    chunks.append(concat_rows(rows, fps=fps))
                    rows.clear()
                new = chunks[n_chunks:]
                checkpoint.save({"consumed": consumed, "chain": chain_stream, "prev_pool": prev_pool, "prev_frame": prev_frame,
                                 "refine": refine_stream, "refine_wait": dict(refine_wait)},
                                {"rows": _plain(concat_rows(new, fps=fps)) if new else None, "reports": reports[n_reports:],
                                 "latency": latency[n_latency:]})
                n_chunks, n_reports, n_latency = len(chunks), len(reports), len(latency)
            t0 = time.perf_counter()
    if balance is not None:
        balance.close()
    if front == "process":
        timings["segment"], timings["flow"], seen[0] = front_end["segment"], front_end["flow"], front_end["seen"]
        timings["features"] += front_end["features"]  # both processes may have described and retrieved
        timings["retrieve"] += front_end["retrieve"]
        for k in ("wait_front", "front_wait_input", "front_wait_output", "front_wait_pool"):  # where the two halves idled (wall s)
            timings[k] = front_end.get(k, 0.0)
        if balance is not None:  # person frames the contention guard kept in the front
            timings["balance_guarded"] = front_end.get("balance_guarded", 0)
    front_target = front_end["target"] if front == "process" else (None if target is None else target.describe())
    if not reports:
        from ._errors import InputError

        raise InputError("the video has no frames; check the file (recogpose_core.read_video reads it)")
    if seen[0] < skip:
        from ._errors import InputError

        raise InputError(f"the video has {seen[0]} frames but the checkpoint was taken after {skip}; "
                         "it is not the video the checkpoint was made from")
    t = time.perf_counter()
    stream = None
    if chain_stream is not None:
        emit(chain_stream.close())
        raw = concat_rows(chunks + rows, fps=fps)
        stream = StreamStats(lag_frames, chain_stream.n_exact, chain_stream.n_lagged, chain_stream.horizon,
                             np.asarray(latency, np.float32))
    else:
        if offline_stream is not None:  # chained and refined frame by frame: the rows are done
            emit(offline_stream.close())
            raw = concat_rows(chunks + rows, fps=fps)
            chunks.clear()
            rows.clear()
        else:
            raw = stages.chainer.chain(pools, kept, library, fps=fps)
            timings["chain"] += time.perf_counter() - t
            t = time.perf_counter()
            raw = to_original(stages.refiner.refine(raw, refine_kept, library, fps=fps))
            timings["refine"] += time.perf_counter() - t
            t = time.perf_counter()
    timings["chain"] += time.perf_counter() - t
    if side is not None:
        raw = side.apply(raw, to_working=to_working())
    t = time.perf_counter()
    smooth = stages.smoother.smooth(raw)
    if stages.output is not None:  # subject proportions ([output], docs/formats.md)
        smooth = stages.output(smooth, library)
    timings["smooth"] += time.perf_counter() - t
    return TrackingResult(track=smooth, raw_track=raw, pools=pools, reports=reports, timings=dict(timings),
                          stream=stream, target=front_target, retrieved=(retrieved[0], retrieved[1]))


def concat_rows(rows: list[PoseTrack], *, fps: float) -> PoseTrack:
    """One track from consecutive pieces (the one-frame rows of :meth:`Chainer.stream`), in order.

    Parameters
    ----------
    rows : list of PoseTrack
        With the same diagnostics keys.
    fps : float

    Returns
    -------
    PoseTrack
    """
    if not rows:
        raise ValueError("concat_rows needs at least one row")
    keys = list(rows[0].diagnostics)
    return PoseTrack(
        fps=float(fps),
        frame_index=np.concatenate([r.frame_index for r in rows]),
        valid=np.concatenate([r.valid for r in rows]),
        joints_3d=np.concatenate([r.joints_3d for r in rows]),
        joints_2d=np.concatenate([r.joints_2d for r in rows]),
        facing_deg=np.concatenate([r.facing_deg for r in rows]),
        diagnostics={k: np.concatenate([r.diagnostics[k] for r in rows]) for k in keys},
    )


def track_row(track: PoseTrack, i: int) -> PoseTrack:
    """Row ``i`` of a track as a one-frame track (the form :meth:`Chainer.stream` hands out).

    Parameters
    ----------
    track : PoseTrack
    i : int

    Returns
    -------
    PoseTrack
        One frame; the optional per-frame fields (``root_world``, ``contacts``) sliced too.
    """
    n = len(track)
    if not -n <= i < n:
        raise IndexError(f"row {i} of a {n}-frame track")
    sl = slice(i, i + 1) if i >= 0 else slice(n + i, n + i + 1)
    return PoseTrack(
        fps=track.fps, frame_index=track.frame_index[sl], valid=track.valid[sl], joints_3d=track.joints_3d[sl],
        joints_2d=track.joints_2d[sl], facing_deg=track.facing_deg[sl],
        diagnostics={k: v[sl] for k, v in track.diagnostics.items()},
        root_world=None if track.root_world is None else track.root_world[sl],
        contacts=None if track.contacts is None else track.contacts[sl], skeleton=track.skeleton)


def _plain(track: PoseTrack) -> dict:
    """A track's fields as plain values (picklable; ``PoseTrack(**d)`` rebuilds it)."""
    return {"fps": track.fps, "frame_index": track.frame_index, "valid": track.valid, "joints_3d": track.joints_3d,
            "joints_2d": track.joints_2d, "facing_deg": track.facing_deg, "diagnostics": dict(track.diagnostics)}


def _prepare_in_background(stage) -> None:
    """Run ``stage.prepare()`` (a stage's optional one-off set-up, e.g. the smoother's imports) in a
    daemon thread; an error there is left for the stage's own call to meet."""
    prepare = getattr(stage, "prepare", None)
    if not callable(prepare):
        return

    def run():
        try:
            prepare()
        except Exception:  # the stage's main method raises it where it belongs
            pass

    threading.Thread(target=run, name="recogpose-prepare", daemon=True).start()


class _Balance:
    """The channels of ``track_frames(retrieval="balance")``, made before the front process
    is forked: ``waiting``, a shared byte that the tracking process sets while it waits for the
    front's next item (:func:`run_ahead_process`); ``sent``, a shared count of the frames its
    reader has queued for the front (:meth:`counted`; the front counts those it got in
    ``received``) and ``read_all``, set once it has read the last; and a queue of the
    ``(index, pool)`` of the person frames the tracking process retrieved, for the front's next
    local search.

    The contention guard: each process's main thread measures the share of its runnable time
    it waited for a core (:class:`~recogpose_core.parallel.RunQueueShare`, over its last
    ``CONTENTION_WINDOW`` frames; the tracking process's in the shared ``tracking_share``). While
    either share is above ``CONTENDED_SHARE``, or the kernel gives no such figure, the front keeps
    every frame: with the cores contended (another job, or the tracking process's reader decoding
    large frames), a frame handed over comes back late and the front waits for its pool, time
    that other threads take rather than this job (``retrieval="balance"`` was slower than
    ``"front"`` there before the guard, benchmarks/speed_notes.md)."""

    CONTENDED_SHARE = 0.2  # run-queue share above which the cores count as contended
    CONTENTION_WINDOW = 16  # frames over which each share is measured

    def __init__(self):
        ctx = multiprocessing.get_context("fork")
        self.waiting = ctx.RawValue("b", 0)
        self.sent = ctx.RawValue("q", 0)
        self.read_all = ctx.RawValue("b", 0)
        self.tracking_share = ctx.RawValue("d", -1.0)  # the tracking process's share (-1: none yet / unknown)
        self.received = 0  # front process: frames got from the reader
        self._pools = ctx.Queue()  # unbounded (a feeder thread): the tracking process never blocks on it
        self._pools.cancel_join_thread()  # nor waits at exit for pools a stopped front will not read
        self.wait_s = 0.0  # front process: wall seconds spent waiting for a pool
        self.guarded = 0  # front process: frames kept because the cores were contended
        self._front_share = RunQueueShare(window=self.CONTENTION_WINDOW)
        self._tracking = RunQueueShare(window=self.CONTENTION_WINDOW)

    def idle(self) -> bool:
        """Front process: whether the tracking process is waiting for an item now."""
        return bool(self.waiting.value)

    def measure_tracking(self) -> None:
        """Tracking process (its main thread, once per item): publish its run-queue share."""
        share = self._tracking.sample()
        self.tracking_share.value = -1.0 if share is None else share

    def hand_over(self) -> bool:
        """Front process (its main thread, once per person frame): whether to leave this frame's
        features and retrieval to the tracking process: it waits for an item now, the front's
        next frame is already read (:meth:`frames_waiting`), and the cores are not contended."""
        front = self._front_share.sample()  # every frame, so that the window is the recent past
        if not (self.idle() and self.frames_waiting()):
            return False
        tracking = self.tracking_share.value
        if front is None or tracking < 0 or max(front, tracking) > self.CONTENDED_SHARE:
            self.guarded += 1
            return False
        return True

    def counted(self, source: Iterator) -> Iterator:
        """Tracking process: ``source``'s items, ``sent`` counting those the reader has queued
        (the reader asks for the next item once it has queued the last one)."""
        for it in source:
            yield it
            self.sent.value += 1
        self.read_all.value = 1

    def frames_waiting(self) -> bool:
        """Front process: whether a frame it has not got yet is already queued for it, or the
        reader has read the whole video (it is no longer anyone's supply)."""
        return self.sent.value > self.received or bool(self.read_all.value)

    def send(self, index: int, pool: CandidatePool) -> None:
        """Tracking process: the pool it made for frame ``index``."""
        self._pools.put((index, pool))

    def pool_of(self, index: int) -> CandidatePool | None:
        """Front process: the pool of frame ``index`` (None when empty: a global search next), waiting
        for it; the pools of earlier frames (not needed after a frame without a person) are skipped."""
        while True:
            t = time.perf_counter()
            i, pool = self._pools.get()
            self.wait_s += time.perf_counter() - t
            if i == index:
                return pool if len(pool) > 0 else None
            if i > index:
                raise RuntimeError(f"the pool of frame {index} was not sent back (frame {i} came first)")

    def close(self) -> None:
        self._pools.close()
        self._pools.cancel_join_thread()


def _frame_transfer(slots: FrameSlots):
    """``(send, receive)`` of :func:`run_ahead_process` for the ``(frame, scale, read_at)`` items
    of a video: the image in a shared slot (a frame of another size travels pickled)."""

    def send(k: int, item):
        frame = item[0]
        if not slots.fits(frame.image):
            return item
        slots.put(k, frame.image)
        return ("slot", k, frame.index, frame.time) + tuple(item[1:])

    def receive(sent):
        if not (isinstance(sent, tuple) and len(sent) > 0 and isinstance(sent[0], str)):
            return sent
        _, k, index, t, *rest = sent
        return (Frame(index=index, image=slots.take(k), time=t), *rest)

    return send, receive


def _pack_planes(item: Mask | Flow | None, *, slots: ByteSlots | None = None, k: int = 0):
    """A mask or a flow with its arrays in :class:`~recogpose_core.parallel.CompactArray` form,
    for the pipe from a front process (:func:`_unpack_planes` rebuilds it bit for bit); with
    ``slots``, the flow field's box goes into slot ``k`` (the item's number) and the pipe carries
    only where it is: no pickling of its bytes, no pushing them through the pipe."""
    from .parallel._compact import compact_array

    if item is None:
        return None
    if isinstance(item, Mask):
        return ("mask", item.index, compact_array(item.mask))
    if isinstance(item, Flow):
        field = compact_array(item.field)
        if slots is not None and slots.put(k, field.data):
            field = ("slot", field.shape, field.dtype, field.box, field.data.shape, field.data.dtype.str)
        return ("flow", item.index, field, None if item.valid is None else compact_array(item.valid))
    return item


def _unpack_planes(packed, *, slots: ByteSlots | None = None, k: int = 0):
    """The :class:`Mask` or :class:`Flow` of :func:`_pack_planes`' tuple (fresh numpy buffers;
    a field in slot ``k`` of ``slots`` is copied out here, before the next item is got)."""
    from .parallel._compact import CompactArray

    if not isinstance(packed, tuple):
        return packed

    def frozen(c):  # a fresh array, read-only: the dataclass then keeps it instead of copying it
        if isinstance(c, tuple):  # ("slot", shape, dtype, box, data shape, data dtype): the box's values in the slot
            _, shape, dtype, box, dshape, ddtype = c
            c = CompactArray(shape=shape, dtype=dtype, box=box, data=slots.view(k, dshape, ddtype))
        a = c.expand()
        a.flags.writeable = False
        return a

    if packed[0] == "mask":
        return Mask(index=packed[1], mask=frozen(packed[2]))
    return Flow(index=packed[1], field=frozen(packed[2]), valid=None if packed[3] is None else frozen(packed[3]))


_IMMUTABLE = (int, float, complex, str, bytes, bool, type(None))


def _fresh_copy(obj):
    """``copy.deepcopy(obj)`` for the items of a front process, without its per-object Python
    overhead: numpy arrays copied into fresh buffers (``ndarray.copy``, as ``deepcopy`` does),
    tuples, lists and dicts rebuilt, dataclass instances shallow-copied with their fields
    copied in turn, immutable scalars shared; anything else goes through ``copy.deepcopy``."""
    if isinstance(obj, _IMMUTABLE):
        return obj
    if isinstance(obj, np.ndarray):
        return obj.copy(order="K") if obj.dtype != object else copy.deepcopy(obj)
    if type(obj) is tuple:
        return tuple(_fresh_copy(x) for x in obj)
    if type(obj) is list:
        return [_fresh_copy(x) for x in obj]
    if type(obj) is dict:
        return {k: _fresh_copy(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type) and not hasattr(obj, "__slots__"):
        out = copy.copy(obj)
        for f in dataclasses.fields(obj):
            if f.name in obj.__dict__:
                object.__setattr__(out, f.name, _fresh_copy(obj.__dict__[f.name]))
        return out
    return copy.deepcopy(obj)


class ClosingIterator:
    """An iterator over ``items`` whose :meth:`close` also calls ``cleanup()``, even when it was
    never advanced (a generator's ``finally`` runs only once the generator has started, so a stop
    between its creation and its first item would skip it); also on garbage collection."""

    def __init__(self, items: Iterator, cleanup: Callable[[], Any]):
        self._items, self._cleanup = items, cleanup

    def __iter__(self):
        return self

    def __next__(self):
        return next(self._items)

    def close(self) -> None:
        try:
            close = getattr(self._items, "close", None)
            if close is not None:
                close()
        finally:
            self._cleanup()

    def __del__(self):
        with contextlib.suppress(Exception):
            self.close()


def _put_unless_stopped(q, item, stop: threading.Event) -> bool:
    """``q.put(item)`` on a bounded queue, giving up once ``stop`` is set (True: it was put)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def _get_or_flag(q, flag, timeout: float = 0.5):
    """``q.get(timeout=timeout)`` with ``flag.value`` set to 1 while the get has to wait."""
    try:
        return q.get_nowait()
    except queue.Empty:
        pass
    flag.value = 1
    try:
        return q.get(timeout=timeout)
    finally:
        flag.value = 0


def run_ahead(items: Iterator, *, depth: int = 2) -> Iterator:
    """Iterate ``items`` in a worker thread, at most ``depth`` items ahead of the consumer.

    The items come out in order; an exception raised by ``items`` is raised here, where the
    consumer would have met it. When the consumer stops early (an error, ``close()``), the
    worker stops after its current item.

    Parameters
    ----------
    items : iterator
    depth : int, keyword-only
        Items buffered between the threads (>= 1).

    Yields
    ------
    The items of ``items``.
    """
    if depth < 1:
        raise ValueError(f"depth must be >= 1, got {depth}")
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        return _put_unless_stopped(q, item, stop)

    def work():
        try:
            for it in items:
                if not put((None, it)):
                    return
            put((done, None))
        except BaseException as exc:  # handed to the consumer
            put((exc, None))

    worker = threading.Thread(target=work, name="recogpose-front", daemon=True)
    worker.start()
    try:
        while True:
            tag, it = q.get()
            if tag is done:
                return
            if tag is not None:
                raise tag
            yield it
    finally:
        stop.set()
        worker.join()


def run_ahead_process(make_items: Callable[[Iterator], Iterator], source: Iterable, *, depth: int = 2,
                      finish: Callable[[], Any] | None = None, into: dict | None = None,
                      send: Callable[[int, Any], Any] | None = None, receive: Callable[[Any], Any] | None = None,
                      waiting=None) -> Iterator:
    """``make_items(source)`` iterated in a forked worker process, at most ``depth`` items ahead.

    The worker is forked at this call (so it has this process's state as it is now). This
    process keeps reading ``source`` (in a thread: a video opened here, whose decoder threads
    a fork would not have) and sends its items to the worker, which iterates
    ``make_items`` over them and sends each result back pickled (numpy arrays bit for bit, copied
    into numpy's own buffers on arrival: their alignment then matches arrays made here);
    both queues are bounded, so memory stays bounded whatever the length. When the items end,
    ``finish()`` runs in the worker and its mapping updates ``into`` (state the consumer needs:
    timings, counters).

    The worker never outlives the consumer: it dies with this process
    (:func:`~recogpose_core._executor.die_with_parent`: SIGKILL, OOM), ignores Ctrl-C (this
    process stops it), and is stopped when the consumer stops early (an error, Ctrl-C,
    ``close()``). An exception raised in the worker or by ``source`` is raised here after the
    items before it; a worker that dies without a word (killed) is a :class:`RecogposeError`.

    Parameters
    ----------
    make_items : callable
        ``make_items(iterator) -> iterator``, run in the worker; its items must be picklable.
    source : iterable
        Read in this process; its items must be picklable.
    depth : int, keyword-only
        Items buffered in each direction (>= 1).
    finish : callable, optional, keyword-only
        Called in the worker after the last item; returns a picklable mapping.
    into : dict, optional, keyword-only
        Updated with ``finish()``'s mapping once the items are exhausted, and with the wall
        seconds spent blocked: ``wait_front`` (this process, waiting for the worker's items),
        ``front_wait_input`` (the worker, waiting for ``source``'s items) and
        ``front_wait_output`` (the worker, waiting for room to send).
    send, receive : callable, optional, keyword-only
        A transfer form of ``source``'s items: ``send(k, item)`` (here, for the ``k``-th item,
        before it is queued) and ``receive(sent)`` (in the worker, as soon as it got it, before
        it gets the next one), e.g. an image in a :class:`~recogpose_core.parallel.FrameSlots`
        slot; ``receive(send(k, item))`` must give the item back.
    waiting : multiprocessing RawValue, optional, keyword-only
        A shared flag made before this call (so that the worker sees it): set to 1 while the
        consumer waits for the worker's next item (none is ready), 0 otherwise, e.g. for the
        worker to hand work to an idle consumer.

    Returns
    -------
    iterator
        The items, in order.
    """
    from ._errors import RecogposeError
    from .parallel._fork import fork_safe, forked_child_setup, picklable_error, stop_process

    if depth < 1:
        raise ValueError(f"depth must be >= 1, got {depth}")
    ctx = multiprocessing.get_context("fork")
    to_worker, from_worker = ctx.Queue(maxsize=depth), ctx.Queue(maxsize=depth)
    parent = os.getpid()

    waits = {"front_wait_input": 0.0, "front_wait_output": 0.0, "wait_front": 0.0}  # wall seconds blocked

    def received():
        while True:
            t = time.perf_counter()
            tag, it = to_worker.get()
            waits["front_wait_input"] += time.perf_counter() - t
            if tag == "item":
                yield it if receive is None else receive(it)
            elif tag == "done":
                return
            else:
                raise it

    def work():
        forked_child_setup(parent)
        try:
            for it in make_items(received()):
                t = time.perf_counter()
                from_worker.put(("item", it))
                waits["front_wait_output"] += time.perf_counter() - t
            done = dict(finish() if finish is not None else {})
            done.update(front_wait_input=waits["front_wait_input"], front_wait_output=waits["front_wait_output"])
            from_worker.put(("done", done))
        except BaseException as exc:  # handed to the consumer
            from_worker.put(("error", picklable_error(exc)))

    # not daemonic, so that it may fork helpers of its own (the segmenter's fit_workers); it is
    # stopped below and dies with this process anyway
    proc = ctx.Process(target=work, name="recogpose-front", daemon=False)
    stop = threading.Event()
    stopped = []

    def shutdown(ended: bool = False) -> None:
        """Stop the worker and the reader for good (once; also when the items were never read)."""
        if stopped:
            return
        stopped.append(True)
        stop.set()
        if proc.pid is not None:
            stop_process(proc, grace=2.0 if ended else None)  # ended: it has sent everything and is exiting
        if reader.ident is not None:
            reader.join()
        for q in (to_worker, from_worker):
            q.close()
            q.cancel_join_thread()

    def put(item) -> bool:
        return _put_unless_stopped(to_worker, item, stop)

    def pump():
        try:
            for k, it in enumerate(source):
                if not put(("item", it if send is None else send(k, it))):
                    return
            put(("done", None))
        except BaseException as exc:  # raised in the worker, then here, in order
            put(("error", picklable_error(exc)))

    reader = threading.Thread(target=pump, name="recogpose-read", daemon=True)
    try:  # a stop (Ctrl-C, SIGTERM) from here on stops the worker too
        with fork_safe():
            proc.start()
        reader.start()
    except BaseException:
        shutdown()
        raise

    def results():
        ended = False
        try:
            while True:
                t = time.perf_counter()
                try:
                    if waiting is None:
                        tag, it = from_worker.get(timeout=0.5)
                    else:
                        tag, it = _get_or_flag(from_worker, waiting)
                except queue.Empty:
                    waits["wait_front"] += time.perf_counter() - t
                    if proc.is_alive():
                        continue
                    try:  # it may have sent its last message as it ended
                        tag, it = from_worker.get(timeout=1.0)
                    except queue.Empty:
                        raise RecogposeError(
                            f"the front-half process died (exit code {proc.exitcode}: killed by a signal or by the "
                            "system, e.g. out of memory); rerun, or track with --front thread") from None
                waits["wait_front"] += time.perf_counter() - t
                if tag == "item":
                    # fresh numpy buffers: an unpickled array lies inside its pickle's bytes, at another
                    # offset from a 64-byte boundary than numpy's own allocation, and numpy's SIMD
                    # reductions (sums over a mask, a flow field) may then add in another order
                    yield _fresh_copy(it)
                elif tag == "done":
                    ended = True
                    if into is not None:
                        into.update(it, wait_front=waits["wait_front"])
                    return
                else:
                    raise it
        finally:
            shutdown(ended)

    return ClosingIterator(results(), shutdown)
