"""Inputs and outputs that cannot lose data: videos, regular files, output folders published
whole, config merging (docs/reliability.md)."""

from .. import _files, _merge, _outdir, _video
from .._api import reexport

__all__ = reexport(globals(), _video, _files, _outdir, _merge)
