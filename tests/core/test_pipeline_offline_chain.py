"""Offline tracking chains (and refines) frame by frame through the chainer's exact stream (and the
refiner's): the raw and smoothed tracks and track.json are the bits of the chain run once over
all the pools at the end, then refined."""

from __future__ import annotations

import pytest

CHAIN_OPTIONS = {
    "paper": "",
    # the recogpose preset's chain: travel prior, leg-side repair, candidate blending
    "additions": """
[chainer]
travel_weight = 30.0
travel_window_s = 0.5
rate_normalize = true
swap_repair = true
blend_temperature = 1000.0
blend_radius_cm = 12.0
""",
    # the depth-order side vote, which votes on each row as the chain decides it (from edge
    # samples cut in the front half) against one vote over every sample at the end
    "side": """
[chainer]
swap_repair = true
side_cue = true
side_cue_threshold = 0.1
""",
    # and the limb refiner, which then refines row by row as the chain decides them
    "refined": """
[chainer]
swap_repair = true
blend_temperature = 1000.0
blend_radius_cm = 12.0

[refiner]
plugin = "silhouette_fit"
""",
}


@pytest.mark.parametrize("options", sorted(CHAIN_OPTIONS))
def test_offline_track_is_the_single_chain_over_all_pools(tmp_path, options):
    import numpy as np

    from recogpose_core.io import read_video
    from recogpose_core.library import PoseLibrary
    from recogpose_core.pipeline import track_frames, write_track
    from recogpose_registry import load_catalog
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import load_config_file, resolve_config

    from test_track_cli import GAP, make_walk_video, run_cli, write_tiny_config

    cfg_path = write_tiny_config(tmp_path / "tiny.toml")
    cfg_path.write_text(cfg_path.read_text() + CHAIN_OPTIONS[options])
    assert run_cli("library", "build", "--config", cfg_path, "--out", tmp_path / "lib", "--quiet").returncode == 0
    video = tmp_path / "walk.avi"
    make_walk_video(video, gap=GAP)  # two runs of person frames
    catalog = load_catalog()
    cfg = resolve_config(load_config_file(cfg_path), catalog)
    lib = PoseLibrary.open(tmp_path / "lib")

    runs = {}
    for how in ("stream", "once") + (("process",) if options == "side" else ()):
        pipe = build_pipeline(cfg, catalog)
        calls = {"chain": 0, "refine": 0}
        if how == "once":  # a chainer without a stream: chain() over every pool after the last frame, then refine()
            pipe.chainer.stream = lambda *a, **k: None

        def counted(stage, method, calls=calls):
            call = getattr(stage, method)

            def counting(*a, **k):
                calls[method] += 1
                return call(*a, **k)

            setattr(stage, method, counting)

        counted(pipe.chainer, "chain")
        counted(pipe.refiner, "refine")
        res = track_frames(read_video(video), pipe, lib, fps=15.0, front="process" if how == "process" else "off")
        write_track(tmp_path / f"{how}.json", res.track)
        runs[how] = (res, calls)
    if options == "side":  # the vote ran, in line and with a front process alike
        assert np.isfinite(runs["stream"][0].raw_track.diagnostics["side_vote"]).sum() > 5
        p, q = runs.pop("process")[0].raw_track, runs["stream"][0].raw_track
        for k in ("joints_3d", "joints_2d"):
            assert getattr(p, k).tobytes() == getattr(q, k).tobytes(), k
        for k in ("side_vote", "side_exchanged"):
            np.testing.assert_array_equal(p.diagnostics[k], q.diagnostics[k])
    (a, calls_stream), (b, calls_once) = runs["stream"], runs["once"]
    assert calls_stream == {"chain": 0, "refine": 0} and calls_once == {"chain": 1, "refine": 1}
    if options == "refined":  # the refiner moved the chained joints
        assert np.nanmax(a.raw_track.diagnostics["refine_px"]) > 0.1
    assert a.track.valid.sum() > 5 and (~a.track.valid).sum() >= len(GAP)
    # the refiner's fits can differ in their last bits between two runs in one process (the
    # alignment of its temporaries orders some of numpy's sums), so the refined case compares values
    exact = options != "refined"
    for t, u in ((a.raw_track, b.raw_track), (a.track, b.track)):
        for k in ("frame_index", "valid", "joints_3d", "joints_2d", "facing_deg"):
            if exact or getattr(t, k).dtype.kind != "f":
                assert getattr(t, k).tobytes() == getattr(u, k).tobytes(), k
            else:
                np.testing.assert_allclose(getattr(t, k), getattr(u, k), rtol=0, atol=1e-6, err_msg=k)
        assert list(t.diagnostics) == list(u.diagnostics)  # the same order: the same track.json
        for k in t.diagnostics:
            if exact:
                np.testing.assert_array_equal(t.diagnostics[k], u.diagnostics[k])
            else:
                np.testing.assert_allclose(t.diagnostics[k], u.diagnostics[k], rtol=0, atol=1e-6, err_msg=k)
    if exact:
        assert (tmp_path / "stream.json").read_bytes() == (tmp_path / "once.json").read_bytes()
    assert len(a.pools) == len(b.pools) == len(a.reports) and a.stream is None
