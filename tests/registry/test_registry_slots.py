"""The stage-slot table: config schema, resolved config, Pipeline and docs derive from it."""

import dataclasses
from pathlib import Path

import pydantic
import pytest

from recogpose_core import STAGE_BASES, STAGE_SLOTS, ConfigError, StageParams, StageSlot
from recogpose_registry import build_pipeline, load_catalog, parse_config, resolve_config
from recogpose_registry._assemble import Pipeline
from recogpose_registry._config import PipelineConfig, slots_markdown

DOCS = Path(__file__).resolve().parents[2] / "docs" / "config.md"


def test_schema_pipeline_and_stage_tables_follow_the_slots():
    top = [s.name for s in STAGE_SLOTS if "." not in s.table]
    assert list(PipelineConfig.model_fields) == ["library"] + top + ["output"]
    assert [f.name for f in dataclasses.fields(Pipeline)] == [s.name for s in STAGE_SLOTS] + ["output", "config"]
    cfg = PipelineConfig()
    names = [name.split(".")[0] if not name.startswith("library.") else name for name, _, _ in cfg.stage_tables()]
    assert names == [s.table for s in STAGE_SLOTS for _ in (s.default if s.keyed else (0,))]
    for slot in STAGE_SLOTS:
        table = cfg.slot_table(slot)
        plugins = [t.plugin for t in table.values()] if slot.keyed else [table.plugin]
        assert tuple(plugins) == slot.default


def test_built_pipeline_has_one_instance_per_slot_of_its_kind():
    pipe = build_pipeline(resolve_config(parse_config({}), load_catalog()))
    for slot in STAGE_SLOTS:
        value = getattr(pipe, slot.name)
        for stage in (value.values() if slot.keyed else [value]):
            assert isinstance(stage, STAGE_BASES[slot.kind])
    assert pipe.library is pipe.config.library


def test_slot_declaration_is_checked():
    with pytest.raises(ValueError, match="unknown stage kind"):
        StageSlot("x", "x", "no_such_kind", ("a",))
    with pytest.raises(ValueError, match="one default plugin"):
        StageSlot("x", "x", "segmenter", ("a", "b"))


def test_docs_table_is_the_derived_one():
    assert slots_markdown(load_catalog()) in DOCS.read_text(encoding="utf-8"), \
        "docs/config.md's table of tables is stale: paste recogpose_registry._config.slots_markdown(load_catalog())"


def test_params_are_validated_once_and_kept_as_objects(monkeypatch):
    cfg = resolve_config(parse_config({"segmenter": {"plugin": "howe_graphcut", "delta_fg": 1.5}}), load_catalog())
    params = cfg.segmenter.validated
    assert isinstance(params, StageParams) and params.delta_fg == 1.5
    calls = []
    real = pydantic.BaseModel.__init__

    def counting(self, **data):
        if isinstance(self, StageParams):
            calls.append(type(self).__name__)
        real(self, **data)

    monkeypatch.setattr(pydantic.BaseModel, "__init__", counting)
    pipe = build_pipeline(cfg)
    assert pipe.segmenter.params is params
    assert calls == [], f"params validated again while building: {calls}"


def test_a_typo_reads_the_same_from_a_config_and_from_python():
    from recogpose_plugins.segmentation import HoweGraphCut

    with pytest.raises(ConfigError) as from_config:
        resolve_config(parse_config({"segmenter": {"plugin": "howe_graphcut", "delta_fgg": 1.0}}, source="c.toml"),
                       load_catalog())
    with pytest.raises(ConfigError) as from_python:
        HoweGraphCut(delta_fgg=1.0)
    hint = "unknown key 'delta_fgg'"
    tail_cfg = str(from_config.value).split(hint)[1]
    tail_py = str(from_python.value).split(hint)[1]
    assert "(did you mean 'delta_fg'?)" in tail_cfg and "(did you mean 'delta_fg'?)" in tail_py
    assert tail_cfg.split("allowed keys: ")[1] == "plugin, " + tail_py.split("allowed keys: ")[1]
