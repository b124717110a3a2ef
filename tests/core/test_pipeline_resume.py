"""A run resumed from a checkpoint starts after it: the frames before it are segmented again (for
the background model and the target's tracklets) but neither retrieved nor chained again, and
the track is the uninterrupted run's."""

from __future__ import annotations

import pickle

import pytest


@pytest.mark.parametrize("front", ["off", "process"])
def test_a_resumed_run_retrieves_only_the_frames_after_its_checkpoint(tmp_path, front):
    from recogpose_core.io import read_video
    from recogpose_core.library import PoseLibrary
    from recogpose_core.pipeline import Checkpoint, track_frames
    from recogpose_registry import load_catalog
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._config import load_config_file, resolve_config

    from test_track_cli import make_walk_video, run_cli, write_tiny_config

    cfg_path = write_tiny_config(tmp_path / "tiny.toml")
    assert run_cli("library", "build", "--config", cfg_path, "--out", tmp_path / "lib", "--quiet").returncode == 0
    video = tmp_path / "walk.avi"
    make_walk_video(video, n_empty=10, n_person=30)
    catalog = load_catalog()
    cfg = resolve_config(load_config_file(cfg_path), catalog)
    lib = PoseLibrary.open(tmp_path / "lib")

    saves = []  # (state, done since the save before), through pickle as on disk

    def save(state, done):
        saves.append(pickle.loads(pickle.dumps((state, done))))

    full = track_frames(read_video(video), build_pipeline(cfg, catalog), lib, fps=15.0, front=front,
                        checkpoint=Checkpoint(save=save, every=5))
    at = [s["consumed"] for s, _ in saves].index(25)  # 15 person frames done
    resumed_from = Checkpoint(save=lambda *a: None, every=5, state=saves[at][0], done=[d for _, d in saves[:at + 1]])
    again = track_frames(read_video(video), build_pipeline(cfg, catalog), lib, fps=15.0, front=front,
                         checkpoint=resumed_from)

    person = [r.index for r in full.reports if r.pool_size > 0]
    assert sum(full.retrieved) == len(person) > 20
    assert sum(again.retrieved) == len([i for i in person if i >= 25])  # not the 15 before the checkpoint
    for k in ("frame_index", "valid", "joints_3d", "joints_2d", "facing_deg"):
        assert getattr(again.track, k).tobytes() == getattr(full.track, k).tobytes(), k
    assert [r.status for r in again.reports] == [r.status for r in full.reports]
