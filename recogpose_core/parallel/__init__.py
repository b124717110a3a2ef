"""Executors for library builds and batch tracking: local processes or Dask (docs/scale-out.md)."""

from .. import _executor
from .._api import reexport

__all__ = reexport(globals(), _executor)
