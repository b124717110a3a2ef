"""Executors for library builds and batch tracking: local processes or Dask (docs/scale-out.md);
forked helpers for in-memory splits (:func:`fork_map`); the compact transfer form of masks and
flow fields (:func:`compact_array`); shared slots for the frames handed to a forked process
(:class:`FrameSlots`, :class:`ByteSlots`); how much a thread waits for a core (:class:`RunQueueShare`)."""

from .. import _executor
from .._api import reexport
from . import _compact, _contention, _fork, _slots

__all__ = reexport(globals(), _executor, _fork, _compact, _slots, _contention)
