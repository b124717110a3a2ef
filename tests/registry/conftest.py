"""Fixtures of the registry tests: fake installed plugins and a fake catalog.

Fake entry points are real modules written into ``tmp_path`` and real
``importlib.metadata.EntryPoint`` objects; only the function that lists the installed entry
points (``recogpose_registry._manager.discover_entry_points``) is replaced.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import itertools
import sys
import textwrap
from typing import Literal

import pydantic
import pytest

import recogpose_registry._manager as manager
from recogpose_core import (
    Chainer,
    Feature,
    FlowEstimator,
    LibraryRenderer,
    Retriever,
    Segmenter,
    Refiner,
    Smoother,
    StageParams,
)
from recogpose_core.hookspecs import ENTRY_POINT_GROUP, hookimpl
from recogpose_registry import DiscoveredEntryPoint, build_catalog, make_plugin_manager

_counter = itertools.count()


@pytest.fixture
def plugin_module(tmp_path, monkeypatch):
    """Write a plugin module into a directory on sys.path; return its (unique) module name."""
    root = tmp_path / "fake_plugin_modules"
    root.mkdir()
    monkeypatch.syspath_prepend(str(root))
    written = []

    def write(source: str) -> str:
        name = f"fake_recogpose_plugin_{next(_counter)}"
        (root / f"{name}.py").write_text(textwrap.dedent(source))
        written.append(name)
        importlib.invalidate_caches()
        return name

    yield write
    for name in written:
        sys.modules.pop(name, None)


@pytest.fixture
def fake_entry_points(monkeypatch):
    """Replace the installed entry points by ``[(distribution, ep_name, value), ...]``."""

    def install(items):
        eps = [
            DiscoveredEntryPoint(name, value, dist, md.EntryPoint(name, value, ENTRY_POINT_GROUP))
            for dist, name, value in items
        ]
        monkeypatch.setattr(manager, "discover_entry_points", lambda group=ENTRY_POINT_GROUP: list(eps))
        return eps

    return install


FEATURE_SOURCE = '''
import numpy as np
from recogpose_core import Feature, StageParams
from recogpose_core.hookspecs import hookimpl

class {cls}(Feature):
    """A fake feature for registry tests."""
    name = "{name}"
    def describe(self, observation):
        return np.zeros(3, np.float32)
    def distances(self, query, library):
        return np.zeros(len(library))

@hookimpl
def register_stage_classes():
    return [{cls}]
'''


def _feature_plugin_source(name: str, cls: str = "FakeFeature") -> str:
    return FEATURE_SOURCE.format(name=name, cls=cls)


@pytest.fixture
def feature_source():
    """``feature_source(name, cls="FakeFeature")``: source of a plugin module offering one Feature."""
    return _feature_plugin_source


# ------------------------------------------------------------------ a fake catalog of all kinds

def _unused(*args, **kwargs):
    raise AssertionError("config tests never run stages")


class FakeBody(StageParams):
    """A nested params model: a TOML sub-table ``[library.renderer.body]``."""

    height: float = pydantic.Field(40.0, gt=0, description="Torso length.")
    density: float = pydantic.Field(1.0, gt=0, description="Density.")


class FakeRenderer(LibraryRenderer):
    """Fake library renderer."""
    name = "pyrender"

    class Params(StageParams):
        size: int = pydantic.Field(64, gt=0, description="Image size.")
        body: FakeBody = pydantic.Field(default_factory=FakeBody, description="Body model.")

    render = _unused


class FakeSegmenter(Segmenter):
    """Fake paper segmenter."""
    name = "howe_graphcut"

    class Params(StageParams):
        delta_fg: float = pydantic.Field(1.2, gt=0, description="Delta_FG.")
        nu: float = pydantic.Field(3.0, ge=0, description="nu.")
        eq4_sigma: Literal["v", "s"] = pydantic.Field("v", description="eq 4 denominator.")

    segment = _unused


class FakeThreshold(Segmenter):
    """Fake threshold segmenter."""
    name = "threshold"

    class Params(StageParams):
        level: float = pydantic.Field(0.5, description="Threshold.")

    segment = _unused


class FakeFlow(FlowEstimator):
    """Fake flow."""
    name = "krause"
    estimate = _unused


def _fake_feature(fname):
    return type(f"Fake_{fname}", (Feature,), {
        "__doc__": f"Fake {fname}.", "name": fname, "describe": _unused, "distances": _unused,
    })


class FakeRetriever(Retriever):
    """Fake rank fusion."""
    name = "rank_fusion"

    class Params(StageParams):
        n_local: tuple[int, int, int] = pydantic.Field((20, 10, 10), description="N_L.")
        n_global: tuple[int, int, int] = pydantic.Field((10, 5, 5), description="N_G.")
        mirror: bool = pydantic.Field(True, description="Mirror.")

    retrieve = _unused


class FakeChainer(Chainer):
    """Fake chainer."""
    name = "momentum_viterbi"

    class Params(StageParams):
        lambda_1: float = pydantic.Field(0.01, ge=0, description="lambda_1.")
        lambda_2: float = pydantic.Field(100.0, ge=0, description="lambda_2.")
        facing_limit_deg: float | None = pydantic.Field(90.0, description="Facing rule.")
        note: str | None = pydantic.Field(None, description="A string that may be None (ambiguous with 'none').")

    chain = _unused


class FakeLowpass(Smoother):
    """Fake low-pass."""
    name = "lowpass"

    class Params(StageParams):
        cutoff_hz: float = pydantic.Field(4.0, gt=0, description="Cutoff.")

    smooth = _unused


class FakeNone(Smoother):
    """Fake identity."""
    name = "none"
    smooth = _unused


class FakeNoRefiner(Refiner):
    """Fake no refinement."""
    name = "none"
    start = _unused


FAKE_CLASSES = [
    FakeRenderer, FakeSegmenter, FakeThreshold, FakeFlow,
    *(_fake_feature(n) for n in ("turning_angle", "half_chamfer", "flow_moments")),
    FakeRetriever, FakeChainer, FakeNoRefiner, FakeLowpass, FakeNone,
]


class _FakePlugin:
    """A plugin object (not a module) implementing the hook."""

    @staticmethod
    @hookimpl
    def register_stage_classes():
        return list(FAKE_CLASSES)


@pytest.fixture
def fake_catalog():
    """Catalog of fake classes named like the paper's plugins (distribution ``fake-dist``)."""
    return build_catalog(make_plugin_manager(load_entry_points=False, plugins=[(_FakePlugin(), "fake-dist")]))
