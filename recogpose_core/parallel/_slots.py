"""A ring of shared-memory slots for the frames a process hands to the process it forked.

Sent through a ``multiprocessing`` queue, a 656x490 frame is pickled by the sender's feeder
thread (a 0.96 MB copy), pushed through a 64 kB pipe in many pieces (a wake-up of the reader
for each) and unpickled by the receiver (another copy, into the pickle's bytes). With
:class:`FrameSlots` the sender copies the image into the next slot of an anonymous shared
mapping made before the fork, the queue carries only the slot's number, and the receiver
copies the slot out into a fresh array of numpy's own allocation: one copy on each side, the
same bytes.

Slot reuse is safe when items are put in order through a queue bounded at ``depth`` and the
receiver takes each slot out before it gets its next item: the sender writes item ``k`` before
putting it, when at most ``depth`` items are waiting, so item ``k - depth - 2`` (the last one
whose slot could be in use) has been taken out; ``depth + 2`` slots suffice.
"""

from __future__ import annotations

import mmap

import numpy as np

__all__ = ["FrameSlots", "ByteSlots"]


class FrameSlots:
    """``depth + 2`` shared slots for arrays of one shape and dtype (see the module docstring).

    Parameters
    ----------
    shape : tuple of int
        Shape of every array, e.g. ``(H, W, 3)``.
    dtype : numpy dtype
    depth : int
        Bound of the queue the slot numbers travel through (>= 1).
    """

    def __init__(self, shape: tuple, dtype, *, depth: int):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.shape, self.dtype = tuple(int(s) for s in shape), np.dtype(dtype)
        if self.dtype.hasobject or any(s < 0 for s in self.shape):
            raise ValueError(f"FrameSlots needs a fixed-size dtype and a valid shape, got {self.dtype} {self.shape}")
        size = int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize
        self._ring = ByteSlots(size, depth=depth)  # the shared ring, its slots seen as arrays of this shape
        self.n = self._ring.n
        self._slots = self._ring.slot_bytes.view(self.dtype).reshape((self.n,) + self.shape)

    def fits(self, a: np.ndarray) -> bool:
        """Whether ``a`` can travel in a slot (same shape and dtype)."""
        return a.shape == self.shape and a.dtype == self.dtype

    def put(self, k: int, a: np.ndarray) -> None:
        """Copy ``a`` into the slot of item ``k`` (sender side, before the item is queued)."""
        if not self.fits(a):
            raise ValueError(f"FrameSlots holds {self.shape} {self.dtype}, got {a.shape} {a.dtype}")
        self._slots[k % self.n] = a

    def take(self, k: int) -> np.ndarray:
        """The array of item ``k``: a fresh copy (receiver side, before it gets the next item)."""
        return self._slots[k % self.n].copy()


class ByteSlots:
    """``depth + 2`` shared slots of up to ``nbytes`` bytes each, for arrays of varying shape
    (e.g. the box of a flow field) sent back by a forked process; the same ring and the same
    reuse rule as :class:`FrameSlots` (the module docstring), the shape and dtype travelling
    with the slot's number.

    Parameters
    ----------
    nbytes : int
        Capacity of each slot (>= 0); a larger array does not fit (:meth:`put` says so).
    depth : int, keyword-only
        Bound of the queue the slot numbers travel through (>= 1).
    """

    def __init__(self, nbytes: int, *, depth: int):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        if nbytes < 0:
            raise ValueError(f"nbytes must be >= 0, got {nbytes}")
        self.n, self.nbytes = depth + 2, int(nbytes)
        # anonymous, MAP_SHARED: a fork sees the same pages; pages are touched only as used
        self._map = mmap.mmap(-1, max(1, self.n * self.nbytes))
        self.slot_bytes = np.frombuffer(self._map, np.uint8, count=self.n * self.nbytes).reshape(self.n, self.nbytes)
        """The slots' bytes, (n, nbytes) uint8 (a view of the shared mapping)."""

    def put(self, k: int, a: np.ndarray) -> bool:
        """Copy ``a``'s bytes into the slot of item ``k`` (sender side, before the item is
        queued); False (nothing copied) when ``a`` is larger than a slot or holds objects."""
        if a.dtype.hasobject or a.nbytes > self.nbytes:
            return False
        a = np.ascontiguousarray(a)
        self.slot_bytes[k % self.n, :a.nbytes] = a.reshape(-1).view(np.uint8)
        return True

    def view(self, k: int, shape: tuple, dtype) -> np.ndarray:
        """Item ``k``'s array as a read-only view of its slot (receiver side): copy what is kept
        out of it before getting the next item."""
        dtype = np.dtype(dtype)
        n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        v = self.slot_bytes[k % self.n, :n].view(dtype).reshape(shape)
        v.flags.writeable = False
        return v
