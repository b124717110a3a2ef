"""The accuracy benchmarks' helpers: second-set clips of an older actor revision are rendered
again (benchmarks/bench_additions.py), and bench_accuracy's variants are valid stage params."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_accuracy as bacc  # noqa: E402
import bench_additions as ba  # noqa: E402


def _fake_gt(revision, video):
    return lambda directory: SimpleNamespace(meta={"actor_revision": revision}, video_path=video)


def test_clip_is_current_reads_the_actor_revision(tmp_path, monkeypatch):
    video = tmp_path / "video.mp4"
    video.write_bytes(b"x")
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION, video))
    assert ba.clip_is_current(tmp_path)
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION - 1, video))
    assert not ba.clip_is_current(tmp_path)
    monkeypatch.setattr(ba, "load_ground_truth", _fake_gt(ba.ACTOR_REVISION, tmp_path / "missing.mp4"))
    assert not ba.clip_is_current(tmp_path)


def test_clip_is_current_is_false_without_a_clip(tmp_path):
    assert not ba.clip_is_current(tmp_path / "nothing_here")


def test_synth_valid_clip_renders_older_clips_again(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(ba.subprocess, "run", lambda cmd, **kw: calls.append(cmd))
    d = tmp_path / "walk_01_s7000"
    d.mkdir()
    monkeypatch.setattr(ba, "clip_is_current", lambda directory: False)
    ba.synth_valid_clip(d, "walk_01", 7000, quiet=True)
    assert len(calls) == 1 and "--overwrite" in calls[0]
    assert calls[0][calls[0].index("--seed") + 1] == "7000" and calls[0][calls[0].index("--duration") + 1] == "2"
    ba.synth_valid_clip(tmp_path / "run_01_s7005", "run_01", 7005, quiet=True)
    assert "--overwrite" not in calls[1] and calls[1][calls[1].index("--duration") + 1] == "0"
    monkeypatch.setattr(ba, "clip_is_current", lambda directory: True)
    ba.synth_valid_clip(d, "walk_01", 7000, quiet=True)
    assert len(calls) == 2


@pytest.mark.parametrize("variant", list(bacc.VARIANTS))
def test_accuracy_variants_are_valid_params_of_the_preset(variant):
    from recogpose_registry import load_catalog, resolve_config
    from recogpose_registry._config import load_preset

    catalog = load_catalog()
    cfg = resolve_config(load_preset("recogpose"), catalog)
    for table, over in bacc.VARIANTS[variant].items():
        stage = getattr(cfg, table)
        cls = catalog.get(table, stage.plugin)
        params = cls.Params(**{**stage.params, **over})
        assert {k: getattr(params, k) for k in over} == over
    assert set(bacc.PAIR) <= set(bacc.VARIANTS)
