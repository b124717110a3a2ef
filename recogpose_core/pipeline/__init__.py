"""Running a pipeline and writing its results: track_frames, the track file, the BVH, overlays,
the viewer page (docs/formats.md)."""

from .. import _bvh_export, _overlay, _pipeline, _track_outputs, _trackio, _viewer
from .._api import reexport

__all__ = reexport(globals(), _pipeline, _trackio, _track_outputs, _bvh_export, _overlay, _viewer)
