"""The third-party example plugin, installed for real with pip.

``plugins/examples/recogpose-example-feature`` is built and installed with
``pip install --no-deps --no-build-isolation --no-index --target <tmp>`` from a copy of its
source (so the repository stays clean); ``PYTHONPATH=<tmp>`` then makes its distribution
metadata, and so its entry point, visible to a ``recogpose`` subprocess.
"""

import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recogpose_core import ConfigError, Feature, InputError, Mask, Observation

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "plugins" / "examples" / "recogpose-example-feature"
DIST = "recogpose-example-feature"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """Directory the example distribution was pip-installed into (``--target``)."""
    work = tmp_path_factory.mktemp("example_plugin")
    src = work / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = work / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
           "--no-build-isolation", "--no-index", "--target", str(target), str(src)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"pip install of the example plugin failed:\n{res.stdout}\n{res.stderr}"
    assert list(target.glob("recogpose_example_feature-*.dist-info")), sorted(p.name for p in target.iterdir())
    return target


def cli(args, target, cwd):
    exe = Path(sys.executable).with_name("recogpose")
    exe = str(exe) if exe.is_file() else shutil.which("recogpose")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    return subprocess.run([exe, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def test_recogpose_plugins_lists_the_installed_example(installed, tmp_path):
    res = cli(["plugins", "--kind", "feature"], installed, tmp_path)
    assert res.returncode == 0, res.stderr
    rows = [line.split(None, 3) for line in res.stdout.splitlines()[1:]]
    hu = [r for r in rows if r[1] == "hu_moments"]
    assert hu == [["feature", "hu_moments", DIST, hu[0][3]]]
    assert hu[0][3].startswith("Silhouette Hu moment invariants")


def test_without_the_install_it_is_not_listed(tmp_path):
    res = cli(["plugins", "--kind", "feature"], tmp_path / "nothing-here", tmp_path)
    assert res.returncode == 0 and "hu_moments" not in res.stdout


def test_a_config_can_select_the_example_feature(installed, tmp_path):
    cfg = tmp_path / "hu.toml"
    cfg.write_text('extends = "howe2008"\n\n[features.hu]\nplugin = "hu_moments"\nmetric = "l2"\n')
    res = cli(["config", "validate", str(cfg)], installed, tmp_path)
    assert res.returncode == 0, res.stderr
    assert "features.hu=hu_moments" in res.stdout
    cfg.write_text('[features.hu]\nplugin = "hu_moments"\nmetric = "l3"\n')
    res = cli(["config", "validate", str(cfg)], installed, tmp_path)
    assert res.returncode == 2
    assert "[features.hu] metric for plugin 'hu_moments': Input should be 'l1' or 'l2' (got 'l3')" in res.stderr


def test_in_process_discovery_and_behaviour(installed, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    importlib.invalidate_caches()
    from recogpose_registry import discover_entry_points, load_catalog

    eps = [d for d in discover_entry_points() if d.distribution == DIST]
    assert [(d.name, d.value) for d in eps] == [("hu_moments", "recogpose_example_feature")]
    entry = load_catalog().entry("feature", "hu_moments")
    assert entry.distribution == DIST
    assert Path(sys.modules[entry.cls.__module__].__file__).is_relative_to(installed)

    feat = entry.cls()
    assert isinstance(feat, Feature) and feat.params.metric == "l1"
    with pytest.raises(ConfigError, match="metric"):
        entry.cls(metric="cosine")

    mask = np.zeros((60, 60), bool)
    mask[10:50, 25:35] = True  # upright bar
    wide = np.zeros((60, 60), bool)
    wide[25:35, 10:50] = True  # the same bar lying down: Hu moments are rotation invariant
    blob = np.zeros((60, 60), bool)
    yy, xx = np.mgrid[:60, :60]
    blob[(yy - 30) ** 2 + (xx - 30) ** 2 < 144] = True  # a disc
    descs = [feat.describe(Observation(index=i, mask=Mask(i, m))) for i, m in enumerate((mask, wide, blob))]
    assert all(d.shape == (7,) and d.dtype == np.float32 and np.isfinite(d).all() for d in descs)
    lib = np.stack(descs)
    d1 = feat.distances(descs[0], lib)
    assert d1.shape == (3,) and d1.dtype == np.float64
    assert d1[0] == 0 and d1[1] < 1e-2 * d1[2]
    d2 = entry.cls(metric="l2").distances(descs[0], lib)
    np.testing.assert_allclose(d2, np.linalg.norm(lib - descs[0], axis=1), rtol=1e-6)
    with pytest.raises(InputError, match="frame 7: hu_moments: the silhouette mask is empty"):
        feat.describe(Observation(index=7, mask=Mask(7, np.zeros((8, 8), bool))))
    with pytest.raises(ValueError, match=r"library must have shape \(E, 7\)"):
        feat.distances(descs[0], lib[:, :5])
