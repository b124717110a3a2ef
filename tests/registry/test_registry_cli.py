"""The ``recogpose`` CLI: built-in commands, command modules, error printing."""

import importlib
import shutil
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest

import recogpose_registry.cli as cli
from recogpose_core import InputError


def console_script() -> str:
    exe = Path(sys.executable).with_name("recogpose")
    found = str(exe) if exe.is_file() else shutil.which("recogpose")
    assert found, "the `recogpose` console script is not installed (pip install -e .)"
    return found


def run_cli(*args, env=None, cwd=None):
    return subprocess.run([console_script(), *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def test_misspelled_key_prints_one_line_naming_it_and_exits_2(tmp_path):
    bad = tmp_path / "config.toml"
    bad.write_text('extends = "howe2008"\n\n[library]\nn_view = 24\n')
    res = run_cli("config", "validate", str(bad))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"recogpose: error: {bad}: [library] unknown key 'n_view' (did you mean 'n_views'?)")
    assert "allowed keys: clips, d_l, d_n, n_views, fps, n_points, renderer" in lines[0]
    assert res.stdout == ""


def test_misspelled_plugin_param_prints_one_line_naming_it(tmp_path):
    bad = tmp_path / "config.toml"
    bad.write_text('[segmenter]\nplugin = "howe_graphcut"\ndelta_fgg = 1.0\n')
    res = run_cli("config", "validate", str(bad))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert "[segmenter] unknown key 'delta_fgg' for plugin 'howe_graphcut' (did you mean 'delta_fg'?)" in lines[0]


def test_validate_a_good_config(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('extends = "howe2008"\n[segmenter]\nplugin = "howe_graphcut"\ndelta_fg = 0.7\n')
    res = run_cli("config", "validate", str(good))
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"{good}: ok (library.renderer=pyrender, segmenter=howe_graphcut,")


def test_plugins_lists_kind_name_distribution_doc(capsys):
    assert cli.main(["plugins"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["KIND", "NAME", "DISTRIBUTION", "DESCRIPTION"]
    from recogpose_registry import load_catalog

    catalog = load_catalog()
    assert len(out) == 1 + len(catalog)
    for line, entry in zip(out[1:], catalog):
        assert line.split()[:3] == [entry.kind, entry.name, entry.distribution]
        assert line.rstrip().endswith(entry.summary)


def test_plugins_unknown_kind(capsys):
    assert cli.main(["plugins", "--kind", "segmentr"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("recogpose: error: unknown stage kind 'segmentr' (did you mean 'segmenter'?)")


def test_config_show_raw_prints_the_merged_preset(capsys):
    assert cli.main(["config", "show", "table2-k", "--raw"]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data["segmenter"]["delta_fg"] == 2.4 and data["segmenter"]["nu"] == 3.0


def test_config_show_resolves_plugin_defaults(capsys):
    assert cli.main(["config", "show", "howe2008"]) == 0
    out = capsys.readouterr().out
    assert "(resolved: all params)" in out.splitlines()[0]
    data = tomllib.loads(out)
    assert data["segmenter"]["delta_fg"] == 1.2
    assert {"tau", "eq4_sigma"} <= set(data["segmenter"])  # defaults the preset does not spell out


def test_config_show_unknown_preset(capsys):
    assert cli.main(["config", "show", "howe2009"]) == 2
    assert "no preset named 'howe2009' (did you mean 'howe2008'?)" in capsys.readouterr().err


def test_config_list(capsys):
    assert cli.main(["config", "list"]) == 0
    out = capsys.readouterr().out.split("\n")
    assert "recogpose  (default)" in out and "howe2008" in out and "table2-m" in out


def fake_modules(monkeypatch, modules: dict):
    """Make cli import the given {module name: module or exception} instead of the real ones."""
    real = importlib.import_module

    def fake_import(name, package=None):
        short = name.rsplit(".", 1)[-1]
        if short in modules:
            item = modules[short]
            if isinstance(item, BaseException):
                raise item
            return item
        return real(name, package)

    monkeypatch.setattr(cli.importlib, "import_module", fake_import)
    monkeypatch.setattr(cli, "COMMAND_MODULES", tuple((m, m[5:], f"help of {m}") for m in modules))


def test_missing_command_module_is_reported_broken(monkeypatch, capsys):
    fake_modules(monkeypatch, {"_cmd_frob": ModuleNotFoundError("nope", name="recogpose_registry._cmd_frob")})
    assert cli.main(["frob", "--any", "args"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("recogpose: error: command module recogpose_registry._cmd_frob is broken: ModuleNotFoundError")
    assert len(err.splitlines()) == 1


def test_real_import_errors_of_command_modules_are_not_hidden(monkeypatch, capsys):
    fake_modules(monkeypatch, {
        "_cmd_frob": ModuleNotFoundError("No module named 'frobnicator'", name="frobnicator"),
        "_cmd_zap": SyntaxError("invalid syntax"),
    })
    assert cli.main(["frob"]) == 1
    err = capsys.readouterr().err
    assert "command module recogpose_registry._cmd_frob is broken: ModuleNotFoundError: No module named 'frobnicator'" in err
    assert cli.main(["--debug", "zap"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "SyntaxError: invalid syntax" in err
    assert cli.main(["plugins"]) == 0  # the rest of the CLI still works


def _module_with(func, name="_cmd_boom"):
    mod = types.ModuleType(name)

    def register(subparsers):
        p = subparsers.add_parser("boom", help="explodes")
        p.add_argument("--level", type=int, default=1)
        p.set_defaults(func=func)

    mod.register = register
    return mod


def test_command_module_protocol_and_error_printing(monkeypatch, capsys):
    calls = []

    def run(args):
        calls.append(args.level)
        if args.level > 1:
            raise InputError("video.avi: no frames\nsecond line")
        return 0

    fake_modules(monkeypatch, {"_cmd_boom": _module_with(run)})
    assert cli.main(["boom"]) == 0
    assert cli.main(["boom", "--level", "2"]) == InputError.exit_code == 3
    err = capsys.readouterr().err
    assert err == "recogpose: error: video.avi: no frames second line\n"
    assert cli.main(["--debug", "boom", "--level", "2"]) == 3
    assert "Traceback" in capsys.readouterr().err
    assert calls == [1, 2, 2]


def test_non_recogpose_errors_are_real_bugs_and_propagate(monkeypatch):
    def run(args):
        raise ZeroDivisionError("bug")

    fake_modules(monkeypatch, {"_cmd_boom": _module_with(run)})
    with pytest.raises(ZeroDivisionError):
        cli.main(["boom"])


def test_every_listed_command_is_offered(capsys):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {c for _, c, _ in cli.COMMAND_MODULES} | {"plugins", "config"} <= set(sub.choices)


@pytest.mark.parametrize("module", [m for m, _, _ in cli.COMMAND_MODULES])
def test_every_command_module_imports_and_registers(module):
    mod = importlib.import_module(f"recogpose_registry.{module}")  # a missing listed module fails here
    assert callable(getattr(mod, "register", None)), f"{module} must define register(subparsers)"


def test_no_command_prints_help_and_exits_2(capsys):
    assert cli.main([]) == 2
    assert "usage: recogpose" in capsys.readouterr().err


def test_version():
    res = run_cli("--version")
    assert res.returncode == 0 and res.stdout.startswith("recogpose ")


def test_plugins_params_lists_defaults_and_descriptions(capsys):
    from recogpose_registry import load_catalog

    assert cli.main(["plugins", "--params"]) == 0
    out = capsys.readouterr().out
    for entry in load_catalog():
        assert f"[{entry.kind}] {entry.name}  ({entry.distribution}): {entry.summary}" in out
        for name, field in entry.cls.Params.model_fields.items():
            assert f"    {name} = " in out
    assert cli.main(["plugins", "--params", "--kind", "nope"]) == 2


def test_a_failing_register_is_reported_when_its_command_runs(monkeypatch, capsys):
    half = types.ModuleType("_cmd_half")

    def register(subparsers):
        subparsers.add_parser("half", help="registers, then fails")
        raise RuntimeError("oops in register")

    half.register = register
    fake_modules(monkeypatch, {"_cmd_half": half})
    assert cli.main(["half"]) == 1
    assert "command module recogpose_registry._cmd_half is broken: RuntimeError: oops in register" in capsys.readouterr().err
    assert cli.main(["config", "list"]) == 0
