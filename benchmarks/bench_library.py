"""Benchmark: build the pose library from the 10 bundled CMU clips at the paper's settings.

Section 2.2: d_L = 4 units, n_A = 36 azimuths, flow from the predecessor at 60 Hz, the three
retrieval features (turning angle, half-chamfer, flow moments), neighbour lists d_N = 12.
Reports |L| per clip and in total, entries, bytes on disk, and build time per renderer and
worker count, with the CPU time split by stage (render, boundary, each feature, packing).

``--limit-poses N`` (per renderer, e.g. ``pyrender=120``) builds from a prefix of every clip
holding about N library poses and extrapolates the full build time linearly in the number of
entries; the table says so. Writes ``docs/bench/library.md`` (unless ``--no-write``).

    python benchmarks/bench_library.py                          # raster x {1,2}, pyrender x 1 (limited)
    python benchmarks/bench_library.py --renderers raster --workers 2
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path


from recogpose_core import build_library, bundled_clip_path, cm_per_unit, list_bundled_clips, select_clip_poses
from recogpose_core.io import write_bytes_atomic
from recogpose_registry._assemble import build_stage
from recogpose_registry._catalog import load_catalog
from recogpose_registry._config import StageTable

REPO = Path(__file__).resolve().parents[1]
OUT_MD = REPO / "docs" / "bench" / "library.md"
FEATURES = ("turning_angle", "half_chamfer", "flow_moments")


def _parse_limits(values: list[str]) -> dict[str, int]:
    out = {}
    for v in values:
        name, _, n = v.partition("=")
        if not n:
            raise SystemExit(f"--limit-poses wants RENDERER=N (e.g. pyrender=120), got {v!r}")
        out[name] = int(n)
    return out


def _prefix(clip, frames: int):
    frames = max(2, min(len(clip), frames))
    return dataclasses.replace(clip, positions=clip.positions[:frames], rotations=clip.rotations[:frames],
                               canonical=clip.canonical[:frames])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--renderers", default="raster,pyrender", help="comma-separated renderer plugins")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (raster)")
    ap.add_argument("--pyrender-workers", default="1", help="worker counts for pyrender")
    ap.add_argument("--limit-poses", action="append", default=["pyrender=150"], metavar="RENDERER=N",
                    help="build that renderer on about N poses and extrapolate (default pyrender=150); "
                         "RENDERER=0 builds it in full")
    ap.add_argument("--d-l", type=float, default=4.0)
    ap.add_argument("--n-views", type=int, default=36)
    ap.add_argument("--keep", metavar="DIR", default=None, help="keep the built libraries under DIR")
    ap.add_argument("--no-write", action="store_true", help=f"do not write {OUT_MD.relative_to(REPO)}")
    args = ap.parse_args(argv)
    limits = _parse_limits(args.limit_poses)
    catalog = load_catalog()
    source = catalog.get("motion_source", "bvh")()
    names = list_bundled_clips(source="bvh")
    clips = [source.read(bundled_clip_path(n)) for n in names]

    t0 = time.perf_counter()
    sels = [select_clip_poses(c, d_l=args.d_l, fps=60.0) for c in clips]
    t_sel = time.perf_counter() - t0
    n_sel = {n: int(s.frames.size) for n, s in zip(names, sels)}
    total = sum(n_sel.values())
    print(f"|L| per clip (d_l = {args.d_l:g} units, 60 Hz), selection {t_sel:.2f} s:")
    for c, s in zip(clips, sels):
        print(f"  {c.name:<8} {s.frames.size:>5} of {s.n_frames:>4} frames")
    print(f"  total    {total:>5} poses -> {total * args.n_views} entries")

    features = {k: build_stage(catalog, "feature", StageTable(plugin=k)) for k in FEATURES}
    rows = []
    keep = Path(args.keep) if args.keep else None
    work = Path(tempfile.mkdtemp(prefix="bench_library_"))
    try:
        for rname in [r for r in args.renderers.split(",") if r]:
            renderer = build_stage(catalog, "library_renderer", StageTable(plugin=rname))
            wlist = args.pyrender_workers if rname == "pyrender" else args.workers
            limit = limits.get(rname, 0)
            use = clips
            if limit and limit < total:
                frac = limit / total
                use = [_prefix(c, math.ceil(frac * len(c))) for c in clips]
            for w in [int(x) for x in wlist.split(",") if x]:
                out = (keep or work) / f"lib_{rname}_w{w}"
                if out.exists():
                    shutil.rmtree(out)
                print(f"\nbuilding with {rname}, {w} worker(s)" + (f", about {limit} poses" if use is not clips else ""))
                load0 = os.getloadavg()[0]
                t = time.perf_counter()
                lib = build_library(use, renderer=renderer, features=features, out=out, d_l=args.d_l,
                                    n_views=args.n_views, workers=w, progress=True, resume=False)
                wall = time.perf_counter() - t
                m = lib.manifest
                rep = m["build_report"]
                nbytes = sum(a["bytes"] for a in m["arrays"].values())
                scale = (total * args.n_views) / lib.n_entries
                cpu = rep["cpu_seconds_by_stage"]
                rows.append({
                    "renderer": rname, "workers": w, "entries": lib.n_entries, "poses": lib.n_poses,
                    "wall": wall, "full_wall": wall * scale, "extrapolated": scale > 1.0001,
                    "bytes": nbytes * scale, "ms_per_view": 1e3 * sum(cpu.values()) / lib.n_entries,
                    "cpu_ms": {k: 1e3 * v / lib.n_entries for k, v in cpu.items()},
                    "render_wall": rep["seconds_render"], "assemble": rep["seconds_assemble"],
                    "load": (load0, os.getloadavg()[0]),
                    # what the same work costs on otherwise idle cores: CPU seconds spread over
                    # the workers, plus selection and assembly (single process)
                    "idle_estimate": (sum(cpu.values()) / w + rep["seconds_select"] + rep["seconds_assemble"]) * scale,
                })
                r = rows[-1]
                print(f"  {lib.n_entries} entries in {wall:.1f} s ({r['ms_per_view']:.2f} ms CPU per view, "
                      f"idle-cores estimate {r['idle_estimate']:.0f} s for the full library); "
                      f"{nbytes / 2**20:.1f} MB"
                      + (f"; full library extrapolated: {r['full_wall']:.0f} s" if r["extrapolated"] else ""))
                print("  CPU ms per view: " + ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_ms"].items()))
                del lib
                if keep is None:
                    shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    cmd = "python benchmarks/bench_library.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    md = _markdown(cmd.strip(), names, sels, total, args, rows, t_sel, cm_per_unit(clips))
    print("\n" + md)
    if not args.no_write:
        OUT_MD.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(OUT_MD, (md).encode("utf-8"))
        print(f"wrote {OUT_MD}")
    return 0


def _markdown(cmd, names, sels, total, args, rows, t_sel, cpu) -> str:
    n_cpu = os.cpu_count()
    lines = [
        "## Pose library build (section 2.2)",
        "",
        f"Command: `{cmd}` ({n_cpu} cores, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).",
        "",
        f"Ten bundled CMU clips, resampled to 60 Hz, d_L = {args.d_l:g} units, n_A = {args.n_views} azimuths, "
        f"features {', '.join(FEATURES)}, neighbour lists d_N = 12 units. Selection took {t_sel:.2f} s. "
        f"The clips' scale is {cpu:.3f} cm per unit, so d_L = {args.d_l:g} units is {args.d_l * cpu:.1f} cm "
        f"(the paper: 4 units, about 5.5 cm).",
        "",
        "| clip | frames at 60 Hz | \\|L\\| |",
        "|---|---:|---:|",
    ]
    for n, s in zip(names, sels):
        lines.append(f"| {n} | {s.n_frames} | {s.frames.size} |")
    lines += [f"| **total** | {sum(s.n_frames for s in sels)} | **{total}** |", "",
              f"Entries |L| x n_A = {total * args.n_views}.", "",
              "| renderer | workers | entries built | wall s | full library wall s | idle-cores estimate s | bytes (full) | CPU ms/view | load avg before/after |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        full = f"{r['full_wall']:.0f} (extrapolated)" if r["extrapolated"] else f"{r['full_wall']:.1f}"
        lines.append(f"| {r['renderer']} | {r['workers']} | {r['entries']} | {r['wall']:.1f} | {full} | "
                     f"{r['idle_estimate']:.0f} | "
                     f"{r['bytes'] / 2**20:.0f} MB | {r['ms_per_view']:.2f} | {r['load'][0]:.1f} / {r['load'][1]:.1f} |")
    if rows:
        stages = list(rows[0]["cpu_ms"])
        lines += ["", "CPU milliseconds per view by stage (process CPU time, summed over workers):", "",
                  "| renderer | workers | " + " | ".join(stages) + " |",
                  "|---|---:|" + "---:|" * len(stages)]
        for r in rows:
            lines.append(f"| {r['renderer']} | {r['workers']} | "
                         + " | ".join(f"{r['cpu_ms'].get(k, 0.0):.2f}" for k in stages) + " |")
    lines += ["", "`render` is the renderer plugin (including its rendered flow), `boundary` is "
              "`extract_boundary` (contour, chain code, resampling), `feature:*` each feature's "
              "`describe`, `pack` the library's own per-view packing and chunk writing. "
              "Extrapolated rows built about the limited number of poses from a prefix of every clip "
              "and scale the time by the entry count. The machine is shared with other jobs: the 1-minute "
              "load average (2 cores) is given per row, and wall times are inflated when it exceeds 2. "
              "The idle-cores estimate is the measured CPU time divided by the workers, plus selection "
              "and assembly: what the build would take on two otherwise idle cores.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
