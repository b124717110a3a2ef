"""Abstract stage interfaces, one per stage kind of the design (docs/writing-plugins.md).

A stage class has a class attribute ``kind`` (one of :data:`STAGE_KINDS`), a ``name``
unique within its kind, a pydantic ``Params`` model (``extra="forbid"``, validated
defaults), and one main method. Stages are constructed with keyword params only::

    seg = HoweGraphCut(delta_fg=1.2)     # or HoweGraphCut.from_params({"delta_fg": 1.2})

Invalid params raise :class:`~recogpose_core.ConfigError` naming the stage, key and reason.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Iterable, Iterator, Mapping, Sequence

import numpy as np
import pydantic

from ._errors import ConfigError
from ._validation import format_validation_error
from ._types import (
    CandidatePool,
    Flow,
    Frame,
    Mask,
    MotionClip,
    Observation,
    PoseTrack,
    RenderedView,
)

if TYPE_CHECKING:  # pragma: no cover
    from ._library import PoseLibrary

__all__ = [
    "StageParams",
    "Stage",
    "MotionSource",
    "LibraryRenderer",
    "Segmenter",
    "FlowEstimator",
    "Feature",
    "Retriever",
    "Chainer",
    "Refiner",
    "Smoother",
    "STAGE_KINDS",
    "STAGE_BASES",
    "StageSlot",
    "STAGE_SLOTS",
    "format_validation_error",
]


class StageParams(pydantic.BaseModel):
    """Base of every stage's ``Params``: unknown keys are errors, defaults are validated.

    Numbers are finite (NaN and infinity are refused); give every field bounds that refuse
    what cannot run (a pool of 1e8 candidates) while allowing every real use.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


class Stage(abc.ABC):
    """Base of all stages. Subclasses set ``kind``, ``name`` and ``Params``."""

    kind: ClassVar[str]
    name: ClassVar[str]
    Params: ClassVar[type[StageParams]] = StageParams

    def __init__(self, params: StageParams | Mapping[str, Any] | None = None, /, **kwargs: Any):
        if isinstance(params, StageParams):
            if kwargs:
                params = params.model_copy(update=kwargs)
            if not isinstance(params, self.Params):
                raise ConfigError(
                    f"{self.kind} {self.name!r}: expected {self.Params.__qualname__}, got {type(params).__qualname__}"
                )
            self.params = params
        else:
            data = dict(params or {})
            data.update(kwargs)
            try:
                self.params = self.Params(**data)
            except pydantic.ValidationError as exc:
                raise ConfigError(
                    format_validation_error(f"{self.kind} {self.name!r}", exc, self.Params)
                ) from None

    @classmethod
    def from_params(cls, params: Mapping[str, Any] | None = None):
        """Construct from a plain mapping (as read from a TOML table)."""
        return cls(params or {})

    @classmethod
    def summary(cls) -> str:
        """First line of the class docstring (shown by ``recogpose plugins``)."""
        doc = (cls.__doc__ or "").strip()
        return doc.splitlines()[0] if doc else ""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


class MotionSource(Stage):
    """Reads a motion-capture file into a :class:`MotionClip`."""

    kind: ClassVar[str] = "motion_source"
    extensions: ClassVar[tuple[str, ...]] = ()
    """Lower-case file suffixes this reader accepts (``(".bvh",)``)."""

    @abc.abstractmethod
    def read(self, path) -> MotionClip:
        """Read one clip.

        Parameters
        ----------
        path : str or os.PathLike

        Returns
        -------
        MotionClip
            ``positions`` (F, J, 3) float64 cm, ``canonical`` (F, 20, 3) float64 cm.

        Raises
        ------
        InputError
            Malformed file, with the line number and what was expected.
        """


class LibraryRenderer(Stage):
    """Renders library views of the body model: silhouette, part ids, depth, flow."""

    kind: ClassVar[str] = "library_renderer"

    @abc.abstractmethod
    def render(self, pose: np.ndarray, *, azimuth_deg: float, previous: np.ndarray | None = None) -> RenderedView:
        """Render one orthographic view (zero pitch) of a pose.

        Parameters
        ----------
        pose : ndarray of shape (20, 3), float64
            Canonical joints in the body frame (units).
        azimuth_deg : float
            View azimuth (see ``recogpose_core.rotation_y``).
        previous : ndarray of shape (20, 3), optional
            The pose's predecessor, in the *same* body frame; when given the rendered flow
            from ``previous`` to ``pose`` is filled in.

        Returns
        -------
        RenderedView
        """

    def render_views(self, pose: np.ndarray, azimuths, *, previous: np.ndarray | None = None) -> list[RenderedView]:
        """Render one pose at several azimuths (a library renders each pose at ``n_views``).

        The default calls :meth:`render` once per azimuth; renderers may vectorize it.

        Parameters
        ----------
        pose : ndarray of shape (20, 3)
        azimuths : array_like of shape (V,), degrees
        previous : ndarray of shape (20, 3), optional

        Returns
        -------
        list of V RenderedView
        """
        return [self.render(pose, azimuth_deg=float(a), previous=previous) for a in np.asarray(azimuths, np.float64).ravel()]


class Segmenter(Stage):
    """Separates the person from a static background, frame by frame."""

    kind: ClassVar[str] = "segmenter"

    @abc.abstractmethod
    def segment(self, frames: Iterable[Frame], *, background: Iterable[Frame] | None = None) -> Iterator[Mask]:
        """Segment a video.

        Parameters
        ----------
        frames : iterable of Frame
            All frames of one video, in order, of one size (H, W).
        background : iterable of Frame, optional, keyword-only
            Frames of the empty scene from the same camera (e.g. a recording before the
            person enters). When given, a segmenter with a background model fits it on these
            instead of the video's first frames; this is the remedy when the person covers
            some pixels in most of the video (the paper's model assumes < 40 %).

        Yields
        ------
        Mask
            One per input frame, same index, (H, W) bool. Empty when there is no person.

        Raises
        ------
        InputError
            Too few frames for the background model, or a frame of another size.
        """


class FlowEstimator(Stage):
    """Estimates optical flow between consecutive frames."""

    kind: ClassVar[str] = "flow_estimator"

    @abc.abstractmethod
    def estimate(self, previous: Frame, current: Frame, *, roi: Mask | None = None) -> Flow:
        """Flow from ``previous`` to ``current``.

        Parameters
        ----------
        previous, current : Frame
            Same (H, W).
        roi : Mask, optional
            Where the flow is needed (usually the current silhouette); an estimator may
            compute only a box around it and mark the rest invalid.

        Returns
        -------
        Flow
            ``field`` (H, W, 2) float32, pixels per frame.
        """


class Feature(Stage):
    """A retrieval feature: a descriptor of a silhouette/flow and a distance between two."""

    kind: ClassVar[str] = "feature"

    @abc.abstractmethod
    def describe(self, observation: Observation) -> np.ndarray:
        """Descriptor of one observation (observed frame or rendered library view).

        Returns
        -------
        ndarray, float32
            Fixed shape for a given Params (stored per library view).
        """

    @abc.abstractmethod
    def distances(self, query: np.ndarray, library: np.ndarray) -> np.ndarray:
        """Distance of one query descriptor to many library descriptors.

        Parameters
        ----------
        query : ndarray of shape D
        library : ndarray of shape (E, *D)

        Returns
        -------
        ndarray of shape (E,), float64
        """

    def prepare(self, library: np.ndarray):
        """Precompute a fast form of a library's descriptor array, once per library.

        Retrievers call this at first use of a library and then :meth:`score` per frame.
        The default keeps the array as a C-contiguous float32 array; features whose
        per-frame distance can reuse library-only work (e.g. lookup indices) override it.

        Parameters
        ----------
        library : ndarray of shape (E, *D)

        Returns
        -------
        object
            Opaque to the caller; passed back to :meth:`score`.
        """
        return np.ascontiguousarray(library, dtype=np.float32)

    def score(self, query: np.ndarray, prepared, rows: np.ndarray | None = None) -> np.ndarray:
        """Distances of one query to all prepared library entries, or to ``rows`` of them.

        Must equal ``distances(query, library)`` (restricted to ``rows``).

        Parameters
        ----------
        query : ndarray of shape D
        prepared : object returned by :meth:`prepare`
        rows : ndarray of shape (R,), int, optional
            Entry ids to score; None scores every entry.

        Returns
        -------
        ndarray of shape (E,) or (R,), float64 or float32
        """
        lib = prepared if rows is None else prepared[rows]
        return self.distances(query, lib)


class Retriever(Stage):
    """Looks an observation up in the library and returns a registered candidate pool."""

    kind: ClassVar[str] = "retriever"

    @abc.abstractmethod
    def retrieve(
        self,
        observation: Observation,
        library: "PoseLibrary",
        *,
        features: Mapping[str, Feature],
        previous: CandidatePool | None = None,
    ) -> CandidatePool:
        """Candidate pool of one frame (section 2.3).

        ``previous`` is the last frame's pool (None on the first frame or after a lost
        frame: global search).
        """

    def check_library(self, library: "PoseLibrary", *, features: Mapping[str, "Feature"] | None = None) -> None:
        """Refuse a library this retriever's params cannot search (default: accept any).

        Called before tracking starts and by ``recogpose config validate --library``, so that a
        mismatch of params and library fails at once and not at the first frame. ``features``:
        the pipeline's built features (a retriever checks that the library has descriptors of
        the ones it uses, built with the same params).

        Raises
        ------
        LibraryError
            Names the library and the fix (e.g. a search radius beyond its neighbour lists).
        """


class Chainer(Stage):
    """Links candidate pools over time into one pose per frame (section 2.4)."""

    kind: ClassVar[str] = "chainer"

    def observe(self, observation: Observation) -> Any:
        """Reduce one frame's observation to what :meth:`chain` needs (called per frame).

        The pipeline keeps only the returned value, so a chainer can keep memory bounded on
        long videos (e.g. flow samples at a few points instead of the full field). The
        default keeps the whole observation. ``chain`` must accept both this method's
        return values and plain observations.
        """
        return observation

    @abc.abstractmethod
    def chain(
        self,
        pools: Sequence[CandidatePool | None],
        observations: Sequence[Observation],
        library: "PoseLibrary",
        *,
        fps: float,
    ) -> PoseTrack:
        """Pick one candidate per frame minimizing the chain objective (eq 12).

        ``pools[i]`` is None where frame i is missing; the track marks it invalid.
        ``observations[i]`` is what :meth:`observe` returned for frame i (or the
        observation itself).
        """

    def stream(self, library: "PoseLibrary", *, fps: float, lag_frames: int | None = None):
        """A streamed form of :meth:`chain`, or None when the chainer has none (the default).

        The returned object has ``push(pool, observed, *, index) -> list[PoseTrack]`` (the
        one-frame rows decided now, in frame order; ``observed`` is :meth:`observe`'s value)
        and ``close() -> list[PoseTrack]`` (the rest). With ``lag_frames`` a frame waits for
        at most that many newer frames; without, decisions are exact (the offline track).
        """
        return None


class Refiner(Stage):
    """Refines each chained pose locally against its frame's observation (not in the paper).

    Runs between the chainer and the smoother, frame by frame in frame order, so that the
    offline and the streamed track are the same: :meth:`observe` reduces a frame's
    observation to what the refinement needs (called on every frame, like
    :meth:`Chainer.observe`), and :meth:`start` returns the per-video state, whose
    ``push(row, sample) -> PoseTrack`` refines one one-frame row (``row`` as the chainer
    decided it, ``sample`` that frame's :meth:`observe` value) and may keep what the next
    frame needs (a temporal prior). The state must be picklable (streamed checkpoints); one
    that leaves the library out of its pickle gets it back through its ``attach(library)``
    method, when it has one.
    """

    kind: ClassVar[str] = "refiner"

    def observe(self, observation: Observation) -> Any:
        """Reduce one frame's observation to what :meth:`start`'s ``push`` needs (default: None)."""
        return None

    @abc.abstractmethod
    def start(self, library: "PoseLibrary", *, fps: float):
        """The state of one video: an object with ``push(row, sample) -> PoseTrack``.

        ``row`` is a one-frame :class:`PoseTrack` (valid or not), ``sample`` the frame's
        :meth:`observe` value; the returned row has the same frame, validity and diagnostics
        keys (it may add keys, the same on every row).
        """

    def refine(self, track: PoseTrack, samples: Sequence[Any], library: "PoseLibrary", *, fps: float) -> PoseTrack:
        """Refine a whole chained track: its rows pushed through :meth:`start`'s state in order.

        Parameters
        ----------
        track : PoseTrack
            F rows, as the chainer returned them.
        samples : sequence of F values
            :meth:`observe`'s value of each row's frame.

        Returns
        -------
        PoseTrack
            The rows as ``push`` returned them (the streamed rows, bit for bit).
        """
        if len(samples) != len(track):
            raise ValueError(f"{len(track)} rows but {len(samples)} samples")
        from ._pipeline import concat_rows, track_row

        state = self.start(library, fps=fps)
        rows = [state.push(track_row(track, i), s) for i, s in enumerate(samples)]
        return concat_rows(rows, fps=track.fps) if rows else track


class Smoother(Stage):
    """Smooths a pose track over time."""

    kind: ClassVar[str] = "smoother"

    @abc.abstractmethod
    def smooth(self, track: PoseTrack) -> PoseTrack:
        """Return a smoothed copy of ``track`` (same frames, same validity)."""


STAGE_BASES: dict[str, type[Stage]] = {
    cls.kind: cls
    for cls in (MotionSource, LibraryRenderer, Segmenter, FlowEstimator, Feature, Retriever, Chainer, Refiner, Smoother)
}
"""Stage kind -> abstract base class."""

STAGE_KINDS: tuple[str, ...] = tuple(STAGE_BASES)


@dataclass(frozen=True)
class StageSlot:
    """One slot of a pipeline: where its config table lives and which stage kind fills it.

    :data:`STAGE_SLOTS` is the one declaration of the pipeline's slots; the config schema
    (``PipelineConfig``), the resolved config, the built ``Pipeline`` and the table in
    docs/config.md are all derived from it.

    Attributes
    ----------
    name : str
        Attribute of the built pipeline and of the config (``pipe.segmenter``).
    table : str
        The config table (``[segmenter]``, ``[features.<key>]``, ``[library.renderer]``).
    kind : str
        The stage kind (one of :data:`STAGE_KINDS`) whose plugins may fill the slot.
    default : tuple of str
        Default plugin; for a keyed slot, the default set (one table per plugin, keyed by
        its name).
    keyed : bool
        True for a slot of several named stages (``[features.<key>]``).
    tracking : bool
        True if the tracker runs it on every frame; False for a library-build stage.
    summary : str
        One line for the docs.
    """

    name: str
    table: str
    kind: str
    default: tuple[str, ...]
    keyed: bool = False
    tracking: bool = True
    summary: str = ""

    def __post_init__(self):
        if self.kind not in STAGE_BASES:
            raise ValueError(f"slot {self.name!r}: unknown stage kind {self.kind!r}")
        if not self.default or (len(self.default) > 1 and not self.keyed):
            raise ValueError(f"slot {self.name!r}: one default plugin unless keyed")


STAGE_SLOTS: tuple[StageSlot, ...] = (
    StageSlot("renderer", "library.renderer", "library_renderer", ("pyrender",), tracking=False,
              summary="renders the library's silhouettes, part maps and flow (section 2.2)"),
    StageSlot("segmenter", "segmenter", "segmenter", ("howe_graphcut",),
              summary="background model and graph cut: the person's mask (section 2.1)"),
    StageSlot("flow", "flow", "flow_estimator", ("krause",),
              summary="optical flow inside the mask (section 2.1)"),
    StageSlot("features", "features", "feature", ("turning_angle", "half_chamfer", "flow_moments"), keyed=True,
              summary="silhouette and flow descriptors, one table each (section 2.1)"),
    StageSlot("retriever", "retriever", "retriever", ("rank_fusion",),
              summary="looks the features up in the library: a candidate pool per frame (section 2.3)"),
    StageSlot("chainer", "chainer", "chainer", ("momentum_viterbi",),
              summary="links the pools over time: the pose track (section 2.4)"),
    StageSlot("refiner", "refiner", "refiner", ("none",),
              summary="refines each chained pose against its frame's silhouette (not in the paper; docs/refinement.md)"),
    StageSlot("smoother", "smoother", "smoother", ("lowpass",),
              summary="low-pass filter over the track's pose parameters (section 2.4)"),
)
"""The pipeline's slots, in pipeline order (see :class:`StageSlot`)."""
