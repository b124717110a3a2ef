"""Pipeline config: TOML files and presets, validated in two steps (docs/config.md).

Step 1 (:func:`parse_config`) checks the pipeline schema: the known tables, the
``[library]`` settings and that every stage table names a ``plugin``. Step 2
(:func:`resolve_config`) looks every plugin up in the :class:`~recogpose_registry.Catalog`
and validates the rest of its table against that plugin's ``Params``, filling in the
defaults. Every error is one :class:`~recogpose_core.ConfigError` line naming the file,
the table, the key and what is allowed::

    config.toml: [segmenter] unknown key 'delta_fgg' for plugin 'howe_graphcut' (did you mean 'delta_fg'?); allowed keys: plugin, delta_fg, ...

A config file without ``extends`` starts from :data:`DEFAULT_PRESET`. Every number has a
bound in its schema that refuses what cannot run (``[library] fps = 1e9``), and reading
refuses what is not a small, flat enough TOML file (a named pipe, ``/dev/zero``, a file
nested thousands of levels deep) with one line instead of blocking or a traceback.
"""

from __future__ import annotations

import importlib.resources
import os
import tomllib
from pathlib import Path
from typing import Any, Literal, Mapping

import pydantic
import tomli_w

from recogpose_core import STAGE_SLOTS, ConfigError, PluginError, RecogposeError, StageSlot
from recogpose_core.io import FileTooLarge, NotRegularFile, read_regular_file
from recogpose_core.io import deep_merge, did_you_mean
from recogpose_core.io import write_bytes_atomic
from recogpose_core.stages import describe_error, param_errors

from ._catalog import Catalog

__all__ = [
    "DEFAULT_PRESET",
    "MAX_CONFIG_BYTES",
    "MAX_CONFIG_DEPTH",
    "LibrarySection",
    "OutputSection",
    "StageTable",
    "PipelineConfig",
    "slots_markdown",
    "parse_config",
    "load_config_file",
    "load_preset",
    "list_presets",
    "read_config_data",
    "loads_toml",
    "resolve_config",
    "config_to_dict",
    "dumps_config",
    "write_config",
    "NONE_STRING",
    "decode_none",
    "encode_none",
]

_PRESET_PACKAGE = "recogpose_registry.presets"

DEFAULT_PRESET = "recogpose"
"""Preset used when neither ``--config`` nor ``--preset`` is given, and the base of a config
file without ``extends`` (an empty file is this preset)."""

MAX_CONFIG_BYTES = 8 << 20
"""Largest config file read (8 MiB: room for tens of thousands of clip paths)."""

MAX_CONFIG_DEPTH = 16
"""Deepest nesting of tables and arrays in a config (the schema itself needs 5)."""

MAX_CLIPS = 32767
"""Most ``[library] clips`` (the library's clip index is int16)."""


class StageTable(pydantic.BaseModel):
    """A stage table: ``plugin = "name"`` plus that plugin's params (checked in step 2)."""

    model_config = pydantic.ConfigDict(extra="allow", frozen=True, strict=True)

    plugin: str = pydantic.Field(min_length=1, description="Name of the plugin (see `recogpose plugins`).")

    _validated: Any = pydantic.PrivateAttr(default=None)

    @property
    def params(self) -> dict[str, Any]:
        """The table's keys other than ``plugin``."""
        return dict(self.model_extra or {})

    def __eq__(self, other: object) -> bool:  # the validated object is a cache, not part of the table
        if not isinstance(other, StageTable):
            return NotImplemented
        return self.plugin == other.plugin and self.params == other.params

    def __hash__(self) -> int:
        return hash(self.plugin)

    @property
    def validated(self) -> Any:
        """The plugin's ``Params`` object :func:`resolve_config` validated the table into
        (None for a table that was not resolved): stages are built from it, not revalidated."""
        return self._validated


def _stage(plugin: str, **params: Any) -> StageTable:
    return StageTable(plugin=plugin, **params)


_SLOTS = {slot.name: slot for slot in STAGE_SLOTS}
_TOP_SLOTS = tuple(slot for slot in STAGE_SLOTS if "." not in slot.table)


class LibrarySection(pydantic.BaseModel):
    """``[library]``: how ``recogpose library build`` builds a pose library (section 2.2).

    Distances are bounded by 500 units: D_psi (eq 7) is the largest joint displacement, and
    a whole pose spans about 290 units, so no two poses are further apart.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    clips: tuple[str, ...] = pydantic.Field(
        default=tuple(f"bundled:{a}_{i:02d}" for a in ("walk", "run") for i in range(1, 6)),
        min_length=1, max_length=MAX_CLIPS,
        description='Motion-capture clips: "bundled:<name>" or a file path (relative to the config file).',
    )
    d_l: float = pydantic.Field(default=4.0, gt=0, le=500, description="Pose selection threshold d_L (units, eq 7).")
    d_n: float = pydantic.Field(
        default=12.0, gt=0, le=500, description="Neighbour-list radius d_N (units, eq 7; section 3.5)."
    )
    n_views: int = pydantic.Field(default=36, ge=1, le=360, description="Azimuths n_A rendered per pose.")
    fps: float = pydantic.Field(default=60.0, ge=1, le=1000, description="Clips are resampled to this rate (Hz).")
    n_points: int = pydantic.Field(
        default=100, ge=8, le=1024, description="Boundary samples n per silhouette (eq 8, 9)."
    )
    renderer: StageTable = pydantic.Field(
        default_factory=lambda: _stage(_SLOTS["renderer"].default[0]),
        description=f"[library.renderer]: {_SLOTS['renderer'].summary}."
    )
    skeleton: Literal["cmu_bvh", "cmu_asf"] = pydantic.Field(
        default="cmu_bvh", description="Standard skeleton the poses are normalized to (docs/library.md): "
        "cmu_bvh = the bundled DMGNN BVH skeleton (the paper preset's), cmu_asf = the mean of the bundled "
        "CMU ASF subjects (real torso and forearm lengths).",
    )

    @pydantic.field_validator("clips", mode="before")
    @classmethod
    def _list_to_tuple(cls, v):
        return tuple(v) if isinstance(v, list) else v


class OutputSection(pydantic.BaseModel):
    """``[output]``: the skeleton the track's ``joints_3d`` are written on (docs/formats.md).

    ``bone_lengths = "constant"`` writes every frame on one skeleton (each bone keeps its
    direction): the library's standard skeleton at its ``cm_per_unit``, the rig of
    ``skeleton`` (a .asf or .bvh file), scaled to ``subject_height_cm`` when that is set.
    ``"as_chained"`` keeps the smoothed library poses as they are (the paper's). Setting
    ``skeleton`` or ``subject_height_cm`` needs ``"constant"``.
    """

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    bone_lengths: Literal["as_chained", "constant"] = pydantic.Field(
        default="as_chained", description="as_chained: the smoothed library poses as they are (the paper's); "
        "constant: one skeleton for the whole track.")
    subject_height_cm: float = pydantic.Field(
        default=0.0, ge=0, le=272, description="Standing height of the subject (cm, 50-272); 0 = unknown "
        "(the library's median training height).")
    skeleton: str = pydantic.Field(
        default="", max_length=4096, description="A .asf or .bvh file whose skeleton the subject has "
        "(its median bone lengths); empty = the library's standard skeleton.")

    @pydantic.model_validator(mode="after")
    def _check(self):
        if self.subject_height_cm and self.subject_height_cm < 50:
            raise ValueError(f"subject_height_cm must be 0 (unknown) or 50-272 cm, got {self.subject_height_cm:g}")
        if (self.subject_height_cm or self.skeleton) and self.bone_lengths != "constant":
            raise ValueError('subject_height_cm and skeleton need bone_lengths = "constant"')
        return self


def _slot_field(slot: StageSlot) -> tuple[Any, Any]:
    """``(annotation, Field)`` of a top-level slot's table in :class:`PipelineConfig`."""
    if slot.keyed:
        return (dict[str, StageTable], pydantic.Field(
            default_factory=lambda: {name: _stage(name) for name in slot.default},
            min_length=1, max_length=64, description=f"[{slot.table}.<key>] tables: {slot.summary}."))
    return (StageTable, pydantic.Field(default_factory=lambda: _stage(slot.default[0]),
                                       description=f"[{slot.table}]: {slot.summary}."))


class _PipelineConfigBase(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, strict=True)

    library: LibrarySection = pydantic.Field(default_factory=LibrarySection)

    _source: str = pydantic.PrivateAttr(default="config")
    _resolved: bool = pydantic.PrivateAttr(default=False)

    @property
    def source(self) -> str:
        """Where the config came from (file path or ``preset howe2008``), used in messages."""
        return self._source

    @property
    def resolved(self) -> bool:
        """True after :func:`resolve_config` (every table holds all of its plugin's params)."""
        return self._resolved

    def slot_table(self, slot: StageSlot) -> StageTable | dict[str, StageTable]:
        """The table (a keyed slot: the tables by key) that fills ``slot``."""
        value: Any = self
        for part in slot.table.split("."):
            value = getattr(value, part)
        return value

    def stage_tables(self) -> list[tuple[str, str, StageTable]]:
        """``(table name, stage kind, table)`` of every stage table, in :data:`STAGE_SLOTS` order."""
        out: list[tuple[str, str, StageTable]] = []
        for slot in STAGE_SLOTS:
            tables = self.slot_table(slot)
            if slot.keyed:
                out += [(f"{slot.table}.{key}", slot.kind, t) for key, t in tables.items()]
            else:
                out.append((slot.table, slot.kind, tables))
        return out

    def with_tables(self, tables: Mapping[str, StageTable]) -> "PipelineConfig":
        """A copy with stage tables replaced, keyed by table name as in :meth:`stage_tables`."""
        update: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        for slot in STAGE_SLOTS:
            if slot.keyed:
                keys = self.slot_table(slot)
                value: Any = {k: tables.get(f"{slot.table}.{k}", t) for k, t in keys.items()}
            else:
                value = tables.get(slot.table, self.slot_table(slot))
            head, _, rest = slot.table.partition(".")
            if rest:
                nested.setdefault(head, {})[rest] = value
            else:
                update[head] = value
        for head, sub in nested.items():
            update[head] = getattr(self, head).model_copy(update=sub)
        out = self.model_copy(update=update)
        out._source = self._source
        return out


PipelineConfig = pydantic.create_model(
    "PipelineConfig",
    __base__=_PipelineConfigBase,
    __module__=__name__,
    __doc__="""A whole pipeline: ``[library]``, one table per slot of :data:`STAGE_SLOTS`, ``[output]``.

    The fields are derived from :data:`~recogpose_core.STAGE_SLOTS` (the schema's defaults
    are the paper's plugins). Missing tables of a mapping given to :func:`parse_config` take
    those defaults. A config *file* is first merged onto its ``extends`` chain, which starts
    from :data:`DEFAULT_PRESET` when the file names none (:func:`read_config_data`).
    """,
    **{slot.name: _slot_field(slot) for slot in _TOP_SLOTS},
    output=(OutputSection, pydantic.Field(default_factory=OutputSection,
                                          description="[output]: the skeleton joints_3d are written on.")),
)


def slots_markdown(catalog: Catalog, *, distribution: str = "recogpose") -> str:
    """The docs' table of config tables (docs/config.md), derived from :data:`STAGE_SLOTS`.

    ``distribution``: whose plugins are listed as the built-in alternatives.
    """
    rows = ["| table | stage kind | default plugin | alternatives (built in) | what it does |",
            "|---|---|---|---|---|",
            "| `[library]` | (library build settings) | | | how `recogpose library build` selects and renders poses |"]
    for slot in STAGE_SLOTS:
        table = f"`[{slot.table}.<key>]`" if slot.keyed else f"`[{slot.table}]`"
        kind = f"{slot.kind} (one per key)" if slot.keyed else slot.kind
        others = [n for n in catalog.names(slot.kind)
                  if n not in slot.default and catalog.entry(slot.kind, n).distribution == distribution]
        alts = ", ".join(f"`{n}`" for n in others)
        if slot.keyed:
            alts = (alts + ", " if alts else "") + "any installed " + slot.kind
        default = ", ".join(f"`{n}`" for n in slot.default)
        rows.append(f"| {table} | {kind} | {default} | {alts} | {slot.summary} |")
    rows.append("| `[output]` | (output settings) | | | the skeleton `joints_3d` are written on: keys `bone_lengths`, "
                "`subject_height_cm`, `skeleton` (docs/formats.md) |")
    return "\n".join(rows) + "\n"


# ---------------------------------------------------------------- error messages

_TOP_TABLES = ("library",) + tuple(slot.table for slot in _TOP_SLOTS) + ("output",)


def _split_loc(loc: tuple) -> tuple[str, list]:
    """Split a pydantic location of the pipeline schema into (table, key path)."""
    loc = list(loc)
    if not loc or loc[0] not in _TOP_TABLES:
        return "", loc
    n = 1
    for slot in STAGE_SLOTS:  # a slot's table, plus its key for a keyed slot ([features.<key>])
        parts = slot.table.split(".")
        if loc[: len(parts)] == parts:
            n = max(n, min(len(loc), len(parts) + slot.keyed))
    return ".".join(str(x) for x in loc[:n]), loc[n:]


def _join(source: str, messages: list[str]) -> str:
    shown = messages[:3]
    more = f" (and {len(messages) - 3} more)" if len(messages) > 3 else ""
    return f"{source}: " + "; ".join(shown) + more


def _schema_error(source: str, exc: pydantic.ValidationError) -> ConfigError:
    msgs = []
    for err in exc.errors():
        table, key = _split_loc(tuple(err.get("loc", ())))
        if table == "library":
            allowed = list(LibrarySection.model_fields)
        elif table == "output":
            allowed = list(OutputSection.model_fields)
        elif table:
            allowed = ["plugin"]
        else:
            allowed = list(_TOP_TABLES) + ["extends"]
        msgs.append(describe_error(err, table=table, key=key, allowed=allowed, tables=_TOP_TABLES))
    return ConfigError(_join(source, msgs))


# ---------------------------------------------------------------- reading, extends

def _read_toml(path: Path) -> dict[str, Any]:
    try:
        raw = read_regular_file(path, max_bytes=MAX_CONFIG_BYTES)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}; give an existing .toml file or --preset NAME") from None
    except NotRegularFile as exc:
        raise ConfigError(f"{path} is {exc}, not a config file; give a .toml config file") from None
    except FileTooLarge as exc:
        raise ConfigError(f"{path}: too large for a config ({exc}); give a .toml config file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc.reason}); a config must be a UTF-8 TOML file") from None
    return loads_toml(text.removeprefix("\ufeff"), source=str(path))  # a BOM (Windows editors) is no content


def loads_toml(text: str, *, source: str) -> dict[str, Any]:
    """Parse TOML text of a config; every failure is one ConfigError line.

    Parameters
    ----------
    text : str
    source : str
        Named in error messages (the file).

    Raises
    ------
    ConfigError
        Not valid TOML, or tables and arrays nested deeper than :data:`MAX_CONFIG_DEPTH`
        (Python's parser would end in a RecursionError long before a real config's depth).
    """
    deep = f"{source}: tables or arrays nested more than {MAX_CONFIG_DEPTH} levels deep; a config nests a few levels"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(deep) from None
    if _depth(data) > MAX_CONFIG_DEPTH:
        raise ConfigError(deep)
    return data


def _depth(value: Any) -> int:
    """Nesting depth of dicts and lists (iterative: safe on any depth)."""
    deepest, todo = 0, [(value, 0)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d + 1)
            todo.extend((c, d + 1) for c in (v.values() if isinstance(v, dict) else v))
    return deepest


def list_presets() -> tuple[str, ...]:
    """Names of the presets shipped in ``recogpose_registry/presets/`` (sorted)."""
    root = importlib.resources.files(_PRESET_PACKAGE)
    return tuple(sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml")))


def _preset_text(name: str, *, origin: str) -> str:
    if not isinstance(name, str) or "/" in name or "\\" in name or name not in list_presets():
        presets = list_presets()
        raise ConfigError(f"{origin}no preset named {name!r}{did_you_mean(name, presets)}; presets: {', '.join(presets)}")
    return importlib.resources.files(_PRESET_PACKAGE).joinpath(f"{name}.toml").read_text(encoding="utf-8")


def _other_plugin(old: Mapping, new: Mapping) -> bool:
    return "plugin" in new and new.get("plugin") != old.get("plugin")


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``over`` into ``base`` (tables merge key by key, other values replace).

    A stage table whose ``plugin`` differs from the base's replaces the base table
    entirely (the old plugin's params would not fit the new plugin).
    """
    return deep_merge(base, over, replaces=_other_plugin)


def _resolve_extends(data: dict[str, Any], *, source: str, base_dir: Path | None, chain: tuple[str, ...],
                     default_parent: str | None = DEFAULT_PRESET) -> dict[str, Any]:
    """Merge ``data`` onto its ``extends`` chain.

    A config file without ``extends`` extends ``default_parent`` (:data:`DEFAULT_PRESET`;
    None for the presets, whose root ``howe2008`` extends nothing). Its ``[features]``, if
    given, then replace the preset's set instead of adding to it (docs/config.md).
    """
    data = dict(data)
    parent = data.pop("extends", None)
    if parent is None:
        if default_parent is None:
            return data
        base = _resolve_extends({"extends": default_parent}, source=source, base_dir=None, chain=chain)
        if "features" in data:
            base.pop("features", None)
        return _merge(base, data)
    origin = f"{source}: extends = {parent!r}: "
    if not isinstance(parent, str) or not parent:
        raise ConfigError(f"{source}: extends must be a preset name or a .toml path, got {parent!r}")
    if parent.endswith(".toml") or "/" in parent or os.sep in parent:
        path = Path(parent)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        ident = str(path.resolve())
        if ident in chain:
            raise ConfigError(f"{origin}circular extends ({' -> '.join(chain + (ident,))})")
        try:
            parent_data = _read_toml(path)
        except ConfigError as exc:
            raise ConfigError(f"{origin}{exc}") from None
        parent_data = _absolute_clips(parent_data, path.parent)
        resolved = _resolve_extends(parent_data, source=str(path), base_dir=path.parent, chain=chain + (ident,),
                                    default_parent=default_parent)
    else:
        ident = f"preset:{parent}"
        if ident in chain:
            raise ConfigError(f"{origin}circular extends ({' -> '.join(chain + (ident,))})")
        parent_data = loads_toml(_preset_text(parent, origin=origin), source=f"preset {parent}")
        resolved = _resolve_extends(parent_data, source=f"preset {parent}", base_dir=None, chain=chain + (ident,),
                                    default_parent=None)
    return _merge(resolved, data)


def _absolute_clips(data: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    """Make relative clip paths in ``[library] clips`` (and ``[output] skeleton``) relative to the config file."""
    out = data.get("output")
    if isinstance(out, Mapping) and isinstance(out.get("skeleton"), str) and out["skeleton"]:
        if not Path(out["skeleton"]).is_absolute():
            data = {**data, "output": {**out, "skeleton": str((base_dir / out["skeleton"]).resolve())}}
    lib = data.get("library")
    if not isinstance(lib, Mapping) or not isinstance(lib.get("clips"), list):
        return data
    clips = [
        c if not isinstance(c, str) or c.startswith("bundled:") or Path(c).is_absolute() else str((base_dir / c).resolve())
        for c in lib["clips"]
    ]
    return {**data, "library": {**lib, "clips": clips}}


# ---------------------------------------------------------------- step 1

def parse_config(data: Mapping[str, Any], *, source: str = "config") -> PipelineConfig:
    """Step 1: check a config mapping (``extends`` already resolved) against the pipeline schema.

    Parameters
    ----------
    data : Mapping
        Parsed TOML.
    source : str
        Named in error messages (``"config.toml"``).

    Raises
    ------
    ConfigError
        Unknown table or key, wrong type, missing ``plugin``; one line.
    """
    if "extends" in data:
        raise ConfigError(f"{source}: 'extends' must be resolved before parse_config; use read_config_data/load_config_file")
    try:
        cfg = PipelineConfig.model_validate(dict(data))
    except pydantic.ValidationError as exc:
        raise _schema_error(source, exc) from None
    cfg._source = source
    return cfg


def read_config_data(path: str | os.PathLike, *, base: str | None = DEFAULT_PRESET) -> dict[str, Any]:
    """Read a TOML config file and resolve its ``extends`` chain (no validation).

    Parameters
    ----------
    path : str or os.PathLike
        Relative clip paths and relative ``extends`` paths are taken relative to the file.
    base : str or None, keyword-only
        Preset a file without ``extends`` (an empty file too) starts from, default
        :data:`DEFAULT_PRESET`; None reads such a file alone (missing tables then take the
        schema's defaults, the paper's plugins with their defaults).
    """
    path = Path(path)
    data = _absolute_clips(_read_toml(path), path.parent)
    return _resolve_extends(data, source=str(path), base_dir=path.parent, chain=(str(path.resolve()),),
                            default_parent=base)


def load_config_file(path: str | os.PathLike, *, base: str | None = DEFAULT_PRESET) -> PipelineConfig:
    """Read and check (step 1) a config file; see :func:`resolve_config` for step 2.

    ``base``: see :func:`read_config_data`.
    """
    return parse_config(read_config_data(path, base=base), source=str(path))


def load_preset(name: str) -> PipelineConfig:
    """Read and check (step 1) a preset shipped with recogpose (see :func:`list_presets`)."""
    source = f"preset {name}"
    data = loads_toml(_preset_text(name, origin=""), source=source)
    data = _resolve_extends(data, source=source, base_dir=None, chain=(f"preset:{name}",), default_parent=None)
    return parse_config(data, source=source)


# ---------------------------------------------------------------- step 2

def _check_bundled(cfg: PipelineConfig) -> None:
    from recogpose_core import bundled_clip_path

    for i, clip in enumerate(cfg.library.clips):
        if clip.startswith("bundled:"):
            try:
                bundled_clip_path(clip[len("bundled:"):])
            except (RecogposeError, KeyError, FileNotFoundError, ValueError) as exc:
                msg = exc.args[0] if exc.args else exc
                raise ConfigError(f"{cfg.source}: [library] clips[{i}] = {clip!r}: {msg}") from None


class _TableError(Exception):
    """One table's problems (messages without the source prefix)."""

    def __init__(self, messages: list[str]):
        super().__init__("; ".join(messages))
        self.messages = messages


def _resolve_table(table_name: str, kind: str, table: StageTable, catalog: Catalog) -> StageTable:
    try:
        cls = catalog.get(kind, table.plugin)
    except PluginError as exc:
        raise _TableError([f"[{table_name}] plugin = {table.plugin!r}: {exc}"]) from None
    model = cls.Params
    try:
        params = model(**decode_none(model, table.params))
    except pydantic.ValidationError as exc:
        raise _TableError(param_errors(exc, model, table=table_name, keys=("plugin",),
                                       context=f" for plugin {table.plugin!r}")) from None
    out = StageTable(plugin=table.plugin, **encode_none(model, params.model_dump(mode="python")))
    out._validated = params
    return out


NONE_STRING = "none"
"""How a config writes None (TOML has no null): ``facing_limit_deg = "none"``."""


def _none_means_none(field) -> bool:
    """True if a params field accepts None and does not accept the string ``"none"`` itself."""
    adapter = pydantic.TypeAdapter(field.annotation)
    try:
        adapter.validate_python(None)
    except pydantic.ValidationError:
        return False
    try:
        adapter.validate_python(NONE_STRING)
    except pydantic.ValidationError:
        return True
    return False


def _nested_model(field) -> type[pydantic.BaseModel] | None:
    ann = getattr(field, "annotation", None)
    return ann if isinstance(ann, type) and issubclass(ann, pydantic.BaseModel) else None


def decode_none(model: type[pydantic.BaseModel], params: Mapping[str, Any]) -> dict[str, Any]:
    """Params as read from TOML -> as the plugin takes them: ``"none"`` becomes None.

    Only for fields that accept None and would reject the string ``"none"`` (so a field
    whose legal values include the string is never changed); nested tables recurse.
    """
    out = dict(params)
    for key, value in params.items():
        field = model.model_fields.get(key)
        if field is None:
            continue
        sub = _nested_model(field)
        if sub is not None and isinstance(value, Mapping):
            out[key] = decode_none(sub, value)
        elif isinstance(value, str) and value == NONE_STRING and _none_means_none(field):
            out[key] = None
    return out


def encode_none(model: type[pydantic.BaseModel], params: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`decode_none` for writing: None becomes ``"none"`` where that reads back."""
    out = dict(params)
    for key, value in params.items():
        field = model.model_fields.get(key)
        if field is None:
            continue
        sub = _nested_model(field)
        if sub is not None and isinstance(value, Mapping):
            out[key] = encode_none(sub, value)
        elif value is None and _none_means_none(field):
            out[key] = NONE_STRING
    return out


def resolve_config(cfg: PipelineConfig, catalog: Catalog) -> PipelineConfig:
    """Step 2: validate every stage table against its plugin's ``Params``; fill in defaults.

    Parameters
    ----------
    cfg : PipelineConfig
        From :func:`parse_config`, :func:`load_config_file` or :func:`load_preset`.
    catalog : Catalog

    Returns
    -------
    PipelineConfig
        The resolved config: every stage table holds all params of its plugin (defaults
        included), so writing it records exactly what ran.

    Raises
    ------
    ConfigError
        Unknown plugin (lists the available ones), unknown or invalid param (names the
        table, the key and the allowed keys), unknown bundled clip. All tables are
        checked; the one-line message reports the first three problems.
    """
    _check_bundled(cfg)
    errors: list[str] = []
    done: dict[str, StageTable] = {}
    for table_name, kind, table in cfg.stage_tables():
        try:
            done[table_name] = _resolve_table(table_name, kind, table, catalog)
        except _TableError as exc:
            errors += exc.messages
    if errors:
        raise ConfigError(_join(cfg.source, errors))
    out = cfg.with_tables(done)
    out._resolved = True
    return out


# ---------------------------------------------------------------- writing

def _toml_ready(value: Any, *, path: str, nulls: list[str]) -> Any:
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if v is None:
                nulls.append(f"{path}.{k}" if path else str(k))
                continue
            out[str(k)] = _toml_ready(v, path=f"{path}.{k}" if path else str(k), nulls=nulls)
        return out
    if isinstance(value, (list, tuple)):
        return [_toml_ready(v, path=path, nulls=nulls) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def config_to_dict(cfg: PipelineConfig) -> tuple[dict[str, Any], list[str]]:
    """The config as TOML-ready nested dicts, and the dotted keys whose value is None.

    TOML has no null: None values are left out (the second return value lists them).
    """
    nulls: list[str] = []
    raw = cfg.model_dump(mode="python")
    return _toml_ready(raw, path="", nulls=nulls), nulls


def dumps_config(cfg: PipelineConfig, *, header: str | None = None) -> str:
    """TOML text of a config (comment header first; None values listed as comments)."""
    data, nulls = config_to_dict(cfg)
    lines = []
    head = header if header is not None else (
        f"recogpose pipeline config ({'resolved: all params' if cfg.resolved else 'as given'}) from {cfg.source}"
    )
    lines += [f"# {h}" for h in head.splitlines()]
    if nulls:
        lines.append("# params set to None (TOML has no null; not written): " + ", ".join(nulls))
    return "\n".join(lines) + "\n\n" + tomli_w.dumps(data)


def write_config(cfg: PipelineConfig, path: str | os.PathLike, *, header: str | None = None) -> Path:
    """Write :func:`dumps_config` text to ``path`` atomically (temp file, then rename)."""
    path = Path(path)
    text = dumps_config(cfg, header=header)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, text.encode("utf-8"))
    return path
