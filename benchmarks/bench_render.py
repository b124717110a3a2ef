"""Benchmark the library renderers ``pyrender`` and ``raster`` (section 2.2).

Renders real normalized poses of the bundled CMU clips at all 36 library azimuths, as a
library build does (one pose, then its views), and reports

* milliseconds per view (wall clock and process CPU), silhouette/part ids/depth only and
  with rendered flow from the pose's predecessor,
* agreement of ``raster`` with ``pyrender``: silhouette IoU, part-id agreement on the
  common foreground, median depth and flow differences,
* the projected time to render a 60,000-entry library with flow.

Writes ``docs/bench/render.md`` and a comparison image ``docs/bench/render.png``.

Usage::

    python benchmarks/bench_render.py [--poses 24] [--pyrender-poses 12]

``render_views`` (one pose at all 36 azimuths, as a library build calls it) and one
``render`` per view are timed separately for ``raster``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recogpose_core.library import bundled_clip_path, list_bundled_clips
from recogpose_core.body import normalize_pose
from recogpose_plugins.motion._bvh import BvhSource
from recogpose_plugins.render import PyrenderRenderer, RasterRenderer

ROOT = Path(__file__).resolve().parents[1]
AZIMUTHS = np.arange(36) * 10.0


def load_poses(n_poses: int, seed: int = 0):
    """``n_poses`` (pose, predecessor) pairs spread over all bundled clips (body frame)."""
    pairs = []
    for name in list_bundled_clips(source="bvh"):
        body, _ = normalize_pose(BvhSource().read(bundled_clip_path(name)).canonical)
        pairs.append(np.stack([body[1:], body[:-1]], 1))
    allp = np.concatenate(pairs)
    idx = np.random.default_rng(seed).choice(len(allp), size=min(n_poses, len(allp)), replace=False)
    return allp[np.sort(idx)]


def time_renderer(renderer, pairs, *, flow: bool, batched: bool, label: str):
    """(wall ms, CPU ms) per view: one ``render`` per view, or ``render_views`` per pose."""
    renderer.render(pairs[0, 0], azimuth_deg=0.0)  # warm up (EGL context, mesh upload)
    wall = time.perf_counter()
    cpu = time.process_time()
    n = 0
    for pose, prev in tqdm(pairs, desc=label, leave=False):
        if batched:
            renderer.render_views(pose, AZIMUTHS, previous=prev if flow else None)
        else:
            for az in AZIMUTHS:
                renderer.render(pose, azimuth_deg=az, previous=prev if flow else None)
        n += len(AZIMUTHS)
    return (time.perf_counter() - wall) / n * 1e3, (time.process_time() - cpu) / n * 1e3


def agreement(pr, ra, pairs):
    ious, parts, depth, flow = [], [], [], []
    for pose, prev in tqdm(pairs, desc="agreement", leave=False):
        for az in AZIMUTHS[::3]:
            a = pr.render(pose, azimuth_deg=az, previous=prev)
            b = ra.render(pose, azimuth_deg=az, previous=prev)
            ious.append((a.silhouette & b.silhouette).sum() / (a.silhouette | b.silhouette).sum())
            both = a.silhouette & b.silhouette
            same = both & (a.part_id == b.part_id)
            parts.append(same.sum() / both.sum())
            depth.append(np.median(np.abs(a.depth[same] - b.depth[same])))
            flow.append(np.median(np.linalg.norm(a.flow[same] - b.flow[same], axis=-1)))
    return np.array(ious), np.array(parts), np.array(depth), np.array(flow)


def contact_sheet(pr, ra, pairs, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = [(pairs[i * len(pairs) // 4, 0], az) for i, az in enumerate((0.0, 60.0, 90.0, 210.0))]
    fig, axes = plt.subplots(3, 4, figsize=(10, 8))
    for col, (pose, az) in enumerate(picks):
        a = pr.render(pose, azimuth_deg=az)
        b = ra.render(pose, azimuth_deg=az)
        for row, (view, title) in enumerate(((a, "pyrender"), (b, "raster"))):
            axes[row, col].imshow(np.where(view.part_id < 0, np.nan, view.part_id), cmap="tab20", vmin=0, vmax=19)
            axes[row, col].set_title(f"{title}, azimuth {az:.0f}", fontsize=8)
        either = a.silhouette | b.silhouette
        differs = either & (a.part_id != b.part_id)
        rgb = np.ones(a.silhouette.shape + (3,))
        rgb[either] = 0.75
        rgb[differs] = (0.85, 0.1, 0.1)
        axes[2, col].imshow(rgb)
        axes[2, col].set_title(f"differs (red): {differs.sum() / either.sum():.1%} of pixels", fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("part ids, pyrender vs raster (bottom: pixels whose part id or coverage differs)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=80)
    tmp.replace(path)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=24, help="poses timed with raster (x 36 views)")
    ap.add_argument("--pyrender-poses", type=int, default=12, help="poses timed with pyrender (x 36 views)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "render.md")
    args = ap.parse_args(argv)

    pairs = load_poses(max(args.poses, args.pyrender_poses))
    pr, ra = PyrenderRenderer(), RasterRenderer()
    rows = []
    for name, r, n, batched in (
        ("raster", ra, args.poses, True), ("raster", ra, args.poses, False),
        ("pyrender", pr, args.pyrender_poses, False),
    ):
        how = "render_views" if batched else "render"
        sil = time_renderer(r, pairs[:n], flow=False, batched=batched, label=f"{name} {how}")
        flo = time_renderer(r, pairs[:n], flow=True, batched=batched, label=f"{name} {how} + flow")
        rows.append((f"`{name}` `{how}`", n * len(AZIMUTHS), sil, flo))
    ious, parts, depth, flow = agreement(pr, ra, pairs[: args.pyrender_poses])
    contact_sheet(pr, ra, pairs, args.out.with_suffix(".png"))

    size, scale = ra.params.size, ra.render(pairs[0, 0], azimuth_deg=0.0).scale
    raster_flow_cpu = rows[0][3][1]
    lines = [
        "# Library renderers (`benchmarks/bench_render.py`)",
        "",
        f"Command: `{' '.join(['python', 'benchmarks/bench_render.py', *sys.argv[1:]])}`  ",
        f"Views: {size}x{size} px, {scale:.3f} px/unit, real normalized poses of the bundled CMU clips, "
        f"all 36 azimuths per pose. Machine: 2 cores shared with other jobs (wall and process-CPU times).",
        "",
        "| renderer, call | views | ms/view, silhouette+ids+depth (wall / CPU) | ms/view, + flow (wall / CPU) |",
        "|---|---|---|---|",
    ]
    for name, n, sil, flo in rows:
        lines.append(f"| {name} | {n} | {sil[0]:.2f} / {sil[1]:.2f} | {flo[0]:.2f} / {flo[1]:.2f} |")
    lines += [
        "",
        f"Projected: 60,000 library views with flow on `raster` (`render_views`) = "
        f"{60000 * raster_flow_cpu / 1e3:.0f} s of CPU ({60000 * raster_flow_cpu / 2e3:.0f} s on 2 cores), "
        f"rendering only. Load average during the run: {os.getloadavg()[0]:.1f} on 2 cores (CPU times "
        "inflate under contention; wall times much more).",
        "",
        f"Agreement of `raster` with `pyrender` over {len(ious)} views "
        f"({args.pyrender_poses} poses x 12 azimuths):",
        "",
        "| measure | min | mean |",
        "|---|---|---|",
        f"| silhouette IoU | {ious.min():.4f} | {ious.mean():.4f} |",
        f"| part id agreement on the common foreground | {parts.min():.4f} | {parts.mean():.4f} |",
        f"| median abs depth difference (units) | {depth.min():.3f} | {depth.mean():.3f} |",
        f"| median flow difference (px) | {flow.min():.4f} | {flow.mean():.4f} |",
        "",
        "![pyrender vs raster](render.png)",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)


if __name__ == "__main__":
    main()
