"""The tracking pipeline: runs built stages over a video (Figure 1 of the paper).

It takes *built* stage instances (the registry assembles them from a config) and knows
nothing of plugins or configs itself.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from ._boundary import extract_boundary
from ._stages import Chainer, Feature, FlowEstimator, Retriever, Segmenter, Smoother
from ._types import CandidatePool, Flow, Frame, Mask, Observation, PoseTrack

__all__ = ["TrackingStages", "TrackingResult", "FrameReport", "track_frames"]


@dataclass(frozen=True)
class TrackingStages:
    """The built stages of a tracking pipeline, in the order they run."""

    segmenter: Segmenter
    flow: FlowEstimator
    features: Mapping[str, Feature]
    retriever: Retriever
    chainer: Chainer
    smoother: Smoother
    output: Callable[[PoseTrack, Any], PoseTrack] | None = None
    """Run on the smoothed track with the library (``recogpose_core._proportions.OutputProportions``)."""


@dataclass(frozen=True)
class FrameReport:
    """Per-frame diagnostics of the front half of the pipeline.

    Attributes
    ----------
    index : int
    status : str
        ``"ok"``, ``"no_person"`` (empty or too small mask) or ``"lost"``.
    mask_area : int
    pool_size : int
    n_scored : int
        Library entries scored by retrieval.
    """

    index: int
    status: str
    mask_area: int
    pool_size: int
    n_scored: int


@dataclass(frozen=True)
class TrackingResult:
    """Output of :func:`track_frames`.

    Attributes
    ----------
    track : PoseTrack
        Smoothed track.
    raw_track : PoseTrack
        Track before smoothing (the chained library poses).
    pools : list of CandidatePool or None
    reports : list of FrameReport
    timings : dict of str to float
        Total seconds spent per stage (segment, flow, features, retrieve, chain, smooth).
    """

    track: PoseTrack
    raw_track: PoseTrack
    pools: list
    reports: list
    timings: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.reports)


def track_frames(
    frames: Iterable[Frame],
    stages: TrackingStages,
    library,
    *,
    fps: float,
    min_area_fraction: float = 0.0005,
    background: Iterable[Frame] | None = None,
    on_mask: Callable[[Frame, Mask], None] | None = None,
    progress: Callable[[int], None] | None = None,
) -> TrackingResult:
    """Track one video.

    Parameters
    ----------
    frames : iterable of Frame
        The video, in order (streamed; only the previous frame is kept).
    stages : TrackingStages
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

    Returns
    -------
    TrackingResult
    """
    timings: dict[str, float] = defaultdict(float)
    params = library.manifest.get("params", {})
    n_points = int(params.get("n_points", 100))
    library_fps = float(params.get("fps") or fps)
    rate = fps / library_fps  # observed flow per video frame -> per library frame
    pools: list[CandidatePool | None] = []
    kept: list[Any] = []
    reports: list[FrameReport] = []
    prev_frame: Frame | None = None
    prev_pool: CandidatePool | None = None
    frame_iter = iter(frames)
    buffered: list[Frame] = []

    def tee():
        for fr in frame_iter:
            buffered.append(fr)
            yield fr

    t0 = time.perf_counter()
    if background is None:
        masks = stages.segmenter.segment(tee())
    else:
        masks = stages.segmenter.segment(tee(), background=background)
    for mask in masks:
        timings["segment"] += time.perf_counter() - t0
        frame = buffered.pop(0)
        if frame.index != mask.index:
            raise RuntimeError(f"segmenter returned mask {mask.index} for frame {frame.index}")
        if on_mask is not None:
            on_mask(frame, mask)
        h, w = mask.mask.shape
        area = mask.area
        boundary = None
        if area >= min_area_fraction * h * w:
            boundary = extract_boundary(mask.mask, n_points=n_points)
        flow = None
        if boundary is not None and prev_frame is not None:
            t = time.perf_counter()
            flow = stages.flow.estimate(prev_frame, frame, roi=mask)
            timings["flow"] += time.perf_counter() - t
        if boundary is None:
            obs = Observation(index=frame.index, mask=mask)
            pools.append(None)
            kept.append(stages.chainer.observe(obs))
            reports.append(FrameReport(frame.index, "no_person", area, 0, 0))
            prev_pool = None  # recovery: global search on the next person frame
        else:
            t = time.perf_counter()
            # library flows span one library frame (1 / library fps): describe the observed
            # flow at that rate so the flow features compare like with like
            lib_flow = flow
            if flow is not None and abs(rate - 1.0) > 1e-9:
                lib_flow = Flow(index=flow.index, field=flow.field * np.float32(rate), valid=flow.valid)
            base = Observation(index=frame.index, mask=mask, boundary=boundary, flow=lib_flow)
            desc = {name: feat.describe(base) for name, feat in stages.features.items()}
            obs = Observation(index=frame.index, mask=mask, boundary=boundary, flow=flow, descriptors=desc)
            timings["features"] += time.perf_counter() - t
            t = time.perf_counter()
            pool = stages.retriever.retrieve(obs, library, features=stages.features, previous=prev_pool)
            timings["retrieve"] += time.perf_counter() - t
            t = time.perf_counter()
            kept.append(stages.chainer.observe(obs))
            timings["chain"] += time.perf_counter() - t
            pools.append(pool)
            ok = len(pool) > 0
            reports.append(FrameReport(frame.index, "ok" if ok else "lost", area, len(pool), int(pool.n_scored)))
            prev_pool = pool if ok else None
        prev_frame = frame
        if progress is not None:
            progress(1)
        t0 = time.perf_counter()
    if not reports:
        from ._errors import InputError

        raise InputError("the video has no frames; check the file (recogpose_core.read_video reads it)")
    t = time.perf_counter()
    raw = stages.chainer.chain(pools, kept, library, fps=fps)
    timings["chain"] += time.perf_counter() - t
    t = time.perf_counter()
    smooth = stages.smoother.smooth(raw)
    if stages.output is not None:  # subject proportions ([output], docs/formats.md)
        smooth = stages.output(smooth, library)
    timings["smooth"] += time.perf_counter() - t
    return TrackingResult(track=smooth, raw_track=raw, pools=pools, reports=reports, timings=dict(timings))
