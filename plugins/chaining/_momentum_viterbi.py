"""Chainer ``momentum_viterbi``: exact second-order Viterbi over eq 12-15 (section 2.4)."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from pydantic import Field

from recogpose_core import (
    CANONICAL_JOINTS,
    HUMANEVA_INDEX,
    CandidatePool,
    Chainer,
    Observation,
    PoseTrack,
    StageParams,
    wrap_degrees,
)
from recogpose_core import _blas
from recogpose_core.silhouette import grid_points, registered_image, silhouette_scale
from recogpose_core.chain import slope_from_sums, travel_cost, travel_rates
from recogpose_core.chain import BODY_MASS_KG, PartKinematics, facing_from_joints, flow_match_cost, momentum_cost, momentum_cost_rows, momentum_features, motion_rate_scales, pair_velocities, part_kinematics
from recogpose_core.chain import FORBIDDEN, OnlineViterbi2, viterbi2

from ._heap import keep_freed_heap
from ._library_velocity import library_velocities, velocity_match_cost

from recogpose_plugins.smoothing import valid_runs

from ._blend import BlendStream, blend_chain, travel_costs_of, with_leg_swaps, with_registration
from ._swaps import SwapStream, repair_leg_swaps
from ._side_cue import SideCueParams, SideVote

__all__ = ["MomentumViterbi", "FlowSamples", "ChainStream"]

#: the target rule's statuses of frames the chain coasts across (coast_gap_s); None: no status given
_COASTED = frozenset({"partial", "hidden", "occluded", None})

#: the candidate rows of the last this many candidates asked for are kept (_ChainModel._candidate_rows): the
#: pools of the frames not yet blended (a stream's undecided tail), about 2.8 KB each
_KEEP_ROWS = 4096
#: the last this many pools' candidate rows are handed out again to the same pool (_ChainModel._candidate_rows)
_LAST_POOLS = 4
#: the chosen path's candidates are made in batches of this many frames (_ChainModel.solve)
_CHOSEN_BATCH = 64
#: how often (frames) the offline programme looks for decided frames (viterbi2's default trim_every)
_TRIM_EVERY = 16

_L_HIP = CANONICAL_JOINTS.index("l_hip")
_R_HIP = CANONICAL_JOINTS.index("r_hip")


@dataclass(frozen=True)
class FlowSamples:
    """What the chainer keeps of one frame: the observed flow at P* (eq 15).

    Attributes
    ----------
    index : int
    points : ndarray of shape (N, 2), float64
        P* grid points ``(x, y)`` inside the silhouette (pixels).
    flow : ndarray of shape (N, 2), float64 or None
        Observed flow at the points (None on the first frame).
    height : float
        Silhouette height in pixels (normalization of Q_frame and Q_flow).
    centre_x : float
        Silhouette centroid x in pixels (the travel prior; NaN when not measured).
    """

    index: int
    points: np.ndarray
    flow: np.ndarray | None
    height: float
    centre_x: float = float("nan")


class MomentumViterbiParams(SideCueParams):  # the side vote's params first (_side_cue.py)
    lambda_1: float = Field(0.01, ge=0, le=1e6, description="weight of Q_mom, conservation of momentum (eq 13)")
    lambda_2: float = Field(100.0, ge=0, le=1e6, description="weight of Q_flow, match to observed flow (eq 13)")
    facing_limit_deg: float | None = Field(
        90.0, gt=0, le=180,
        description="Q_motion is infinite when pelvis facing changes by more than this between "
        "successive frames (section 2.4); null disables the rule",
    )
    n_grid: int = Field(200, ge=1, le=10_000, description="|P*|, grid points for the flow term (eq 15)")
    frame_unit: float = Field(
        100.0, gt=0, le=1e6,
        description="Q_frame = frame_unit * chamfer / silhouette height (chamfer in percent of "
        "the body's height by default), so all terms are independent of image scale",
    )
    travel_weight: float = Field(
        0.0, ge=0, le=1e6,
        description="weight of the forward-travel prior (not in the paper; recogpose_core._travel): "
        "per frame, weight * disagreement (1/s) of the candidate's facing with the direction the "
        "silhouette travels (growing = approaching, moving sideways); rules out the mirror "
        "line-of-sight inverse of walkers and runners. 0 = the paper's objective",
    )
    travel_window_s: float = Field(
        0.5, gt=0, le=10,
        description="half-width (seconds) of the window the travel rates are fitted over (about half a gait cycle or more)",
    )
    rate_normalize: bool = Field(
        False,
        description="not in the paper: express Q_mom and Q_flow at the library's frame spacing "
        "(recogpose_core._motion_terms.motion_rate_scales), so that video at another frame rate than the "
        "library's keeps the balance of eq 12's terms; false = the paper's per-video-frame terms",
    )
    rate_momentum_power: float = Field(
        4.0, ge=2, le=6,
        description="not in the paper: exponent p of Q_mom's factor r^p (r = video fps / library fps) under "
        "rate_normalize and in the leg-side repair; 4 keeps a smooth motion's Q_mom, 3 weighs it as a "
        "random-acceleration motion's log-likelihood (recogpose_core._motion_terms.motion_rate_scales); "
        "no effect at the library's own frame rate",
    )
    velocity_weight: float = Field(
        0.0, ge=0, le=1e6,
        description="not in the paper: weight of the library-velocity term (plugins/chaining/_library_velocity.py): "
        "per pair of successive frames, the mean squared mismatch (units^2 per library frame) of the chain's joint "
        "displacement, at the library's frame spacing, against the candidate's own library velocity; keeps the chain "
        "from freezing on one entry; 0 = the paper's objective",
    )
    velocity_rate_gate: bool = Field(
        False,
        description="not in the paper: weigh the library-velocity term by clip(library fps / video fps - 1, 0, 1): "
        "off at (and above) the library's frame rate, whole from half of it down (30, 25, 24 fps against a 60 Hz "
        "library); measured: at the library's rate the term cost accuracy on held-out subjects, below it it keeps "
        "the chain off frozen entries (docs/chaining.md)",
    )
    swap_repair: bool = Field(
        False,
        description="not in the paper: after the chain, exchange the legs' sides on the runs of frames where "
        "that removes more momentum change than it costs (plugins/chaining/_swaps.py); false = the paper's chain",
    )
    swap_penalty: float = Field(
        1.0, ge=0, le=1e6,
        description="cost of exchanging one frame's legs in the leg-side repair, in Q_frame units (percent of the "
        "body's height)",
    )
    swap_order_weight: float = Field(
        0.0, ge=0, le=1e6,
        description="not in the paper: weight, relative to lambda_2, of the leg-order flow cue in the leg-side repair "
        "(plugins/chaining/_leg_order.py: the observed flow where the legs overlap against each hypothesis's depth "
        "order); 0 = momentum only",
    )
    swap_order_radius: float = Field(
        0.03, gt=0, le=0.5,
        description="half-width of a leg bone in the leg-order cue, fraction of the silhouette height",
    )
    swap_order_contrast: float = Field(
        0.0, ge=0, le=1,
        description="the leg-order cue counts only overlap points where the visible and the hidden leg's predicted "
        "flows differ by more than this, fraction of the silhouette height per frame",
    )
    blend_temperature: float = Field(
        0.0, ge=0, le=1e6,
        description="not in the paper: each chained pose is the mean of the consistent candidates of its pool weighted "
        "by exp(-local cost / this), the chain's own terms with the neighbours' choices (plugins/chaining/_blend.py), "
        "in Q_frame units (percent of the body's height); 0 = the chosen candidate alone (the paper's chain)",
    )
    blend_radius_cm: float = Field(
        8.0, gt=0, le=100,
        description="largest mean joint distance (cm) from the chosen pose of a blended candidate (same mirror branch "
        "and sides of legs and arms besides)",
    )
    heap_keep_mb: int = Field(
        0, ge=0, le=4096,
        description="not in the paper, results unchanged: the C heap serves blocks up to 32 MB and keeps up to this "
        "many MB of freed memory (glibc mallopt, process-wide; plugins/chaining/_heap.py), so the terms' large "
        "temporaries reuse their pages instead of page-faulting afresh every frame; RSS stays at its peak; 0 = the "
        "allocator's defaults",
    )
    blend_chain_pairs: bool = Field(
        False,
        description="not in the paper: candidate blending takes each frame's pair terms (facing rule, lambda_2 Q_flow, "
        "library velocity) from the chain's own pair matrices (the row of the previous choice, the column of the next) "
        "instead of evaluating them again with one-candidate neighbours, so the pool's P* geometry and flow are made "
        "once; the values differ from the re-evaluated ones only in float32's last bits of Q_flow where the neighbour "
        "is a mirror LOS-inverse (the chain copies those rows from its twin; docs/chaining.md); false = re-evaluated",
    )
    prune_predecessors: int = Field(
        0, ge=0, le=255,
        description="not in the paper, an approximation: each state of the second-order Viterbi (a pair of successive "
        "candidates) takes its predecessor among this many states of lowest value that end in its first candidate "
        "(recogpose_core._viterbi.OnlineViterbi2), so Q_mom (eq 14) is evaluated for this many of the K_{f-2} first "
        "candidates of each triple; pools of at most this many candidates are chained exactly; 0 = exact (docs/chaining.md)",
    )
    coast_gap_s: float = Field(
        0.0, ge=0, le=10,
        description="not in the paper: a run of frames without a pose inside a person's run (partial, briefly hidden "
        "or occluded: the target rule's statuses; any frame without a pool when no status is given) lasting at most "
        "this long (seconds) does not restart the chain: it coasts across them on stand-in frames that carry no "
        "observation (the last pool with Q_frame 0, no flow, the silhouette's height and centroid interpolated for the "
        "travel prior), so the momentum, travel and velocity terms span the gap's real duration; the gap's frames "
        "still get no pose (valid false, as before); 0 = every such frame ends the chain (the paper's)",
    )


class MomentumViterbi(Chainer):
    """Second-order Viterbi over candidate pools minimizing eq 12 (momentum + flow, 90-degree facing rule)."""

    name = "momentum_viterbi"
    Params = MomentumViterbiParams

    # ------------------------------------------------------------------ per frame
    def observe(self, observation: Observation) -> FlowSamples | None:
        """Keep P* and the observed flow there (a few KB per frame)."""
        if observation.missing:
            return None
        mask = observation.mask.mask
        pts = grid_points(mask, target=self.params.n_grid)
        flow = None
        if observation.flow is not None:
            f = observation.flow.field
            flow = f[pts[:, 1], pts[:, 0]].astype(np.float64)
        cols = mask.sum(axis=0, dtype=np.int64)
        centre_x = float(cols @ np.arange(cols.shape[0]) / max(1, cols.sum()))
        return FlowSamples(observation.index, pts.astype(np.float64), flow, float(silhouette_scale(mask)), centre_x)

    def side_vote(self) -> SideVote | None:
        """The depth-order side vote after the chain (``side_cue``; _side_cue.py), or None when off."""
        return SideVote.of(self.params)

    # ------------------------------------------------------------------ whole video
    def chain(self, pools: Sequence[CandidatePool | None], observations: Sequence[Any], library, *, fps: float) -> PoseTrack:
        # one BLAS thread: the terms are many small products (recogpose_core._blas)
        with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
            return self._chain(pools, observations, library, fps=fps)

    def _chain(self, pools, observations, library, *, fps: float) -> PoseTrack:
        if len(pools) != len(observations):
            raise ValueError(f"{len(pools)} pools but {len(observations)} observations")
        samples = [o if (o is None or isinstance(o, FlowSamples)) else self.observe(o) for o in observations]
        if self.params.coast_gap_s > 0:  # coasting across gaps: the exact stream is the offline chain
            from recogpose_core.pipeline import concat_rows

            st = self.stream(library, fps=fps)
            rows = [r for i, (pool, smp) in enumerate(zip(pools, samples))
                    for r in st.push(pool, smp, index=_index(pool, smp, i))]
            return concat_rows(rows + st.close(), fps=fps)
        n = len(pools)
        choice = np.full(n, -1, dtype=np.int64)
        diag = {k: np.full(n, np.nan) for k in ("q_frame", "q_mom", "q_flow", "q_travel", "approach", "lateral", "pool_size")}
        model = None  # built on the first segment (the body model's mass properties take a while)
        pair_blend = self.params.blend_temperature > 0 and self.params.blend_chain_pairs
        blended: dict[int, list] = {}  # the segments' blended frames, by first frame (pair_blend)
        start = 0
        while start < n:
            if pools[start] is None or len(pools[start]) == 0 or samples[start] is None:
                start += 1
                continue
            stop = start
            while stop < n and pools[stop] is not None and len(pools[stop]) > 0 and samples[stop] is not None:
                stop += 1
            seg = range(start, stop)
            model = model or _ChainModel(library, self.params)
            if pair_blend:  # blended while chained (the chain's pair matrices), as the stream does
                stream = BlendStream(model, fps=fps, temperature=self.params.blend_temperature,
                                     radius_cm=self.params.blend_radius_cm)
                path, terms, blended[start] = model.solve([pools[f] for f in seg], [samples[f] for f in seg], fps=fps,
                                                          blend=stream)
            else:
                path, terms = model.solve([pools[f] for f in seg], [samples[f] for f in seg], fps=fps)
            choice[start:stop] = path
            for k, v in terms.items():
                diag[k][start:stop] = v
            start = stop
        joints = None
        if model is not None and self.params.swap_repair:
            joints, diag["leg_swap"] = model.post_chain(pools, choice, fps=fps, samples=samples)
        if model is not None and self.params.blend_temperature > 0:  # on the chain's choices; the repair's sides kept
            pools, blended, diag["blend_n"], diag["blend_cm"] = blend_chain(
                model, pools, samples, choice, diag, fps=fps, temperature=self.params.blend_temperature,
                radius_cm=self.params.blend_radius_cm, blended=blended if pair_blend else None)
            joints = with_leg_swaps(blended, diag.get("leg_swap"))
        return (model or _ChainModel.empty(library, self.params)).track(pools, choice, fps=fps, diagnostics=diag, frame_index=[_index(p, o, i) for i, (p, o) in enumerate(zip(pools, samples))], joints=joints)


    # ------------------------------------------------------------------ streaming
    def stream(self, library, *, fps: float, lag_frames: int | None = None) -> "ChainStream":
        """A :class:`ChainStream`: frames in one by one, each frame's row out once decided."""
        return ChainStream(self, library, fps=fps, lag_frames=lag_frames)


class ChainStream:
    """The chain of :meth:`MomentumViterbi.chain`, decided while the video streams in.

    Frames go in with :meth:`push` and come out, in order, as one-frame
    :class:`~recogpose_core.PoseTrack` rows (the offline track's fields and diagnostics)
    once decided; :meth:`close` ends the video and returns the rest.

    A frame is decided

    * *exactly*, as soon as every surviving path of the Viterbi programme agrees on it
      (:class:`~recogpose_core._viterbi.OnlineViterbi2`), or when its run of person frames
      ends (a frame without a person, or the end of the video): then it is the offline
      choice;
    * else, with ``lag_frames`` set, when ``lag_frames`` newer frames have arrived: the
      fixed-lag decision (its state on the best path to the newest frame).

    The travel prior is not causal: a frame's rates are fitted over ``travel_window_s``
    either side of it, so a frame enters the programme only once ``H`` =
    :meth:`_ChainModel.travel_half` newer frames have arrived (or its run ended). The rates
    come from running prefix sums, the window sums of
    :func:`~recogpose_core._travel.travel_rates` bit for bit. With
    ``lag_frames >= H`` that is exact and the programme decides at a lag of
    ``lag_frames - H``; with a shorter lag the window's future half is cut to
    ``lag_frames`` frames (an approximation) and the programme decides on arrival. Without
    ``lag_frames`` every decision is exact: the streamed track is the offline track, and
    the wait is the chain's decision horizon plus ``H``.

    With candidate blending (``blend_temperature > 0``, :mod:`._blend`) a decided frame waits
    for the next two decided frames (its local cost needs their choices); the two frames are
    taken out of the lag, so rows still come within ``lag_frames``.

    Memory is bounded: the undecided tail of the programme, a travel window of centroids
    and the last three frames' candidates.
    """

    def __init__(self, chainer: "MomentumViterbi", library, *, fps: float, lag_frames: int | None = None):
        if lag_frames is not None and lag_frames < 0:
            raise ValueError(f"lag_frames must be >= 0 or None, got {lag_frames}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.chainer, self.library, self.fps, self.lag = chainer, library, float(fps), lag_frames
        self.model: _ChainModel | None = None
        self.segment: _SegmentStream | None = None
        # the leg-side repair (swap_repair) decides after the chain: the lag is split between them
        self.repair = bool(chainer.params.swap_repair)
        self.chain_lag = lag_frames if lag_frames is None or not self.repair else lag_frames - lag_frames // 2
        self.repair_lag = None if lag_frames is None or not self.repair else lag_frames // 2
        # candidate blending waits for the next two chained frames, beside the repair (or out of the chain's lag)
        self.blend = chainer.params.blend_temperature > 0
        self.blend_look = 2 if lag_frames is None else min(2, self.repair_lag if self.repair else lag_frames)
        if self.blend and lag_frames is not None and not self.repair:
            self.chain_lag = lag_frames - self.blend_look
        self.blender: BlendStream | None = None
        self.blend_rows: list = []  # rows waiting for their blend, and blends waiting for their row
        self.blended: list = []
        self.swaps: SwapStream | None = None
        self.held: dict[int, tuple[CandidatePool, dict, bool]] = {}  # chained frames waiting for the repair
        self.order_samples: dict[int, FlowSamples] = {}  # the leg-order cue's samples of the frames not yet chained
        self.horizon = 0  # largest wait (frames) for an exact decision so far
        self.n_exact = 0  # frames decided exactly
        self.n_lagged = 0  # frames decided by the fixed lag
        # coasting across short gaps (coast_gap_s): the gap's frames held inside the live run, the run's
        # newest real frame (the stand-ins' pool and samples come from it) and the stand-ins not yet out
        self.coast = int(np.floor(chainer.params.coast_gap_s * self.fps + 1e-9))
        self.gap: list[int] = []
        self.last: tuple[CandidatePool, FlowSamples] | None = None
        self.standins: set[int] = set()

    def __getstate__(self):  # a checkpoint: the library is attached again on resume
        state = dict(self.__dict__)
        state["library"] = state["model"] = None
        return state

    def __setstate__(self, state):  # a checkpoint of before coasting: no gap held
        for k, v in (("coast", 0), ("gap", []), ("last", None), ("standins", set())):
            state.setdefault(k, v)
        self.__dict__.update(state)

    def attach(self, library) -> None:
        """Attach the library after unpickling a checkpoint."""
        self.library = library
        if self.segment is not None:
            self.model = _ChainModel(library, self.chainer.params)
            self.segment.attach(self.model)
            if self.blender is not None:
                self.blender.attach(self.model)
                if self.segment.memo is not None:  # shared again (a checkpoint drops the memo)
                    self.blender.memo = self.segment.memo
            if self.swaps is not None:
                self.swaps.attach(**self.model.swap_inputs())

    @property
    def coasts(self) -> bool:
        """True when the chain coasts across short gaps (``coast_gap_s``): :meth:`push` takes ``status``."""
        return self.coast > 0

    def push(self, pool: CandidatePool | None, sample, *, index: int, status: str | None = None) -> list[PoseTrack]:
        """Add the next frame (``pool`` None or empty, or ``sample`` None: no person); return
        the rows decided now, in frame order.

        ``status`` (keyword-only): the target rule's status of a frame without a pose
        (:mod:`recogpose_core._target`); with ``coast_gap_s`` the chain coasts across a short run
        of ``"partial"``, ``"hidden"`` or ``"occluded"`` frames (or of frames without a status),
        not of ``"absent"`` ones (the person is gone) (:meth:`_coast`)."""
        if pool is None or len(pool) == 0 or sample is None:
            at = pool.index if pool is not None else index
            if self.segment is not None and len(self.gap) < self.coast and status in _COASTED:
                self.gap.append(at)  # its row waits: the chain may coast across it
                return []
            rows = self._end_segment()
            rows.append(self._invalid(at))
            return rows
        if not isinstance(sample, FlowSamples):
            raise TypeError(f"ChainStream.push needs the chainer's observe() result, got {type(sample).__name__}")
        if self.gap:
            return self._coast(pool, sample)
        if self.segment is None:
            with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
                self.model = self.model or _ChainModel(self.library, self.chainer.params)
            # blending: the chosen path's terms and the blend's local costs share one memo (the
            # chosen candidates' one-candidate geometries and pair features are made once)
            memo = {} if self.blend else None
            self.segment = _SegmentStream(self.model, fps=self.fps, lag_frames=self.chain_lag, memo=memo)
            if self.blend:
                p = self.chainer.params
                self.segment.blend_ctx = []
                self.blender = BlendStream(self.model, fps=self.fps, temperature=p.blend_temperature,
                                           radius_cm=p.blend_radius_cm, lookahead=self.blend_look, memo=memo)
            if self.repair:
                p = self.chainer.params
                self.swaps = SwapStream(**self.model.swap_inputs(), lambda_1=p.lambda_1,
                                        mom_scale=self.model.swap_scale(self.fps), penalty=p.swap_penalty,
                                        lag_frames=self.repair_lag, **self.model.swap_order(self.fps))
        if self.repair and self.chainer.params.swap_order_weight > 0:
            self.order_samples[pool.index] = sample
        if self.coast:
            self.last = (pool, sample)
        with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
            return self._rows(self.segment.push(pool, sample))

    def _coast(self, pool: CandidatePool, sample: FlowSamples) -> list[PoseTrack]:
        """A person frame after a short gap (``self.gap``) in the run: the run goes on across it.

        Each frame of the gap enters the chain as a stand-in that carries no observation: the
        candidates of the run's last real frame with Q_frame 0, no flow (so no Q_flow), and the
        silhouette's height (geometric) and centroid interpolated between the frames either side
        (the travel prior's window keeps its real length). Q_mom, the facing rule, the library
        velocity and the travel prior then span the gap's real duration. The stand-ins' rows come
        out as frames without a pose (:meth:`_rows`), and ``pool``'s frame enters without its flow
        (measured from a frame the chain holds no pose of)."""
        prev, smp = self.last
        n = len(self.gap) + 1
        zeros = np.zeros(len(prev))
        rows = []
        for k, at in enumerate(self.gap, 1):
            t = k / n
            stand = CandidatePool(index=at, entries=prev.entries, mirrored=prev.mirrored,
                                  registration=prev.registration, q_frame=zeros, n_scored=0)
            height = float(np.exp((1 - t) * np.log(max(smp.height, 1.0)) + t * np.log(max(sample.height, 1.0))))
            self.standins.add(at)
            with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
                rows += self._rows(self.segment.push(stand, FlowSamples(
                    at, smp.points, None, height, (1 - t) * smp.centre_x + t * sample.centre_x)))
        self.gap.clear()
        return rows + self.push(pool, dataclasses.replace(sample, flow=None), index=pool.index)

    def close(self) -> list[PoseTrack]:
        """End of the video: the remaining rows."""
        return self._end_segment()

    def _end_segment(self) -> list[PoseTrack]:
        if self.segment is None:
            return []
        with _blas.limit_blas_threads(_blas.CHAIN_BLAS_THREADS):
            rows = self._rows(self.segment.push(None, None), end=True)
        self.segment = self.swaps = self.blender = None
        self.order_samples.clear()
        rows += [self._invalid(at) for at in self.gap]  # a gap the run did not come back from
        self.gap.clear()
        self.last = None
        return rows

    def _rows(self, out, *, end: bool = False) -> list[PoseTrack]:
        """The rows of the frames the segment decided (``out``), after the leg-side repair's
        own decision when it is on."""
        seg = self.segment
        if self.swaps is None:
            self.horizon = max(self.horizon, seg.solver.horizon + (self.blend_look if self.blend else 0))
            decided = [(sub, diag, exact, None) for sub, diag, exact in out]
        else:  # each chained frame waits for its own decision: keep or exchange the legs
            swapped = []
            for sub, diag, exact in out:
                self.held[self.swaps.n] = (sub, diag, exact)
                smp = self.order_samples.pop(sub.index, None)
                swapped += self.swaps.push(self.model.library.joints_camera(sub.entries, sub.mirrored)[0],
                                           None if smp is None else (smp, sub.registration[0]))
            if end:
                swapped += self.swaps.finish()
            self.horizon = max(self.horizon, seg.solver.horizon
                               + max(self.swaps.horizon, self.blend_look if self.blend else 0))
            decided = []
            for g, joints, legs_swapped, exact in swapped:
                sub, diag, chain_exact = self.held.pop(g)
                decided.append((sub, {**diag, "leg_swap": np.array([float(legs_swapped)])}, exact and chain_exact,
                                joints[None]))
        if self.blender is not None:
            decided = self._blended(out, decided, end=end)
        rows = []
        for sub, diag, exact, joints in decided:
            self.n_exact += exact
            self.n_lagged += not exact
            if sub.index in self.standins:  # a frame of a gap the chain coasted across: no pose
                self.standins.discard(sub.index)
                rows.append(self._invalid(sub.index))
                continue
            rows.append(self.model.track([sub], np.array([0]), fps=self.fps, diagnostics=diag,
                                         frame_index=[sub.index], joints=joints))
        return rows

    def _blended(self, out, decided, *, end: bool) -> list:
        """The decided rows (``(sub, diag, exact, joints)``) whose blend is known, with the blended pose
        (and the repair's leg sides) and registration; the others wait (:class:`~._blend.BlendStream`)."""
        for sub, diag, exact in out:  # the chained frames, in order, with the context _decided kept
            pool, c, smp, *kept = self.segment.blend_ctx.pop(0)  # (a checkpoint of before the pair: three)
            pair, q_travel, chosen = (kept + [None, None, None])[:3]
            if q_travel is None:  # the chain's own travel costs of the pool, else the same made again
                q_travel = travel_costs_of(self.model, pool, float(diag["approach"][0]), float(diag["lateral"][0]))
            self.blended += self.blender.push(pool, c, smp, q_travel, pair=pair, sub=chosen)
        if end:
            self.blended += self.blender.finish()
        self.blend_rows += decided
        n = min(len(self.blend_rows), len(self.blended))
        ready = []
        for (sub, diag, exact, _), b in zip(self.blend_rows[:n], self.blended[:n]):
            joints = with_leg_swaps(b.joints[None], diag.get("leg_swap"))
            diag = {**diag, "blend_n": np.array([b.n_effective]), "blend_cm": np.array([b.shift_cm])}
            ready.append((with_registration(sub, 0, b.registration), diag, exact, joints))
        del self.blend_rows[:n], self.blended[:n]
        return ready

    def _invalid(self, index: int) -> PoseTrack:
        keys = ("q_frame", "q_mom", "q_flow", "q_travel", "approach", "lateral", "pool_size")
        keys += ("leg_swap",) if self.repair else ()
        keys += ("blend_n", "blend_cm") if self.blend else ()
        model = self.model or _ChainModel.empty(self.library, self.chainer.params)
        return model.track([None], np.array([-1]), fps=self.fps, diagnostics={k: np.full(1, np.nan) for k in keys},
                           frame_index=[index])


class _SegmentStream:
    """One run of person frames, streamed (:class:`ChainStream`)."""

    def __init__(self, model: "_ChainModel", *, fps: float, lag_frames: int | None, memo: dict | None = None):
        from recogpose_core.chain import OnlineViterbi2

        self.fps = fps
        self.prior = model.params.travel_weight > 0
        self.half = max(1, int(round(model.params.travel_window_s * fps)))
        # exact: wait for the whole window (without the prior, for the diagnostics' rates)
        self.future = self.half if lag_frames is None else min(model.travel_half(fps), lag_frames)
        self.vlag = None if lag_frames is None else lag_frames - self.future
        self.pools: dict[int, CandidatePool] = {}
        self.samples: dict[int, FlowSamples] = {}
        self.chosen: dict[int, CandidatePool] = {}
        self.q_travel: dict[int, np.ndarray] = {}
        self.rates: dict[int, tuple[float, float]] = {}
        self.heights: dict[int, float] = {}
        # running prefix sums of 1, t, t^2, log h, t log h, x, t x (travel_rates' window sums, bit for bit)
        self.sums: dict[int, np.ndarray] = {0: np.zeros(7)}
        self.finite = True  # centroids measured so far
        self.final: dict[int, int] = {}
        self.solver = OnlineViterbi2(check_every=1, predecessors=model.params.prune_predecessors or None)
        self.n_arrived = self.n_pushed = self.n_emitted = self.n_final = 0
        self.blend_ctx: list | None = None  # set by ChainStream when blending: (pool, choice, sample, pair) per decided frame
        self.pairs: dict[int, np.ndarray] = {}  # the pushed pair matrices kept for the blend (blend_chain_pairs)
        self.memo = memo  # the chosen path's terms' memo (model.terms), shared with the blend's local costs
        self.attach(model)

    def __getstate__(self):
        state = dict(self.__dict__)
        for k in ("model", "unary", "pair", "triple", "u1", "q_mom", "q_flow"):
            state.pop(k, None)
        if state.get("memo") is not None:  # geometries: made again on demand
            state["memo"] = {}
        return state

    def __setstate__(self, state):
        state.setdefault("pairs", {})
        state.setdefault("memo", None)
        self.__dict__.update(state)

    def attach(self, model: "_ChainModel") -> None:
        """The term functions (their caches are rebuilt from the kept frames)."""
        self.model = model
        self.unary, self.pair, self.triple, _, _ = model.terms(self.pools, self.samples,
                                                               q_travel=self.q_travel if self.prior else None,
                                                               fps=self.fps, restricted=True)
        self.u1, _, _, self.q_mom, self.q_flow = model.terms(self.chosen, self.samples, fps=self.fps, memo=self.memo)

    def push(self, pool, sample) -> list[tuple[CandidatePool, dict, bool]]:
        """Add a frame (None: the segment ends); the frames decided now, in order, as
        ``(chosen candidate as a one-candidate pool, diagnostics, decided exactly)``."""
        end = pool is None
        if not end:
            f = self.n_arrived
            self.pools[f], self.samples[f] = pool, sample
            h, x, t = max(sample.height, 1.0), float(sample.centre_x), float(f)
            self.heights[f] = h
            self.finite = self.finite and bool(np.isfinite(x))
            ly = float(np.log(np.array([h]))[0])
            self.sums[f + 1] = self.sums[f] + np.array([1.0, t, t * t, ly, t * ly, x, t * x])
            self.n_arrived += 1
        while self.n_pushed < self.n_arrived and (end or self.n_pushed + self.future < self.n_arrived):
            self._enter(self.n_pushed)
        if end:
            self.solver.finish()
        for c in self.solver.pop_final():
            if self.n_final >= self.n_emitted:  # (released frames were handed out by the lag)
                self.final[self.n_final] = c
            self.n_final += 1
        rows = []
        while self.n_emitted < self.n_arrived:
            g = self.n_emitted
            if g in self.final:
                rows.append((*self._decided(g, self.final.pop(g)), True))
            elif self.vlag is not None and self.n_pushed - 1 - g >= self.vlag:
                rows.append((*self._decided(g, self.solver.best(g)), False))
            else:
                break
            self.n_emitted += 1
        if self.vlag is not None:  # handed out: the programme need not trace back to them
            self.solver.release(self.n_emitted)
        self._forget()
        return rows

    def _rates(self, g: int, hi: int) -> tuple[float, float]:
        """Frame ``g``'s rates over frames ``[g - half, hi)`` (:func:`~recogpose_core._travel.travel_rates`
        of the segment when ``hi`` is its end or ``g + half + 1``; NaN when centroids are missing)."""
        if not self.finite:
            return float("nan"), float("nan")
        if hi < 3:  # travel_rates: fewer than three frames have no rates
            return 0.0, 0.0
        s = self.sums[hi] - self.sums[max(0, g - self.half)]
        a = float(slope_from_sums(s[0], s[1], s[2], s[3], s[4])) * self.fps
        u = float(slope_from_sums(s[0], s[1], s[2], s[5], s[6])) * self.fps / self.heights[g]
        return a, u

    def _enter(self, g: int) -> None:
        """Frame ``g`` into the programme (its travel window is as complete as it gets)."""
        if self.prior:
            a, u = self._rates(g, min(self.n_arrived, g + self.future + 1))
            self.rates[g] = (a, u)
            if np.isfinite(a):
                self.q_travel[g] = self.model.travel_costs([self.pools[g]], ([a], [u]))[0]
            else:
                self.q_travel[g] = np.zeros(len(self.pools[g]))
        pair = self.pair(g) if g >= 1 else None
        if pair is not None and self.blend_ctx is not None and self.model.params.blend_chain_pairs:
            self.pairs[g] = pair
        self.solver.push(self.unary(g), pair, self.triple(g) if g >= 2 else None)
        if self.blend_ctx is None:  # else kept for the blend (_decided)
            self.q_travel.pop(g, None)
        self.n_pushed += 1

    def _decided(self, g: int, c: int) -> tuple[CandidatePool, dict[str, np.ndarray]]:
        """Frame ``g`` decided for candidate ``c``: the one-candidate pool and the row's
        diagnostics (the offline chain's, one value each)."""
        pool = self.pools[g]
        sub = _subpool(pool, int(c))
        self.chosen[g] = sub
        if self.blend_ctx is not None:  # candidate blending: the full pool of the decided frame
            self.blend_ctx.append((pool, int(c), self.samples[g], self.pairs.pop(g, None), self.q_travel.pop(g, None), sub))
        nan = float("nan")
        if self.prior:
            a, u = self.rates[g]
        else:  # diagnostics only: the window seen so far (the whole one when exact)
            a, u = self._rates(g, min(self.n_arrived, g + self.half + 1))
        q_travel = self.model.travel_costs([sub], ([a], [u]))[0][0] if self.prior and np.isfinite(a) else nan
        diag = {  # in the offline chain's order (the same track.json)
            "q_frame": self.u1(g)[0],
            "q_mom": self.q_mom(g)[0, 0, 0] if g >= 2 else nan,
            "q_flow": self.q_flow(g)[0, 0] if g >= 2 else nan,
            "q_travel": q_travel,
            "approach": a,
            "lateral": u,
            "pool_size": float(len(pool)),
        }
        return sub, {k: np.array([v], np.float64) for k, v in diag.items()}

    def _forget(self) -> None:
        """Drop what no later term or row needs."""
        keep = min(self.n_emitted, self.n_pushed) - 3
        for d in (self.pools, self.samples):
            for f in [f for f in d if f < keep]:
                del d[f]
        for f in [f for f in self.chosen if f < self.n_emitted - 3]:
            del self.chosen[f]
        for f in [f for f in self.rates if f < self.n_emitted]:
            del self.rates[f]
        old = min(self.n_pushed, self.n_emitted) - self.half - 1
        for d in (self.heights, self.sums):
            for f in [f for f in d if f < old]:
                del d[f]


def forget_memo(memo: dict, before: int) -> None:
    """Drop the entries of frames before ``before`` from a :meth:`_ChainModel.terms` memo."""
    for key in [k for k in memo if k[1] < before]:
        del memo[key]


def _index(pool, sample, i):
    if pool is not None:
        return pool.index
    if sample is not None:
        return sample.index
    return i


def _mass_properties(rec, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Part masses (P,), inertias (P, 3, 3) and centres of mass (P, 3): stored in the library's
    manifest at build time (``rec``, :attr:`LibraryManifest.mass_properties`), else (None)
    computed from the body model."""
    if rec is not None:
        m = np.asarray(rec.masses, np.float64)
        i = np.asarray(rec.inertias, np.float64)
        c = np.asarray(rec.centres_of_mass, np.float64)
        p = len(body.part_names)
        if m.shape == (p,) and i.shape == (p, 3, 3) and c.shape == (p, 3):
            return m, i, c
    return (np.asarray(body.masses, np.float64), np.asarray(body.inertias, np.float64),
            np.asarray(body.centres_of_mass, np.float64))


@functools.lru_cache(maxsize=4)
def _body_model(params_json: str):
    """The library's body model (mass properties are computed once per parameter set)."""
    from recogpose_core.body import BodyModel, BodyModelParams

    return BodyModel(BodyModelParams.model_validate(json.loads(params_json)))


class _ChainModel:
    """Geometry of the candidates of one segment and the eq 12-15 terms."""

    def __init__(self, library, params: MomentumViterbiParams):
        self.library = library
        self.params = params
        if params.heap_keep_mb > 0:
            keep_freed_heap(params.heap_keep_mb)
        self.body = _body_model(json.dumps(library.info.body_model or {}, sort_keys=True))
        masses, inertia, com = _mass_properties(library.info.mass_properties, self.body)
        scale = BODY_MASS_KG / masses.sum()
        self.masses = masses * scale
        self.inertia_sqrt = np.linalg.cholesky(inertia * scale + 1e-12 * np.eye(3))
        self.com_local = com
        self.part_swap = np.asarray(_part_swap(self.body.part_names), np.int64)
        self.part_maps = library.part_lowres
        self.depth_maps = library.depth_lowres
        # the maps as flat views (memory-mapped files: no copy), for gathers by flat cell index
        self.part_flat = np.asarray(self.part_maps).reshape(-1)
        self.depth_flat = np.asarray(self.depth_maps).reshape(-1)
        self.map_scale = float(library.lowres_scale)
        self.map_center = np.asarray(library.lowres_center, np.float64)
        self._rows: dict[int, int] = {}  # see _candidate_rows: candidate key -> slot, in order of use
        self._kept: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # the slots' joints, frames, com
        self._last_rows: dict[bytes, tuple] = {}  # see _candidate_rows: the last pools' rows by their candidates
        self.keep_rows = _KEEP_ROWS
        self._partners: dict[int, tuple[CandidatePool, np.ndarray | None]] = {}  # see mirror_partners

    @classmethod
    def empty(cls, library, params):
        """A model without body data, enough to write an all-invalid track."""
        self = cls.__new__(cls)
        self.library, self.params = library, params
        return self

    # geometry of one frame's candidates --------------------------------------
    def _candidate_rows(self, entries: np.ndarray, mirrored: np.ndarray, *, stack: bool = True):
        """Camera joints (K, 20, 3), part frames (K, P, 4, 4) and part centres of mass (K, P, 3)
        of candidates ``(entry, mirrored)`` (None with ``stack=False``: only made and kept).

        Each candidate's rows depend on it alone (row by row the same arithmetic whatever the
        batch), so the rows of the last :attr:`keep_rows` candidates asked for are kept and only
        the others computed: successive pools share most of their candidates, and a frame's pool is
        asked for again when it is blended (after the chain's decision) and its chosen candidate on
        the chosen path. The kept rows live in three arrays of :attr:`keep_rows` slots (``_rows``:
        candidate key -> slot, least recently used first), so a pool's rows are three gathers.
        A pool is asked for several times in a row (its travel costs, its geometry, its blend): the
        rows of the last :data:`_LAST_POOLS` candidate lists asked for are handed out again (read-only)
        to a call with the same candidates in the same order.
        """
        entries, mirrored = np.asarray(entries, np.int64), np.asarray(mirrored, bool)
        key = entries.tobytes() + mirrored.tobytes() if stack else None
        if key is not None and key in self._last_rows:
            return self._last_rows[key]
        keys = (entries * 2 + mirrored).tolist()
        slots = self._rows
        distinct = set(keys)
        if len(distinct) > self.keep_rows:  # more than are kept: made afresh (the same rows)
            e = np.array(keys, np.int64)
            joints = self.library.joints_camera(e // 2, (e % 2).astype(bool))
            frames = self.body.part_frames(joints)
            return (joints, frames, part_kinematics(frames, self.com_local).com) if stack else None
        for k in keys:  # the ones asked for again: the last used at the end
            if k in slots:
                slots[k] = slots.pop(k)
        new = sorted(k for k in distinct if k not in slots)
        if new:
            e = np.array(new, np.int64)
            joints = self.library.joints_camera(e // 2, (e % 2).astype(bool))
            frames = self.body.part_frames(joints)
            com = part_kinematics(frames, self.com_local).com
            if self._kept is None or self._kept[0].shape[0] != self.keep_rows:
                self._kept = tuple(np.empty((self.keep_rows,) + a.shape[1:], a.dtype) for a in (joints, frames, com))
                slots.clear()
            free = list(range(len(slots), self.keep_rows)) if len(slots) < self.keep_rows else []
            while len(free) < len(new):  # the least recently used go (none of those asked for now)
                free.append(slots.pop(next(iter(slots))))
            at = np.array(free[:len(new)], np.int64)
            for dst, src in zip(self._kept, (joints, frames, com)):
                dst[at] = src
            slots.update(zip(new, at.tolist()))
        if not stack:
            return None
        at = np.array([slots[k] for k in keys], np.int64)
        rows = tuple(np.take(a, at, axis=0) for a in self._kept)
        for a in rows:
            a.flags.writeable = False
        self._last_rows[key] = rows
        while len(self._last_rows) > _LAST_POOLS:
            del self._last_rows[next(iter(self._last_rows))]
        return rows

    def candidate_joints(self, pool: CandidatePool) -> np.ndarray:
        """Camera joints (K, 20, 3) of the pool's candidates (units; :meth:`PoseLibrary.joints_camera`'s
        rows, from the kept candidate rows; read-only)."""
        return self._candidate_rows(pool.entries, pool.mirrored)[0]

    def prefetch(self, pools) -> None:
        """Make the candidate rows of several pools in one batch (one body-model call instead of one
        per pool; the one-candidate pools of a chosen path or of blending's neighbours then find
        theirs kept). The rows are the same whatever the batch."""
        pools = [p for p in pools if p is not None and len(p) > 0]
        if pools:
            self._candidate_rows(np.concatenate([p.entries for p in pools]),
                                 np.concatenate([p.mirrored for p in pools]), stack=False)

    def geometry(self, pool: CandidatePool, sample: FlowSamples, *, points: bool = True):
        """The candidates' joints, part frames, kinematics and facing, and (with ``points``) the body point
        each shows at every P* point (``local``, ``part``, ``valid``; None without ``points``: eq 14 alone)."""
        joints, frames, com = self._candidate_rows(pool.entries, pool.mirrored)  # (K, 20, 3) units, ...
        kin = PartKinematics(com=com, rot=frames[..., :3, :3], frames=frames)
        facing = facing_from_joints(joints, l_hip=_L_HIP, r_hip=_R_HIP)
        if not points:
            return _Geom(joints, frames, kin, facing, None, None, None)
        reg = pool.registration
        # the body point each candidate shows at every P* point, in part-local coordinates
        pts = sample.points
        s = reg[:, 0][:, None]
        qx = (pts[None, :, 0] - reg[:, 1][:, None]) / s
        qy = (reg[:, 2][:, None] - pts[None, :, 1]) / s
        size = self.part_maps.shape[-1]
        a = np.rint(self.map_center[0] + self.map_scale * qx).astype(np.int64)
        b = np.rint(self.map_center[1] - self.map_scale * qy).astype(np.int64)
        inside = (a >= 0) & (a < size) & (b >= 0) & (b < size)
        np.clip(a, 0, size - 1, out=a)
        np.clip(b, 0, size - 1, out=b)
        at = (pool.entries.astype(np.int64)[:, None] * size + b) * size + a  # cell (entry, b, a) of the maps, flat
        part = np.take(self.part_flat, at).astype(np.int64)
        z = np.take(self.depth_flat, at).astype(np.float64)
        valid = inside & (part >= 0) & np.isfinite(z)
        part = np.where(valid, part, 0)
        mir = pool.mirrored[:, None]
        part = np.where(mir, self.part_swap[part], part)
        z = np.where(valid, np.where(mir, -z, z), 0.0)
        x = np.stack([qx, qy, z], axis=-1)  # (K, N, 3) camera units
        # each point's part frame, gathered once as a row of the (K * P, 16) frames
        n_parts = frames.shape[1]
        sel = np.take(frames.reshape(-1, 16), (np.arange(len(pool))[:, None] * n_parts + part).ravel(),
                      axis=0).reshape(part.shape + (4, 4))
        local = np.einsum("knba,knb->kna", sel[..., :3, :3], x - sel[..., :3, 3])
        return _Geom(joints, frames, kin, facing, local, part, valid)

    def pair_motion(self, gp: "_Geom", g: "_Geom", pool_prev: CandidatePool, pool: CandidatePool):
        """:func:`~recogpose_core._motion_terms.pair_velocities` of every pair (j at f-1, k at f).

        The part rotations of a mirror LOS-inverse are those of the pose reflected in depth
        with the sides exchanged, so the rotation vectors of the pair (mirror of j, mirror of
        k) are those of (j, k) with the parts exchanged and fixed components negated
        (:attr:`mirror_signs`, exact: the same products with their signs flipped). With every
        candidate and its mirror in both pools, only the unmirrored previous candidates'
        rotations are computed.
        """
        pm, cm, rows = self.mirror_partners(pool_prev), self.mirror_partners(pool), _mirror_rows(pool_prev)
        if pm is None or cm is None or rows is None or self.mirror_signs is None:
            return pair_velocities(gp.kin, g.kin)
        v, wr = pair_velocities(gp.kin, g.kin, prev_rows=rows)
        wr = wr.transpose(2, 0, 1, 3)  # (P, rows, K_f, 3), C-contiguous
        w = np.empty((wr.shape[0], len(pool_prev)) + wr.shape[2:])
        w[:, rows] = wr
        mirrored = np.take(np.take(wr, self.part_swap, axis=0), cm, axis=2)  # the gathers first: signs are exact
        for i in np.flatnonzero(self.mirror_signs < 0):  # the negated components (a factor of 1 is the identity)
            np.multiply(mirrored[..., i], -1.0, out=mirrored[..., i])
        w[:, pm[rows]] = mirrored
        return v, w.transpose(1, 2, 0, 3)

    def mirror_partners(self, pool: CandidatePool) -> np.ndarray | None:
        """:func:`_mirror_partners` of ``pool``, made once per pool object (the terms ask for it
        up to four times per pool; the last eight pools' are kept, with the pools themselves)."""
        hit = self._partners.get(id(pool))
        if hit is not None and hit[0] is pool:
            return hit[1]
        out = _mirror_partners(pool)
        self._partners[id(pool)] = (pool, out)
        while len(self._partners) > 8:
            del self._partners[next(iter(self._partners))]
        return out

    @functools.cached_property
    def mirror_signs(self) -> np.ndarray | None:
        """Signs (3,) with ``w(mirror j, mirror k)[part] = signs * w(j, k)[swapped part]`` for
        the rotation vectors of :func:`pair_velocities`, from two library poses and their
        mirrors; None when no sign pattern holds exactly (then every rotation is computed)."""
        lib = self.library
        if int(lib.n_poses) < 2:
            return None
        e = np.array([0, (int(lib.n_poses) // 2) * int(lib.n_views) + min(1, int(lib.n_views) - 1)], np.int64)
        for mirrored in (False, True):
            j = self.library.joints_camera(e, np.full(2, mirrored))
            kin = part_kinematics(self.body.part_frames(j), self.com_local)
            if not mirrored:
                w = pair_velocities(kin, kin)[1]
            else:
                wm = pair_velocities(kin, kin)[1][:, :, self.part_swap]
        if not (np.abs(w[0, 1]) > 1e-6).any(axis=0).all():  # every component must show its sign
            return None
        for signs in itertools.product((1.0, -1.0), repeat=3):
            if np.array_equal(wm * np.array(signs), w):
                return np.array(signs)
        return None

    def flow_cost(self, sample: FlowSamples, g: "_Geom", gp: "_Geom", pool: CandidatePool,
                  pool_prev: CandidatePool) -> np.ndarray:
        """Q_flow (eq 15) of every pair (j at f-1, k at f), (K_{f-1}, K_f).

        A candidate's mirror LOS-inverse shows the same silhouette with the depth negated and
        the sides exchanged, so the rendered flow of the pair (mirror of j, mirror of k) is
        that of (j, k): its image coordinates are the same products, summed in the same order
        per part; the per-part float32 sums are added in float64 in another part order, which
        is exact unless they span more than about 2^25 (the values matched bit for bit on
        every frame checked, docs/bench/backspeed.md). When both pools hold every candidate
        with its mirror (the retrievers' pools), only the rows of the unmirrored previous
        candidates are computed and the others are copied: half the work.
        """
        rows, prev_mirror, cur_mirror = _mirror_rows(pool_prev), None, None
        if rows is not None:
            cur_mirror = self.mirror_partners(pool)
            if cur_mirror is not None:
                prev_mirror = self.mirror_partners(pool_prev)
        if prev_mirror is None:
            rows = slice(None)
        half = flow_match_cost(
            sample.points, sample.flow, sample.height,
            local_cur=g.local, part_cur=g.part, valid_cur=g.valid,
            frames_prev=gp.frames[rows], reg_prev=pool_prev.registration[rows],
        )
        if prev_mirror is None:
            return half
        out = np.empty((len(pool_prev), len(pool)))
        out[rows] = half
        out[prev_mirror[rows]] = half[:, cur_mirror]
        return out

    def travel_half(self, fps: float) -> int:
        """Half-width of the travel window in frames (the prior's look-ahead; 0 without the prior)."""
        if self.params.travel_weight <= 0:
            return 0
        return max(1, int(round(self.params.travel_window_s * fps)))

    def travel_rates(self, samples, *, fps: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The segment's approach and lateral rates (:func:`~recogpose_core._travel.travel_rates`),
        two (N,) arrays; None when the centroids were not measured."""
        cx = np.array([smp.centre_x for smp in samples], dtype=np.float64)
        if not np.isfinite(cx).all():
            return None
        h = np.array([max(smp.height, 1.0) for smp in samples])
        return travel_rates(h, cx, fps=fps, half_window_s=self.params.travel_window_s)

    def travel_costs(self, pools, rates) -> list[np.ndarray]:
        """Per frame, the travel prior's (unweighted) cost of every candidate, (K_f,) arrays."""
        costs = []
        for pool, a, u in zip(pools, *rates):
            joints = self.candidate_joints(pool)  # kept for the pool's geometry
            costs.append(travel_cost(facing_from_joints(joints, l_hip=_L_HIP, r_hip=_R_HIP), a, u))
        return costs

    def terms(self, pools, samples, *, q_travel=None, fps: float | None = None, memo: dict | None = None,
              motion_only=(), restricted: bool = False):
        """Lazily evaluated eq 12 terms of one segment, keeping only the last frames' data.

        ``pools``, ``samples`` (and ``q_travel``) are indexed by the segment's frame number:
        lists, or dicts a stream fills as frames arrive and empties behind them. Returns
        ``(unary, pair, triple, q_mom, q_flow)``, callables of the frame number (``unary(f)``
        as :func:`~recogpose_core._viterbi.viterbi2` wants it listed); ``q_travel`` (per-frame
        travel costs, :meth:`travel_costs`) adds ``travel_weight`` times them to the unary
        terms. Caches hold at most three frames, so memory does not grow with the video length.

        ``memo`` (keyword-only): a dict kept by the caller across calls (candidate blending's
        successive local costs, which share the chosen neighbours): the one-candidate frames'
        geometries and the momentum features of pairs of one-candidate frames are looked up in
        it and stored there under ``(kind, frame)`` with the very pool and sample objects they
        were made of (a hit needs the same objects: the values are the same arithmetic on the
        same inputs). The caller drops the frames it no longer needs (:func:`forget_memo`).

        ``restricted`` (keyword-only): with ``prune_predecessors``, ``triple(f)`` returns the function of the
        kept rows that :class:`~recogpose_core._viterbi.OnlineViterbi2` evaluates for them (its
        ``predecessors``), not the array.
        """
        p = self.params
        mom_scale, flow_scale = self.rate_scales(fps)

        def memo_get(key, *inputs):
            hit = None if memo is None else memo.get(key)
            if hit is not None and all(a is b for a, b in zip(hit[0], inputs)):
                return hit[1]
            return None

        def unary(f):  # Q_frame (+ the travel prior)
            u = p.frame_unit * pools[f].q_frame / max(samples[f].height, 1.0)
            return u if q_travel is None else u + p.travel_weight * q_travel[f]

        geo_cache: dict[int, _Geom] = {}
        feat_cache: dict[int, np.ndarray] = {}
        flow_cache: dict[int, np.ndarray] = {}
        mom_cache: dict[int, np.ndarray] = {}

        def geom(f):
            if f not in geo_cache:
                single = memo is not None and len(pools[f]) == 1
                g = memo_get(("geom", f), pools[f], samples[f]) if single else None
                if g is None:
                    g = self.geometry(pools[f], samples[f])
                    if single:
                        memo[("geom", f)] = ((pools[f], samples[f]), g)
                geo_cache[f] = g
                for old in [k for k in geo_cache if k < f - 2]:
                    del geo_cache[old]
            return geo_cache[f]

        kin_cache: dict[int, _Geom] = {}

        def kin_geom(f):  # what eq 14 needs: the rows alone on the motion_only frames
            if f not in motion_only or f in geo_cache:
                return geom(f)
            if f not in kin_cache:
                kin_cache[f] = self.geometry(pools[f], samples[f], points=False)
                for old in [k for k in kin_cache if k < f - 2]:
                    del kin_cache[old]
            return kin_cache[f]

        def mom_features(f):  # eq 14 velocity features of the pairs (f-1, f)
            if f not in feat_cache:
                single = memo is not None and len(pools[f - 1]) == 1 and len(pools[f]) == 1
                a = memo_get(("feat", f), pools[f - 1], pools[f], samples[f - 1], samples[f]) if single else None
                if a is None:
                    v, w = self.pair_motion(kin_geom(f - 1), kin_geom(f), pools[f - 1], pools[f])
                    a = momentum_features(v, w, masses=self.masses, inertia_sqrt=self.inertia_sqrt)
                    if single:
                        memo[("feat", f)] = ((pools[f - 1], pools[f], samples[f - 1], samples[f]), a)
                feat_cache[f] = a
                feat_cache.pop(f - 2, None)
            return feat_cache[f]

        def q_flow(f):
            if f not in flow_cache:
                smp = samples[f]
                if smp.flow is None or smp.points.shape[0] == 0:
                    flow_cache[f] = np.zeros((len(pools[f - 1]), len(pools[f])))
                else:
                    flow_cache[f] = self.flow_cost(smp, geom(f), geom(f - 1), pools[f], pools[f - 1])
                    if flow_scale != 1.0:
                        flow_cache[f] *= flow_scale
                flow_cache.pop(f - 2, None)
            return flow_cache[f]

        def q_mom(f):
            if f not in mom_cache:
                mom_cache[f] = momentum_cost(mom_features(f - 1), mom_features(f))
                if mom_scale != 1.0:
                    mom_cache[f] *= mom_scale
                mom_cache.pop(f - 2, None)
            return mom_cache[f]

        vel_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        vel_weight = 0.0 if fps is None else p.velocity_weight
        if vel_weight > 0 and p.velocity_rate_gate:
            vel_weight *= min(1.0, max(0.0, self.library.fps / fps - 1.0))

        def q_vel(f):  # the library-velocity term of the pairs (f-1, f)
            for g in (f - 1, f):
                if g not in vel_cache:
                    vel_cache[g] = library_velocities(self.library, pools[g].entries, pools[g].mirrored)
            for old in [k for k in vel_cache if k < f - 1]:
                del vel_cache[old]
            return velocity_match_cost(vel_cache[f - 1][0], *vel_cache[f], rate=fps / self.library.fps)

        def pair(f):
            cost = np.zeros((len(pools[f - 1]), len(pools[f])))
            if vel_weight > 0:
                cost = cost + vel_weight * q_vel(f)
            if p.facing_limit_deg is not None:
                d = np.abs(wrap_degrees(geom(f).facing[None, :] - geom(f - 1).facing[:, None]))
                cost = np.where(d > p.facing_limit_deg, FORBIDDEN, cost)
            if f >= 2 and p.lambda_2 > 0:  # eq 12: Q_motion enters from the third frame
                cost = cost + p.lambda_2 * q_flow(f)
            return cost

        def triple(f):  # lambda_1 * q_mom(f), its factors applied while widening (bit for bit)
            if p.lambda_1 <= 0:
                return None
            into, out, factors = mom_features(f - 1), mom_features(f), (mom_scale, p.lambda_1)
            if restricted and p.prune_predecessors > 0:
                return lambda rows: (momentum_cost(into, out, factors=factors) if rows is None
                                     else momentum_cost_rows(into, out, rows, factors=factors))
            return momentum_cost(into, out, factors=factors)

        return unary, pair, triple, q_mom, q_flow

    def rate_scales(self, fps: float | None) -> tuple[float, float]:
        """Factors of Q_mom and Q_flow that put them at the library's frame spacing
        (:func:`~recogpose_core._motion_terms.motion_rate_scales`); (1, 1) when
        ``rate_normalize`` is off or ``fps`` is None."""
        if not self.params.rate_normalize or fps is None:
            return 1.0, 1.0
        return motion_rate_scales(fps, self.library.fps, momentum_power=self.params.rate_momentum_power)

    def solve(self, pools, samples, *, fps: float, blend: BlendStream | None = None):
        """The chain of one segment: ``(path, diagnostics)``, and with ``blend`` (keyword-only, a fresh
        :class:`~._blend.BlendStream` of this model) the segment's blended frames third: each frame is
        blended once it is decided, with the chain's own pair matrices (``blend_chain_pairs``), so only
        the undecided frames' pair matrices are held."""
        n = len(pools)
        rates = self.travel_rates(samples, fps=fps)
        prior = rates is not None and self.params.travel_weight > 0
        q_travel = self.travel_costs(pools, rates) if prior else None
        unary, pair, triple, _, _ = self.terms(pools, samples, q_travel=q_travel, fps=fps, restricted=True)
        keep = self.params.prune_predecessors or None
        if blend is None:
            path = viterbi2([unary(f) for f in range(n)], pair, triple, predecessors=keep).path
        else:  # viterbi2's programme, its decided frames blended as they come
            solver, pairs, blended, done = OnlineViterbi2(check_every=_TRIM_EVERY, predecessors=keep), {}, [], []
            nan = float("nan")

            def feed(choices):
                for c in choices:
                    f = len(done)
                    done.append(c)
                    a, u = (nan, nan) if rates is None else (float(rates[0][f]), float(rates[1][f]))
                    qt = q_travel[f] if q_travel is not None and np.isfinite(a) else travel_costs_of(self, pools[f], a, u)
                    blended.extend(blend.push(pools[f], c, samples[f], qt, pair=pairs.pop(f, None)))

            for f in range(n):
                pr = pair(f) if f >= 1 else None
                if pr is not None:
                    pairs[f] = pr
                solver.push(unary(f), pr, triple(f) if f >= 2 else None)
                feed(solver.pop_final())
            solver.finish()
            feed(solver.pop_final())
            blended.extend(blend.finish())
            path = np.array(done, dtype=np.int64)
        # the chosen path's terms, re-evaluated on one-candidate pools (cheap)
        chosen = [_subpool(pool, int(c)) for pool, c in zip(pools, path)]
        u1, _, _, q_mom, q_flow = self.terms(chosen, samples, fps=fps)
        nan = np.full(n, np.nan)
        # frame by frame, so each chosen frame's geometry is made once (the caches hold three frames);
        # the chosen candidates' rows in batches
        motion = []
        for f in range(2, n):
            if (f - 2) % _CHOSEN_BATCH == 0:
                self.prefetch(chosen[f - 2:f - 2 + _CHOSEN_BATCH + 2])
            motion.append((q_mom(f)[0, 0, 0], q_flow(f)[0, 0]))
        terms = {
            "q_frame": np.array([u1(f)[0] for f in range(n)]),
            "q_travel": np.array([c[0] for c in self.travel_costs(chosen, rates)]) if prior else nan,
            "approach": nan if rates is None else rates[0],
            "lateral": nan if rates is None else rates[1],
            "q_mom": np.array([np.nan, np.nan] + [m for m, _ in motion])[:n],
            "q_flow": np.array([np.nan, np.nan] + [fl for _, fl in motion])[:n],
            "pool_size": np.array([len(pl) for pl in pools], dtype=np.float64),
        }
        return (path, terms) if blend is None else (path, terms, blended)

    def swap_scale(self, fps: float) -> float:
        """Factor of Q_mom in the leg-side repair. The repair is not the paper's: its balance is
        set at the library's frame spacing whatever ``rate_normalize`` says (at 25 fps the
        per-frame Q_mom would over-weight it 33-fold)."""
        return motion_rate_scales(fps, self.library.fps, momentum_power=self.params.rate_momentum_power)[0]

    def swap_order(self, fps: float) -> dict:
        """The leg-order cue's weight and radius: ``swap_order_weight * lambda_2`` times Q_flow's factor
        at the library's frame spacing (as :meth:`swap_scale`)."""
        p = self.params
        return {"order_weight": p.swap_order_weight * p.lambda_2 * motion_rate_scales(fps, self.library.fps)[1],
                "order_radius": p.swap_order_radius, "order_contrast": p.swap_order_contrast}

    def swap_inputs(self) -> dict:
        """The body model's functions and mass properties the leg-side repair needs."""
        return {"part_frames": self.body.part_frames, "com_local": self.com_local, "masses": self.masses,
                "inertia_sqrt": self.inertia_sqrt}

    def chosen_joints(self, pools, choice) -> np.ndarray:
        """Canonical camera-frame joints of the chosen candidates, (F, 20, 3) units (NaN where none)."""
        out = np.full((len(pools), len(CANONICAL_JOINTS), 3), np.nan)
        for f in np.flatnonzero(choice >= 0):
            c = choice[f]
            out[f] = self.library.joints_camera(pools[f].entries[c:c + 1], pools[f].mirrored[c:c + 1])[0]
        return out

    def post_chain(self, pools, choice, *, fps: float, samples=None) -> tuple[np.ndarray, np.ndarray]:
        """The additions that work on the chained poses: the leg-side repair (``swap_repair``,
        :func:`~recogpose_plugins.chaining._swaps.repair_leg_swaps`) over every run of chained frames.
        ``samples`` (the chainer's kept :class:`FlowSamples` per frame) feed the leg-order cue.

        Returns
        -------
        joints : ndarray of shape (F, 20, 3)
            Camera-frame joints (units) to write instead of the chosen candidates' (NaN where none).
        swapped : ndarray of shape (F,), float64
            1 where the legs were exchanged, 0 where kept, NaN where no pose.
        """
        p = self.params
        joints = self.chosen_joints(pools, choice)
        swapped = np.where(choice >= 0, 0.0, np.nan)
        mom_scale = self.swap_scale(fps)
        for a, b in valid_runs(choice >= 0):
            order = None
            if p.swap_order_weight > 0:
                order = [(samples[f], pools[f].registration[choice[f]]) for f in range(a, b)]
            rep = repair_leg_swaps(joints[a:b], **self.swap_inputs(), lambda_1=p.lambda_1,
                                   mom_scale=mom_scale, penalty=p.swap_penalty, order=order,
                                   **self.swap_order(fps))
            joints[a:b] = rep.joints
            swapped[a:b] = rep.swapped
        return joints, swapped

    def track(self, pools, choice, *, fps, diagnostics, frame_index, joints=None) -> PoseTrack:
        n = len(pools)
        j3 = np.full((n, len(HUMANEVA_INDEX), 3), np.nan)
        j2 = np.full((n, len(HUMANEVA_INDEX), 2), np.nan)
        facing = np.full(n, np.nan)
        valid = choice >= 0
        cm = float(self.library.cm_per_unit)
        idx = list(HUMANEVA_INDEX)
        for f in np.flatnonzero(valid):
            pool = pools[f]
            c = choice[f]
            jf = (self.library.joints_camera(pool.entries[c:c + 1], pool.mirrored[c:c + 1])[0]
                  if joints is None else joints[f])
            j3[f] = (jf - jf[0]) [idx] * cm
            j2[f] = registered_image(jf[idx], pool.registration[c])
            facing[f] = facing_from_joints(jf, l_hip=_L_HIP, r_hip=_R_HIP)
        diagnostics = dict(diagnostics)
        diagnostics["entry"] = np.array([pools[f].entries[choice[f]] if valid[f] else -1 for f in range(n)], dtype=np.float64)
        diagnostics["mirrored"] = np.array([float(pools[f].mirrored[choice[f]]) if valid[f] else np.nan for f in range(n)])
        return PoseTrack(
            fps=float(fps),
            frame_index=np.asarray(frame_index, dtype=np.int64),
            valid=valid,
            joints_3d=j3,
            joints_2d=j2,
            facing_deg=facing,
            diagnostics=diagnostics,
        )


@dataclass(frozen=True)
class _Geom:
    joints: np.ndarray
    frames: np.ndarray
    kin: Any
    facing: np.ndarray
    local: np.ndarray
    part: np.ndarray
    valid: np.ndarray


def _mirror_partners(pool: CandidatePool) -> np.ndarray | None:
    """Index of each candidate's mirror LOS-inverse in the pool (same entry, the other
    ``mirrored`` flag, same registration), (K,) int64; None unless every candidate has one."""
    k = len(pool)
    if k % 2 or int(pool.mirrored.sum()) * 2 != k:
        return None
    key = pool.entries.astype(np.int64) * 2 + pool.mirrored
    order = np.argsort(key, kind="stable")
    sk = key[order]
    if not (sk[1:] != sk[:-1]).all() or not (sk[0::2] // 2 == sk[1::2] // 2).all():  # sorted: distinct = no equal neighbours
        return None
    partner = np.empty(k, np.int64)
    partner[order[0::2]], partner[order[1::2]] = order[1::2], order[0::2]
    if not np.array_equal(pool.registration[partner], pool.registration):
        return None
    return partner


def _mirror_rows(pool: CandidatePool) -> np.ndarray | None:
    """The unmirrored candidates of a pool (ascending indices), None when it has none."""
    rows = np.flatnonzero(~pool.mirrored)
    return rows if rows.shape[0] else None


def _subpool(pool: CandidatePool, i: int) -> CandidatePool:
    sl = slice(i, i + 1)
    return CandidatePool(
        index=pool.index, entries=pool.entries[sl], mirrored=pool.mirrored[sl],
        registration=pool.registration[sl], q_frame=pool.q_frame[sl], n_scored=pool.n_scored,
    )


def _part_swap(names: Sequence[str]) -> list[int]:
    """Permutation exchanging left and right parts (for mirror LOS-inverse candidates)."""
    out = []
    for n in names:
        for a, b in (("l_", "r_"), ("r_", "l_"), ("left_", "right_"), ("right_", "left_")):
            if n.startswith(a) and (b + n[len(a):]) in names:
                out.append(list(names).index(b + n[len(a):]))
                break
        else:
            out.append(list(names).index(n))
    return out
