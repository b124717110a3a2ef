"""Benchmark of the evaluation suite: synthesis speed, clip statistics, reference error levels.

For every suite clip (regenerated with ``recogpose synth --suite`` when the folder is missing
or stale) it reports the actor's size and distance, the ground-truth flow magnitude, the file
size, and three reference tracks scored with the section 3.1 measures:

* **floor**: the ground truth expressed in the library's pose representation (standard bone
  lengths, scaled by the leave-one-clip-out library's ``cm_per_unit``): what a perfect
  recognizer would score (the paper's 3.7 cm format-conversion error, section 3.3); also
  scored with the yaw-only and with no rotation correction (the Figure 3 ablation);
* **still**: the standard rest pose, facing the camera, every frame (an upper reference).

Usage::

    /work/venv/bin/python benchmarks/bench_evaluation.py [--suite DIR] [--time-frames N]

Writes ``docs/bench/evaluation.md``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recogpose_core import (
    HUMANEVA_INDEX,
    STANDARD_REST_POSE,
    PoseTrack,
    cm_per_unit,
    evaluate,
)
from recogpose_core.evaluation import evaluation_rotation_deg, representation_track
from recogpose_core.synth import SUITE, SynthSpec, load_ground_truth, synthesize_clip
from recogpose_registry._cmd_synth import _complete_clip, _run_suite, read_motion

REPO = Path(__file__).resolve().parents[1]


def still_track(gt, scale_cm):
    """The standard rest pose facing the camera in every frame (camera-aligned axes)."""
    n = len(gt)
    rest = STANDARD_REST_POSE[list(HUMANEVA_INDEX)] * scale_cm
    j3 = np.broadcast_to(rest - rest[:1], (n, 15, 3)).copy()
    return PoseTrack(fps=gt.fps, frame_index=np.arange(n), valid=np.ones(n, bool), joints_3d=j3,
                     joints_2d=gt.joints_2d.copy(), facing_deg=np.zeros(n))


def silhouette_difference(gt, renderer, n_samples=8):
    """Actor mask vs the library body model's silhouette of the same pose.

    The library silhouette (rendered at the azimuth the track would report) is scaled to the
    actor mask's height and aligned on the bounding-box centre. Returns (mean IoU, mean
    ratio of actor area to library area).
    """
    import cv2

    from recogpose_core import normalize_pose

    rot = evaluation_rotation_deg(gt)
    ious, ratios = [], []
    for i in np.linspace(0, len(gt) - 1, n_samples).round().astype(int):
        m = gt.mask(i).mask
        body, facing = normalize_pose(gt.canonical_3d[i])
        sil = renderer.render(body, azimuth_deg=float(facing - rot[i])).silhouette
        ys, xs = np.nonzero(m)
        sy, sx = np.nonzero(sil)
        crop = sil[sy.min():sy.max() + 1, sx.min():sx.max() + 1].astype(np.uint8)
        h = ys.max() - ys.min() + 1
        w = max(1, int(round(crop.shape[1] * h / crop.shape[0])))
        lib = cv2.resize(crop, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
        canvas = np.zeros_like(m)
        x0 = int(round((xs.min() + xs.max()) / 2 - w / 2))
        xa, xb = max(x0, 0), min(x0 + w, m.shape[1])
        canvas[ys.min():ys.min() + h, xa:xb] = lib[:, xa - x0:xb - x0]
        ious.append((m & canvas).sum() / (m | canvas).sum())
        ratios.append(m.sum() / max(lib.sum(), 1))
    return float(np.mean(ious)), float(np.mean(ratios))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default=os.path.join(tempfile.gettempdir(), "recogpose_suite"),
                    help="suite folder (generated if missing or stale)")
    ap.add_argument("--time-frames", type=int, default=60, help="frames rendered to time synthesis (656x490)")
    ap.add_argument("--out", default=str(REPO / "docs" / "bench" / "evaluation.md"))
    args = ap.parse_args(argv)
    suite = Path(args.suite)
    load = os.getloadavg()[0]

    # synthesis speed on one clip at full size
    tmp = Path(tempfile.mkdtemp(prefix="bench_synth_"))
    clip = read_motion("bundled:walk_02")
    t0 = time.perf_counter()
    synthesize_clip(clip, tmp, spec=SynthSpec(seed=1, duration_s=args.time_frames / 60.0), progress=True)
    ms_frame = (time.perf_counter() - t0) * 1000 / args.time_frames
    shutil.rmtree(tmp)
    print(f"synthesis: {ms_frame:.0f} ms/frame at 656x490 (render, shadow, composite, flow, encode)")

    stale = [e.name for e in SUITE if _complete_clip(suite / e.name, e) is None]
    if stale:
        print(f"generating {len(stale)} suite clip(s) into {suite} ...")
        _run_suite(suite, stale, quiet=False)

    from recogpose_registry._catalog import load_catalog

    lib_renderer = load_catalog().get("library_renderer", "pyrender")(size=256, scale=0.85)
    rows = []
    for e in tqdm(SUITE, desc="evaluate", unit="clip"):
        gt = load_ground_truth(suite / e.name)
        lib = [read_motion(c).canonical for c in e.library_clips]
        cpu = cm_per_unit(lib)
        masks = gt.masks()
        ys = masks.any(axis=2)
        heights = np.array([np.flatnonzero(r)[-1] - np.flatnonzero(r)[0] + 1 for r in ys if r.any()])
        dist = np.linalg.norm(gt.camera.to_camera(gt.joints_3d[:, 0]), axis=1) / 100.0
        flow = np.linalg.norm(gt.flow_values[gt.fg_offsets[1]:], axis=1)
        size_mb = sum(p.stat().st_size for p in (suite / e.name).iterdir()) / 1e6
        floor = representation_track(gt, cm_per_unit=cpu)
        res = {c: evaluate(floor, gt, correction=c).summary() for c in ("figure3", "camera_yaw", "none")}
        still = evaluate(still_track(gt, cpu), gt).summary()
        iou, area_ratio = silhouette_difference(gt, lib_renderer)
        alpha = np.abs(evaluation_rotation_deg(gt, correction="camera_yaw") - evaluation_rotation_deg(gt))
        rows.append((e.name, len(gt), f"{e.spec.resolved().subject_scale:.3f}", f"{np.median(heights):.0f}",
                     f"{dist.min():.1f}-{dist.max():.1f}", f"{alpha.max():.1f}", f"{flow.mean():.2f}",
                     f"{size_mb:.1f}", f"{res['figure3']['error_3d_cm_mean']:.2f}",
                     f"{res['figure3']['pa_mpjpe_cm_mean']:.2f}", f"{res['camera_yaw']['error_3d_cm_mean']:.2f}",
                     f"{res['none']['error_3d_cm_mean']:.1f}", f"{still['error_3d_cm_mean']:.1f}",
                     f"{still['pa_mpjpe_cm_mean']:.1f}", f"{iou:.2f}", f"{area_ratio:.2f}"))
    head = ("clip", "frames", "subject scale", "person px (median)", "pelvis dist m", "max alpha deg",
            "GT flow px/frame", "MB", "floor 3D cm", "floor PA cm", "floor 3D yaw-only", "floor 3D no rot",
            "still 3D cm", "still PA cm", "IoU actor/library", "area actor/library")
    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    table += ["| " + " | ".join(str(x) for x in r) + " |" for r in rows]
    lib_renderer.close()
    floors = np.array([float(r[8]) for r in rows])
    print("\n".join(table))
    cmd = " ".join(["/work/venv/bin/python benchmarks/bench_evaluation.py", *(sys.argv[1:] if argv is None else argv)])
    text = f"""## Evaluation suite

Command: `{cmd}`
(2 cores shared with other jobs, load average {load:.1f} at the start).

Synthesis: **{ms_frame:.0f} ms per 656x490 frame** (pyrender EGL on CPU: colour + part-id
render, ground shadow, compositing, exact flow, mp4v encoding), {args.time_frames} frames of walk_02.
The whole suite ({sum(r[1] for r in rows)} frames) renders in about
{sum(r[1] for r in rows) * ms_frame / 60000:.1f} min.

Per clip: `subject scale` = the actor's size relative to the CMU skeleton (so it is taller or
shorter than the library's median training height), `person px` = mask height, `max alpha`
= the largest Figure 3 perspective correction `atan((u - cx) / f)` along the clip.
Reference tracks, scored with `recogpose_core.evaluate` (section 3.1):
`floor` = the ground truth in the library's pose representation (standard bone lengths,
leave-one-clip-out `cm_per_unit`): the best a perfect recognizer can do (the paper reports
3.7 cm for its own format conversion); scored with the Figure 3 correction, with the camera
yaw only, and with no rotation. `still` = the standard rest pose facing the camera.
`IoU actor/library`, `area actor/library`: the actor's exact mask against the library body
model's silhouette of the same pose (pyrender library renderer, the azimuth a track would
report), scaled to the same height and centred (8 frames per clip): how different the
clothed actor looks from the library's body.

{chr(10).join(table)}

Mean floor: {floors.mean():.2f} cm (3D relative, Figure 3 correction). The floor is the
height-scale error (the subject scale differs from 1 by up to 7 %) and the bone-length
differences between the CMU skeleton and the standard skeleton; the rotation round trip itself
is exact. Without the perspective term (`yaw-only`) the same perfect poses lose the
`max alpha` degrees of rotation; without any rotation the error is meaningless.
"""
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
