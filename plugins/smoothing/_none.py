"""``none``: no smoothing (the ablation of Table 2, row M)."""

from __future__ import annotations

from typing import ClassVar

from recogpose_core import InputError, PoseTrack, Smoother, StageParams

__all__ = ["NoSmoother"]


class NoSmoother(Smoother):
    """No smoothing: returns the track unchanged (ablation, Table 2 M)."""

    name: ClassVar[str] = "none"
    Params: ClassVar[type[StageParams]] = StageParams

    def smooth(self, track: PoseTrack) -> PoseTrack:
        """Return ``track`` itself (it is immutable, so no copy is needed)."""
        if not isinstance(track, PoseTrack):
            raise InputError(f"none smoother needs a recogpose_core.PoseTrack, got {type(track).__name__}")
        return track
