"""Executors: local serial/process pool and Dask LocalCluster give the same results;
a library built on Dask equals the local build bit for bit; a failed build resumes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from recogpose_core import ConfigError, LibraryError, PoseLibrary
from recogpose_core._data import bundled_clip_path
from recogpose_core._executor import DaskExecutor, LocalExecutor, make_executor
from recogpose_core._library_build import build_library


def _square_sum(task):
    """Module-level (picklable) job: deterministic numpy work, tagged with its task id."""
    rng = np.random.default_rng(task["seed"])
    x = rng.standard_normal(1000)
    return task["id"], float(np.sum(x * x))


def _fails_on_three(task):
    if task == 3:
        raise LibraryError("task 3 is broken")
    return task


TASKS = [{"id": i, "seed": 100 + i} for i in range(7)]


@pytest.fixture(scope="module")
def dask_executor():
    pytest.importorskip("dask.distributed")
    with DaskExecutor(workers=2) as ex:
        yield ex


def test_local_serial_and_pool_agree():
    with LocalExecutor(workers=1) as one, LocalExecutor(workers=2) as two:
        a = dict(one.map(_square_sum, TASKS))
        b = dict(two.map(_square_sum, TASKS))
        assert two.n_workers == 2 and "local" in two.describe()
    assert a == b and sorted(a) == list(range(7))


def test_dask_agrees_with_local(dask_executor):
    ref = dict(LocalExecutor().map(_square_sum, TASKS))
    got = dict(dask_executor.map(_square_sum, TASKS))
    assert got == ref
    assert dask_executor.n_workers == 2 and "LocalCluster" in dask_executor.describe()


@pytest.mark.parametrize("which", ["serial", "pool", "dask"])
def test_a_failing_task_raises_its_own_error(which, request):
    ex = request.getfixturevalue("dask_executor") if which == "dask" else LocalExecutor(workers=1 if which == "serial" else 2)
    with pytest.raises(LibraryError, match="task 3 is broken"):
        list(ex.map(_fails_on_three, range(6)))
    if which != "dask":
        ex.close()


def test_make_executor_and_bad_options():
    assert isinstance(make_executor("local", workers=2), LocalExecutor)
    with pytest.raises(ConfigError, match="unknown executor 'spark'"):
        make_executor("spark")
    with pytest.raises(ConfigError, match="--scheduler needs --executor dask"):
        make_executor("local", scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ConfigError, match="workers >= 1"):
        LocalExecutor(workers=0)


def test_unreachable_scheduler_is_a_clear_error():
    pytest.importorskip("dask.distributed")
    with pytest.raises(ConfigError, match=r"cannot reach the Dask scheduler at 'tcp://127\.0\.0\.1:9'.*dask scheduler"):
        DaskExecutor(scheduler="tcp://127.0.0.1:9", timeout=1.0)


# ------------------------------------------------------------------ library builds

N_VIEWS, CHUNK = 3, 2
RENDER = {"size": 64, "scale": 0.19}


@pytest.fixture(scope="module")
def short_clip():
    from recogpose_plugins.motion import BvhSource

    clip = BvhSource().read(bundled_clip_path("walk_01"))
    n = 24
    return dataclasses.replace(clip, positions=clip.positions[:n], rotations=clip.rotations[:n],
                               canonical=clip.canonical[:n])


def _build(clip, out, renderer=None, **kw):
    from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle
    from recogpose_plugins.render._raster import RasterRenderer

    feats = {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer(), "flow_moments": FlowMoments()}
    return build_library([clip], renderer=renderer or RasterRenderer(RENDER), features=feats, out=out,
                         n_views=N_VIEWS, chunk_poses=CHUNK, n_points=32, progress=False, **kw)


def _arrays(lib):
    return {k: np.asarray(v) for k, v in lib._a.items()}


@pytest.fixture(scope="module")
def local_lib(tmp_path_factory, short_clip):
    return _build(short_clip, tmp_path_factory.mktemp("exec") / "local")


def test_dask_build_equals_local_build_bit_for_bit(tmp_path, local_lib, short_clip, dask_executor):
    lib = _build(short_clip, tmp_path / "dask", executor=dask_executor)
    assert lib.manifest["build_report"]["executor"].startswith("dask")
    assert lib.manifest["arrays"] == local_lib.manifest["arrays"]  # same sha256 of every array file
    ref, got = _arrays(local_lib), _arrays(lib)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert dask_executor.n_workers == 2  # the executor stays open for the caller


def _crash_after(task):
    """A chunk job that crashes on the third chunk (a worker lost mid-build, seen by the client)."""
    from recogpose_core import _library_build as lb

    if task["index"] == 2:
        raise RuntimeError("simulated worker crash")
    return lb._render_chunk_job(task, **_crash_after.specs)


class _CrashingExecutor(LocalExecutor):
    """A local executor whose jobs crash on chunk 2 (the real job for the others)."""

    def map(self, fn, tasks):
        _crash_after.specs = fn.keywords
        return super().map(_crash_after, tasks)


def test_resume_after_a_failed_dask_or_local_build(tmp_path, local_lib, short_clip, dask_executor):
    out = tmp_path / "lib"
    with pytest.raises(RuntimeError, match="simulated worker crash"):
        _build(short_clip, out, executor=_CrashingExecutor(workers=1))
    done = sorted(p.name for p in (tmp_path / "lib.partial" / "chunks").glob("chunk_*.npz"))
    assert done == ["chunk_000000.npz", "chunk_000001.npz"] and not out.exists()
    lib = _build(short_clip, out, executor=dask_executor)  # the rerun on Dask resumes
    assert lib.manifest["build_report"]["chunks_reused"] == 2
    assert lib.manifest["arrays"] == local_lib.manifest["arrays"]
    assert isinstance(PoseLibrary.open(out), PoseLibrary)


def test_cli_library_build_on_dask_equals_local(tmp_path):
    pytest.importorskip("dask.distributed")
    from recogpose_registry.cli import main

    cfg = tmp_path / "lib.toml"
    cfg.write_text('extends = "howe2008"\n[library]\nclips = ["bundled:run_01"]\nd_l = 25.0\nn_views = 2\n'
                   '[library.renderer]\nplugin = "raster"\nsize = 64\nscale = 0.19\n')
    base = ["library", "build", "--config", str(cfg), "--quiet"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--executor", "dask", "--workers", "1"]) == 0
    a, b = PoseLibrary.open(tmp_path / "a"), PoseLibrary.open(tmp_path / "b")
    assert a.manifest["arrays"] == b.manifest["arrays"]
    assert b.manifest["build_report"]["executor"].startswith("dask LocalCluster")
    assert main(base + ["--out", str(tmp_path / "c"), "--scheduler", "tcp://127.0.0.1:9"]) == ConfigError.exit_code


def test_missing_dask_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import of it raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'recogpose\[dask\]'"):
        make_executor("dask")


def test_cli_library_build_on_a_standalone_dask_cluster_equals_local(tmp_path, dask_cluster):
    """`--scheduler tcp://...`: a cluster started with `dask scheduler` / `dask worker` (as on other
    machines, sharing the file system) builds the same library, bit for bit, as one local process."""
    from recogpose_registry.cli import main

    cfg = tmp_path / "lib.toml"
    cfg.write_text('extends = "howe2008"\n[library]\nclips = ["bundled:run_01"]\nd_l = 25.0\nn_views = 3\n'
                   '[library.renderer]\nplugin = "raster"\nsize = 64\nscale = 0.19\n')
    base = ["library", "build", "--config", str(cfg), "--quiet"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--out", str(tmp_path / "b"), "--executor", "dask", "--scheduler", dask_cluster]) == 0
    a, b = PoseLibrary.open(tmp_path / "a"), PoseLibrary.open(tmp_path / "b")
    assert a.manifest["arrays"] == b.manifest["arrays"]
    assert b.manifest["build_report"]["executor"] == f"dask {dask_cluster} (2 workers)"


def test_a_worker_that_cannot_see_the_build_directory_says_so(tmp_path, short_clip):
    """On a cluster without a shared file system the chunk job stops with the fix, not a FileNotFoundError."""
    from recogpose_core import _library_build as lb

    task = {"index": 0, "p0": 0, "p1": 1, "path": str(tmp_path / "elsewhere" / "chunks" / "chunk_000000.npz")}
    with pytest.raises(LibraryError, match=r"cannot see the build's chunk directory .*shared file system"):
        lb._render_chunk_job(task, renderer_spec=None, feature_specs={})



def test_workers_start_with_ctrl_c_ignored_and_the_caller_keeps_its_handler():
    """A Ctrl-C while a worker's interpreter starts must not reach it (it would print a
    traceback): a process started inside ``ctrl_c_ignored_by_new_workers`` ignores SIGINT from
    its first instruction, one started outside does not; the caller's handler is back after."""
    import signal
    import subprocess
    import sys

    from recogpose_core._executor import ctrl_c_ignored_by_new_workers

    probe = [sys.executable, "-c", "import signal; print(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)"]
    before = signal.getsignal(signal.SIGINT)
    with ctrl_c_ignored_by_new_workers():
        inside = subprocess.run(probe, capture_output=True, text=True, check=True).stdout.strip()
    outside = subprocess.run(probe, capture_output=True, text=True, check=True).stdout.strip()
    assert (inside, outside) == ("True", "False")
    assert signal.getsignal(signal.SIGINT) is before
    with LocalExecutor(workers=2) as two:  # the pool's workers are started that way
        assert sorted(two.map(_square_sum, TASKS[:3])) == sorted(LocalExecutor().map(_square_sum, TASKS[:3]))
    assert signal.getsignal(signal.SIGINT) is before


def test_the_aborted_pools_cancelled_future_race_is_silenced_only_in_its_manager():
    """Python 3.11's pool manager raises InvalidStateError when it marks a cancelled future
    failed after a worker died (an abort): dropped for that thread; any other error, or the same
    error in another thread, still reaches threading.excepthook."""
    import concurrent.futures as cf
    import threading

    from recogpose_core._executor import _cancelled_future_race_silenced

    seen = []
    previous = threading.excepthook
    threading.excepthook = lambda args: seen.append((args.thread.name, args.exc_type))
    try:
        def raising(exc):
            def run():
                raise exc
            return threading.Thread(target=run, name=type(exc).__name__)

        manager, other, elsewhere = raising(cf.InvalidStateError("CANCELLED")), raising(KeyError("x")), \
            raising(cf.InvalidStateError("CANCELLED"))
        manager.name, elsewhere.name = "manager", "elsewhere"
        with _cancelled_future_race_silenced(manager):
            for th in (manager, other, elsewhere):
                th.start()
                th.join()
        assert seen == [("KeyError", KeyError), ("elsewhere", cf.InvalidStateError)]
    finally:
        threading.excepthook = previous
    assert threading.excepthook is previous
