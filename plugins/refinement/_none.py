"""``none``: no refinement (the paper's pipeline: the chained library poses as they are)."""

from __future__ import annotations

from typing import ClassVar

from recogpose_core import PoseTrack, Refiner, StageParams

__all__ = ["NoRefiner", "PassThrough"]


class PassThrough:
    """The state of :class:`NoRefiner`: every row out as it came in."""

    def push(self, row: PoseTrack, sample) -> PoseTrack:
        return row


class NoRefiner(Refiner):
    """No refinement: the chained poses unchanged (the paper's method)."""

    name: ClassVar[str] = "none"
    Params: ClassVar[type[StageParams]] = StageParams

    def start(self, library, *, fps: float) -> PassThrough:
        return PassThrough()

    def refine(self, track: PoseTrack, samples, library, *, fps: float) -> PoseTrack:
        """Return ``track`` itself (immutable; the streamed rows are the same objects too)."""
        return track
