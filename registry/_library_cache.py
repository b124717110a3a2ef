"""Build a library from a pipeline config, or reuse a cached one (demo and benchmarks)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from recogpose_core import LibraryError
from recogpose_core.library import PoseLibrary
from recogpose_core.library import build_library

from ._assemble import build_stage, motion_source_for, write_resolved_config
from ._catalog import Catalog, load_catalog
from ._config import PipelineConfig

__all__ = ["library_key", "build_library_from_config", "cached_library"]


def library_key(cfg: PipelineConfig) -> str:
    """Fingerprint of everything a library depends on: [library], its renderer, features."""
    from recogpose_core.library import LIBRARY_FORMAT_VERSION

    from . import __version__

    lib = cfg.library.model_dump(mode="json")
    if lib.get("skeleton") == "cmu_bvh":
        del lib["skeleton"]  # the default skeleton keeps the keys of libraries built before it was a setting
    record = {
        "format": LIBRARY_FORMAT_VERSION,
        "recogpose": __version__,
        "library": lib,
        "features": {k: t.model_dump(mode="json") for k, t in cfg.features.items()},
    }
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


def build_library_from_config(
    cfg: PipelineConfig,
    out,
    *,
    catalog: Catalog | None = None,
    clips: list | None = None,
    workers: int = 1,
    progress: bool = True,
    resume: bool = True,
    overwrite: bool = False,
) -> PoseLibrary:
    """Build the library a (resolved) config describes; the resolved config goes beside it.

    ``clips`` (MotionClip objects) replaces reading ``[library] clips`` when given.
    """
    from ._cmd_library import resolve_clip
    from ._config import dumps_config

    catalog = load_catalog() if catalog is None else catalog
    lib_cfg = cfg.library
    renderer = build_stage(catalog, "library_renderer", lib_cfg.renderer, where=f"{cfg.source}: [library.renderer]")
    features = {k: build_stage(catalog, "feature", t, where=f"{cfg.source}: [features.{k}]") for k, t in cfg.features.items()}
    if clips is None:
        clips = []
        for spec in lib_cfg.clips:
            path = resolve_clip(spec)
            clips.append(motion_source_for(path, catalog).read(path))
    out = Path(out)
    lib = build_library(
        clips, renderer=renderer, features=features, out=out,
        d_l=lib_cfg.d_l, d_n=lib_cfg.d_n, n_views=lib_cfg.n_views, fps=lib_cfg.fps, n_points=lib_cfg.n_points,
        skeleton=lib_cfg.skeleton,
        workers=workers, progress=progress, resume=resume, overwrite=overwrite,
        extra_manifest={"config_source": cfg.source, "config_toml": dumps_config(cfg)},
    )
    write_resolved_config(cfg, out)
    return lib


def cached_library(cfg: PipelineConfig, cache_dir, *, workers: int = 2, progress: bool = True, catalog: Catalog | None = None) -> tuple[PoseLibrary, bool]:
    """The library of ``cfg`` from ``cache_dir/libraries/<key>``, built there if missing.

    Returns ``(library, reused)``. A cached library that no longer opens (older format,
    corrupt) is rebuilt.
    """
    path = Path(cache_dir) / "libraries" / library_key(cfg)
    if path.is_dir():
        try:
            return PoseLibrary.open(path), True
        except LibraryError:
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    lib = build_library_from_config(cfg, path, catalog=catalog, workers=workers, progress=progress, overwrite=True)
    return lib, False
