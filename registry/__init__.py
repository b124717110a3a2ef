"""recogpose registry: plugin discovery, pipeline config and presets, the ``recogpose`` CLI.

Plugins are found only through the entry-point group ``recogpose.plugins``; nothing is
loaded when this package is imported (call :func:`load_catalog`). See docs/config.md and
docs/writing-plugins.md.
"""

from importlib.metadata import PackageNotFoundError as _PNF
from importlib.metadata import version as _version

from ._assemble import (
    DEFAULT_PRESET,
    Pipeline,
    add_config_arguments,
    build_pipeline,
    build_stage,
    config_from_args,
    load_pipeline_config,
    motion_source_for,
    pipeline_from_args,
    resolved_config_path,
    write_resolved_config,
)
from ._catalog import Catalog, CatalogEntry, build_catalog, load_catalog
from ._config import (
    NONE_STRING,
    LibrarySection,
    PipelineConfig,
    StageTable,
    config_to_dict,
    decode_none,
    dumps_config,
    encode_none,
    list_presets,
    load_config_file,
    load_preset,
    parse_config,
    read_config_data,
    resolve_config,
    write_config,
)
from ._manager import DiscoveredEntryPoint, RecogposePluginManager, discover_entry_points, make_plugin_manager

try:
    __version__ = _version("recogpose")
except _PNF:  # pragma: no cover - running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    "make_plugin_manager", "discover_entry_points", "DiscoveredEntryPoint", "RecogposePluginManager",
    "Catalog", "CatalogEntry", "build_catalog", "load_catalog",
    "PipelineConfig", "LibrarySection", "StageTable",
    "parse_config", "read_config_data", "load_config_file", "load_preset", "list_presets", "resolve_config",
    "config_to_dict", "dumps_config", "write_config", "NONE_STRING", "decode_none", "encode_none",
    "DEFAULT_PRESET", "Pipeline", "build_pipeline", "build_stage", "load_pipeline_config",
    "add_config_arguments", "config_from_args", "pipeline_from_args", "resolved_config_path",
    "write_resolved_config", "motion_source_for",
]
