"""Scale-out benchmark: executors, a killed Dask worker, ANN retrieval vs library size.

(a) Library build wall time vs executor: local 1 process, local 2 processes, Dask LocalCluster
    of 2 single-threaded processes, a standalone Dask cluster (``dask scheduler`` + ``dask
    worker`` processes reached by ``tcp://`` address, as on several machines), on a small library (raster renderer); the three libraries
    are compared array file by array file (sha256 of the manifest).
(b) A Dask worker process killed (SIGKILL) mid-build: the build still completes; its arrays
    are compared with the local build of (a).
(c) Retrieval ms per frame vs library size for exact (``global`` = rank_fusion's full search)
    and ``ann``, on libraries made by replicating a real library's descriptor and boundary
    arrays (each copy after the first with Gaussian noise of ``--noise`` x the per-feature
    standard deviation), memory-mapped on disk; recall of the ANN pool against the exact
    pool, and how often both pools lead with the same entry. Queries: re-rasterized
    silhouettes of real library entries (2 px/unit) with the entry's stored flow moments.

Usage::

    python benchmarks/bench_scale.py --base-library LIB [--sizes 60000 600000 6000000] [--work DIR]

Writes ``docs/bench/scale.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from recogpose_core import PoseLibrary  # noqa: E402
from recogpose_core.parallel import DaskExecutor, LocalExecutor, standalone_cluster  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402

BUILD_CONFIG = """extends = "howe2008"
[library]
clips = ["bundled:walk_01", "bundled:run_01"]
d_l = {d_l}
n_views = {n_views}
[library.renderer]
plugin = "raster"
"""


# ------------------------------------------------------------------------------ (a), (b)
def _build(out: Path, cfg: Path, executor, chunk_poses: int = 2) -> tuple[float, PoseLibrary]:
    from recogpose_core import build_library
    from recogpose_registry._assemble import build_stage, motion_source_for
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._cmd_library import resolve_clip
    from recogpose_registry._config import load_config_file, resolve_config

    catalog = load_catalog()
    c = resolve_config(load_config_file(cfg), catalog)
    renderer = build_stage(catalog, "library_renderer", c.library.renderer, where="bench")
    feats = {k: build_stage(catalog, "feature", t, where="bench") for k, t in c.features.items()}
    clips = [motion_source_for(resolve_clip(s), catalog).read(resolve_clip(s)) for s in c.library.clips]
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(out.with_name(out.name + ".partial"), ignore_errors=True)
    t0 = time.perf_counter()
    lib = build_library(clips, renderer=renderer, features=feats, out=out, d_l=c.library.d_l, d_n=c.library.d_n,
                        n_views=c.library.n_views, fps=c.library.fps, n_points=c.library.n_points,
                        chunk_poses=chunk_poses, executor=executor, progress=False)
    return time.perf_counter() - t0, lib


@contextlib.contextmanager
def _standalone(directory: Path):
    """A DaskExecutor connected by address to a cluster of separately started processes."""
    with standalone_cluster(directory, workers=2) as address:
        yield DaskExecutor(scheduler=address)


def bench_build(work: Path, *, d_l: float, n_views: int) -> dict:
    cfg = work / "build.toml"
    cfg.write_text(BUILD_CONFIG.format(d_l=d_l, n_views=n_views))
    rows = {}
    ref = None
    for name, make in [("local, 1 process", lambda: contextlib.nullcontext(LocalExecutor(workers=1))),
                       ("local, 2 processes", lambda: contextlib.nullcontext(LocalExecutor(workers=2))),
                       ("Dask LocalCluster, 2 processes", lambda: contextlib.nullcontext(DaskExecutor(workers=2))),
                       ("Dask standalone cluster (dask scheduler + dask worker, 2 processes), --scheduler tcp://",
                        lambda: _standalone(work / "cluster"))]:
        t0 = time.perf_counter()
        with make() as ex0, ex0 as ex:
            t_up = time.perf_counter() - t0
            sec, lib = _build(work / "lib_build", cfg, ex)
        same = None if ref is None else lib.manifest["arrays"] == ref
        ref = ref or dict(lib.manifest["arrays"])
        rows[name] = {"seconds": sec, "startup": t_up, "entries": lib.n_entries, "identical": same}
        print(f"  {name}: {sec:.1f} s build (+{t_up:.1f} s executor start), {lib.n_entries} entries, "
              f"identical to local-1: {same}")
    return {"rows": rows, "ref_arrays": ref}


def bench_kill(work: Path, ref_arrays: dict, *, kill_after_chunks: int = 3) -> dict:
    cfg = work / "build.toml"
    out = work / "lib_kill"
    chunks = out.with_name(out.name + ".partial") / "chunks"
    info = {}
    with DaskExecutor(workers=2) as ex:
        pids = ex.client.run(os.getpid)  # worker address -> pid
        result = {}

        def run():
            try:
                result["value"] = _build(out, cfg, ex)
            except BaseException as exc:  # reported below
                result["error"] = exc

        th = threading.Thread(target=run)
        th.start()
        t0 = time.perf_counter()
        while th.is_alive() and len(list(chunks.glob("chunk_*.npz"))) < kill_after_chunks and time.perf_counter() - t0 < 600:
            time.sleep(0.05)
        done_at_kill = len(list(chunks.glob("chunk_*.npz")))
        victim_addr, victim = sorted(pids.items())[0]
        os.kill(victim, signal.SIGKILL)
        info["killed"] = {"worker": victim_addr, "pid": victim, "chunks_done_at_kill": done_at_kill}
        th.join()
        info["workers_after"] = len(ex.client.scheduler_info()["workers"])
    if "error" in result:
        info["error"] = f"{type(result['error']).__name__}: {result['error']}"
        print(f"  build failed after the kill: {info['error']}")
        return info
    sec, lib = result["value"]
    info.update(seconds=sec, entries=lib.n_entries, identical=lib.manifest["arrays"] == ref_arrays,
                chunks_total=lib.manifest["build_report"]["chunks_total"])
    print(f"  killed worker pid {victim} after {done_at_kill} chunks; build completed in {sec:.1f} s with "
          f"{lib.n_entries} entries, identical to the local build: {info['identical']}")
    return info


# ------------------------------------------------------------------------------ (c)
def _rss_gb() -> float:
    """Resident memory of this process now (GB; pages of memory-mapped files included)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 2**20
    return float("nan")


class ReplicatedLibrary:
    """A library of ``n_entries`` made by replicating a real one's arrays (memory-mapped .npy files).

    Exposes what the retrievers read: ``descriptors``, ``feature_configs``, ``boundary_points``,
    ``n_entries``, ``n_views``, ``n_poses``, ``manifest["arrays"]`` (a sha256 of the generating
    recipe stands for each descriptor file's checksum), ``path``.
    """

    def __init__(self, path: Path):
        self.path = path
        meta = json.loads((path / "meta.json").read_text())
        self._meta = meta
        self.manifest = MappingProxyType({"arrays": meta["arrays"], "features": meta["features"]})
        self.feature_configs = MappingProxyType(meta["features"])
        self.descriptors = MappingProxyType(
            {k: np.load(path / f"desc_{k}.npy", mmap_mode="r") for k in meta["features"]})
        self.boundary_points = np.load(path / "boundary_points.npy", mmap_mode="r")
        self.n_views = int(meta["n_views"])
        self.n_entries = int(self.boundary_points.shape[0])
        self.n_poses = self.n_entries // self.n_views

    @classmethod
    def make(cls, base: PoseLibrary, out: Path, n_entries: int, *, noise: float, seed: int = 0) -> "ReplicatedLibrary":
        A = base.n_views
        P = -(-n_entries // A)
        E = P * A
        recipe = {"base": str(base.path), "base_arrays": {k: v["sha256"] for k, v in base.manifest["arrays"].items()
                                                           if k.startswith("desc_") or k == "boundary_points.npy"},
                  "E": E, "noise": noise, "seed": seed}
        rid = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()
        if (out / "meta.json").is_file() and json.loads((out / "meta.json").read_text()).get("recipe") == rid:
            return cls(out)
        shutil.rmtree(out, ignore_errors=True)
        tmp = out.with_name(out.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        rng = np.random.default_rng(seed)
        src = {f"desc_{k}": v for k, v in base.descriptors.items()}
        src["boundary_points"] = base.boundary_points
        std = {k: float(np.std(np.asarray(v[:: max(1, v.shape[0] // 5000)]))) for k, v in src.items()}
        Eb = base.n_entries
        outs = {k: np.lib.format.open_memmap(tmp / f"{k}.npy", mode="w+", dtype=np.float32, shape=(E,) + v.shape[1:])
                for k, v in src.items()}
        block = 131072
        for e0 in tqdm(range(0, E, block), desc=f"replicate {E}", unit="block"):
            e1 = min(E, e0 + block)
            ids = np.arange(e0, e1) % Eb
            first = np.arange(e0, e1) < Eb  # the first copy is the real library
            for k, v in src.items():
                x = np.asarray(v[ids], np.float32)
                if not first.all():
                    x[~first] += (noise * std[k]) * rng.standard_normal(x[~first].shape).astype(np.float32)
                outs[k][e0:e1] = x
        for m in outs.values():
            m.flush()
        del outs
        meta = {"recipe": rid, "n_views": A, "base_entries": Eb, "features": {k: dict(v) for k, v in base.feature_configs.items()},
                "arrays": {f"desc_{k}.npy": {"sha256": hashlib.sha256(f"{rid}:{k}".encode()).hexdigest()}
                           for k in base.descriptors}}
        (tmp / "meta.json").write_text(json.dumps(meta))
        os.replace(tmp, out)
        return cls(out)


def make_queries(base: PoseLibrary, n: int, seed: int = 1):
    from bench_retrieval import features, library_queries

    from recogpose_core import Observation

    feats = features()
    qs = library_queries(base, feats, n)
    ents = np.linspace(0, base.n_entries - 1, n).astype(int)
    out = []
    for q, e in zip(qs, ents):
        d = dict(q.descriptors)
        d["flow_moments"] = np.asarray(base.descriptors["flow_moments"][e], np.float32)
        out.append(Observation(index=q.index, mask=q.mask, boundary=q.boundary, descriptors=d))
    return feats, out


def _time_retriever(retriever, lib, feats, queries, *, label: str, after_first=None):
    """``(pools, first_call_s, median_ms, median_select_ms)`` of ``retriever`` over ``queries``.

    The first call (on ``queries[0]``, timed on its own) prepares the per-library state;
    ``after_first`` runs right after it. *select* is everything but the registration.
    """
    t0 = time.perf_counter()
    retriever.retrieve(queries[0], lib, features=feats)
    first = time.perf_counter() - t0
    if after_first is not None:
        after_first()
    pools, ms, sel = [], [], []
    for q in tqdm(queries, desc=f"{label} {lib.n_entries}", leave=False):
        t = time.perf_counter()
        pools.append(retriever.retrieve(q, lib, features=feats))
        ms.append(1e3 * (time.perf_counter() - t))
        sel.append(1e3 * (retriever.last_timings["total"] - retriever.last_timings["register"]))
    return pools, first, float(np.median(ms)), float(np.median(sel))


def bench_retrieval(base: PoseLibrary, work: Path, sizes, *, n_queries: int, noise: float, ann_params: dict,
                    exact_max: int) -> dict:
    from recogpose_plugins.retrieval import AnnRetriever, RankFusion

    feats, queries = make_queries(base, n_queries)
    rows = {}
    for size in sizes:
        free = shutil.disk_usage(work).free
        need = size * (base.n_points * 2 * 4 * 2 + base.n_points * 4 + 10 * 4) * 1.6  # arrays + ANN indexes
        if need > free:
            print(f"  {size}: skipped, needs ~{need / 2**30:.0f} GB, {free / 2**30:.0f} GB free")
            rows[size] = {"skipped": f"needs ~{need / 2**30:.0f} GB of disk, {free / 2**30:.0f} GB free"}
            continue
        t0 = time.perf_counter()
        lib = ReplicatedLibrary.make(base, work / f"rep_{size}", size, noise=noise)
        t_make = time.perf_counter() - t0
        row = {"entries": lib.n_entries, "make_s": t_make}
        # ANN: the first call builds (or loads) the indexes
        ann_pools, row["ann_index_s"], row["ann_ms"], row["ann_select_ms"] = _time_retriever(
            AnnRetriever(**ann_params), lib, feats, queries, label="ann")
        row["ann_scored"] = float(np.mean([p.n_scored for p in ann_pools]))
        if lib.n_entries <= exact_max:
            # first frame (no previous pool): full scan, N_L + N_G = (30, 15, 15); the first call prepares
            ex_pools, row["exact_prepare_s"], row["exact_ms"], row["exact_select_ms"] = _time_retriever(
                RankFusion(), lib, feats, queries, label="exact", after_first=lambda: row.update(exact_rss_gb=_rss_gb()))
            rec, lead, rec_b, lead_b = [], [], [], []
            eb = int(lib._meta.get("base_entries", lib.n_entries))
            for a, b in zip(ann_pools, ex_pools):
                sa = set(zip(a.entries.tolist(), a.mirrored.tolist()))
                sb = set(zip(b.entries.tolist(), b.mirrored.tolist()))
                rec.append(len(sa & sb) / max(1, len(sb)))
                lead.append(a.entries[0] == b.entries[0])
                # the same real library entry (any replica): same pose, same view
                ba = {(e % eb, m) for e, m in sa}
                bb = {(e % eb, m) for e, m in sb}
                rec_b.append(len(ba & bb) / max(1, len(bb)))
                lead_b.append(a.entries[0] % eb == b.entries[0] % eb)
            row["recall"] = float(np.mean(rec))
            row["same_leader"] = float(np.mean(lead))
            row["recall_base"] = float(np.mean(rec_b))
            row["same_leader_base"] = float(np.mean(lead_b))
        rows[size] = row
        print(f"  {lib.n_entries} entries: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                                                        for k, v in row.items()))
    return rows


# ------------------------------------------------------------------------------ (d)
def bench_tracking(suite: Path, libraries: Path, clips, work: Path, ann_params: dict) -> dict:
    """Track suite clips with their leave-one-out library, retriever as in the library's config
    (rank_fusion) and ``ann``; section 3.1 errors of both."""
    from recogpose_core.evaluation import evaluate
    from recogpose_core.synth import load_ground_truth
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import StageTable, load_config_file, resolve_config
    from recogpose_registry._tracking import run_tracking

    catalog = load_catalog()
    rows = {}
    for clip in clips:
        lib_dir = libraries / f"loo_{clip.rsplit('_', 1)[0]}"
        if not (lib_dir / "manifest.json").is_file():
            print(f"  {clip}: no library {lib_dir}, skipped")
            continue
        lib = PoseLibrary.open(lib_dir, verify=False)
        gt = load_ground_truth(suite / clip)
        video = next((suite / clip).glob("video.*"))
        base = load_config_file(lib_dir / "config.toml")
        for name, table in [("exact (rank_fusion)", base.retriever), ("ann", StageTable(plugin="ann", cache=False, **ann_params))]:
            cfg = resolve_config(base.model_copy(update={"retriever": table}), catalog)
            pipe = build_pipeline(cfg, catalog)
            run = run_tracking(video, pipe, lib, work / "tracks" / clip / name.split()[0], overlay=False, viewer=False, progress=False)
            res = evaluate(run.result.track, gt)
            rows.setdefault(clip, {})[name] = {
                "err3d": float(np.nanmean(res.error_3d_cm)), "err2d": float(np.nanmean(res.error_2d_px)),
                "frames": int(run.n_frames), "valid": int(np.isfinite(res.error_3d_cm).sum()),
                "retrieve_ms": 1e3 * run.result.timings.get("retrieve", float("nan")) / max(1, run.n_frames),
                "entries": lib.n_entries}
            r = rows[clip][name]
            print(f"  {clip} {name}: 3D {r['err3d']:.1f} cm, 2D {r['err2d']:.1f} px over {r['valid']} of "
                  f"{r['frames']} frames, retrieve {r['retrieve_ms']:.1f} ms/frame")
    return rows


# ------------------------------------------------------------------------------ report
def write_report(path: Path, cmd: str, build, kill, retrieval, ann_params, load, tracking=None) -> None:
    L = ["# Scale-out benchmark", "", f"Command: `{cmd}`", "",
         f"Machine: 2 cores shared with other engineers' runs (load average {load}); wall times are "
         "inflated and vary run to run.", ""]
    if build:
        L += ["## (a) Library build time vs executor", "",
              "Small library: bundled walk_01 + run_01, raster renderer, chunks of 2 poses.", "",
              "| executor | build s | executor start s | entries | arrays identical to local-1 |", "|---|---|---|---|---|"]
        for name, r in build["rows"].items():
            L.append(f"| {name} | {r['seconds']:.1f} | {r['startup']:.1f} | {r['entries']} | "
                     f"{'(reference)' if r['identical'] is None else ('yes' if r['identical'] else 'NO')} |")
        L.append("")
    if kill:
        L += ["## (b) Dask worker killed mid-build", ""]
        if "error" in kill:
            L.append(f"The build FAILED after the kill: {kill['error']}")
        else:
            k = kill["killed"]
            L.append(f"Worker pid {k['pid']} SIGKILLed when {k['chunks_done_at_kill']} of {kill['chunks_total']} "
                     f"chunks were written; the nanny restarted it ({kill['workers_after']} workers after) and the "
                     f"scheduler re-ran its lost task. The build completed in {kill['seconds']:.1f} s with "
                     f"{kill['entries']} entries; every array file identical (sha256) to the local build: "
                     f"**{'yes' if kill['identical'] else 'NO'}**.")
        L.append("")
    if retrieval:
        L += ["## (c) Retrieval ms per frame vs library size", "",
              f"Exact = `rank_fusion` on a first frame (no previous pool: a full scan drawing N_L + N_G = "
              f"(30, 15, 15) per category); ANN = `ann` with {ann_params}, same pool sizes. Median ms per frame (scoring + ranking + chamfer registration "
              "+ pruning; *select* = all but the registration, i.e. the search proper), recall = fraction of the exact pool's (entry, mirror) candidates in the ANN pool, "
              "same leader = both pools' best candidate is the same entry; *base* = the same counted per real library entry "
              "(a replica of a real entry is the same pose and view with noisy descriptors).", "",
              "| entries | exact ms/frame (select) | ANN ms/frame (select) | ANN entries scored | recall (base) | same leader (base) | ANN index build s | replicate s |",
              "|---|---|---|---|---|---|---|---|"]
        for size, r in retrieval.items():
            if "skipped" in r:
                L.append(f"| {size} | skipped: {r['skipped']} | | | | | | |")
                continue
            ex = f"{r['exact_ms']:.1f} ({r['exact_select_ms']:.1f})" if "exact_ms" in r else "not run (see below)"
            rc = f"{r['recall']:.2f} ({r['recall_base']:.2f})" if "recall" in r else "-"
            sl = f"{r['same_leader']:.2f} ({r['same_leader_base']:.2f})" if "same_leader" in r else "-"
            L.append(f"| {r['entries']} | {ex} | {r['ann_ms']:.1f} ({r['ann_select_ms']:.1f}) | {r['ann_scored']:.0f} | {rc} | {sl} | "
                     f"{r['ann_index_s']:.1f} | {r['make_s']:.1f} |")
        L.append("")
    if tracking:
        L += ["## (d) Tracking accuracy, exact vs ANN retrieval", "",
              "Suite clips tracked against their leave-one-clip-out library (raster, d_L = 4, 36 views), the "
              "library's resolved config with the retriever replaced; section 3.1 errors (3D relative cm with the "
              "Figure 3 correction, 2D px), mean over valid frames.", "",
              "| clip | library entries | retriever | 3D cm | 2D px | valid / frames | retrieve ms/frame |",
              "|---|---|---|---|---|---|---|"]
        for clip, rs in tracking.items():
            for name, r in rs.items():
                L.append(f"| {clip} | {r['entries']} | {name} | {r['err3d']:.1f} | {r['err2d']:.1f} | "
                         f"{r['valid']} / {r['frames']} | {r['retrieve_ms']:.1f} |")
        L.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, ("\n".join(L) + "\n").encode("utf-8"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base-library", type=Path, default=None, help="real library to replicate for (c)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/recogpose_bench_scale"))
    ap.add_argument("--sizes", type=int, nargs="*", default=[60000, 600000, 6000000])
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--noise", type=float, default=0.05)
    ap.add_argument("--exact-max", type=int, default=10**9, help="largest library scanned exactly")
    ap.add_argument("--shortlist", type=int, default=4000)
    ap.add_argument("--nprobe", type=int, default=32)
    ap.add_argument("--d-l", type=float, default=8.0, help="(a)/(b) library selection threshold")
    ap.add_argument("--n-views", type=int, default=12, help="(a)/(b) library views")
    ap.add_argument("--skip-build", action="store_true")
    ap.add_argument("--suite", type=Path, default=None, help="(d) suite directory (recogpose synth --suite)")
    ap.add_argument("--loo-libraries", type=Path, default=None,
                    help="(d) directory of leave-one-out libraries loo_<clip> (benchmarks/bench_retrieval.py --work)")
    ap.add_argument("--track-clips", nargs="*", default=[], help="(d) suite clips to track")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "scale.md")
    args = ap.parse_args(argv)
    cmd = "python benchmarks/bench_scale.py " + " ".join(sys.argv[1:] if argv is None else argv)
    args.work.mkdir(parents=True, exist_ok=True)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    build = kill = None
    if not args.skip_build:
        print("(a) library build vs executor")
        build = bench_build(args.work, d_l=args.d_l, n_views=args.n_views)
        print("(b) Dask worker killed mid-build")
        kill = bench_kill(args.work, build["ref_arrays"])
    retrieval = None
    ann_params = {"shortlist": args.shortlist, "nprobe": args.nprobe}
    if args.base_library is not None and args.sizes:
        print("(c) retrieval vs library size")
        base = PoseLibrary.open(args.base_library, verify=False)
        retrieval = bench_retrieval(base, args.work, args.sizes, n_queries=args.queries, noise=args.noise,
                                    ann_params=ann_params, exact_max=args.exact_max)
    tracking = None
    if args.suite is not None and args.loo_libraries is not None and args.track_clips:
        print("(d) tracking, exact vs ANN")
        tracking = bench_tracking(args.suite, args.loo_libraries, args.track_clips, args.work, ann_params)
    load = load + " at the start, " + ", ".join(f"{x:.1f}" for x in os.getloadavg()) + " at the end"
    write_report(args.out, cmd, build, kill, retrieval, ann_params, load, tracking)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
