"""How much a thread waits for a core: the share of its runnable time spent on the run queue.

Linux keeps, per thread, the nanoseconds it ran and the nanoseconds it was runnable but waited
for a core (``/proc/thread-self/schedstat``: ``run_ns wait_ns timeslices``). Over an interval,
``wait / (run + wait)`` is near 0 when the thread always finds a free core, and 1/3 when three
busy threads share two cores. Sleeping and blocking (a queue's ``get``) count in neither, so the
share says whether the *cores* are contended, not whether the thread is busy; it is what a
scheduling rule needs to know before it moves work onto another process's thread (its CPU time
then comes out of a share that other jobs also take).
"""

from __future__ import annotations

import collections

__all__ = ["RunQueueShare", "thread_schedstat"]

_SCHEDSTAT = "/proc/thread-self/schedstat"


def thread_schedstat() -> tuple[int, int] | None:
    """The calling thread's ``(run_ns, wait_ns)`` so far, or None where the kernel does not
    report them (not Linux, or schedstats compiled out)."""
    try:
        with open(_SCHEDSTAT, "rb") as f:
            fields = f.read().split()
        return int(fields[0]), int(fields[1])
    except (OSError, ValueError, IndexError):
        return None


class RunQueueShare:
    """The calling thread's run-queue share over its last ``window`` samples.

    Call :meth:`sample` from the thread to be measured (e.g. once per frame); it returns the
    share ``wait / (run + wait)`` between the oldest kept reading and this one, in [0, 1], or
    None while fewer than two readings are kept, while the thread has neither run nor waited
    since the oldest, or where the kernel gives no readings.

    Parameters
    ----------
    window : int, keyword-only
        Readings kept (>= 2); the share covers the last ``window - 1`` intervals.
    """

    def __init__(self, *, window: int = 16):
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self._readings: collections.deque = collections.deque(maxlen=window)

    def sample(self, reading: tuple[int, int] | None = None) -> float | None:
        """Take a reading (``reading``: one given, e.g. by a test; else the calling thread's
        :func:`thread_schedstat`) and return the share over the kept window."""
        now = thread_schedstat() if reading is None else reading
        if now is None:
            return None
        self._readings.append(now)
        if len(self._readings) < 2:
            return None
        run0, wait0 = self._readings[0]
        run = now[0] - run0
        wait = now[1] - wait0
        if run + wait <= 0:
            return None
        return wait / (run + wait)
