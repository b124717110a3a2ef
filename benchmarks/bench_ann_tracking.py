"""Tracking accuracy with ANN retrieval (`ann`) vs exact (`rank_fusion`) on the evaluation suite.

Issue 9 asks for the accuracy of tracking with ANN retrieval on the evaluation suite vs
exact search. Every suite clip is tracked twice with the same leave-one-clip-out library
(the `--fast` libraries of `bench_tracking.py`: Table 2 I density, raster renderer, cached
by config key) and the segmenter's background model fitted on the clip's `background.mp4`.

    python benchmarks/bench_ann_tracking.py --suite /work/cache/suite --cache /work/cache
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from tqdm import tqdm

from recogpose_core.evaluation import evaluate
from recogpose_core.io import write_bytes_atomic
from recogpose_core.synth import SUITE, load_ground_truth
from recogpose_registry._assemble import StageTable, build_pipeline
from recogpose_registry._catalog import load_catalog
from recogpose_registry._config import load_preset, resolve_config
from recogpose_registry._library_cache import cached_library
from recogpose_registry._tracking import run_tracking

REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", type=Path, required=True, help="suite directory (recogpose synth --suite)")
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"), help="library cache")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "ann_tracking.md")
    ap.add_argument("--work", type=Path, default=Path("/tmp/recogpose_bench_ann_tracking"))
    args = ap.parse_args()
    catalog = load_catalog()
    rows = []
    for entry in tqdm(SUITE, desc="clips", unit="clip"):
        cfg = load_preset("table2-i")
        lib = cfg.library.model_copy(update={"clips": tuple(entry.library_clips),
                                             "renderer": StageTable(plugin="raster", scale=0.44)})
        cfg = resolve_config(cfg.model_copy(update={"library": lib}), catalog)
        library, _ = cached_library(cfg, args.cache, progress=False, catalog=catalog)
        clip = args.suite / entry.name
        gt = load_ground_truth(clip)
        for retriever in ("rank_fusion", "ann"):
            run_cfg = resolve_config(cfg.model_copy(update={"retriever": StageTable(plugin=retriever)}), catalog)
            pipe = build_pipeline(run_cfg, catalog)
            t = time.perf_counter()
            run = run_tracking(clip / "video.mp4", pipe, library, args.work / f"{entry.name}_{retriever}",
                               overlay=False, viewer=False, progress=False, background=clip / "background.mp4")
            res = evaluate(run.result.track, gt)
            s = res.summary()
            rows.append((entry.name, retriever, len(gt), s["error_3d_cm_mean"], s["error_2d_px_mean"],
                         float((res.facing_error_deg > 90).mean()),
                         1000 * run.result.timings.get("retrieve", 0.0) / len(gt), time.perf_counter() - t))
    lines = ["# Tracking with ANN retrieval vs exact", "",
             f"Command: `python benchmarks/bench_ann_tracking.py --suite {args.suite} --cache {args.cache}`",
             "", "Suite clips, leave-one-clip-out libraries (Table 2 I density, raster), background model from "
             "`background.mp4`; `rank_fusion` is the exact search, `ann` the FAISS shortlist (defaults "
             "shortlist 4000, nprobe 32) rescored by the same rank fusion.", "",
             "| clip | frames | exact 3D cm | exact 2D px | ann 3D cm | ann 2D px | exact retrieve ms | ann retrieve ms |",
             "|---|---|---|---|---|---|---|---|"]
    by = {(r[0], r[1]): r for r in rows}
    tot = {"rank_fusion": [0.0, 0.0, 0], "ann": [0.0, 0.0, 0]}
    for e in SUITE:
        x, a = by[(e.name, "rank_fusion")], by[(e.name, "ann")]
        lines.append(f"| {e.name} | {x[2]} | {x[3]:.1f} | {x[4]:.1f} | {a[3]:.1f} | {a[4]:.1f} | {x[6]:.1f} | {a[6]:.1f} |")
        for r in (x, a):
            t = tot[r[1]]
            t[0] += r[3] * r[2]
            t[1] += r[4] * r[2]
            t[2] += r[2]
    x, a = tot["rank_fusion"], tot["ann"]
    lines.append(f"| **all (frames pooled)** | {x[2]} | {x[0] / x[2]:.1f} | {x[1] / x[2]:.1f} | "
                 f"{a[0] / a[2]:.1f} | {a[1] / a[2]:.1f} | | |")
    lines += ["", f"Load average at the end: {os.getloadavg()[0]:.1f} (2 cores)."]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
