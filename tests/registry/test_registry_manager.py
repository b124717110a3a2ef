"""Plugin manager, entry-point discovery and the catalog."""

import subprocess
import sys

import pytest

import recogpose_core
from recogpose_core import Feature, PluginError, STAGE_KINDS
from recogpose_core.hookspecs import ENTRY_POINT_GROUP, RecogposeSpec, hookimpl
from recogpose_registry import (
    Catalog,
    build_catalog,
    discover_entry_points,
    load_catalog,
    make_plugin_manager,
)


def test_factory_adds_the_hookspec_and_loads_nothing_when_asked():
    pm = make_plugin_manager(load_entry_points=False)
    assert pm.project_name == "recogpose"
    assert pm.get_plugins() == set()
    # the one hook of the spec exists and is a historic-free, first-result-free list hook
    caller = pm.hook.register_stage_classes
    assert caller.spec is not None and caller.spec.namespace is RecogposeSpec
    assert caller() == []
    assert len(build_catalog(pm)) == 0


def test_importing_the_registry_loads_no_plugin():
    """Layering: the registry (and every command module the CLI imports) finds plugins only
    through entry points, so nothing of recogpose_plugins is imported before a catalog is built."""
    code = (
        "import sys, recogpose_registry, recogpose_registry.cli;"
        "recogpose_registry.cli.build_parser();"
        "print(sorted(m for m in sys.modules if m.startswith('recogpose_plugins')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_real_entry_points_are_the_builtin_subpackages():
    found = {(d.name, d.value, d.distribution) for d in discover_entry_points()}
    for sub in ("motion", "render", "segmentation", "flow", "features", "retrieval", "chaining", "smoothing"):
        assert (sub, f"recogpose_plugins.{sub}", "recogpose") in found


def test_real_catalog_attributes_builtin_classes_to_recogpose():
    catalog = load_catalog()
    for entry in catalog:
        if entry.cls.__module__.startswith("recogpose_plugins."):
            assert entry.distribution == "recogpose"
            assert entry.plugin.startswith("recogpose:")
        assert catalog.get(entry.kind, entry.name) is entry.cls
        assert issubclass(entry.cls, recogpose_core.STAGE_BASES[entry.kind])


def test_faked_entry_point_is_discovered_with_its_distribution(feature_source, plugin_module, fake_entry_points):
    mod = plugin_module(feature_source("fake_hu"))
    fake_entry_points([("fake-features", "hu", mod)])
    catalog = load_catalog()
    entry = catalog.entry("feature", "fake_hu")
    assert entry.distribution == "fake-features"
    assert entry.plugin == "fake-features:hu"
    assert issubclass(entry.cls, Feature)
    assert entry.summary == "A fake feature for registry tests."
    assert catalog.names("feature") == ("fake_hu",)


def test_direct_plugins_are_registered_besides_entry_points(feature_source, plugin_module, fake_entry_points):
    fake_entry_points([("dist-a", "a", plugin_module(feature_source("from_ep")))])

    class Direct:
        @staticmethod
        @hookimpl
        def register_stage_classes():
            ns = {}
            exec(feature_source("direct_feature", "DirectFeature").split("@hookimpl")[0], ns)
            return [ns["DirectFeature"]]

    catalog = load_catalog(plugins=[Direct()])
    assert catalog.names("feature") == ("direct_feature", "from_ep")
    assert catalog.entry("feature", "direct_feature").distribution == "<direct>"


def test_unknown_name_lists_registry_key_and_available(fake_catalog):
    with pytest.raises(PluginError) as info:
        fake_catalog.get("segmenter", "howe_grapcut")
    msg = str(info.value)
    assert "segmenter registry" in msg and "'howe_grapcut'" in msg
    assert "available: howe_graphcut, threshold" in msg
    assert "did you mean 'howe_graphcut'" in msg


def test_unknown_name_in_an_empty_kind_says_so():
    with pytest.raises(PluginError, match="no installed package offers a chainer plugin"):
        Catalog({}).get("chainer", "momentum_viterbi")


def test_unknown_kind_lists_the_kinds(fake_catalog):
    with pytest.raises(PluginError) as info:
        fake_catalog.get("features", "turning_angle")
    msg = str(info.value)
    assert "unknown stage kind 'features'" in msg and "did you mean 'feature'" in msg
    assert ", ".join(STAGE_KINDS) in msg


def test_duplicate_kind_and_name_names_both_distributions(feature_source, plugin_module, fake_entry_points):
    a = plugin_module(feature_source("shape", "ShapeA"))
    b = plugin_module(feature_source("shape", "ShapeB"))
    fake_entry_points([("pkg-one", "one", a), ("pkg-two", "two", b)])
    with pytest.raises(PluginError) as info:
        load_catalog()
    msg = str(info.value)
    assert "duplicate feature plugin 'shape'" in msg
    assert "'pkg-one'" in msg and "'pkg-two'" in msg


def test_same_class_from_two_hooks_is_not_a_conflict(feature_source, plugin_module, fake_entry_points):
    a = plugin_module(feature_source("shared"))
    b = plugin_module(f"from {a} import FakeFeature\nfrom recogpose_core.hookspecs import hookimpl\n"
                      "@hookimpl\ndef register_stage_classes():\n    return [FakeFeature]\n")
    fake_entry_points([("pkg-one", "one", a), ("pkg-one", "again", b)])
    assert load_catalog().names("feature") == ("shared",)


def test_same_module_in_two_entry_points_is_an_error(feature_source, plugin_module, fake_entry_points):
    a = plugin_module(feature_source("twice"))
    fake_entry_points([("pkg-one", "one", a), ("pkg-two", "two", a)])
    with pytest.raises(PluginError, match="same object as the already registered plugin 'pkg-one:one'"):
        make_plugin_manager()


def test_entry_point_that_fails_to_import_names_distribution_and_exception(plugin_module, fake_entry_points):
    bad = plugin_module("import numpy\nraise RuntimeError('broken on purpose')\n")
    fake_entry_points([("broken-dist", "bad", bad)])
    with pytest.raises(PluginError) as info:
        make_plugin_manager()
    msg = str(info.value)
    assert "'broken-dist'" in msg and "RuntimeError: broken on purpose" in msg and "failed to import" in msg


def test_entry_point_to_a_missing_module(fake_entry_points):
    fake_entry_points([("ghost-dist", "ghost", "no_such_module_recogpose_xyz")])
    with pytest.raises(PluginError, match=r"'ghost-dist' failed to import: ModuleNotFoundError"):
        make_plugin_manager()


def test_unknown_hook_name_is_refused(plugin_module, fake_entry_points):
    mod = plugin_module(
        "from recogpose_core.hookspecs import hookimpl\n"
        "@hookimpl\ndef register_stage_clases():\n    return []\n"
    )
    fake_entry_points([("typo-dist", "typo", mod)])
    with pytest.raises(PluginError, match=r"typo-dist.*unknown hook.*register_stage_clases"):
        make_plugin_manager()


def test_module_without_hooks_contributes_nothing(plugin_module, fake_entry_points):
    fake_entry_points([("empty-dist", "empty", plugin_module("X = 1\n"))])
    assert len(load_catalog()) == 0


HOOK_RESULTS = {
    "not a list": ("'oops'", "must return a list of stage classes"),
    "not a class": ("[42]", "returned 42, which is not a class"),
    "no kind": ("[type('K', (), {'name': 'k'})]", "has kind None, which is not a stage kind; kinds:"),
    "wrong base": ("[WrongBase]", "declares kind 'feature' but does not subclass recogpose_core.Feature"),
    "abstract": ("[Abstract]", "is abstract; implement distances"),
    "no name": ("[NoName]", "needs a non-empty string class attribute 'name'"),
    "bad params": ("[BadParams]", "must be a subclass of recogpose_core.StageParams"),
    "raises": ("1/0", "raised ZeroDivisionError"),
}

CLASSES = '''
import numpy as np, pydantic
from recogpose_core import Feature, Segmenter, StageParams
from recogpose_core.hookspecs import hookimpl

class WrongBase(Segmenter):
    """Says it is a feature."""
    kind = "feature"
    name = "wrong"
    def segment(self, frames):
        return iter(())

class Abstract(Feature):
    """Forgot distances."""
    name = "abstract"
    def describe(self, observation):
        return np.zeros(1, np.float32)

class NoName(Feature):
    """No name."""
    def describe(self, observation):
        return np.zeros(1, np.float32)
    def distances(self, q, lib):
        return np.zeros(len(lib))

class BadParams(NoName):
    """Params is a plain pydantic model."""
    name = "bad_params"
    class Params(pydantic.BaseModel):
        x: int = 1

@hookimpl
def register_stage_classes():
    return {result}
'''


@pytest.mark.parametrize("case", sorted(HOOK_RESULTS))
def test_bad_hook_results_are_clear_plugin_errors(case, plugin_module, fake_entry_points):
    result, expected = HOOK_RESULTS[case]
    fake_entry_points([("bad-dist", "bad", plugin_module(CLASSES.format(result=result)))])
    with pytest.raises(PluginError) as info:
        load_catalog()
    assert expected in str(info.value)
    assert "'bad-dist'" in str(info.value)


def test_hook_returning_none_is_skipped(plugin_module, fake_entry_points):
    mod = plugin_module("from recogpose_core.hookspecs import hookimpl\n@hookimpl\ndef register_stage_classes():\n    return None\n")
    fake_entry_points([("none-dist", "n", mod)])
    assert len(load_catalog()) == 0


def test_discovery_lists_group_members_once(monkeypatch):
    import importlib.metadata as md

    import recogpose_registry._manager as manager

    ep = md.EntryPoint("x", "mod_x", ENTRY_POINT_GROUP)
    monkeypatch.setattr(manager._md, "entry_points", lambda group: [ep, ep])
    found = manager.discover_entry_points()
    assert [(d.name, d.value, d.distribution) for d in found] == [("x", "mod_x", "<unknown distribution>")]


def test_catalog_iterates_in_kind_order(fake_catalog):
    kinds = [e.kind for e in fake_catalog]
    assert kinds == sorted(kinds, key=STAGE_KINDS.index)
    assert ("smoother", "none") in fake_catalog and ("smoother", "lowpas") not in fake_catalog
