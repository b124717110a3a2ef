"""``recogpose library build`` and ``recogpose library info``: pose libraries (section 2.2).

``build`` reads the ``[library]`` table (clips, d_l, d_n, n_views, fps, n_points and the
``[library.renderer]`` plugin) and the ``[features.*]`` tables of a config or preset, builds
the library (resumable; see docs/library.md) and writes the resolved config next to it
(``<out>/config.toml``). ``info`` prints sizes, parameters and |L| per clip, and can draw a
contact sheet of stored silhouettes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from recogpose_core import ConfigError, PoseLibrary, bundled_clip_path, build_library
from recogpose_core.parallel import EXECUTOR_NAMES, make_executor
from recogpose_core.io import not_regular_reason
from recogpose_core.library import is_library_dir
from recogpose_core.io import check_output_dir, write_figure_atomic

from ._assemble import DEFAULT_PRESET, build_stage, motion_source_for, write_resolved_config
from ._catalog import load_catalog
from ._config import StageTable, dumps_config, load_config_file, load_preset, resolve_config

__all__ = ["register", "add_executor_arguments", "resolve_clip", "library_summary", "contact_sheet"]


def add_executor_arguments(p) -> None:
    """``--executor local|dask`` and ``--scheduler tcp://host:port`` (docs/scale-out.md)."""
    p.add_argument("--executor", choices=EXECUTOR_NAMES, default="local",
                   help="where the parallel jobs run: local processes (default) or a Dask cluster")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="Dask scheduler address (tcp://host:port); with --executor dask and no address a "
                   "LocalCluster of --workers processes is started")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "library",
        help="build and inspect pose libraries",
        description="Build a pose library from motion capture (section 2.2) or describe one.",
    )
    sub = p.add_subparsers(dest="library_command", metavar="{build,info}")
    sub.required = True

    b = sub.add_parser(
        "build",
        help="render a pose library from the [library] and [features.*] tables of a config",
        description="Select poses from the clips (d_l), render every pose at n_views azimuths, store "
        "boundaries, chain codes, feature descriptors, low-res part/depth maps and neighbour lists "
        "(d_n). An interrupted build resumes from <out>.partial when rerun with the same inputs.",
    )
    group = b.add_mutually_exclusive_group()
    group.add_argument("--config", metavar="FILE", help="pipeline config (TOML, see docs/config.md)")
    group.add_argument("--preset", metavar="NAME", default=None,
                       help=f"named preset (default: {DEFAULT_PRESET}; `recogpose config list`)")
    b.add_argument("--out", required=True, metavar="DIR", help="library directory to create")
    b.add_argument("--workers", type=int, default=None, metavar="N",
                   help="rendering processes (default 1 locally; a Dask LocalCluster defaults to the CPU count)")
    add_executor_arguments(b)
    b.add_argument("--renderer", metavar="NAME", default=None,
                   help="draw the library with this renderer plugin (e.g. raster), keeping the view params of [library.renderer] it also has")
    b.add_argument("--overwrite", action="store_true", help="replace an existing library at --out")
    b.add_argument("--restart", action="store_true", help="ignore an unfinished build in <out>.partial")
    b.add_argument("--quiet", action="store_true", help="no progress output")
    b.set_defaults(func=run_build)

    i = sub.add_parser("info", help="sizes, parameters and |L| per clip of a library",
                       description="Describe a pose library; --sheet draws stored silhouettes.")
    i.add_argument("path", metavar="PATH", help="library directory")
    i.add_argument("--sheet", metavar="PNG", default=None,
                   help="write a contact sheet of sample silhouettes (rebuilt from the stored chain codes)")
    i.add_argument("--no-verify", action="store_true", help="skip the checksum verification")
    i.set_defaults(func=run_info)


# ------------------------------------------------------------------ build

def resolve_clip(spec: str) -> Path:
    """``"bundled:<name>"`` -> the bundled file; anything else is a path (must exist)."""
    if spec.startswith("bundled:"):
        return bundled_clip_path(spec[len("bundled:"):])
    path = Path(spec)
    try:
        kind = not_regular_reason(path.stat().st_mode)
    except OSError:
        raise ConfigError(f"[library] clips: {spec} does not exist (use a file path or bundled:<name>)") from None
    if kind is not None:
        raise ConfigError(f"[library] clips: {spec} is {kind}, not a motion-capture file; give a .bvh or .amc file")
    return path


def _resolve_for_library(cfg, catalog):
    """The config resolved for a library build.

    The tables a library depends on (``[library.renderer]``, ``[features.*]``) must resolve;
    the others (segmenter, retriever, ...) do not enter the library, so when one of their
    plugins is not installed the config is written with those tables as given.
    """
    source = cfg.source

    def resolved_table(kind, table, where):
        stage = build_stage(catalog, kind, table, where=f"{source}: [{where}]")  # validates the params
        return StageTable(plugin=table.plugin, **stage.params.model_dump(mode="json"))

    renderer = resolved_table("library_renderer", cfg.library.renderer, "library.renderer")
    features = {k: resolved_table("feature", t, f"features.{k}") for k, t in cfg.features.items()}
    try:
        return resolve_config(cfg, catalog)
    except ConfigError:
        out = cfg.model_copy(update={"library": cfg.library.model_copy(update={"renderer": renderer}),
                                     "features": features})
        out._source = f"{source} (library tables resolved; other stages as given)"
        return out


def run_build(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    check_output_dir(args.out, command="library build", inputs=[args.config], overwrite=args.overwrite,
                     recognise=is_library_dir)
    catalog = load_catalog()
    if args.config is not None:
        cfg = load_config_file(args.config)
    else:
        cfg = load_preset(args.preset or DEFAULT_PRESET)
    if args.renderer is not None:
        source = cfg.source
        # the view (size, scale, pelvis row, body) is the preset's, whichever renderer draws it:
        # keep the params the new plugin also declares (the raster's own default scale clips
        # the ASF skeleton's feet)
        fields = (catalog.get("library_renderer", args.renderer).Params.model_fields
                  if ("library_renderer", args.renderer) in catalog else {})  # unknown: the resolve names it
        kept = {k: v for k, v in cfg.library.renderer.params.items() if k in fields}
        cfg = cfg.model_copy(update={"library": cfg.library.model_copy(
            update={"renderer": StageTable(plugin=args.renderer, **kept)})})
        cfg._source = f"{source} with --renderer {args.renderer}"
    cfg = _resolve_for_library(cfg, catalog)
    lib_cfg = cfg.library
    renderer = build_stage(catalog, "library_renderer", lib_cfg.renderer, where=f"{cfg.source}: [library.renderer]")
    features = {k: build_stage(catalog, "feature", t, where=f"{cfg.source}: [features.{k}]")
                for k, t in cfg.features.items()}
    paths = [resolve_clip(spec) for spec in lib_cfg.clips]
    check_output_dir(args.out, command="library build", inputs=paths, overwrite=args.overwrite,
                     recognise=is_library_dir)
    out = Path(args.out)
    clips = [motion_source_for(path, catalog).read(path) for path in paths]
    with make_executor(args.executor, workers=args.workers, scheduler=args.scheduler) as executor:
        if not args.quiet:
            print(f"  executor: {executor.describe()}")
        lib = build_library(
            clips, renderer=renderer, features=features, out=out,
            d_l=lib_cfg.d_l, d_n=lib_cfg.d_n, n_views=lib_cfg.n_views, fps=lib_cfg.fps, n_points=lib_cfg.n_points,
            skeleton=lib_cfg.skeleton, executor=executor, progress=not args.quiet, resume=not args.restart, overwrite=args.overwrite,
            extra_manifest={"config_source": cfg.source, "config_toml": dumps_config(cfg)},
        )
    written = write_resolved_config(cfg, out)
    if not args.quiet:
        print(library_summary(lib))
        print(f"resolved config: {written}")
    return 0


# ------------------------------------------------------------------ info

def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} GB"  # pragma: no cover


def library_summary(lib: PoseLibrary) -> str:
    """Human-readable description of a library (``recogpose library info``)."""
    m = lib.info
    p = m.params
    renderer = m.renderer.plugin if m.renderer else "?"
    rparams = m.renderer.params if m.renderer else {}
    lines = [
        f"pose library {lib.path}",
        f"  format {m.format} v{m.format_version}, built by recogpose {m.recogpose_version} on {m.created_utc}",
        f"  |L| = {lib.n_poses} poses x {lib.n_views} views = {lib.n_entries} entries, "
        f"{lib.n_points} boundary points per view",
        f"  d_l = {p.d_l if p.d_l is not None else float('nan'):g}, d_n = {p.d_n:g} units; fps = {p.fps:g}; "
        f"cm per unit = {lib.cm_per_unit:.4f}; skeleton {lib.skeleton}",
        f"  renderer: {renderer}  " + ", ".join(f"{k}={v}" for k, v in rparams.items() if not isinstance(v, dict)),
        "  features: " + ", ".join(f"{k} ({v.plugin}, shape {tuple(v.shape)})" for k, v in m.features.items()),
        f"  neighbour pairs (D_psi < d_n): {lib.nbr_indices.shape[0]} "
        f"(mean {lib.nbr_indices.shape[0] / max(lib.n_poses, 1):.1f} per pose)",
        f"  low-res maps: {m.lowres.size}^2, {m.lowres.scale:.4f} px/unit"
        + (f", window +-{m.lowres.half_extent_units:.1f} units" if m.lowres.half_extent_units is not None else ""),
        "  clips:",
    ]
    for c in m.clips:
        lines.append(f"    {c.name:<16} |L| = {c.n_selected!s:>5} of {c.n_frames_resampled!s:>5} frames "
                     f"({c.n_frames} at {c.fps:g} fps)  sha256 {str(c.sha256)[:12]}" if c.fps is not None else
                     f"    {c.name:<16} |L| = {c.n_selected!s:>5}")
    rep = m.build_report
    if rep:
        lines.append(f"  build: {rep.get('seconds')} s with {rep.get('workers')} worker(s), "
                     f"{rep.get('chunks_total')} chunks ({rep.get('chunks_reused')} reused from an interrupted run)")
    total = sum(a.bytes or 0 for a in m.arrays.values())
    lines.append(f"  arrays: {_bytes(total)} in {len(m.arrays)} files")
    for name, a in sorted(m.arrays.items(), key=lambda kv: -(kv[1].bytes or 0)):
        lines.append(f"    {name:<26} {str(a.dtype):<8} {str(tuple(a.shape)):<18} {_bytes(a.bytes or 0):>9}")
    return "\n".join(lines)


def contact_sheet(lib: PoseLibrary, path, *, n_poses: int = 6, n_views: int = 6) -> Path:
    """PNG of sample silhouettes: rows = poses spread over the library, columns = azimuths.

    Each silhouette is the polygon of the entry's boundary rebuilt from its stored chain
    code (:meth:`PoseLibrary.contour_units`), filled; the stored evenly spaced boundary points
    are dotted on top (the first, topmost one in red) to show they agree.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    poses = np.unique(np.linspace(0, lib.n_poses - 1, min(n_poses, lib.n_poses)).round().astype(int))
    views = np.unique(np.linspace(0, lib.n_views, min(n_views, lib.n_views), endpoint=False).astype(int))
    fig, axes = plt.subplots(len(poses), len(views), figsize=(1.6 * len(views), 2.2 * len(poses)), squeeze=False)
    pts_all = lib.boundary_points
    lim = float(np.abs(pts_all[lib.entry_id(poses[:, None], views[None, :]).ravel()]).max()) * 1.05
    clip_names = lib.clip_names
    for r, p in enumerate(poses):
        for c, v in enumerate(views):
            ax = axes[r, c]
            e = int(lib.entry_id(p, v))
            poly = lib.contour_units(e)
            ax.fill(poly[:, 0], poly[:, 1], color="0.25", lw=0)
            pts = pts_all[e]
            ax.plot(pts[:, 0], pts[:, 1], ".", color="tab:orange", ms=1.5)
            ax.plot(pts[0, 0], pts[0, 1], "o", color="tab:red", ms=3)
            ax.set_xlim(-lim, lim)
            ax.set_ylim(-lim, lim)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"az {float(lib.azimuths_deg[v]):g}", fontsize=8)
            if c == 0:
                ax.set_ylabel(f"{clip_names[int(lib.clip_index[p])]}\nframe {int(lib.frame_index[p])}", fontsize=7)
    fig.suptitle(f"{lib.path.name}: {lib.n_poses} poses x {lib.n_views} views (chain-code silhouettes, "
                 f"boundary points; red = first)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_figure_atomic(fig, path, dpi=110)


def run_info(args: argparse.Namespace) -> int:
    lib = PoseLibrary.open(args.path, verify=not args.no_verify)
    print(library_summary(lib))
    if args.sheet:
        print(f"contact sheet: {contact_sheet(lib, args.sheet)}")
    return 0
