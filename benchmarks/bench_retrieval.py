"""Retrieval benchmark (sections 2.3, 3.3, 3.5): pool quality and speed.

Quality, on the synthetic evaluation suite (``recogpose synth --suite DIR``) with a
leave-one-clip-out library per test clip (built from the other bundled clips): observations
are made from the suite's exact masks and exact flow, so the figures measure retrieval
alone, not segmentation or flow. Per frame:

* pool size (distinct library entries before the mirror supplement, and after mirrors and
  pruning);
* whether the pool holds the best available library pose (the entry + mirror flag of least
  3D error over the whole library; paper: 27 of 557 frames);
* oracle 3D error of the best pose in the pool vs the best pose in the whole library
  (paper: 4.2 cm for the whole library), with the section 3.1 vertical-axis correction;
* library entries scored per frame, rank_fusion and local vs global (paper ~4,000 vs >60,000).

Speed, on libraries built from all ten bundled clips at d_L = 6, 4, 2 units (36 views):
ms per frame of feature scoring + ranking (the retrieval proper) and of the chamfer
registration, for the ``global``, ``rank_fusion`` and ``local`` retrievers; plot of entries
vs ms.

Usage::

    python benchmarks/bench_retrieval.py --suite SUITE_DIR [--work DIR] [--clips N] [--stride K]

Libraries are cached in ``--work`` (built with ``recogpose library build``, raster renderer).
Writes ``docs/bench/retrieval.md`` and ``docs/bench/retrieval.png``.

Microbenchmark (``--micro LIBRARY``): CPU ms per query of the default preset's retriever over
one library (e.g. a 60k-entry one), by phase (feature scoring, ranking, registration), with
the queries of a clip's exact masks and flow (``--micro-clip``, a ``recogpose synth`` folder),
each frame searched with the previous frame's pool as the pipeline does; the pools' digest is
printed so that two code versions can be checked for the same results::

    python benchmarks/bench_retrieval.py --micro LIB --micro-clip CLIP_DIR [--micro-out FILE.md]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recogpose_core import (
    HUMANEVA_INDEX,
    Observation,
    PoseLibrary,
    extract_boundary,
    rotation_y,
)
from recogpose_core.evaluation import evaluation_rotation_deg
from recogpose_core.io import write_bytes_atomic, write_figure_atomic
from recogpose_core.synth import library_clips_for, load_ground_truth
from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle
from recogpose_plugins.retrieval import GlobalRetriever, LocalRetriever, RankFusion

REPO = Path(__file__).resolve().parents[1]
ALL_CLIPS = tuple(f"bundled:{k}_{i:02d}" for k in ("walk", "run") for i in range(1, 6))


def features():
    return {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer(), "flow_moments": FlowMoments()}


def build_library(out: Path, clips, *, d_l: float, d_n: float = 12.0, n_views: int = 36, workers: int = 1) -> PoseLibrary:
    """Build (once) a library with the CLI and the raster renderer; open it."""
    if not (out / "manifest.json").exists():
        cfg = out.with_suffix(".toml")
        cfg.parent.mkdir(parents=True, exist_ok=True)
        cl = ", ".join(f'"{c}"' for c in clips)
        cfg.write_text(
            f'extends = "howe2008"\n\n[library]\nclips = [{cl}]\nd_l = {d_l}\nd_n = {d_n}\nn_views = {n_views}\n\n'
            '[library.renderer]\nplugin = "raster"\n'
        )
        exe = Path(sys.executable).with_name("recogpose")
        t0 = time.perf_counter()
        subprocess.run([str(exe), "library", "build", "--config", str(cfg), "--out", str(out),
                        "--workers", str(workers), "--quiet"], check=True)
        print(f"built {out.name} in {time.perf_counter() - t0:.0f} s")
    return PoseLibrary.open(out, verify=False)


def observation(gt, i, feats, n_points):
    mask = gt.mask(i)
    b = extract_boundary(mask.mask, n_points=n_points)
    if b is None:
        return None
    base = Observation(index=i, mask=mask, boundary=b, flow=gt.flow(i))
    desc = {k: f.describe(base) for k, f in feats.items()}
    return Observation(index=i, mask=mask, boundary=b, flow=base.flow, descriptors=desc)


def library_joints_cm(lib: PoseLibrary):
    """(2E, 15, 3) root-relative camera-axes joints (cm) of every entry and its mirror."""
    e = np.arange(lib.n_entries)
    out = []
    for mir in (False, True):
        j = lib.joints_camera(e, np.full(e.shape, mir))[:, list(HUMANEVA_INDEX)] * lib.cm_per_unit
        out.append((j - j[:, :1]).astype(np.float32))
    return np.concatenate(out)


def evaluate_clip(name, gt, lib, retrievers, *, stride: int):
    """Run each retriever over the clip; per-frame pool statistics and oracle errors."""
    feats = features()
    allj = library_joints_cm(lib)
    E = lib.n_entries
    rot = evaluation_rotation_deg(gt)
    stats = {name: [] for name in retrievers}
    prev = {name: None for name in retrievers}
    lib_oracle = []
    frames = range(0, len(gt), stride)
    for i in tqdm(frames, desc=name, leave=False):
        obs = observation(gt, i, feats, lib.n_points)
        if obs is None:
            for name in retrievers:
                prev[name] = None
            continue
        g = gt.joints_3d[i] - gt.joints_3d[i, :1]
        g_cam = (g @ rotation_y(rot[i])).astype(np.float32)  # = R^T g: truth in track axes
        err = np.linalg.norm(allj - g_cam, axis=-1).mean(axis=1)  # (2E,)
        best = int(np.argmin(err))
        lib_oracle.append(float(err[best]))
        for name, r in retrievers.items():
            pool = r.retrieve(obs, lib, features=feats, previous=prev[name] if stride == 1 else None)
            prev[name] = pool
            flat = pool.entries + E * pool.mirrored.astype(np.int64)
            t = r.last_timings
            stats[name].append(dict(
                unique=len(np.unique(pool.entries)), size=len(pool), n_scored=pool.n_scored,
                best_in=bool(np.any(flat == best)),
                best_in_either=bool(np.any(pool.entries == best % E)),
                pool_oracle=float(err[flat].min()), lib_oracle=float(err[best]),
                ms_rank=1e3 * (t["score"] + t["rank"]), ms_register=1e3 * t["register"],
                cpu_rank=1e3 * (t["score_cpu"] + t["rank_cpu"]), cpu_register=1e3 * t["register_cpu"],
            ))
    return stats


def library_queries(lib: PoseLibrary, feats, n: int):
    """Observations made from library silhouettes (chain codes), at 2 px/unit, no flow."""
    import cv2

    from recogpose_core import Mask

    out = []
    for i, e in enumerate(np.linspace(0, lib.n_entries - 1, n).astype(int)):
        c = lib.contour_units(int(e))
        px = np.stack([328 + 2.0 * c[:, 0], 245 - 2.0 * c[:, 1]], -1)
        m = np.zeros((490, 656), np.uint8)
        cv2.fillPoly(m, [np.rint(px).astype(np.int32)], 1)
        mask = Mask(i, m.astype(bool))
        b = extract_boundary(mask.mask, n_points=lib.n_points)
        base = Observation(index=i, mask=mask, boundary=b)
        out.append(Observation(index=i, mask=mask, boundary=b,
                               descriptors={k: f.describe(base) for k, f in feats.items()}))
    return out


def speed(lib: PoseLibrary, queries, retrievers, *, repeat: int = 1):
    """Mean ms per frame (scoring+ranking, registration) and entries scored, per retriever."""
    feats = features()
    out = {}
    for name, r in retrievers.items():
        r.retrieve(queries[0], lib, features=feats)  # warm-up: per-library preparation
        rank, reg, scored, cpu, wall, cpu_rank = [], [], [], [], [], []
        for _ in range(repeat):
            prev = None
            for q in queries:
                c0, w0 = time.process_time(), time.perf_counter()
                prev = r.retrieve(q, lib, features=feats, previous=prev)
                cpu.append(1e3 * (time.process_time() - c0))
                wall.append(1e3 * (time.perf_counter() - w0))
                t = r.last_timings
                rank.append(1e3 * (t["score"] + t["rank"]))
                cpu_rank.append(1e3 * (t["score_cpu"] + t["rank_cpu"]))
                reg.append(1e3 * t["register"])
                scored.append(prev.n_scored)
        out[name] = dict(ms_rank=float(np.mean(rank)), ms_rank_median=float(np.median(rank)),
                         ms_register=float(np.mean(reg)), n_scored=float(np.mean(scored)),
                         ms_total=float(np.mean(wall)), cpu_ms_total=float(np.mean(cpu)),
                         cpu_rank=float(np.mean(cpu_rank)))
    return out


def retrievers():
    return {"rank_fusion": RankFusion(), "local": LocalRetriever(), "global": GlobalRetriever()}


def micro(library: Path, clip: Path, *, preset: str = "recogpose", frames: int = 120, repeat: int = 3) -> dict:
    """CPU ms per query of ``preset``'s retriever over ``library``, queries from ``clip``.

    Each repeat runs the clip's frames in order (the previous pool feeding the next frame, as
    in the pipeline); per phase the least CPU over the repeats is kept (the machine is shared).

    Returns
    -------
    dict
        ``entries``, ``frames``, ``cpu_ms`` (phase -> CPU ms per query: ``score``, ``rank``,
        ``register``, ``total``), ``wall_ms_total``, ``prepare_cpu_s`` (first call: the
        per-library preparation), ``digest`` (SHA-256 of the pools), ``load``.
    """
    import hashlib

    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    catalog = load_catalog()
    pipe = build_pipeline(resolve_config(load_preset(preset), catalog), catalog)
    lib = PoseLibrary.open(library, verify=False)
    feats = dict(pipe.features)
    gt = load_ground_truth(clip)
    obs = []
    for i in range(min(frames, len(gt))):
        o = observation(gt, i, feats, lib.n_points)
        if o is not None:
            obs.append(o)
    r = pipe.retriever
    c0 = time.process_time()
    r.retrieve(obs[0], lib, features=feats)
    prepare = time.process_time() - c0
    best: dict[str, float] = {}
    walls, loads = [], []
    h = hashlib.sha256()
    for rep in range(repeat):
        sums: dict[str, float] = {}
        prev = None
        w0 = time.perf_counter()
        for o in obs:
            prev = r.retrieve(o, lib, features=feats, previous=prev)
            if rep == 0:
                for a in (prev.entries, prev.mirrored, prev.registration, prev.q_frame):
                    h.update(np.ascontiguousarray(a).tobytes())
            for k, v in r.last_timings.items():
                if k.endswith("_cpu"):
                    sums[k[:-4]] = sums.get(k[:-4], 0.0) + v
        walls.append(1e3 * (time.perf_counter() - w0) / len(obs))
        loads.append(os.getloadavg()[0])
        for k, v in sums.items():
            best[k] = min(best.get(k, np.inf), 1e3 * v / len(obs))
    return {"entries": int(lib.n_entries), "frames": len(obs), "cpu_ms": best, "wall_ms_total": float(min(walls)),
            "prepare_cpu_s": prepare, "digest": h.hexdigest()[:16], "load": loads, "retriever": r.name}


PAPER_CM_PER_UNIT = 1.375  # "d_N = 12 (approximately 16 cm)": the paper's unit on HumanEva
LOO_D_N = 30.0  # neighbour lists of the quality libraries: room for the paper's radii in cm


def quality_retrievers(lib: PoseLibrary):
    """The three retrievers with the paper's radii in units, and rank_fusion/local with the
    paper's radii in *centimetres* (this skeleton's unit is smaller than HumanEva's)."""
    k = PAPER_CM_PER_UNIT / lib.cm_per_unit
    r = retrievers()
    r["rank_fusion_cm"] = RankFusion(local_radius=round(6.0 * k, 1))
    r["local_cm"] = LocalRetriever(d_n=round(12.0 * k, 1), local_radius=round(6.0 * k, 1))
    return r


def suite_clips(suite: Path | None) -> list[tuple[str, str]]:
    """(folder, "bundled:<clip>") of every suite clip on disk (folders holding gt.json)."""
    if suite is None:
        return []
    out = []
    for gj in sorted(suite.glob("*/gt.json")):
        meta = json.loads(gj.read_text())
        out.append((gj.parent.name, f"bundled:{meta['clip']['name']}"))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", type=Path, default=None, help="suite directory (recogpose synth --suite DIR)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/recogpose_bench_retrieval"), help="library cache")
    ap.add_argument("--clips", type=int, default=None, help="evaluate only the first N suite clips found")
    ap.add_argument("--only", nargs="*", default=None, help="evaluate only these suite clips (folder names)")
    ap.add_argument("--stride", type=int, default=1, help="every K-th frame (K > 1 disables local search)")
    ap.add_argument("--speed-dl", type=float, nargs="*", default=[6.0, 4.0, 2.0])
    ap.add_argument("--speed-frames", type=int, default=40)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--skip-speed", action="store_true", help="only the suite quality part")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "retrieval.md")
    ap.add_argument("--micro", type=Path, default=None, help="microbenchmark: CPU ms per query over this library only")
    ap.add_argument("--micro-clip", type=Path, default=None, help="with --micro: clip folder of the queries (recogpose synth)")
    ap.add_argument("--micro-frames", type=int, default=120)
    ap.add_argument("--micro-repeat", type=int, default=3)
    ap.add_argument("--micro-preset", default="recogpose")
    ap.add_argument("--micro-out", type=Path, default=None, help="with --micro: also write the figures as JSON here")
    args = ap.parse_args(argv)
    cmd = "python benchmarks/bench_retrieval.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.micro is not None:
        if args.micro_clip is None:
            raise SystemExit("--micro needs --micro-clip (a clip folder with gt.json and gt.npz)")
        res = micro(args.micro, args.micro_clip, preset=args.micro_preset, frames=args.micro_frames,
                    repeat=args.micro_repeat)
        c = res["cpu_ms"]
        print(f"{res['entries']} entries, {res['frames']} queries ({res['retriever']}): CPU ms per query: score "
              f"{c['score']:.2f}, rank {c['rank']:.2f}, register {c['register']:.2f}, total {c['total']:.2f} "
              f"(wall {res['wall_ms_total']:.2f}); prepare {res['prepare_cpu_s']:.2f} s CPU; pools {res['digest']}; "
              f"load {min(res['load']):.1f}-{max(res['load']):.1f}")
        if args.micro_out is not None:
            args.micro_out.write_text(json.dumps(res, indent=1))
        return

    # ---------------------------------------------------------------- quality (suite)
    found = suite_clips(args.suite)
    missing = [] if args.suite is not None else ["the whole suite (no --suite)"]
    if args.only is not None:
        missing += [n for n, _ in found if n not in args.only]
        found = [(n, c) for n, c in found if n in args.only]
    if args.clips is not None:
        missing += [n for n, _ in found[args.clips:]]
        found = found[: args.clips]
    quality = {}
    gts = {}
    cached = []
    for name, clip in found:
        gt = load_ground_truth(args.suite / name)
        gts[name] = gt
        lib = build_library(args.work / f"loo_{clip.split(':')[1]}", library_clips_for(clip), d_l=4.0,
                            d_n=LOO_D_N, workers=args.workers)
        cache = args.work / f"quality_{name}_s{args.stride}.json"
        if cache.exists() and json.loads(cache.read_text())["entries"] == lib.n_entries:
            c = json.loads(cache.read_text())
            quality[name] = (c["entries"], c["frames"])  # evaluated by an earlier run of this script
            cached.append(name)
        else:
            quality[name] = (lib.n_entries, evaluate_clip(name, gt, lib, quality_retrievers(lib), stride=args.stride))
            write_bytes_atomic(cache, (json.dumps({"entries": quality[name][0], "frames": quality[name][1]})).encode("utf-8"))
        s = quality[name][1]["rank_fusion"]
        print(f"{name}: {len(s)} frames, pool {np.mean([x['unique'] for x in s]):.1f}, "
              f"best in pool {sum(x['best_in'] for x in s)}, oracle pool {np.mean([x['pool_oracle'] for x in s]):.1f} cm "
              f"vs library {np.mean([x['lib_oracle'] for x in s]):.1f} cm")

    # ---------------------------------------------------------------- speed (full libraries)
    feats = features()
    queries = []
    for name, gt in list(gts.items())[:2]:
        for i in range(0, min(len(gt), args.speed_frames)):
            o = observation(gt, i, feats, 100)
            if o is not None:
                queries.append(o)
    speeds = {}
    for d_l in [] if args.skip_speed else args.speed_dl:
        lib = build_library(args.work / f"all_d{d_l:g}", ALL_CLIPS, d_l=d_l, workers=args.workers)
        if not queries:  # no suite: query with re-rasterized library silhouettes (no flow)
            queries = library_queries(lib, feats, args.speed_frames)
        speeds[d_l] = (lib.n_entries, speed(lib, queries[: args.speed_frames], retrievers()))
        print(f"d_l={d_l:g}: {lib.n_entries} entries: " + ", ".join(
            f"{k} {v['ms_rank']:.1f} ms rank + {v['ms_register']:.1f} ms reg ({v['n_scored']:.0f} scored)"
            for k, v in speeds[d_l][1].items()))

    write_report(args.out, cmd, quality, speeds, missing, args.work, cached)


def write_report(out: Path, cmd, quality, speeds, missing, work: Path, cached=()):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# Retrieval benchmark (sections 2.3, 3.3, 3.5)", "", f"Command: `{cmd}`", ""]
    env = f"{os.cpu_count()} cores, numpy {np.__version__}, load average {os.getloadavg()[0]:.1f} at the end"
    lines += [f"Machine: {env}. Other engineers' jobs shared the two cores during the run, so wall times "
              "are upper bounds; the process CPU time is given beside them.", ""]
    if quality:
        lines += ["## Pool quality on the synthetic suite (exact masks and flow, leave-one-clip-out libraries, d_L = 4, 36 views)", "",
                  "| clip | library entries | retriever | frames | distinct entries in pool (paper 20-30) | pool after mirrors+pruning | "
                  "best pose in pool (paper 27/557) | best pose or its mirror in pool | oracle error pool (cm) | oracle error library (cm, paper 4.2) | "
                  "entries scored / frame (paper ~4,000 local, >60,000 global) | ms score+rank | ms registration |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        tot = {}
        for clip, (n_e, st) in quality.items():
            for name, s in st.items():
                if not s:
                    continue
                row = dict(
                    frames=len(s), unique=np.mean([x["unique"] for x in s]), size=np.mean([x["size"] for x in s]),
                    best=sum(x["best_in"] for x in s), either=sum(x["best_in_either"] for x in s),
                    po=np.mean([x["pool_oracle"] for x in s]), lo=np.mean([x["lib_oracle"] for x in s]),
                    ns=np.mean([x["n_scored"] for x in s]), mr=np.mean([x["ms_rank"] for x in s]),
                    mg=np.mean([x["ms_register"] for x in s]),
                )
                tot.setdefault(name, []).extend(s)
                lines.append(f"| {clip} | {n_e} | {name} | {row['frames']} | {row['unique']:.1f} | {row['size']:.1f} | "
                             f"{row['best']}/{row['frames']} | {row['either']}/{row['frames']} | {row['po']:.1f} | {row['lo']:.1f} | "
                             f"{row['ns']:.0f} | {row['mr']:.1f} | {row['mg']:.1f} |")
        for name, s in tot.items():
            lines.append(f"| **all** | | **{name}** | {len(s)} | {np.mean([x['unique'] for x in s]):.1f} | "
                         f"{np.mean([x['size'] for x in s]):.1f} | {sum(x['best_in'] for x in s)}/{len(s)} | "
                         f"{sum(x['best_in_either'] for x in s)}/{len(s)} | {np.mean([x['pool_oracle'] for x in s]):.1f} | "
                         f"{np.mean([x['lib_oracle'] for x in s]):.1f} | {np.mean([x['n_scored'] for x in s]):.0f} | "
                         f"{np.mean([x['ms_rank'] for x in s]):.1f} | {np.mean([x['ms_register'] for x in s]):.1f} |")
        lines.append("")
    if cached:
        lines += [f"Per-clip quality figures of {', '.join(cached)} were read from `{work}/quality_<clip>_s<stride>.json`, "
                  "written by earlier runs of this same script (`--only <clip> --skip-speed`) while the "
                  "leave-one-clip-out libraries were still being built.", ""]
    if missing:
        lines += [f"Suite clips not evaluated in this run (time): {', '.join(missing)}.", ""]
    if speeds:
        lines += ["## Speed vs library size (all ten bundled clips, 36 views; queries: suite frames, exact masks)", "",
                  "| d_L (units) | entries | retriever | ms score+rank / frame (wall, mean) | median | CPU ms score+rank | "
                  "ms registration / frame | ms whole retrieve (wall) | CPU ms whole retrieve (process, all threads) | entries scored / frame |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for d_l, (n_e, sp) in speeds.items():
            for name, v in sp.items():
                lines.append(f"| {d_l:g} | {n_e} | {name} | {v['ms_rank']:.1f} | {v['ms_rank_median']:.1f} | {v['cpu_rank']:.1f} | "
                             f"{v['ms_register']:.1f} | {v['ms_total']:.1f} | {v['cpu_ms_total']:.1f} | {v['n_scored']:.0f} |")
        lines.append("")
        fig, ax = plt.subplots(figsize=(6, 4))
        names = next(iter(speeds.values()))[1].keys()
        for name in names:
            xs = [speeds[d][0] for d in speeds]
            ys = [speeds[d][1][name]["ms_rank"] for d in speeds]
            yc = [speeds[d][1][name]["cpu_rank"] for d in speeds]
            o = np.argsort(xs)
            line, = ax.plot(np.array(xs)[o], np.array(ys)[o], "o-", label=f"{name} (wall)")
            ax.plot(np.array(xs)[o], np.array(yc)[o], "s--", color=line.get_color(), label=f"{name} (CPU)")
        ax.set_xlabel("library entries (d_L = " + ", ".join(f"{d:g}" for d in speeds) + ")")
        ax.set_ylabel("ms per frame (feature scoring + ranking)")
        ax.set_title("Retrieval time vs library size")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        png = out.with_suffix(".png")
        write_figure_atomic(fig, png, dpi=110)
        lines += [f"![retrieval time vs library size]({png.name})", ""]
    write_bytes_atomic(out, ("\n".join(lines)).encode("utf-8"))
    raw = work / "bench_retrieval.json"
    tmp = raw.with_name(raw.name + ".tmp")
    tmp.write_text(json.dumps({"quality": {k: {"entries": v[0], "frames": v[1]} for k, v in quality.items()},
                               "speed": {str(k): {"entries": v[0], **v[1]} for k, v in speeds.items()}}, indent=1))
    os.replace(tmp, raw)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
