"""Benchmark of the motion readers and the pose math on the ten bundled CMU clips.

For every bundled clip (``recogpose_core/data/mocap``): BVH read time (parse + FK), the
120 -> 60 Hz resampling, normalization (section 2.2), and the library selection |L| of each
clip on its own (as the paper does, d_L = 4 units) and, for comparison, at the paper's
d_L in centimetres (4 units "around 5.5 cm" on HumanEva, i.e. 5.5 / CM_PER_UNIT units on
this skeleton). Then neighbour lists (D_psi < d_N = 12 units) over the combined library and
the all-pairs D_psi.

Run from the repository root::

    /work/venv/bin/python benchmarks/bench_motion.py

Prints a table and writes ``docs/bench/motion.md`` and ``docs/bench/motion.png``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import recogpose_core as rc  # noqa: E402
from recogpose_plugins.motion import BvhSource  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT_MD = ROOT / "docs" / "bench" / "motion.md"
OUT_PNG = ROOT / "docs" / "bench" / "motion.png"
D_L, D_N, FPS = 4.0, 12.0, 60.0
D_L_PAPER_CM = 5.5


def main() -> int:
    src = BvhSource()
    d_l_cm = D_L_PAPER_CM / rc.CM_PER_UNIT
    rows, bodies, kept_all, clips = [], [], [], []
    for name in tqdm(rc.list_bundled_clips(source="bvh"), desc="clips"):
        path = rc.bundled_clip_path(name)
        t0 = time.perf_counter()
        clip = src.read(path)
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        c60 = rc.resample_clip(clip, FPS)
        t_res = time.perf_counter() - t0
        t0 = time.perf_counter()
        body, facing = rc.normalize_pose(c60.canonical)
        t_norm = time.perf_counter() - t0
        t0 = time.perf_counter()
        kept = rc.select_library_poses(body, d_l=D_L)
        t_sel = time.perf_counter() - t0
        kept_cm = rc.select_library_poses(body, d_l=d_l_cm)
        rows.append((name, len(clip), len(c60), len(kept), len(kept_cm), t_read, t_res, t_norm, t_sel))
        bodies.append(body)
        kept_all.append(body[kept])
        clips.append(clip)
    lib = np.concatenate(kept_all)
    t0 = time.perf_counter()
    nl = rc.neighbour_lists(lib, d_n=D_N)
    t_nl = time.perf_counter() - t0
    t0 = time.perf_counter()
    rc.pairwise_pose_distance(lib)
    t_pw = time.perf_counter() - t0
    group = rc.select_library_poses(np.concatenate(bodies), d_l=D_L)
    group_cm = rc.select_library_poses(np.concatenate(bodies), d_l=d_l_cm)
    scale = rc.cm_per_unit(clips)
    counts = np.diff(nl.indptr)

    tot = [sum(r[i] for r in rows) for i in (1, 2, 3, 4)]
    lines = [
        "# Motion import and pose library selection (bundled CMU clips)",
        "",
        "Command: `/work/venv/bin/python benchmarks/bench_motion.py` (2 cores, numpy).",
        "",
        f"Scale: torso (pelvis -> thorax) = 40 units = {40 * rc.CM_PER_UNIT:.2f} cm on this skeleton, so "
        f"1 unit = {rc.CM_PER_UNIT:.4f} cm (`CM_PER_UNIT`; `cm_per_unit(clips)` from the median skeletal "
        f"height gives {scale:.4f}). d_L = 4 units is {D_L * rc.CM_PER_UNIT:.2f} cm here; the paper's "
        f"4 units are about 5.5 cm, i.e. {d_l_cm:.2f} units on this skeleton.",
        "",
        f"| clip | frames 120 Hz | frames 60 Hz | \\|L\\| d_L=4 units | \\|L\\| d_L=5.5 cm ({d_l_cm:.2f} u) "
        "| read ms | resample ms | normalize ms | select ms |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5] * 1e3:.1f} | {r[6] * 1e3:.1f} "
                     f"| {r[7] * 1e3:.1f} | {r[8] * 1e3:.1f} |")
    lines.append(f"| **total** | {tot[0]} | {tot[1]} | **{tot[2]}** | {tot[3]} | "
                 f"{sum(r[5] for r in rows) * 1e3:.1f} | {sum(r[6] for r in rows) * 1e3:.1f} | "
                 f"{sum(r[7] for r in rows) * 1e3:.1f} | {sum(r[8] for r in rows) * 1e3:.1f} |")
    lines += [
        "",
        "Paper: |L| = 1711 over its HumanEva I training clips (S1-S3, walking and jogging, selected per clip).",
        f"Selecting over all ten clips as one group keeps {len(group)} poses instead of {tot[2]} at "
        f"d_L = 4 units, and {len(group_cm)} instead of {tot[3]} at 5.5 cm.",
        "",
        f"Neighbour lists over the combined library ({len(lib)} poses, D_psi < {D_N:g} units): "
        f"{len(nl.indices)} entries, {counts.mean():.1f} neighbours per pose on average "
        f"(median {np.median(counts):.0f}, max {counts.max()}), built in {t_nl * 1e3:.0f} ms; "
        f"the dense all-pairs D_psi matrix takes {t_pw * 1e3:.0f} ms.",
        "",
        "![selection](motion.png)",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    OUT_MD.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT_MD.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(OUT_MD)

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 1.6]})
    x = np.arange(len(rows))
    axes[0].bar(x - 0.2, [r[2] for r in rows], 0.4, label="frames at 60 Hz", color="0.75")
    axes[0].bar(x - 0.2, [r[3] for r in rows], 0.4, label="|L|, d_L = 4 units", color="C0")
    axes[0].bar(x + 0.2, [r[4] for r in rows], 0.4, label="|L|, d_L = 5.5 cm", color="C1")
    axes[0].set_xticks(x, [r[0] for r in rows], rotation=45)
    axes[0].set_ylabel("poses")
    axes[0].legend()
    axes[0].set_title("library selection per clip")
    body = bodies[rc.list_bundled_clips(source="bvh").index("walk_01")]
    kept = set(rc.select_library_poses(body, d_l=d_l_cm).tolist())
    ax = axes[1]
    for i in range(0, min(len(body), 72), 3):
        p = body[i] + [0, 0, i * 12.0]
        color = "C1" if i in kept else "0.7"
        for j, par in enumerate(rc.CANONICAL_PARENTS):
            if par >= 0:
                ax.plot([p[par, 2], p[j, 2]], [p[par, 1], p[j, 1]], color=color, lw=1)
    ax.set_aspect("equal")
    ax.set_title("walk_01, normalized body poses (side view, every 3rd frame at 60 Hz; "
                 "orange: kept at 5.5 cm)", fontsize=9)
    ax.set_xlabel("z (units, offset per frame)")
    ax.set_ylabel("y (units)")
    fig.tight_layout()
    fig.savefig(OUT_PNG, dpi=90)
    print(f"wrote {OUT_MD.relative_to(ROOT)} and {OUT_PNG.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
