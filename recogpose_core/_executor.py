"""Executors for embarrassingly parallel, idempotent jobs (library chunks, videos).

An :class:`Executor` runs one picklable function over a list of tasks and yields the results
*as they complete* (in no particular order: a result must say which task it belongs to).
Jobs run through it must be idempotent and write their outputs atomically (temporary file,
then rename), so that a task lost with a killed worker, retried elsewhere or rerun after an
interrupted run leaves exactly one complete output.

Backends:

* :class:`LocalExecutor` - ``workers=1`` runs every task in this process (no pickling);
  ``workers > 1`` uses a ``concurrent.futures.ProcessPoolExecutor`` (``spawn`` start method)
  whose workers die with this process (:func:`die_with_parent`), even when it is killed.
* :class:`DaskExecutor` - ``dask.distributed``: a ``Client`` connected to a running scheduler
  (``scheduler="tcp://host:port"``), or, without an address, a ``LocalCluster`` of
  ``workers`` single-threaded worker processes. Dask reschedules the tasks of a worker that
  dies on the remaining/restarted workers. Install with ``pip install 'recogpose[dask]'``.

:func:`make_executor` builds one from the CLI's ``--executor/--scheduler/--workers``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal

from ._errors import ConfigError, RecogposeError

__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "make_executor", "standalone_cluster", "EXECUTOR_NAMES",
           "die_with_parent"]

EXECUTOR_NAMES: tuple[str, ...] = ("local", "dask")
"""Names accepted by :func:`make_executor` (``--executor``)."""

_DASK_HINT = "install it with: pip install 'recogpose[dask]'"

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


@contextlib.contextmanager
def _cancelled_future_race_silenced(thread: threading.Thread | None) -> Iterator[None]:
    """Drop the ``InvalidStateError`` that ``thread`` (a ``ProcessPoolExecutor``'s manager) may
    raise while its pool is aborted; other threads' errors and other errors go on as before.

    Python 3.11's manager marks every pending future failed when a worker dies
    (``terminate_broken``), cancelled ones included, and ``set_exception`` on a cancelled
    future raises: "Exception in thread ..." with a traceback would follow the command's one
    line. Newer Pythons skip futures that are done.
    """
    previous = threading.excepthook

    def hook(args):
        if args.thread is thread and thread is not None and issubclass(args.exc_type, cf.InvalidStateError):
            return
        previous(args)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = previous


@contextlib.contextmanager
def ctrl_c_ignored_by_new_workers() -> Iterator[None]:
    """Start worker processes with Ctrl-C ignored from their first instruction.

    Ctrl-C reaches the whole process group. A worker whose interpreter is still starting (before
    :func:`die_with_parent` ignores SIGINT) would print a ``KeyboardInterrupt`` traceback beside
    the command's one line. An ignored SIGINT stays ignored across ``exec`` (a signal mask does
    not: a spawned interpreter starts with an empty one), so this thread ignores SIGINT while
    the workers are started, and takes its handler back after; a Ctrl-C in those few
    milliseconds is lost (press it again). Only in the main thread (elsewhere nothing changes).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def die_with_parent(parent_pid: int, *, poll_seconds: float = 0.5) -> None:
    """Make this (worker) process exit as soon as its parent ``parent_pid`` is gone.

    On Linux the kernel sends SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``);
    everywhere a daemon thread also polls ``os.getppid()`` and exits when the process has
    been re-parented. So a worker never outlives a parent that was killed (SIGKILL, OOM killer)
    and cannot block forever on the parent's pipes. SIGINT is ignored: Ctrl-C reaches the whole
    process group, and the parent alone handles it (it stops its workers).

    Parameters
    ----------
    parent_pid : int
        Process id of the parent (the process that started the worker).
    poll_seconds : float, keyword-only
        Interval of the watchdog thread.
    """
    with contextlib.suppress(ValueError):  # not the main thread of the worker: keep SIGINT as is
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_seconds)
        os._exit(1)

    threading.Thread(target=watch, name="recogpose-parent-watchdog", daemon=True).start()


class Executor(ABC):
    """Runs ``fn(task)`` for every task, possibly in parallel, yielding results as they complete.

    Use as a context manager (or call :meth:`close`) to release the workers.
    """

    name: str = ""

    @property
    @abstractmethod
    def n_workers(self) -> int:
        """Number of worker processes (1 = in this process)."""

    @abstractmethod
    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        """Apply ``fn`` to every task; yield each result as soon as its task completes.

        Parameters
        ----------
        fn : callable
            A module-level (picklable) function of one task. It must be idempotent.
        tasks : iterable
            Picklable task descriptions.

        Yields
        ------
        The results, in completion order. The first task that raises stops the map: the
        tasks not yet started are cancelled and the exception is raised here.
        """

    def describe(self) -> str:
        """One line for logs and build reports."""
        return f"{self.name} ({self.n_workers} worker{'s' if self.n_workers != 1 else ''})"

    def close(self) -> None:
        """Release the workers (idempotent)."""

    def abort(self) -> None:
        """Stop the workers now, dropping running tasks (an error, SIGTERM or Ctrl-C). Idempotent.

        Jobs are idempotent and write atomically, so a dropped task leaves no partial output;
        the default just closes.
        """
        self.close()

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:  # do not wait for running tasks whose results nobody will read
            self.abort()


class LocalExecutor(Executor):
    """This machine: serial for ``workers=1``, else a pool of ``workers`` spawned processes.

    Parameters
    ----------
    workers : int, keyword-only
        Processes (>= 1). The pool is created at the first :meth:`map` with more than one task
        and kept until :meth:`close`.
    """

    name = "local"

    def __init__(self, *, workers: int = 1):
        if int(workers) < 1:
            raise ConfigError(f"the local executor needs workers >= 1, got {workers!r}")
        self._workers = int(workers)
        self._pool: cf.ProcessPoolExecutor | None = None

    @property
    def n_workers(self) -> int:
        return self._workers

    def map(self, fn, tasks):
        tasks = list(tasks)
        if self._workers == 1 or len(tasks) <= 1:
            for t in tasks:
                yield fn(t)
            return
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(max_workers=self._workers,
                                                mp_context=multiprocessing.get_context("spawn"),
                                                initializer=die_with_parent, initargs=(os.getpid(),))
        with ctrl_c_ignored_by_new_workers():  # the workers are spawned inside submit
            futs = [self._pool.submit(fn, t) for t in tasks]
        try:
            for fut in cf.as_completed(futs):
                try:
                    result = fut.result()
                except cf.process.BrokenProcessPool:
                    raise RecogposeError(
                        "a worker process died (killed by a signal or by the system, e.g. out of memory); "
                        "rerun the same command to resume, with fewer --workers if memory is short"
                    ) from None
                yield result
        finally:  # an error, or the consumer stopped early: drop what has not started
            for f in futs:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def abort(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())  # no public handle before 3.14
        manager = getattr(pool, "_executor_manager_thread", None)
        with _cancelled_future_race_silenced(manager):
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                with contextlib.suppress(OSError, ValueError):
                    p.terminate()
            for p in procs:
                with contextlib.suppress(OSError, ValueError, AssertionError):
                    p.join(timeout=5)
                    if p.is_alive():
                        p.kill()
                        p.join(timeout=5)
            if manager is not None:  # it sees the workers gone and ends (within the silenced hook)
                manager.join(timeout=5)


class DaskExecutor(Executor):
    """``dask.distributed``: a running scheduler, or a LocalCluster of single-threaded processes.

    Parameters
    ----------
    scheduler : str, optional, keyword-only
        Scheduler address (``tcp://host:port``). None starts a ``LocalCluster`` here.
    workers : int, optional, keyword-only
        Worker processes of the LocalCluster (default: the CPU count). Ignored with
        ``scheduler`` (the cluster has the workers it has).
    timeout : float, keyword-only
        Seconds to wait for the scheduler.

    Raises
    ------
    ConfigError
        dask.distributed is not installed, or the scheduler cannot be reached.
    """

    name = "dask"

    def __init__(self, *, scheduler: str | None = None, workers: int | None = None, timeout: float = 10.0):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError(f"the dask executor needs dask.distributed, which is not installed; {_DASK_HINT}") from None
        if workers is not None and int(workers) < 1:
            raise ConfigError(f"the dask executor needs workers >= 1, got {workers!r}")
        self._cluster = None
        self._scheduler = scheduler
        if scheduler:
            try:
                self._client = Client(scheduler, timeout=timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(
                    f"cannot reach the Dask scheduler at {scheduler!r} within {timeout:g} s ({type(exc).__name__}: "
                    f"{exc}); start one with `dask scheduler` and workers with `dask worker {scheduler}` "
                    f"(see docs/scale-out.md), or drop --scheduler to use a local cluster"
                ) from None
        else:
            n = int(workers) if workers is not None else (os.cpu_count() or 1)
            # the workers are this process's children: each arms die_with_parent as it starts
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                         dashboard_address=":0",  # any free port
                                         preload=["recogpose_core._dask_worker"])
            self._client = Client(self._cluster)
            self._client.wait_for_workers(n, timeout=max(60.0, timeout))

    @property
    def client(self):
        """The ``dask.distributed.Client``."""
        return self._client

    @property
    def n_workers(self) -> int:
        return max(1, len(self._client.scheduler_info().get("workers", {})))

    def describe(self) -> str:
        where = self._scheduler or "LocalCluster"
        return f"dask {where} ({self.n_workers} workers)"

    def map(self, fn, tasks):
        from dask.distributed import as_completed

        futs = self._client.map(fn, list(tasks), pure=False)
        try:
            for fut in as_completed(futs):
                yield fut.result()
        finally:
            self._client.cancel(futs)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_executor(name: Literal["local", "dask"] = "local", *, workers: int | None = None,
                  scheduler: str | None = None) -> Executor:
    """An executor by name (the CLI's ``--executor``, ``--workers``, ``--scheduler``).

    Parameters
    ----------
    name : {"local", "dask"}
    workers : int, optional, keyword-only
        Local processes (default 1) or LocalCluster workers (default: CPU count).
    scheduler : str, optional, keyword-only
        Dask scheduler address; only with ``name="dask"``.

    Returns
    -------
    Executor
    """
    if name == "local":
        if scheduler:
            raise ConfigError("--scheduler needs --executor dask (the local executor has no scheduler)")
        return LocalExecutor(workers=1 if workers is None else workers)
    if name == "dask":
        return DaskExecutor(scheduler=scheduler, workers=workers)
    raise ConfigError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTOR_NAMES)}")


@contextlib.contextmanager
def standalone_cluster(directory, *, workers: int = 2, timeout: float = 120.0) -> Iterator[str]:
    """A Dask cluster started the way a multi-machine one is, on this machine.

    Runs ``dask scheduler`` and ``dask worker ADDRESS --nworkers N --nthreads 1`` as separate
    command-line processes (not children of a ``LocalCluster`` in this process): the workers
    import only installed packages and share nothing with this process but the file system,
    as workers on other machines with a shared file system would. For trying out
    ``--scheduler`` and for tests and benchmarks.

    Parameters
    ----------
    directory : path
        Scheduler file, worker scratch space and the processes' log (``cluster.log``).
    workers : int, keyword-only
        Single-threaded worker processes.
    timeout : float, keyword-only
        Seconds to wait for the scheduler and the workers.

    Yields
    ------
    str
        The scheduler's ``tcp://`` address (pass it as ``DaskExecutor(scheduler=...)``).

    Raises
    ------
    ConfigError
        dask.distributed is not installed, or the cluster did not come up within ``timeout``.
    """
    try:
        from dask.distributed import Client
    except ImportError:
        raise ConfigError(f"a Dask cluster needs dask.distributed, which is not installed; {_DASK_HINT}") from None
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    sched_file, log_path = d / "scheduler.json", d / "cluster.log"
    sched_file.unlink(missing_ok=True)
    log = log_path.open("w")
    run = dict(cwd=d, stdout=log, stderr=subprocess.STDOUT)
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--scheduler-file", str(sched_file),
                               "--host", "127.0.0.1", "--port", "0", "--no-dashboard"], **run)]
    try:
        t0 = time.monotonic()
        while not sched_file.is_file():
            if time.monotonic() - t0 > timeout or procs[0].poll() is not None:
                raise ConfigError(f"the dask scheduler did not start; see {log_path}")
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", str(int(workers)),
                                       "--nthreads", "1", "--no-dashboard", "--local-directory", str(d / "work")], **run))
        with Client(address, timeout=timeout) as c:
            try:
                c.wait_for_workers(int(workers), timeout=timeout)
            except TimeoutError:
                raise ConfigError(f"the dask workers did not start within {timeout:g} s; see {log_path}") from None
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()
