"""`recogpose library build` / `recogpose library info` end to end (real plugins, tiny library)."""

import pytest

from recogpose_core import ConfigError, LibraryError, PoseLibrary
from recogpose_registry.cli import main

CONFIG = """
extends = "howe2008"
[library]
clips = ["bundled:run_01"]
d_l = 25.0
n_views = 3
[library.renderer]
plugin = "raster"
size = 64
scale = 0.19
"""


@pytest.fixture(scope="module")
def cli_library(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    cfg = d / "lib.toml"
    cfg.write_text(CONFIG)
    out = d / "lib"
    assert main(["library", "build", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


def test_build_writes_library_and_resolved_config(cli_library):
    lib = PoseLibrary.open(cli_library)
    assert lib.n_views == 3 and 3 <= lib.n_poses < 40
    m = lib.manifest
    assert m["renderer"]["plugin"] == "raster" and m["renderer"]["params"]["size"] == 64
    assert m["params"]["d_l"] == 25.0 and sorted(m["features"]) == ["flow_moments", "half_chamfer", "turning_angle"]
    assert m["clips"][0]["name"] == "run_01"
    text = (cli_library / "config.toml").read_text()
    assert 'plugin = "raster"' in text and "d_l = 25.0" in text


def test_info_prints_summary_and_contact_sheet(cli_library, tmp_path, capsys):
    sheet = tmp_path / "sheet.png"
    assert main(["library", "info", str(cli_library), "--sheet", str(sheet)]) == 0
    out = capsys.readouterr().out
    assert "|L| =" in out and "run_01" in out and "boundary_points.npy" in out
    import matplotlib.image as mpimg

    img = mpimg.imread(sheet)
    assert img.shape[0] > 100 and img.std() > 0.05  # silhouettes drawn, not a blank image


def test_build_refuses_existing_out_and_info_refuses_non_library(cli_library, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    assert main(["library", "build", "--config", str(cfg), "--out", str(cli_library), "--quiet"]) == ConfigError.exit_code
    assert "earlier recogpose library build output; pass --overwrite" in capsys.readouterr().err
    (tmp_path / "notalib").mkdir()
    assert main(["library", "info", str(tmp_path / "notalib")]) == LibraryError.exit_code
    err = capsys.readouterr().err
    assert err.startswith("recogpose: error:") and "no manifest.json" in err and err.count("\n") == 1


def test_unknown_renderer_is_a_config_error(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    code = main(["library", "build", "--config", str(cfg), "--out", str(tmp_path / "x"), "--renderer", "nope"])
    assert code == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_renderer_option_keeps_the_view_params(tmp_path):
    """``--renderer raster`` on a config whose ``[library.renderer]`` is pyrender with its own
    size and scale draws with raster at that size and scale, not at raster's defaults (which
    clip a taller skeleton's feet)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG.replace('plugin = "raster"', 'plugin = "pyrender"'))
    out = tmp_path / "lib"
    assert main(["library", "build", "--config", str(cfg), "--out", str(out), "--renderer", "raster", "--quiet"]) == 0
    r = PoseLibrary.open(out).manifest["renderer"]
    assert r["plugin"] == "raster" and r["params"]["size"] == 64 and r["params"]["scale"] == 0.19
