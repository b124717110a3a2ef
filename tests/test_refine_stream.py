"""The ``silhouette_fit`` refiner in the whole pipeline: offline and streamed (``--jsonl``) tracks are
the same, it moves the chained poses, and its state survives a checkpoint (real subprocesses and
the tiny library, config and walk video of tests/test_track_cli.py)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from test_track_cli import TINY_CONFIG, make_walk_video, run_cli

REFINED = TINY_CONFIG + '\n[refiner]\nplugin = "silhouette_fit"\n'


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("refine_stream")
    cfg = root / "refined.toml"
    cfg.write_text(REFINED)
    plain = root / "plain.toml"
    plain.write_text(TINY_CONFIG)
    lib = root / "lib"
    built = run_cli("library", "build", "--config", cfg, "--out", lib, "--quiet")
    assert built.returncode == 0, built.stderr
    video, bg = root / "walk.avi", root / "bg.avi"
    make_walk_video(video, n_empty=10, n_person=30, gap=range(25, 28))
    make_walk_video(bg, n_empty=20, n_person=0)
    return {"root": root, "cfg": cfg, "plain": plain, "lib": lib, "video": video, "bg": bg}


def _track(s, out, *extra, cfg=None):
    res = run_cli("track", s["video"], "--library", s["lib"], "--out", out, "--config", cfg or s["cfg"], "--quiet",
                  "--no-overlay", "--no-viewer", "--background", s["bg"], *extra)
    assert res.returncode == 0, res.stderr
    return json.loads((Path(out) / "track_raw.json").read_text())


def test_streamed_refined_track_is_the_offline_one_and_differs_from_the_chain(setup):
    s = setup
    offline = _track(s, s["root"] / "offline")
    streamed = _track(s, s["root"] / "streamed", "--jsonl", s["root"] / "rows.jsonl")
    lines = [json.loads(x) for x in (s["root"] / "rows.jsonl").read_text().splitlines()]
    assert lines == streamed["frames"]
    # in separate processes the refined joints agree to about 1e-8 (not bit for bit; in one process they do,
    # test_refiner_state_resumes_from_a_pickle_to_the_same_rows and the pipeline's own offline/stream paths)
    assert [f["valid"] for f in streamed["frames"]] == [f["valid"] for f in offline["frames"]]
    for key in ("joints_3d", "joints_2d"):
        a = np.array([f[key] for f in offline["frames"] if f["valid"]], float)
        b = np.array([f[key] for f in streamed["frames"] if f["valid"]], float)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-6)
    shift = np.array([np.nan if v is None else v for v in offline["extra"]["diagnostics"]["refine_px"]])
    assert np.isfinite(shift).sum() > 10 and np.nanmax(shift) > 0.1
    chained = _track(s, s["root"] / "chained", cfg=s["plain"])
    assert [f["valid"] for f in chained["frames"]] == [f["valid"] for f in offline["frames"]]
    j_ref = [f["joints_2d"] for f in offline["frames"] if f["valid"]]
    j_chain = [f["joints_2d"] for f in chained["frames"] if f["valid"]]
    assert not np.allclose(np.array(j_ref), np.array(j_chain))
    assert "refine_px" not in chained["extra"]["diagnostics"]  # the paper's pipeline: no refiner


def test_refiner_state_resumes_from_a_pickle_to_the_same_rows(setup):
    from recogpose_core import Observation, Mask, PoseLibrary
    from recogpose_core._boundary import extract_boundary
    from recogpose_core._pipeline import track_row
    from recogpose_core._trackio import read_track
    from recogpose_plugins.refinement import SilhouetteFit

    s = setup
    lib = PoseLibrary.open(s["lib"])
    track = read_track(s["root"] / "offline" / "track_raw.json") if (s["root"] / "offline").exists() else None
    if track is None:
        _track(s, s["root"] / "offline")
        track = read_track(s["root"] / "offline" / "track_raw.json")
    refiner = SilhouetteFit()
    # synthetic silhouettes: a filled box around each valid row's 2D joints
    samples = []
    for i in range(len(track)):
        m = np.zeros((120, 160), bool)
        if track.valid[i]:
            lo = np.floor(track.joints_2d[i].min(0)).astype(int)
            hi = np.ceil(track.joints_2d[i].max(0)).astype(int)
            m[max(0, lo[1] - 2):hi[1] + 3, max(0, lo[0] - 4):hi[0] + 5] = True
            obs = Observation(index=i, mask=Mask(i, m), boundary=extract_boundary(m, n_points=40))
        else:
            obs = Observation(index=i, mask=Mask(i, m))
        samples.append(refiner.observe(obs))
    whole = refiner.refine(track, samples, lib, fps=track.fps)
    state = refiner.start(lib, fps=track.fps)
    half = len(track) // 2
    rows = [state.push(track_row(track, i), samples[i]) for i in range(half)]
    state = pickle.loads(pickle.dumps(state))
    assert state.library is None
    state.attach(lib)
    rows += [state.push(track_row(track, i), samples[i]) for i in range(half, len(track))]
    np.testing.assert_array_equal(np.concatenate([r.joints_3d for r in rows]), whole.joints_3d)
    np.testing.assert_array_equal(np.concatenate([r.joints_2d for r in rows]), whole.joints_2d)
