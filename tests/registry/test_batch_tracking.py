"""Batch tracking: several videos through the executor, resumable, local = Dask."""

import json
import shutil
import socket

import pytest

from recogpose_core._data import bundled_clip_path
from recogpose_core.synth import SynthSpec, synthesize_clip
from recogpose_plugins.motion import BvhSource
from recogpose_registry.cli import main

LIB_CONFIG = """
extends = "howe2008"
[library]
clips = ["bundled:walk_01"]
d_l = 25.0
n_views = 4
[library.renderer]
plugin = "raster"
size = 96
scale = 0.25
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch")
    cfg = d / "lib.toml"
    cfg.write_text(LIB_CONFIG)
    assert main(["library", "build", "--config", str(cfg), "--out", str(d / "lib"), "--quiet"]) == 0
    spec = SynthSpec(seed=3, duration_s=0.25, image_size=(320, 240), noise_sigma=0.0, flicker=0.0,
                     heading_deg=80.0, optics_blur_px=0.0)
    res = synthesize_clip(BvhSource().read(bundled_clip_path("walk_02")), d / "clip", spec=spec)
    videos = d / "videos"
    videos.mkdir()
    src = next(p for p in (d / "clip").iterdir() if p.suffix in (".avi", ".mp4"))
    for name in ("a", "b"):
        shutil.copy(src, videos / f"{name}{src.suffix}")
    return d, cfg, videos, res


def _track(d, cfg, videos, out, *extra):
    return main(["track", "--batch", str(videos), "--library", str(d / "lib"), "--config", str(cfg),
                 "--out", str(out), "--no-overlay", "--quiet", *extra])


def test_batch_tracks_every_video_then_resumes(setup, capsys):
    d, cfg, videos, _ = setup
    out = d / "out_local"
    assert _track(d, cfg, videos, out) == 0
    printed = capsys.readouterr().out
    assert printed.count("tracked ") == 2
    tracks = {n: json.loads((out / n / "track.json").read_text()) for n in ("a", "b")}
    assert tracks["a"]["frames"] == tracks["b"]["frames"]  # same video, same track
    assert not list(out.glob(".*staging*"))
    # a rerun skips complete outputs; a stale staging dir of a killed task is cleaned up
    shutil.rmtree(out / "b")
    stale = out / f".b.staging-{socket.gethostname()}-{2 ** 22 + 1}-deadbeef"  # pid above pid_max: dead
    stale.mkdir()
    assert _track(d, cfg, videos, out) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sum(line.startswith("skipped") for line in lines) == 1
    assert sum(line.startswith("tracked") for line in lines) == 1
    assert not stale.exists()
    assert json.loads((out / "b" / "track.json").read_text())["frames"] == tracks["a"]["frames"]


def test_batch_on_dask_equals_local(setup, tmp_path):
    """One video on a Dask LocalCluster of one worker process: the same track as the local run."""
    pytest.importorskip("dask.distributed")
    d, cfg, videos, _ = setup
    local = d / "out_local"
    if not (local / "a" / "track.json").is_file():
        assert _track(d, cfg, videos, local) == 0
    listing = tmp_path / "list.txt"
    video = next(videos.glob("a.*"))
    listing.write_text(f"{video.name}\n")
    shutil.copy(video, tmp_path / video.name)
    dask = tmp_path / "out"
    assert _track(d, cfg, listing, dask, "--executor", "dask", "--workers", "1") == 0
    a = json.loads((local / "a" / "track.json").read_text())
    b = json.loads((dask / "a" / "track.json").read_text())
    assert a["frames"] == b["frames"]


def test_batch_input_errors(setup, tmp_path, capsys):
    d, cfg, videos, _ = setup
    listing = tmp_path / "list.txt"
    listing.write_text(f"# videos\n{next(videos.glob('a.*'))}\nmissing.avi\n")
    code = main(["track", "--batch", str(listing), "--library", str(d / "lib"), "--out", str(tmp_path / "o")])
    assert code != 0 and "missing.avi" in capsys.readouterr().err


def test_batch_on_a_standalone_dask_cluster_equals_local(setup, tmp_path, dask_cluster):
    """Both videos on a cluster started with `dask scheduler` / `dask worker` (`--scheduler tcp://...`)."""
    d, cfg, videos, _ = setup
    local = d / "out_local"
    if not (local / "a" / "track.json").is_file():
        assert _track(d, cfg, videos, local) == 0
    out = tmp_path / "out"
    assert _track(d, cfg, videos, out, "--executor", "dask", "--scheduler", dask_cluster) == 0
    a = json.loads((local / "a" / "track.json").read_text())
    for name in ("a", "b"):
        assert json.loads((out / name / "track.json").read_text())["frames"] == a["frames"]


def test_a_worker_that_cannot_see_the_inputs_says_so(setup, tmp_path):
    from recogpose_core import InputError
    from recogpose_registry._batch import _track_job

    d, _, videos, _ = setup
    task = {"video": str(next(videos.glob("a.*"))), "out_dir": str(tmp_path / "runs" / "a"),
            "library": str(tmp_path / "no_lib"), "background": None}
    with pytest.raises(InputError, match=r"cannot see the library .*no_lib, output directory .*runs.*shared file system"):
        _track_job(task)
