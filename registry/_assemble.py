"""Turn a config into built stages; helpers the ``recogpose`` command modules share.

Command modules (``recogpose_registry/_cmd_*.py``) use::

    from ._assemble import add_config_arguments, pipeline_from_args, write_resolved_config

    def register(subparsers):
        p = subparsers.add_parser("track", help="...")
        add_config_arguments(p)             # --config FILE | --preset NAME (default recogpose)
        p.set_defaults(func=run)

    def run(args) -> int:
        pipe = pipeline_from_args(args)     # resolved config -> built stage instances
        ...                                 # use pipe.segmenter, pipe.features, ...
        write_resolved_config(pipe.config, output_path)
        return 0
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

from recogpose_core.pipeline import Pipeline
from recogpose_core import (
    STAGE_SLOTS,
    ConfigError,
    InputError,
    MotionSource,
    PluginError,
    RecogposeError,
)

from ._catalog import Catalog, load_catalog
from ._config import (
    DEFAULT_PRESET,
    PipelineConfig,
    StageTable,
    decode_none,
    load_config_file,
    load_preset,
    resolve_config,
    write_config,
)

__all__ = [
    "DEFAULT_PRESET",
    "Pipeline",
    "build_pipeline",
    "build_stage",
    "load_pipeline_config",
    "add_config_arguments",
    "config_from_args",
    "pipeline_from_args",
    "resolved_config_path",
    "write_resolved_config",
    "motion_source_for",
]



def build_stage(catalog: Catalog, kind: str, table: StageTable, *, where: str = ""):
    """Instantiate the plugin a stage table selects, with the table's params.

    Raises
    ------
    ConfigError
        Unknown plugin or invalid params (prefixed with ``where``, e.g. ``"[segmenter]"``).
    """
    prefix = f"{where} " if where else ""
    try:
        cls = catalog.get(kind, table.plugin)
    except PluginError as exc:
        raise ConfigError(f"{prefix}plugin = {table.plugin!r}: {exc}") from None
    params = table.validated if isinstance(table.validated, cls.Params) else decode_none(cls.Params, table.params)
    try:
        return cls(params)
    except RecogposeError as exc:
        raise type(exc)(f"{prefix}{exc}") from exc


def build_pipeline(config: PipelineConfig, catalog: Catalog | None = None) -> Pipeline:
    """Build every stage of a config.

    Parameters
    ----------
    config : PipelineConfig
        Resolved or not (it is resolved against ``catalog`` first if needed).
    catalog : Catalog, optional
        Defaults to the installed plugins (:func:`load_catalog`).

    Returns
    -------
    Pipeline
    """
    catalog = load_catalog() if catalog is None else catalog
    if not config.resolved:
        config = resolve_config(config, catalog)
    src = config.source

    def make(slot, table, name):
        return build_stage(catalog, slot.kind, table, where=f"{src}: [{name}]")

    stages = {}
    for slot in STAGE_SLOTS:
        tables = config.slot_table(slot)
        if slot.keyed:
            stages[slot.name] = MappingProxyType({k: make(slot, t, f"{slot.table}.{k}") for k, t in tables.items()})
        else:
            stages[slot.name] = make(slot, tables, slot.table)
    from ._tracking import output_step

    return Pipeline(**stages, output=output_step(config.output, catalog), config=config)


def load_pipeline_config(
    *, config: str | os.PathLike | None = None, preset: str | None = None, catalog: Catalog | None = None
) -> PipelineConfig:
    """Load a config file or a preset (default :data:`DEFAULT_PRESET`) and resolve it (both steps)."""
    if config is not None and preset is not None:
        raise ConfigError("give either a config file or a preset, not both")
    if config is not None:
        cfg = load_config_file(config)
    else:
        cfg = load_preset(preset or DEFAULT_PRESET)
    return resolve_config(cfg, load_catalog() if catalog is None else catalog)


def add_config_arguments(parser: argparse.ArgumentParser, *, default_preset: str = DEFAULT_PRESET) -> None:
    """Add ``--config FILE`` / ``--preset NAME`` (mutually exclusive) to a subcommand parser."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--config", metavar="FILE", help="pipeline config (TOML, see docs/config.md)")
    group.add_argument(
        "--preset", metavar="NAME", default=None,
        help=f"named preset (default: {default_preset}; `recogpose config list` shows them)",
    )
    parser.set_defaults(_default_preset=default_preset)


def config_from_args(args: argparse.Namespace, *, catalog: Catalog | None = None) -> PipelineConfig:
    """Resolved config from the options :func:`add_config_arguments` added."""
    preset = getattr(args, "preset", None)
    path = getattr(args, "config", None)
    if path is None and preset is None:
        preset = getattr(args, "_default_preset", DEFAULT_PRESET)
    return load_pipeline_config(config=path, preset=preset, catalog=catalog)


def pipeline_from_args(args: argparse.Namespace, *, catalog: Catalog | None = None) -> Pipeline:
    """Built :class:`Pipeline` from the options :func:`add_config_arguments` added."""
    catalog = load_catalog() if catalog is None else catalog
    return build_pipeline(config_from_args(args, catalog=catalog), catalog)


def resolved_config_path(output: str | os.PathLike) -> Path:
    """Where the resolved config of ``output`` goes.

    An existing directory ``out/`` -> ``out/config.toml``; a file ``out/track.json`` ->
    ``out/track.config.toml`` (next to it); a path without suffix that is not an existing
    directory, ``out/run`` -> ``out/run.config.toml``.
    """
    output = Path(output)
    if output.is_dir():
        return output / "config.toml"
    return output.with_name(f"{output.stem}.config.toml" if output.suffix else f"{output.name}.config.toml")


def write_resolved_config(config: PipelineConfig, output: str | os.PathLike, *, name: str | None = None) -> Path:
    """Write the resolved config next to an output (atomically); return the path written.

    Parameters
    ----------
    config : PipelineConfig
        Should be resolved (:attr:`Pipeline.config`); an unresolved one is written as given.
    output : path
        The output file or directory the config belongs to (see :func:`resolved_config_path`).
    name : str, optional, keyword-only
        The output's name in the header, when ``output`` is a staging folder.
    """
    from . import __version__

    output = Path(output)
    path = resolved_config_path(output)
    header = (
        f"Resolved recogpose {__version__} pipeline config for {name or output.name} (from {config.source}).\n"
        f"Reproduce with: --config {path.name}"
    )
    return write_config(config, path, header=header)


def motion_source_for(path: str | os.PathLike, catalog: Catalog | None = None, *, plugin: str | None = None) -> MotionSource:
    """The motion-source plugin instance that reads ``path`` (chosen by file extension).

    Parameters
    ----------
    path : path
        A motion-capture file (``.bvh``, ``.amc``, ...).
    catalog : Catalog, optional
    plugin : str, optional
        Force a motion-source plugin by name instead of choosing by extension.

    Raises
    ------
    InputError
        No installed motion source reads this extension (lists the supported ones).
    """
    catalog = load_catalog() if catalog is None else catalog
    if plugin is not None:
        return catalog.get("motion_source", plugin)()
    suffix = Path(path).suffix.lower()
    readers = [catalog.entry("motion_source", n).cls for n in catalog.names("motion_source")]
    for cls in readers:
        if suffix in tuple(e.lower() for e in cls.extensions):
            return cls()
    known = sorted({e for cls in readers for e in cls.extensions})
    raise InputError(
        f"{path}: no motion-capture reader for {suffix or 'files without extension'!r}; "
        f"supported: {', '.join(known) or 'none installed'}"
    )


def sets_library(config_path) -> bool:
    """True if the config file ``config_path`` (None: a preset) has a ``[library]`` table of its own."""
    if config_path is None:
        return False
    from ._config import _read_toml

    return "library" in _read_toml(Path(config_path))


def config_for_library(config: PipelineConfig, library, *, warn: bool = True) -> PipelineConfig:
    """``config`` with the ``[library]`` table of the library that is actually used.

    A track is made with the library as built, whatever the config's ``[library]`` says; the
    saved config must say what ran. When the two differ and ``warn`` is true (the user's
    config file sets ``[library]``, :func:`sets_library`), a :class:`RecogposeWarning` names
    the differing keys. Libraries without a recorded config (built from Python) leave
    ``config`` as it is.

    Parameters
    ----------
    config : PipelineConfig
        Resolved.
    library : PoseLibrary
    warn : bool, keyword-only
    """
    import tomllib
    import warnings

    from recogpose_core import RecogposeWarning

    from ._config import parse_config

    text = library.info.config_toml
    if not text:
        return config
    try:
        built = parse_config(tomllib.loads(text), source=f"library {library.path}").library
    except Exception:  # a library from another recogpose version: nothing to compare with
        return config
    if built == config.library:
        return config
    if not warn:
        return config.model_copy(update={"library": built})
    ours, theirs = config.library.model_dump(mode="json"), built.model_dump(mode="json")
    keys = [k for k in theirs if ours.get(k) != theirs.get(k)]
    shown = ", ".join(f"{k} = {_short(theirs[k])} (config: {_short(ours.get(k))})" for k in keys[:4])
    warnings.warn(
        f"the config's [library] differs from the library {library.path} ({shown}); tracking uses the library "
        f"as built and the saved config.toml records its [library]", RecogposeWarning, stacklevel=2,
    )
    return config.model_copy(update={"library": built})


def _short(value) -> str:
    text = str(value)
    return text if len(text) <= 40 else text[:37] + "..."
