"""Running a pipeline and writing its results: track_frames, the track file, the path on the
ground and planted feet, the BVH (and its check in Blender), overlays, the viewer page
(docs/formats.md)."""

from .. import _blender, _bvh_export, _contact, _overlay, _pipeline, _track_outputs, _trackio, _trajectory, _viewer
from .._api import reexport

__all__ = reexport(globals(), _pipeline, _trackio, _track_outputs, _trajectory, _contact, _bvh_export, _blender,
                   _overlay, _viewer)
