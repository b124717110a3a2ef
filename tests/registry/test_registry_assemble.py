"""build_pipeline and the helpers command modules share."""

import argparse
import dataclasses
import tomllib

import pytest

from recogpose_core import ConfigError, InputError, MotionSource, PluginError
from recogpose_registry import (
    Pipeline,
    add_config_arguments,
    build_pipeline,
    config_from_args,
    load_catalog,
    motion_source_for,
    parse_config,
    resolved_config_path,
    write_resolved_config,
)


def test_build_pipeline_instantiates_every_stage_with_its_params(fake_catalog):
    cfg = parse_config({
        "segmenter": {"plugin": "threshold", "level": 0.3},
        "features": {"ta": {"plugin": "turning_angle"}, "fm": {"plugin": "flow_moments"}},
        "library": {"n_views": 12, "d_l": 3.0, "clips": ["bundled:walk_01"], "renderer": {"plugin": "pyrender", "size": 32}},
    }, source="c.toml")
    pipe = build_pipeline(cfg, fake_catalog)
    assert isinstance(pipe, Pipeline)
    assert pipe.segmenter.name == "threshold" and pipe.segmenter.params.level == 0.3
    assert list(pipe.features) == ["ta", "fm"] and pipe.features["fm"].name == "flow_moments"
    assert pipe.renderer.params.size == 32
    assert (pipe.library.n_views, pipe.library.d_l, pipe.library.clips) == (12, 3.0, ("bundled:walk_01",))
    assert pipe.config.resolved and pipe.config.segmenter.params == {"level": 0.3}
    with pytest.raises(dataclasses.FrozenInstanceError):
        pipe.segmenter = None
    with pytest.raises(TypeError):
        pipe.features["x"] = None


def test_build_pipeline_reports_config_errors(fake_catalog):
    with pytest.raises(ConfigError, match=r"c.toml: \[flow\] plugin = 'dis'"):
        build_pipeline(parse_config({"flow": {"plugin": "dis"}}, source="c.toml"), fake_catalog)


def test_config_arguments_choose_preset_or_file(tmp_path, fake_catalog):
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    path = tmp_path / "c.toml"
    path.write_text('[segmenter]\nplugin = "threshold"\n')
    # the file starts from the default preset, whose params only the real plugins know
    cfg = config_from_args(parser.parse_args(["--config", str(path)]), catalog=load_catalog())
    assert cfg.resolved and cfg.segmenter.plugin == "threshold" and cfg.source == str(path)
    with pytest.raises(SystemExit):
        parser.parse_args(["--config", str(path), "--preset", "howe2008"])
    with pytest.raises(ConfigError, match="no preset named 'nope'"):
        config_from_args(parser.parse_args(["--preset", "nope"]), catalog=fake_catalog)


def test_default_preset_is_recogpose(monkeypatch, fake_catalog):
    import recogpose_registry._assemble as assemble

    seen = []
    monkeypatch.setattr(assemble, "load_preset", lambda name: seen.append(name) or parse_config({}))
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    config_from_args(parser.parse_args([]), catalog=fake_catalog)
    config_from_args(parser.parse_args(["--preset", "table2-k"]), catalog=fake_catalog)
    assert seen == ["recogpose", "table2-k"]


def test_resolved_config_is_written_next_to_the_output(tmp_path, fake_catalog):
    pipe = build_pipeline(parse_config({"segmenter": {"plugin": "threshold"}}, source="c.toml"), fake_catalog)
    track = tmp_path / "track.json"
    assert resolved_config_path(track) == tmp_path / "track.config.toml"
    written = write_resolved_config(pipe.config, track)
    assert written == tmp_path / "track.config.toml"
    text = written.read_text()
    assert text.startswith("# Resolved recogpose ") and "for track.json (from c.toml)" in text
    assert tomllib.loads(text)["segmenter"] == {"plugin": "threshold", "level": 0.5}
    outdir = tmp_path / "lib"
    outdir.mkdir()
    assert write_resolved_config(pipe.config, outdir) == outdir / "config.toml"


def test_motion_source_is_chosen_by_extension():
    catalog = load_catalog()
    assert "bvh" in catalog.names("motion_source"), "the built-in bvh motion source is not registered"
    reader = motion_source_for("walk.BVH", catalog)
    assert isinstance(reader, MotionSource) and reader.name == "bvh"
    with pytest.raises(InputError, match=r"no motion-capture reader for '.c3d'; supported: .*\.bvh"):
        motion_source_for("walk.c3d", catalog)
    with pytest.raises(PluginError, match="motion_source registry has no plugin 'c3d'"):
        motion_source_for("walk.c3d", catalog, plugin="c3d")
