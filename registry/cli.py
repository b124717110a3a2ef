"""The ``recogpose`` command line (argparse).

Built-in commands: ``plugins``, ``config validate FILE``, ``config show PRESET|FILE``,
``config list``. The other commands live in command modules
``recogpose_registry/_cmd_<name>.py`` listed in :data:`COMMAND_MODULES`; each exposes
``register(subparsers)`` that adds its subparser(s) and sets ``func(args) -> int``
(protocol: docs/writing-plugins.md). A listed module that is missing or fails to import
still gets its subcommand, which reports it as broken in one line and exits 1.

Every :class:`~recogpose_core.RecogposeError` is printed as one line
``recogpose: error: <message>`` and the process exits with ``exc.exit_code``
(``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import contextlib
import os
import signal
import sys
import threading
import traceback
import warnings
from typing import Sequence

from recogpose_core import RecogposeError, RecogposeWarning

from . import __version__
from ._assemble import DEFAULT_PRESET
from ._catalog import load_catalog
from ._config import dumps_config, list_presets, load_config_file, load_preset, resolve_config

__all__ = ["COMMAND_MODULES", "build_parser", "main"]

COMMAND_MODULES: tuple[tuple[str, str, str], ...] = (
    ("_cmd_library", "library", "build and inspect pose libraries (library build)"),
    ("_cmd_segment", "segment", "segment a video into foreground masks"),
    ("_cmd_synth", "synth", "make synthetic evaluation clips with ground truth"),
    ("_cmd_evaluate", "evaluate", "compare a track with ground truth (section 3.1 errors)"),
    ("_cmd_track", "track", "recover a 3D pose track from a video"),
    ("_cmd_view", "view", "write the viewer page (view.html) of a track folder"),
    ("_cmd_demo", "demo", "run the whole pipeline on the built-in example"),
    ("_cmd_bench", "bench", "run the benchmarks"),
)
"""``(module, subcommand, help)`` of every command module, in ``--help`` order."""


# ------------------------------------------------------------------ built-in commands

def _default_text(field) -> str:
    if field.default_factory is not None:
        value = field.default_factory()
    else:
        value = field.default
    if hasattr(value, "model_dump"):
        return "(table of params)"
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        value = list(value)
    return repr(value).replace("'", '"')


def _print_params(catalog, kind) -> None:
    for e in catalog:
        if kind not in (None, e.kind):
            continue
        print(f"[{e.kind}] {e.name}  ({e.distribution}): {e.summary}")
        fields = e.cls.Params.model_fields
        if not fields:
            print("    (no params)")
        for name, field in fields.items():
            print(f"    {name} = {_default_text(field)}  # {field.description or ''}".rstrip(" #"))
        print()


def _cmd_plugins(args: argparse.Namespace) -> int:
    catalog = load_catalog()
    if args.params:
        if args.kind is not None:
            catalog.names(args.kind)
        _print_params(catalog, args.kind)
        return 0
    rows = [(e.kind, e.name, e.distribution, e.summary) for e in catalog if args.kind in (None, e.kind)]
    if args.kind is not None:
        catalog.names(args.kind)  # unknown kind -> PluginError listing the kinds
    head = ("KIND", "NAME", "DISTRIBUTION", "DESCRIPTION")
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(3)]
    for r in [head] + rows:
        print(f"{r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}".rstrip())
    if not rows:
        print("(no stage plugins installed)")
    return 0


def _load_any(what: str):
    """A preset name or a config file path -> step-1 config."""
    if what in list_presets():
        return load_preset(what)
    if what.endswith(".toml") or "/" in what:
        return load_config_file(what)
    return load_preset(what)  # unknown preset -> one-line error listing the presets


def _cmd_config_validate(args: argparse.Namespace) -> int:
    cfg = resolve_config(load_config_file(args.file), load_catalog())
    stages = ", ".join(f"{name}={t.plugin}" for name, _, t in cfg.stage_tables())
    if args.library is not None:
        from recogpose_core import PoseLibrary

        from ._assemble import build_pipeline

        pipe = build_pipeline(cfg)
        library = PoseLibrary.open(args.library, verify=False)
        pipe.retriever.check_library(library, features=pipe.features)
        stages += f"; library {args.library}: {library.n_entries} entries, the retriever's features match"
    print(f"{args.file}: ok ({stages})")
    return 0


def _cmd_config_show(args: argparse.Namespace) -> int:
    cfg = _load_any(args.preset)
    if not args.raw:
        cfg = resolve_config(cfg, load_catalog())
    sys.stdout.write(dumps_config(cfg))
    return 0


def _cmd_config_list(args: argparse.Namespace) -> int:
    for name in list_presets():
        print(name + ("  (default)" if name == DEFAULT_PRESET else ""))
    return 0


def _add_builtin(sub) -> None:
    p = sub.add_parser("plugins", help="list the installed stage plugins", description="List every registered stage class: kind, name, distribution, one-line doc.")
    p.add_argument("--kind", help="only this stage kind")
    p.add_argument("--params", action="store_true", help="also list every plugin's params with defaults and descriptions")
    p.set_defaults(func=_cmd_plugins)

    c = sub.add_parser("config", help="validate and show pipeline configs", description="Validate and show pipeline configs (docs/config.md).")
    csub = c.add_subparsers(dest="config_command", metavar="{validate,show,list}")
    csub.required = True
    v = csub.add_parser("validate", help="check a config file (both steps); exit 2 on error")
    v.add_argument("file", metavar="FILE")
    v.add_argument("--library", metavar="DIR", default=None,
                   help="also check that this pose library serves the config's retriever: the features it uses "
                   "exist in the library, built with the same params (exit 4 if not)")
    v.set_defaults(func=_cmd_config_validate)
    s = csub.add_parser("show", help="print a preset (or config file) resolved, as TOML")
    s.add_argument("preset", metavar="PRESET", help="preset name (see `config list`) or a .toml path")
    s.add_argument("--raw", action="store_true", help="only merge `extends`; do not fill in plugin defaults")
    s.set_defaults(func=_cmd_config_show)
    ls = csub.add_parser("list", help="list the presets")
    ls.set_defaults(func=_cmd_config_list)


# ------------------------------------------------------------------ command modules

def _broken(module: str, exc: BaseException):
    def run(args: argparse.Namespace) -> int:
        if getattr(args, "debug", False):
            traceback.print_exception(exc)
        print(
            f"recogpose: error: command module recogpose_registry.{module} is broken: "
            f"{type(exc).__name__}: {exc} (run with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1

    return run


def _broken_command(sub, command: str, help_text: str, func) -> None:
    p = sub.add_parser(command, help=help_text, add_help=False, prefix_chars="\0")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=func)


def _add_command_modules(sub) -> None:
    for module, command, help_text in COMMAND_MODULES:
        full = f"{__package__}.{module}"
        try:
            mod = importlib.import_module(full)
        except Exception as exc:  # a real error in an existing module: report it, don't hide it
            _broken_command(sub, command, f"{help_text} [broken]", _broken(module, exc))
            continue
        register = getattr(mod, "register", None)
        if not callable(register):
            _broken_command(sub, command, f"{help_text} [broken]",
                         _broken(module, AttributeError("module has no register(subparsers) function")))
            continue
        try:
            register(sub)
        except Exception as exc:  # a bug in register(): report it when the command runs
            broken = _broken(module, exc)
            if command in sub.choices:
                sub.choices[command].set_defaults(func=broken)
            else:
                _broken_command(sub, command, f"{help_text} [broken]", broken)


def build_parser() -> argparse.ArgumentParser:
    """The full ``recogpose`` parser (built-in commands and every command module)."""
    parser = argparse.ArgumentParser(
        prog="recogpose",
        description="Monocular 3D human pose recovery by recognition (Howe 2008), as a plugin framework.",
    )
    parser.add_argument("--version", action="version", version=f"recogpose {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_builtin(sub)
    _add_command_modules(sub)
    return parser


_shown_warnings: set[str] = set()


class _Terminated(BaseException):
    """Raised in the main thread by SIGTERM/SIGHUP, so that ``finally`` blocks and executors
    clean up (workers stopped, temporary files removed) before the process exits."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_terminated(signum, frame):
    signal.signal(signum, signal.SIG_DFL)  # a second signal kills at once
    raise _Terminated(signum)


@contextlib.contextmanager
def _termination_as_exception():
    """While the command runs, SIGTERM and SIGHUP raise :class:`_Terminated` (main thread only;
    handlers someone else installed are left alone)."""
    installed = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is not None and signal.getsignal(sig) is signal.SIG_DFL:
                installed[sig] = signal.signal(sig, _raise_terminated)
    try:
        yield
    finally:
        for sig, previous in installed.items():
            signal.signal(sig, previous)


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """RecogposeWarnings as one line ``recogpose: warning: ...``; others as Python prints them."""
    if issubclass(category, RecogposeWarning):
        # each text once per command (a video read twice, for tracking and for the overlay,
        # warns once; the "once" filter is not enough: imports that add filters reset it)
        if str(message) not in _shown_warnings:
            _shown_warnings.add(str(message))
            print(f"recogpose: warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``recogpose``; returns the exit code (0 ok, ``exc.exit_code`` on a RecogposeError)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    if not args.debug:
        # FFmpeg logs its own lines (e.g. "moov atom not found") before our one-line error;
        # keep them for --debug. -8 is AV_LOG_QUIET; read by OpenCV when it first opens a video.
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    try:
        with warnings.catch_warnings(), _termination_as_exception():
            warnings.showwarning = _show_warning
            _shown_warnings.clear()
            return int(func(args) or 0)
    except _Terminated as exc:
        print(f"recogpose: terminated ({signal.Signals(exc.signum).name})", file=sys.stderr)
        return 128 + exc.signum
    except RecogposeError as exc:
        if args.debug:
            traceback.print_exc()
        message = " ".join(str(exc).split("\n"))
        print(f"recogpose: error: {message}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("recogpose: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `recogpose plugins | head`
        return 0
    except OSError as exc:  # disk full, permission denied, ...: the system's reason, one line
        if args.debug:
            traceback.print_exc()
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"recogpose: error: {exc.strerror or exc}{where}; check the path, its permissions and free disk space",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
