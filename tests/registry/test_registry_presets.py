"""Presets: the paper's settings and the Table 2 variants; each assembles."""

import tomllib

import pytest

from recogpose_core import (
    Chainer,
    Feature,
    FlowEstimator,
    LibraryRenderer,
    Retriever,
    Segmenter,
    Smoother,
)
from recogpose_registry import (
    build_pipeline,
    config_to_dict,
    dumps_config,
    list_presets,
    load_catalog,
    load_preset,
    parse_config,
)

TABLE2 = {  # Howe 2008, Table 2: what each variant changes relative to howe2008
    "a": {"chainer": {"lambda_1": 0.001}},
    "b": {"chainer": {"lambda_1": 0.1}},
    "c": {"chainer": {"lambda_2": 10.0}},
    "d": {"chainer": {"lambda_2": 1000.0}},
    "e": {"retriever": {"n_local": [15, 6, 6], "n_global": [6, 3, 3]}},
    "f": {"retriever": {"n_local": [32, 16, 16], "n_global": [16, 8, 8]}},
    "g": {"retriever": {"n_local": [0, 0, 0], "n_global": [35, 15, 15]}},
    "h": {"retriever": {"n_local": [45, 0, 0], "n_global": [20, 0, 0]}},
    "i": {"library": {"d_l": 6.0, "n_views": 24}},
    "j": {"library": {"d_l": 2.0, "n_views": 48}},
    "k": {"segmenter": {"delta_fg": 2.4}},
    "l": {"segmenter": {"nu": 6.0}},
    "m": {"smoother": {"plugin": "none"}},
}


def flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat(v, key + "."))
        else:
            out[key] = v
    return out


def test_the_presets_exist():
    names = list_presets()
    assert {"howe2008", "howe2008-local"} <= set(names)
    assert {f"table2-{v}" for v in TABLE2} <= set(names)


def test_howe2008_has_the_paper_settings():
    cfg = config_to_dict(load_preset("howe2008"))[0]
    assert cfg["library"]["d_l"] == 4.0 and cfg["library"]["n_views"] == 36 and cfg["library"]["d_n"] == 12.0
    assert cfg["segmenter"]["plugin"] == "howe_graphcut"
    assert (cfg["segmenter"]["delta_fg"], cfg["segmenter"]["nu"]) == (1.2, 3.0)
    assert (cfg["segmenter"]["w_h"], cfg["segmenter"]["w_s"], cfg["segmenter"]["w_v"]) == (0.4, 0.2, 0.4)
    assert cfg["retriever"] == {
        "plugin": "rank_fusion", "n_local": [20, 10, 10], "n_global": [10, 5, 5], "local_radius": 6.0,
        "prune_ratio": 0.5, "min_pool": 10, "mirror": True,
    }
    assert cfg["chainer"] == {
        "plugin": "momentum_viterbi", "lambda_1": 0.01, "lambda_2": 100.0, "facing_limit_deg": 90.0, "n_grid": 200,
    }
    assert sorted(cfg["features"]) == ["flow_moments", "half_chamfer", "turning_angle"]
    assert cfg["smoother"] == {"plugin": "lowpass"} and cfg["flow"] == {"plugin": "krause"}


def test_howe2008_local_uses_the_local_retriever_with_d_n_12():
    base = flat(config_to_dict(load_preset("howe2008"))[0])
    local = flat(config_to_dict(load_preset("howe2008-local"))[0])
    diff = {k: v for k, v in local.items() if base.get(k) != v}
    assert diff == {"retriever.plugin": "local", "retriever.d_n": 12.0}
    assert local["library.d_n"] == 12.0


@pytest.mark.parametrize("variant", sorted(TABLE2))
def test_table2_variant_changes_exactly_its_parameters(variant):
    base = flat(config_to_dict(load_preset("howe2008"))[0])
    cfg = flat(config_to_dict(load_preset(f"table2-{variant}"))[0])
    expected = flat(TABLE2[variant])
    changed = {k: v for k, v in cfg.items() if base.get(k) != v}
    removed = set(base) - set(cfg)
    assert changed == expected and not removed


@pytest.mark.parametrize("name", list_presets())
def test_preset_text_round_trips_through_toml(name):
    cfg = load_preset(name)
    again = parse_config(tomllib.loads(dumps_config(cfg)), source="again")
    assert again.model_dump() == cfg.model_dump()


@pytest.fixture(scope="module")
def real_catalog():
    return load_catalog()


@pytest.mark.parametrize("name", list_presets())
def test_preset_assembles_with_the_installed_plugins(name, real_catalog):
    pipe = build_pipeline(load_preset(name), real_catalog)
    assert pipe.config.resolved and pipe.config.source == f"preset {name}"
    assert isinstance(pipe.segmenter, Segmenter) and isinstance(pipe.flow, FlowEstimator)
    assert isinstance(pipe.retriever, Retriever) and isinstance(pipe.chainer, Chainer)
    assert isinstance(pipe.smoother, Smoother) and isinstance(pipe.renderer, LibraryRenderer)
    assert set(pipe.features) == {"turning_angle", "half_chamfer", "flow_moments"}
    assert all(isinstance(f, Feature) for f in pipe.features.values())
    raw = load_preset(name)
    assert pipe.segmenter.name == raw.segmenter.plugin and pipe.retriever.name == raw.retriever.plugin
    for key, value in raw.retriever.params.items():  # the preset's values reach the built stage
        got = getattr(pipe.retriever.params, key)
        assert (list(got) if isinstance(got, tuple) else got) == value
    assert pipe.library.n_views == raw.library.n_views and pipe.library.d_l == raw.library.d_l


def test_recogpose_presets_are_the_paper_plus_the_additions():
    """`recogpose` (the default) and `recogpose-local` differ from howe2008 / howe2008-local only
    in the chainer's forward-travel prior, frame-rate normalization, leg-side repair, candidate blending and library
    velocity term, the retriever's global stride (`recogpose` only), the
    segmenter's shadow test, model refits, target selection and working resolution, the library's skeleton and clips,
    and the output's constant bone lengths; the paper presets keep them off."""
    from recogpose_registry import load_catalog, resolve_config

    catalog = load_catalog()
    for ours, paper in (("recogpose", "howe2008"), ("recogpose-local", "howe2008-local")):
        # resolved: recogpose-local extends recogpose and takes the local retriever's defaults
        a, b = (config_to_dict(resolve_config(load_preset(n), catalog))[0] for n in (ours, paper))
        assert a["chainer"].pop("travel_weight") > 0 and b["chainer"].pop("travel_weight") == 0
        assert a["segmenter"].pop("shadow_value_ratio") != "none"
        assert b["segmenter"].pop("shadow_value_ratio") == "none"
        assert a["segmenter"].pop("refine_rounds") > 0 and b["segmenter"].pop("refine_rounds", 0) == 0
        assert a["segmenter"].pop("refine_scale") == 0.5 and b["segmenter"].pop("refine_scale", 1.0) == 1.0
        assert a["segmenter"].pop("refine_max_frames") == 150 and b["segmenter"].pop("refine_max_frames", "none") == "none"
        assert isinstance(a["segmenter"].pop("target"), dict) and b["segmenter"].pop("target") == "none"
        assert a["segmenter"].pop("shadow_max_saturation_drop") > 0
        assert b["segmenter"].pop("shadow_max_saturation_drop") == "none"
        # the working resolution for big frames
        assert a["segmenter"].pop("max_pixels") == 360_000 and b["segmenter"].pop("max_pixels") == "none"
        a["chainer"].pop("travel_window_s", None)
        b["chainer"].pop("travel_window_s", None)
        for key in ("rate_normalize", "swap_repair"):  # the chainer's frame-rate and leg-side additions
            assert a["chainer"].pop(key) is True and b["chainer"].pop(key) is False
        a["chainer"].pop("swap_penalty", None)
        b["chainer"].pop("swap_penalty", None)
        # candidate blending after the chain (off in the paper's presets)
        assert a["chainer"].pop("blend_temperature") > 0 and b["chainer"].pop("blend_temperature") == 0
        assert a["chainer"].pop("blend_radius_cm") == 20.0
        b["chainer"].pop("blend_radius_cm", None)
        # the chain's speed settings (the blend's pair terms from the chain's matrices, the kept heap)
        assert a["chainer"].pop("blend_chain_pairs") is True and b["chainer"].pop("blend_chain_pairs") is False
        assert a["chainer"].pop("heap_keep_mb") > 0 and b["chainer"].pop("heap_keep_mb") == 0
        # the Viterbi's predecessor pruning (an approximation; exact in the paper's presets)
        assert a["chainer"].pop("prune_predecessors") == 32 and b["chainer"].pop("prune_predecessors") == 0
        # the chain coasts across short gaps of partial / hidden frames (docs/chaining.md)
        assert a["chainer"].pop("coast_gap_s") == 0.25 and b["chainer"].pop("coast_gap_s") == 0
        # the smoother's cut-off: 4 Hz in ours, the plugin's 6 Hz in the paper's presets
        assert a["smoother"].pop("cutoff_hz") == 4.0 and b["smoother"].pop("cutoff_hz", 6.0) == 6.0
        # the library-velocity term (off in the paper's presets) and Q_mom's rate factor r^3 (no effect there:
        # rate_normalize and swap_repair are off)
        assert a["chainer"].pop("velocity_weight") > 0 and b["chainer"].pop("velocity_weight") == 0
        assert a["chainer"].pop("velocity_rate_gate") is True and b["chainer"].pop("velocity_rate_gate") is False
        assert a["chainer"].pop("rate_momentum_power") == 2.6 and b["chainer"].pop("rate_momentum_power") == 4.0
        # the chain's balance re-weighed for unseen subjects: Q_mom's weight, the facing rule
        assert a["chainer"].pop("lambda_1") == 0.007 and b["chainer"].pop("lambda_1") == 0.01
        assert a["chainer"].pop("facing_limit_deg") == 45.0 and b["chainer"].pop("facing_limit_deg") == 90.0
        # the default library: the ASF/AMC trials on their mean skeleton, a view that fits it
        assert a["library"].pop("skeleton") == "cmu_asf" and b["library"].pop("skeleton") == "cmu_bvh"
        assert a["library"].pop("clips") != b["library"].pop("clips")
        for key in ("pelvis_row", "scale"):
            assert a["library"]["renderer"].pop(key) != b["library"]["renderer"].pop(key)
        # the output on one skeleton
        assert (a["output"].pop("bone_lengths"), b["output"].pop("bone_lengths")) == ("constant", "as_chained")
        # the limb refinement after the chain
        assert (a.pop("refiner")["plugin"], b.pop("refiner")["plugin"]) == ("silhouette_fit", "none")
        # the global part of retrieval over a different quarter of the library's poses per frame (rank_fusion only:
        # recogpose-local's retriever is the local one)
        if ours == "recogpose":
            assert (a["retriever"].pop("global_stride"), b["retriever"].pop("global_stride")) == (4, 1)
            # the chamfer registration's fit: one round less, on every 4th observed sample
            assert (a["retriever"].pop("iterations"), b["retriever"].pop("iterations")) == (2, 3)
            assert (a["retriever"].pop("fit_samples"), b["retriever"].pop("fit_samples")) == (32, 64)
        # the depth-order side vote is shipped off in both (opt-in; its threshold and gate written out in ours)
        assert a["chainer"].pop("side_cue") is False and b["chainer"].pop("side_cue") is False
        for key in ("side_cue_threshold", "side_cue_agreement"):
            a["chainer"].pop(key)
            b["chainer"].pop(key)
        assert a == b
