"""The layers of docs/architecture.md, checked on the source: who may import what."""

import ast
from pathlib import Path

import pytest

import recogpose_core

REPO = Path(__file__).resolve().parents[1]
OUTSIDE_CORE = ("plugins", "registry", "benchmarks")
TOPICS = ("stages", "body", "silhouette", "library", "chain", "pipeline", "io", "evaluation", "parallel", "synth")


def _imports(path: Path):
    """``(line, module)`` of every import in a file, including those inside functions."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name


def _private(module: str) -> bool:
    return any(part.startswith("_") for part in module.split(".")[1:])


def _sources(*roots: str):
    for root in roots:
        yield from sorted((REPO / root).rglob("*.py"))


def test_no_private_core_import_outside_the_core():
    bad = [f"{p.relative_to(REPO)}:{line}: {mod}" for p in _sources(*OUTSIDE_CORE) for line, mod in _imports(p)
           if mod.startswith("recogpose_core.") and _private(mod)]
    assert not bad, "import the topic subpackage (recogpose_core.<topic>) instead:\n" + "\n".join(bad)


def test_the_core_imports_nothing_of_ours():
    bad = [f"{p.relative_to(REPO)}:{line}: {mod}" for p in _sources("recogpose_core") for line, mod in _imports(p)
           if mod.split(".")[0] in ("recogpose_plugins", "recogpose_registry")]
    assert not bad, "\n".join(bad)


def test_plugins_do_not_import_the_registry():
    bad = [f"{p.relative_to(REPO)}:{line}: {mod}" for p in _sources("plugins") for line, mod in _imports(p)
           if mod.split(".")[0] == "recogpose_registry"]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("topic", TOPICS)
def test_every_topic_name_is_also_top_level(topic):
    import importlib

    mod = importlib.import_module(f"recogpose_core.{topic}")
    assert mod.__all__, topic
    if topic != "synth":
        missing = [n for n in mod.__all__ if getattr(recogpose_core, n, None) is not getattr(mod, n)]
        assert not missing, missing


def test_every_private_core_module_belongs_to_a_topic():
    import importlib

    claimed = set()
    for topic in TOPICS[:-1]:
        claimed |= {n for n in dir(importlib.import_module(f"recogpose_core.{topic}")) if n.startswith("_")
                    and (REPO / "recogpose_core" / f"{n}.py").is_file()}
    modules = {p.stem for p in (REPO / "recogpose_core").glob("_*.py")} - {"__init__", "_api", "_dask_worker"}
    assert modules <= claimed, f"modules in no topic subpackage: {sorted(modules - claimed)}"
