"""Pipeline config: schema (step 1), plugin params (step 2), extends, writing."""

import tomllib

import pytest

from recogpose_core import ConfigError
from recogpose_registry import (
    PipelineConfig,
    dumps_config,
    load_config_file,
    load_preset,
    parse_config,
    resolve_config,
    write_config,
)


def write(tmp_path, text, name="config.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def one_line_error(func, *args):
    with pytest.raises(ConfigError) as info:
        func(*args)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


# ------------------------------------------------------------------ step 1: the schema

def test_empty_config_takes_the_paper_plugins():
    cfg = parse_config({})
    assert cfg.segmenter.plugin == "howe_graphcut" and cfg.flow.plugin == "krause"
    assert list(cfg.features) == ["turning_angle", "half_chamfer", "flow_moments"]
    assert (cfg.retriever.plugin, cfg.chainer.plugin, cfg.smoother.plugin) == ("rank_fusion", "momentum_viterbi", "lowpass")
    assert cfg.library.renderer.plugin == "pyrender"
    assert (cfg.library.d_l, cfg.library.d_n, cfg.library.n_views, cfg.library.fps) == (4.0, 12.0, 36, 60.0)


def test_stage_tables_keep_their_params_for_step_two(tmp_path):
    cfg = load_config_file(write(tmp_path, '[segmenter]\nplugin = "howe_graphcut"\ndelta_fg = 0.7\n'), base=None)
    assert cfg.segmenter.params == {"delta_fg": 0.7}
    assert cfg.source.endswith("config.toml") and not cfg.resolved


def test_a_file_without_extends_starts_from_the_default_preset(tmp_path):
    """An empty file is DEFAULT_PRESET; a table without `plugin` keeps the preset's plugin and
    the keys it does not set; [features] given in such a file replace the preset's set."""
    from recogpose_registry import DEFAULT_PRESET, config_to_dict, load_preset

    assert config_to_dict(load_config_file(write(tmp_path, "")))[0] == config_to_dict(load_preset(DEFAULT_PRESET))[0]
    cfg = load_config_file(write(tmp_path, "[segmenter]\ndelta_fg = 1.0\n[features.turning_angle]\nplugin = 'turning_angle'\n"))
    preset = load_preset(DEFAULT_PRESET).segmenter
    assert cfg.segmenter.plugin == preset.plugin and cfg.segmenter.params == {**preset.params, "delta_fg": 1.0}
    assert list(cfg.features) == ["turning_angle"]


def test_unknown_table_is_named_with_the_allowed_tables(tmp_path):
    msg = one_line_error(load_config_file, write(tmp_path, '[segmentr]\nplugin = "mog2"\n'))
    assert msg.endswith(
        "config.toml: unknown table [segmentr] (did you mean 'segmenter'?); allowed tables: "
        "library, segmenter, flow, features, retriever, chainer, refiner, smoother, output"
    )


def test_library_typo_names_table_key_and_allowed_keys(tmp_path):
    msg = one_line_error(load_config_file, write(tmp_path, "[library]\nd_ll = 4.0\n"))
    assert "config.toml: [library] unknown key 'd_ll' (did you mean 'd_l'?); allowed keys: clips, d_l, d_n," in msg


@pytest.mark.parametrize("text, expected", [
    ('[library]\nn_views = "36"\n', "[library] n_views: Input should be a valid integer (got '36')"),
    ("[library]\nn_views = 3.5\n", "[library] n_views: Input should be a valid integer"),
    ("[library]\nd_l = -1.0\n", "[library] d_l: Input should be greater than 0 (got -1.0)"),
    ("[library]\nclips = []\n", "[library] clips: "),
    ("[library]\nclips = [1]\n", "[library] clips[0]: Input should be a valid string (got 1)"),
    ('segmenter = "mog2"\n', "[segmenter] must be a table, got 'mog2'"),
    ("[features.hu]\nmetric = 'l1'\n", "[features.hu] missing key 'plugin'"),
    ("[library.renderer]\nplugin = 3\n", "[library.renderer] plugin: Input should be a valid string (got 3)"),
    ("[features]\n", "[features] "),
    ("scale = 2\n", "unknown key 'scale'"),
])
def test_schema_errors_are_one_line_naming_table_and_key(tmp_path, text, expected):
    msg = one_line_error(load_config_file, write(tmp_path, text))
    assert expected in msg, msg
    assert msg.startswith(str(tmp_path / "config.toml") + ": ")


def test_invalid_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in one_line_error(load_config_file, write(tmp_path, "[library\nd_l = 1\n"))
    assert "config file not found" in one_line_error(load_config_file, tmp_path / "nope.toml")
    assert "is a directory" in one_line_error(load_config_file, tmp_path)


def test_relative_clip_paths_are_relative_to_the_config_file(tmp_path):
    sub = tmp_path / "cfgs"
    sub.mkdir()
    cfg = load_config_file(write(sub, '[library]\nclips = ["bundled:walk_01", "../clips/a.bvh", "/abs/b.bvh"]\n'))
    assert cfg.library.clips == ("bundled:walk_01", str((tmp_path / "clips" / "a.bvh").resolve()), "/abs/b.bvh")


# ------------------------------------------------------------------ extends

def test_extends_a_preset_merges_tables(tmp_path):
    text = 'extends = "howe2008"\n[segmenter]\ndelta_fg = 0.7\n[features.hu]\nplugin = "hu_moments"\n'
    cfg = load_config_file(write(tmp_path, text))
    base = load_preset("howe2008")
    assert cfg.segmenter.plugin == "howe_graphcut"
    assert cfg.segmenter.params == {**base.segmenter.params, "delta_fg": 0.7}
    assert list(cfg.features) == ["turning_angle", "half_chamfer", "flow_moments", "hu"]
    assert cfg.chainer == base.chainer and cfg.library == base.library


def test_changing_the_plugin_replaces_the_table(tmp_path):
    cfg = load_config_file(write(tmp_path, 'extends = "howe2008"\n[segmenter]\nplugin = "mog2"\n'))
    assert cfg.segmenter.plugin == "mog2" and cfg.segmenter.params == {}


def test_extends_a_file_relative_to_the_config(tmp_path):
    write(tmp_path, '[segmenter]\nplugin = "threshold"\nlevel = 0.3\n[library]\nclips = ["x.bvh"]\n', "base.toml")
    sub = tmp_path / "sub"
    sub.mkdir()
    cfg = load_config_file(write(sub, 'extends = "../base.toml"\n[library]\nn_views = 12\n'))
    assert cfg.segmenter.plugin == "threshold" and cfg.segmenter.params == {"level": 0.3}
    assert cfg.library.n_views == 12
    assert cfg.library.clips == (str((tmp_path / "x.bvh").resolve()),)


def test_extends_errors(tmp_path):
    msg = one_line_error(load_config_file, write(tmp_path, 'extends = "howe2009"\n'))
    assert "extends = 'howe2009': no preset named 'howe2009' (did you mean 'howe2008'?); presets: " in msg
    assert "howe2008, " in msg and "howe2008-local" in msg
    write(tmp_path, 'extends = "b.toml"\n', "a.toml")
    write(tmp_path, 'extends = "a.toml"\n', "b.toml")
    assert "circular extends" in one_line_error(load_config_file, tmp_path / "a.toml")
    assert "config file not found" in one_line_error(load_config_file, write(tmp_path, 'extends = "gone.toml"\n'))
    with pytest.raises(ConfigError, match="must be resolved"):
        parse_config({"extends": "howe2008"})


# ------------------------------------------------------------------ step 2: plugin params

def test_resolve_fills_in_plugin_defaults(fake_catalog):
    cfg = resolve_config(parse_config({"segmenter": {"plugin": "howe_graphcut", "nu": 6.0}}), fake_catalog)
    assert cfg.resolved
    assert cfg.segmenter.params == {"delta_fg": 1.2, "nu": 6.0, "eq4_sigma": "v"}
    assert cfg.retriever.params == {"n_local": (20, 10, 10), "n_global": (10, 5, 5), "mirror": True}
    assert cfg.flow.params == {}
    assert cfg.library.renderer.params == {"size": 64, "body": {"height": 40.0, "density": 1.0}}


def test_errors_in_nested_param_tables_name_the_sub_table(tmp_path, fake_catalog):
    text = '[library.renderer]\nplugin = "pyrender"\n[library.renderer.body]\nheigth = 1.0\ndensity = -1.0\n'
    msg = one_line_error(resolve_config, load_config_file(write(tmp_path, text)), fake_catalog)
    assert "[library.renderer.body] unknown key 'heigth' for plugin 'pyrender' (did you mean 'height'?); " \
           "allowed keys: height, density" in msg
    assert "[library.renderer.body] density for plugin 'pyrender': Input should be greater than 0 (got -1.0)" in msg


def test_misspelled_param_names_table_key_and_allowed_keys(tmp_path, fake_catalog):
    cfg = load_config_file(write(tmp_path, '[segmenter]\nplugin = "howe_graphcut"\ndelta_fgg = 1.0\n'), base=None)
    msg = one_line_error(resolve_config, cfg, fake_catalog)
    assert msg == (
        f"{tmp_path / 'config.toml'}: [segmenter] unknown key 'delta_fgg' for plugin 'howe_graphcut' "
        "(did you mean 'delta_fg'?); allowed keys: plugin, delta_fg, nu, eq4_sigma"
    )


@pytest.mark.parametrize("table, expected", [
    ({"segmenter": {"plugin": "howe_graphcut", "delta_fg": "high"}},
     "[segmenter] delta_fg for plugin 'howe_graphcut': Input should be a valid number"),
    ({"segmenter": {"plugin": "howe_graphcut", "eq4_sigma": "x"}},
     "[segmenter] eq4_sigma for plugin 'howe_graphcut': Input should be 'v' or 's' (got 'x')"),
    ({"retriever": {"plugin": "rank_fusion", "n_local": [1, 2]}},
     "[retriever] n_local for plugin 'rank_fusion': "),
    ({"smoother": {"plugin": "none", "cutoff_hz": 3.0}},
     "[smoother] unknown key 'cutoff_hz' for plugin 'none'; allowed keys: plugin"),
    ({"segmenter": {"plugin": "howe_grapcut"}},
     "[segmenter] plugin = 'howe_grapcut': segmenter registry has no plugin 'howe_grapcut' "
     "(did you mean 'howe_graphcut'?); available: howe_graphcut, threshold"),
    ({"features": {"hu": {"plugin": "hu_moments"}}},
     "[features.hu] plugin = 'hu_moments': feature registry has no plugin 'hu_moments'"),
    ({"library": {"renderer": {"plugin": "raster"}}},
     "[library.renderer] plugin = 'raster': library_renderer registry has no plugin 'raster'; available: pyrender"),
])
def test_step_two_errors(fake_catalog, table, expected):
    msg = one_line_error(resolve_config, parse_config(table, source="c.toml"), fake_catalog)
    assert msg.startswith("c.toml: ") and expected in msg, msg


def test_all_tables_are_checked_in_one_message(fake_catalog):
    cfg = parse_config({"segmenter": {"plugin": "howe_graphcut", "nuu": 1.0}, "smoother": {"plugin": "lowpas"}})
    msg = one_line_error(resolve_config, cfg, fake_catalog)
    assert "unknown key 'nuu'" in msg and "plugin = 'lowpas'" in msg


def test_unknown_bundled_clip_is_a_config_error(fake_catalog):
    cfg = parse_config({"library": {"clips": ["bundled:walk_01", "bundled:fly_99"]}}, source="c.toml")
    msg = one_line_error(resolve_config, cfg, fake_catalog)
    assert msg.startswith("c.toml: [library] clips[1] = 'bundled:fly_99': no bundled clip")


# ------------------------------------------------------------------ writing

def test_written_config_round_trips(tmp_path, fake_catalog):
    data = {"segmenter": {"plugin": "threshold", "level": 0.25}, "library": {"n_views": 8}}
    cfg = resolve_config(parse_config(data), fake_catalog)
    path = write_config(cfg, tmp_path / "out" / "run.config.toml")
    assert path.is_file() and not list(path.parent.glob(".*.tmp"))
    again = load_config_file(path, base=None)  # the fake plugins know none of the default preset's params
    assert resolve_config(again, fake_catalog).model_dump() == cfg.model_dump()
    assert tomllib.loads(path.read_text())["segmenter"] == {"plugin": "threshold", "level": 0.25}


def test_written_resolved_config_reads_back_the_same_on_the_default_base(tmp_path):
    """A resolved config spells out every param, so reading it back on top of the default
    preset (it has no extends) changes nothing, for a preset far from the default too."""
    from recogpose_registry import load_catalog, load_preset

    catalog = load_catalog()
    for name in ("howe2008", "table2-m", "recogpose-local"):
        cfg = resolve_config(load_preset(name), catalog)
        again = resolve_config(load_config_file(write_config(cfg, tmp_path / f"{name}.toml")), catalog)
        assert again.model_dump() == cfg.model_dump(), name


def test_none_is_written_as_the_string_none_and_reads_back(tmp_path, fake_catalog):
    from recogpose_registry import build_pipeline

    cfg = resolve_config(parse_config({"chainer": {"plugin": "momentum_viterbi", "facing_limit_deg": "none"}}), fake_catalog)
    assert cfg.chainer.params["facing_limit_deg"] == "none"
    pipe = build_pipeline(cfg, fake_catalog)
    assert pipe.chainer.params.facing_limit_deg is None  # "none" disables the facing rule
    text = dumps_config(cfg)
    assert tomllib.loads(text)["chainer"]["facing_limit_deg"] == "none"
    # a str-or-None field keeps None unwritten (the string "none" would be a legal value there)
    assert "# params set to None (TOML has no null; not written): chainer.note" in text
    again = build_pipeline(load_config_file(write_config(cfg, tmp_path / "c.toml"), base=None), fake_catalog)
    assert again.chainer.params == pipe.chainer.params


def test_the_string_none_is_kept_where_it_is_a_legal_value(fake_catalog):
    cfg = resolve_config(parse_config({"chainer": {"plugin": "momentum_viterbi", "note": "none"}}), fake_catalog)
    from recogpose_registry import build_pipeline

    assert build_pipeline(cfg, fake_catalog).chainer.params.note == "none"
    msg = one_line_error(resolve_config, parse_config({"chainer": {"plugin": "momentum_viterbi", "lambda_1": "none"}}), fake_catalog)
    assert "[chainer] lambda_1 for plugin 'momentum_viterbi': Input should be a valid number" in msg


def test_write_is_atomic_on_failure(tmp_path, monkeypatch, fake_catalog):
    import recogpose_registry._config as config

    target = tmp_path / "c.toml"
    target.write_text("old = 1\n")
    monkeypatch.setattr(config.os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        write_config(parse_config({}), target)
    assert target.read_text() == "old = 1\n" and list(tmp_path.iterdir()) == [target]


def test_config_model_is_frozen():
    cfg = parse_config({})
    with pytest.raises(Exception):
        cfg.segmenter = cfg.flow
    assert isinstance(cfg, PipelineConfig)
