"""Forked helper processes for exact, deterministic splits of in-memory work (no pickling of inputs).

A fork sees the caller's memory as it is: large inputs (model frames, a fitted model) need no
transfer, only the results come back (pickled, numpy arrays bit for bit). Every helper dies
with its parent (:func:`~recogpose_core._executor.die_with_parent`), ignores Ctrl-C (the
parent stops it) and takes back the default SIGTERM/SIGHUP actions (not the parent's
handlers), and the parent stops every helper before it returns or raises.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
import warnings
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from .._errors import RecogposeError
from .._executor import die_with_parent

__all__ = ["fork_map", "can_fork", "forked_child_setup", "picklable_error", "stop_process", "fork_safe"]

#: Seconds a helper may go without using CPU, its results not sent, before it counts as hung
STALL_SECONDS = 20.0

# OpenCV's thread count of the process that forked (None: cv2 not loaded), for the child to restore
_cv2_threads_at_fork: int | None = None

#: The signals that stop a command; held back around a fork (:func:`fork_safe`)
_STOP_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)

# the signal mask of the thread that forked, before fork_safe() blocked the stop signals (None:
# not inside fork_safe), for the child to restore once its own handlers are set
_mask_at_fork: set | None = None


@contextmanager
def fork_safe() -> Iterator[None]:
    """Wrap the start of forked processes: OpenCV's worker threads are stopped for the fork, and
    the stop signals (SIGINT, SIGTERM, SIGHUP) are held back until the fork is over.

    A worker of OpenCV's thread pool can still hold the pool's lock for a moment after a
    parallel call has returned; a fork at that moment copies the held lock into the child,
    whose first parallel OpenCV call then waits forever. With ``cv2.setNumThreads(0)`` around
    the fork there is no worker; the parent gets its thread count back on exit, the child in
    :func:`forked_child_setup` (so both compute as before).

    A stop signal that arrives during the fork would otherwise run the parent's Python handler
    inside the interpreter's at-fork callbacks, which swallow its exception (the command went on
    as if never stopped), or the child's before it has set its own handlers (a traceback of the
    child beside the parent's one line). So the calling thread blocks them and, in the main
    thread, the Python handlers only note them (another thread may take the signal); on leaving
    the block the handlers are back and a noted signal is handled here. The child lets them
    through once :func:`forked_child_setup` has set its own handlers (Ctrl-C is ignored there:
    the parent stops its helpers).
    """
    global _cv2_threads_at_fork, _mask_at_fork
    held: list[int] = []
    handlers = {}
    holding = [True]  # the noting handlers forward to the real ones once this is False

    def noting(signum, frame):
        if holding[0]:
            held.append(signum)
        else:
            handlers[signum](signum, frame)

    if threading.current_thread() is threading.main_thread():
        for sig in _STOP_SIGNALS:
            handler = signal.getsignal(sig)
            if callable(handler):
                handlers[sig] = handler
                signal.signal(sig, noting)
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    _mask_at_fork = old_mask
    cv2 = sys.modules.get("cv2")
    n = None
    try:
        if cv2 is not None:
            n = cv2.getNumThreads()
            _cv2_threads_at_fork = n
            cv2.setNumThreads(0)
        yield
    finally:
        # The mask first: another thread may take a stop signal at any moment and its Python
        # handler then runs here between any two lines; had the real handler been back before
        # the mask, its exception would skip the mask's restore and leave this thread blocking
        # the stop signals for good. Until ``holding`` is cleared the handlers only note.
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)  # a signal held by the mask is noted from here on
        if n is not None:
            cv2.setNumThreads(n)
        _cv2_threads_at_fork = _mask_at_fork = None
        holding[0] = False  # from here a signal goes to its real handler (also while they are put back)
        raised = None
        for sig, handler in handlers.items():
            try:  # signal.signal runs a pending handler once it has set the new one: every one is put back
                signal.signal(sig, handler)
            except BaseException as exc:  # e.g. KeyboardInterrupt: raised once all are back
                raised = raised or exc
        if raised is not None:
            raise raised
        if held:
            handlers[held[0]](held[0], sys._getframe())  # raises here, e.g. KeyboardInterrupt


def can_fork() -> bool:
    """Whether this process may start forked helpers: Linux (a fork of a process with threads is
    unsafe on macOS, missing on Windows), and not a daemonic multiprocessing worker (which may
    not have children)."""
    return (sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon)


def forked_child_setup(parent_pid: int) -> None:
    """First thing in a forked helper: die with ``parent_pid``, ignore Ctrl-C, default SIGTERM/SIGHUP;
    then the stop signals that :func:`fork_safe` held back are let through (a pending Ctrl-C is dropped)."""
    die_with_parent(parent_pid)
    if _cv2_threads_at_fork is not None:  # started inside fork_safe(): OpenCV's threads back
        sys.modules["cv2"].setNumThreads(_cv2_threads_at_fork)
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, signal.SIG_DFL)
    if _mask_at_fork is not None:  # started inside fork_safe(): the stop signals were held back for the fork
        signal.pthread_sigmask(signal.SIG_SETMASK, _mask_at_fork)


def picklable_error(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling, else a RuntimeError with its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def stop_process(proc, *, grace: float | None = None) -> None:
    """Stop a helper process for good: wait ``grace`` seconds for it to end on its own (None:
    do not wait), then SIGTERM, 5 s, SIGKILL; returns once it is gone."""
    if grace is not None and proc.is_alive():
        proc.join(grace)
    if proc.is_alive():
        proc.terminate()
    proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (None: not readable, e.g. gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _wait_or_stalled(proc, conn, stall_seconds: float) -> bool:
    """Wait until ``conn`` has data (or EOF); False when ``proc`` used no CPU for ``stall_seconds``
    before that (a helper that hangs, e.g. on a lock that another thread held at the fork)."""
    last, since = _cpu_seconds(proc.pid), time.monotonic()
    while not conn.poll(min(1.0, stall_seconds / 4)):
        cpu = _cpu_seconds(proc.pid)
        now = time.monotonic()
        if cpu is None or cpu != last:
            last, since = cpu, now
        elif now - since >= stall_seconds:
            return False
    return True


def fork_map(fn: Callable[[int], Any], n: int, *, workers: int = 2,
             stall_seconds: float = STALL_SECONDS) -> list[Any]:
    """``[fn(0), ..., fn(n - 1)]``, the calls shared by this process and ``workers - 1`` forks.

    Call ``k`` runs in helper ``k % workers`` (helper 0 is this process), so the split is
    fixed; each call must depend on its index and the memory it sees alone (then the results
    are those of the calls made in line). Without fork (:func:`can_fork`), with
    ``workers == 1`` or ``n < 2``, everything runs here.

    Parameters
    ----------
    fn : callable
        ``fn(k) -> picklable``.
    n : int
        Number of calls.
    workers : int, keyword-only
        Processes, this one included (>= 1).
    stall_seconds : float, keyword-only
        A helper that uses no CPU for this long before its results arrive is taken for hung
        (a lock held by another thread at the fork stays held in the child): it is stopped,
        its calls are made here instead (the same results: each depends on its index alone)
        and a ``RuntimeWarning`` says so. Hangs cost this delay, never the run.

    Returns
    -------
    list
        The results in index order.

    Raises
    ------
    The first exception of a call (from the lowest helper), or RecogposeError when a helper died.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not stall_seconds > 0:
        raise ValueError(f"stall_seconds must be > 0, got {stall_seconds}")
    workers = min(workers, n)
    if workers <= 1 or not can_fork():
        return [fn(k) for k in range(n)]
    ctx = multiprocessing.get_context("fork")
    parent = os.getpid()
    procs, pipes = [], []

    def child(w: int, conn) -> None:
        forked_child_setup(parent)
        try:
            conn.send(("ok", [fn(k) for k in range(w, n, workers)]))
        except BaseException as exc:
            conn.send(("error", picklable_error(exc)))
        finally:
            conn.close()

    try:
        with fork_safe():
            for w in range(1, workers):
                recv, send = ctx.Pipe(duplex=False)
                p = ctx.Process(target=child, args=(w, send), name=f"recogpose-fork-{w}", daemon=True)
                p.start()
                send.close()
                procs.append(p)
                pipes.append(recv)
        mine = [fn(k) for k in range(0, n, workers)]
        parts = [mine]
        for w, (p, conn) in enumerate(zip(procs, pipes), start=1):
            if not _wait_or_stalled(p, conn, stall_seconds):
                stop_process(p)
                warnings.warn(f"helper process {w} of {workers} used no CPU for {stall_seconds:g} s (hung); "
                              "its share was computed here instead", RuntimeWarning, stacklevel=2)
                parts.append([fn(k) for k in range(w, n, workers)])
                continue
            try:
                tag, val = conn.recv()
            except EOFError:
                p.join()
                raise RecogposeError(f"a helper process died (exit code {p.exitcode}: killed by a signal or by the "
                                     "system, e.g. out of memory)") from None
            if tag == "error":
                raise val
            parts.append(val)
        out: list[Any] = [None] * n
        for w, part in enumerate(parts):
            out[w::workers] = part
        return out
    finally:
        for p in procs:
            stop_process(p, grace=0.5)
        for conn in pipes:
            conn.close()
