"""Executors for library builds and batch tracking: local processes or Dask (docs/scale-out.md);
forked helpers for in-memory splits (:func:`fork_map`)."""

from .. import _executor
from .._api import reexport
from . import _fork

__all__ = reexport(globals(), _executor, _fork)
