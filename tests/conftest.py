"""Fixtures shared by the test packages."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest


@pytest.fixture(scope="session")
def dask_cluster(tmp_path_factory):
    """A standalone Dask cluster, the way a multi-machine one is run: a ``dask scheduler``
    process and a ``dask worker`` process (two single-threaded worker processes) started
    from the command line, not from this process; yields the scheduler's ``tcp://`` address.

    The workers only see what they import themselves (installed packages), as on another
    machine; they share this machine's file system (the shared file system of a cluster).
    """
    pytest.importorskip("dask.distributed")
    d = tmp_path_factory.mktemp("dask_cluster")
    sched_file = d / "scheduler.json"
    run = dict(cwd=d, stdout=(d / "log").open("w"), stderr=subprocess.STDOUT)
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--scheduler-file", str(sched_file),
                               "--host", "127.0.0.1", "--port", "0", "--no-dashboard"], **run)]
    try:
        t0 = time.monotonic()
        while not sched_file.is_file():
            if time.monotonic() - t0 > 60 or procs[0].poll() is not None:
                pytest.fail(f"dask scheduler did not start: {(d / 'log').read_text()[-2000:]}")
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard", "--local-directory", str(d / "work")],
                                      **run))
        from dask.distributed import Client

        with Client(address, timeout=30) as c:
            c.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
