"""Pose libraries: the format and its typed manifest, the build (section 2.2), bundled mocap
(docs/library.md)."""

from .. import _data, _library, _library_build
from .._api import reexport

__all__ = reexport(globals(), _library, _library_build, _data)
