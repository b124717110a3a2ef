"""Output benchmark: the path on the ground, planted feet, and ``track.bvh`` in Blender.

On the synthetic suite clips present in ``--cache``/suite (true pelvis path, camera and mocap
feet in ``gt.npz``/``gt.json``), each clip is tracked with the default preset ``recogpose``
(the ``table2-i`` leave-one-clip-out library of ``bench_tracking.py``, cached by config key in
``--cache``/bench_tracking) and placed on the ground (:func:`recogpose_core._trajectory.ground_track`):

* camera: estimated focal length, tilt and height against the true camera;
* path: mean horizontal distance of ``root_world`` to the true pelvis (the ground frame
  below the true camera), in cm and as a fraction of the distance walked; also after
  removing the mean offset (the path's shape; the offset is mostly depth, i.e. the focal);
* contacts: per-frame agreement of the planted labels with the mocap's (a foot is planted
  where its ankle or its toe moves below 0.5 leg lengths/s within 5 cm of its lowest height);
* foot skating: horizontal ankle travel per frame (cm) on the frames the mocap has the foot
  planted (and the frame before), before and after pinning;
* Blender: ``track.bvh`` imported with Blender's own importer, headless
  (:mod:`recogpose_core._blender`): frame count, bone lengths over time, root travel and
  foot heights on planted frames.

Three sources per clip: the tracked pose with the camera estimated (what ``recogpose track``
writes), the tracked pose with the true camera given (``--camera-*`` options), and the true
pose (the ground truth's own joints and 2D; the method's floor without pose errors).

Usage::

    python benchmarks/bench_output.py --cache /work/cache-NAME

Writes ``docs/bench/output.md`` (or ``--doc``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tracking import Runner, md_table, with_library  # noqa: E402

from recogpose_core import CANONICAL_JOINTS, HUMANEVA_JOINTS  # noqa: E402
from recogpose_core.pipeline import blender_import_bvh, find_blender  # noqa: E402
from recogpose_core.pipeline import TRACK_BVH_PARENTS, write_track_bvh  # noqa: E402
from recogpose_core.pipeline import LEGS  # noqa: E402
from recogpose_core.evaluation import ground_truth_track  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.pipeline import read_track  # noqa: E402
from recogpose_core.pipeline import CameraHints, ground_track  # noqa: E402
from recogpose_core.synth import SUITE, load_ground_truth  # noqa: E402
from recogpose_registry._config import load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ANKLES = [a for _, _, a in LEGS]
TOES = [CANONICAL_JOINTS.index(n) for n in ("l_toe", "r_toe")]
CANON_ANKLES = [CANONICAL_JOINTS.index(n) for n in ("l_ankle", "r_ankle")]


def ground_frame(gt) -> tuple[np.ndarray, np.ndarray]:
    """Origin (camera centre at ground level) and rows (x right, y up, z toward the camera) of the ground frame."""
    r, t = gt.camera.R, gt.camera.t
    c = -r.T @ t
    x = r[0] * (1, 0, 1)
    x /= np.linalg.norm(x)
    fwd = r[2] * (1, 0, 1)
    fwd /= np.linalg.norm(fwd)
    return np.array([c[0], 0.0, c[2]]), np.stack([x, [0, 1.0, 0], -fwd])


def to_ground(gt, pts: np.ndarray) -> np.ndarray:
    o, axes = ground_frame(gt)
    return (pts - o) @ axes.T


def true_camera(gt) -> CameraHints:
    c = -gt.camera.R.T @ gt.camera.t
    return CameraHints(focal_px=float(gt.camera.K[0, 0]), tilt_deg=float(gt.meta["camera"]["pitch_deg"]),
                       height_cm=float(c[1]))


def gt_contacts(gt) -> np.ndarray:
    """Planted feet from the mocap: ankle or toe below 0.5 leg lengths/s within 5 cm of its lowest height."""
    j = gt.joints_3d
    leg = float(np.median(sum(np.linalg.norm(j[:, LEGS[0][a]] - j[:, LEGS[0][a + 1]], axis=1) for a in (0, 1))))
    out = np.zeros((len(gt), 2), bool)
    for k in range(2):
        still = np.zeros(len(gt), bool)
        for p in (gt.canonical_3d[:, CANON_ANKLES[k]], gt.canonical_3d[:, TOES[k]]):
            v = np.gradient(p[:, [0, 2]], axis=0) * gt.fps
            low = p[:, 1] < np.percentile(p[:, 1], 2) + 5.0
            still |= (np.linalg.norm(v, axis=1) < 0.5 * leg) & low
        out[:, k] = still
    return out


def skating(joints: np.ndarray, planted: np.ndarray) -> float:
    """Mean horizontal ankle travel (cm per frame) over frames where the foot is planted now and the frame before."""
    steps = []
    for k, a in enumerate(ANKLES):
        both = planted[1:, k] & planted[:-1, k]
        d = np.linalg.norm(np.diff(joints[:, a][:, [0, 2]], axis=0), axis=1)
        steps.append(d[both])
    s = np.concatenate(steps)
    return float(s.mean()) if s.size else float("nan")


def evaluate_output(gt, track, camera: CameraHints) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    g = ground_track(track, image_size=gt.image_size, camera=camera)
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    true_root = to_ground(gt, gt.joints_3d[:, 0])
    valid = track.valid
    d = np.linalg.norm((g.root_world - true_root)[:, [0, 2]], axis=1)[valid]
    walked = float(np.linalg.norm(np.diff(true_root[:, [0, 2]], axis=0), axis=1).sum())
    off = (g.root_world - true_root)[valid][:, [0, 2]].mean(axis=0)
    d_al = np.linalg.norm((g.root_world - true_root)[valid][:, [0, 2]] - off, axis=1)
    truth = gt_contacts(gt)
    est = g.contacts
    agree = (truth == est)[valid]
    tp = (truth & est)[valid].sum()
    true_w = to_ground(gt, gt.joints_3d)
    c = -gt.camera.R.T @ gt.camera.t
    return {
        "g": g, "sec": sec, "cpu": cpu, "walked": walked, "err": float(d.mean()), "err_aligned": float(d_al.mean()),
        "frac": float(d.mean()) / walked, "frac_aligned": float(d_al.mean()) / walked,
        "acc": float(agree.mean()), "precision": float(tp / max(est[valid].sum(), 1)),
        "recall": float(tp / max(truth[valid].sum(), 1)), "planted_true": float(truth[valid].mean()),
        "planted_est": float(est[valid].mean()),
        "skate_before": skating(g.joints_unpinned, truth & valid[:, None]),
        "skate_after": skating(g.joints_world, truth & valid[:, None]),
        "skate_before_own": skating(g.joints_unpinned, est), "skate_after_own": skating(g.joints_world, est),
        "skate_mocap": skating(true_w, truth),
        "cam": g.camera, "true_cam": (float(gt.camera.K[0, 0]), float(gt.meta["camera"]["pitch_deg"]), float(c[1])),
    }


def blender_check(track, res: dict, out: Path) -> dict:
    """Import the BVH in Blender and measure frames, bone lengths, root travel, planted foot heights."""
    g = res["g"]
    bvh = write_track_bvh(out, track, world_joints=g.joints_world, offsets=g.offsets)
    t0 = time.perf_counter()
    imp = blender_import_bvh(bvh)
    sec = time.perf_counter() - t0
    heads = imp.heads * 100.0  # cm, Blender axes (z up)
    idx = [imp.names.index(n) for n in HUMANEVA_JOINTS]
    h = heads[:, idx]
    spread = []
    for i, p in enumerate(TRACK_BVH_PARENTS):
        if p >= 0:
            length = np.linalg.norm(h[:, i] - h[:, p], axis=1)
            spread.append(float(length.max() - length.min()))
    root = h[:, 0, :2]
    travel = float(np.linalg.norm(np.diff(root, axis=0), axis=1).sum())
    ours = float(np.linalg.norm(np.diff(g.joints_world[:, 0][:, [0, 2]], axis=0), axis=1).sum())
    feet = np.concatenate([h[g.contacts[:, k], a, 2] for k, a in enumerate(ANKLES)])
    return {"sec": sec, "frames": heads.shape[0], "n": len(track), "bone_spread": max(spread), "travel": travel,
            "travel_ours": ours, "foot_mean": float(feet.mean()) if feet.size else np.nan,
            "foot_dev": float(np.abs(feet - g.ankle_height_cm).max()) if feet.size else np.nan,
            "ankle_h": g.ankle_height_cm, "version": imp.version,
            "names_ok": all(imp.flipped[imp.names.index(n)] == _mirror_name(n) for n in HUMANEVA_JOINTS)}


def _mirror_name(n: str) -> str:
    return {"l_": "r_", "r_": "l_"}.get(n[:2], n[:2]) + n[2:]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="/work/cache", help="suite clips, libraries, tracking results")
    ap.add_argument("--clips", nargs="*", help="suite entries (default: every one present in CACHE/suite)")
    ap.add_argument("--no-blender", action="store_true", help="skip the Blender import")
    ap.add_argument("--doc", default=str(REPO / "docs" / "bench" / "output.md"))
    args = ap.parse_args(argv)
    t_start, c_start = time.time(), _cpu()
    load0 = os.getloadavg()
    cache = Path(args.cache)
    entries = [e for e in SUITE if (not args.clips or e.name in args.clips) and (cache / "suite" / e.name / "gt.json").is_file()]
    if not entries:
        ap.error(f"no suite clips in {cache / 'suite'} (render them with `recogpose synth --suite`)")
    runner = Runner(cache, cache / "suite", workers=1, rerun=False, progress=False)
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    base = resolve_config(load_preset("recogpose"), cat)
    blender = None if args.no_blender else find_blender()
    rows: dict[str, list] = {"tracked": [], "tracked, true camera": [], "true pose": []}
    cams, blend = [], []
    tmp = Path(tempfile.mkdtemp(prefix="bench-output-"))
    for e in entries:
        gt = load_ground_truth(cache / "suite" / e.name)
        rec = runner.track("recogpose", with_library(base, lib_cfg, e, cat), e)
        track = read_track(cache / "bench_tracking" / rec.config_key / "track.json")
        sources = {"tracked": (track, CameraHints()), "tracked, true camera": (track, true_camera(gt)),
                   "true pose": (ground_truth_track(gt, correction="camera_yaw"), CameraHints())}
        for label, (tr, cam) in sources.items():
            r = evaluate_output(gt, tr, cam)
            rows[label].append((e.name, r))
            print(f"{e.name:14s} {label:22s} path {r['err']:6.1f} cm ({100 * r['frac']:5.1f} %), shape "
                  f"{r['err_aligned']:5.1f} cm; contacts {100 * r['acc']:5.1f} %; skating {r['skate_before']:.2f} -> "
                  f"{r['skate_after']:.2f} cm/frame", flush=True)
            if label == "tracked":
                cams.append((e.name, r["cam"], r["true_cam"]))
                if blender:
                    blend.append((e.name, blender_check(tr, r, tmp / f"{e.name}.bvh")))
    write_doc(args, argv, rows, cams, blend, blender, t_start, c_start, load0)
    bad = [f"{n}: {what}" for n, b in blend for what, fails in (
        (f"{b['frames']} frames in Blender for {b['n']}", b["frames"] != b["n"]),
        (f"bone lengths vary by {b['bone_spread']:.4f} cm", b["bone_spread"] > 0.01),
        (f"root travel {b['travel']:.1f} cm, ours {b['travel_ours']:.1f}", abs(b["travel"] - b["travel_ours"]) > 1e-3 * b["travel_ours"]),
        (f"planted ankles at {b['foot_mean']:.2f} cm on average, expected {b['ankle_h']:.2f} + heel lift",
         not b["ankle_h"] - 0.01 <= b["foot_mean"] < b["ankle_h"] + 2.0),
        ("left/right names Blender does not pair", not b["names_ok"])) if fails]
    for line in bad:
        print(f"FAIL {line}")
    return 1 if bad else 0


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _f(x, nd=1):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def write_doc(args, argv, rows, cams, blend, blender, t_start, c_start, load0) -> None:
    cmd = "python benchmarks/bench_output.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = ["# Output: path on the ground, planted feet, BVH in Blender (`benchmarks/bench_output.py`)", "",
           f"Command: `nice -n 10 {cmd}`; {len(cams)} suite clips (those rendered in the cache), "
           f"tracked with preset `recogpose` on the `table2-i` leave-one-clip-out library. "
           f"Wall {time.time() - t_start:.0f} s, CPU {_cpu() - c_start:.0f} s (this process and its Blender runs; "
           f"tracking a clip not cached yet counts too), load average at the start "
           f"{load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} on {os.cpu_count()} cores ({platform.machine()}).", ""]
    head = ["clip", "walked cm", "path err cm", "of walked", "shape err cm", "of walked", "contact acc.", "precision",
            "recall", "planted (true / est.)", "skating before", "after", "(own labels) before", "after",
            "mocap's own", "s"]
    for label, items in rows.items():
        out += [f"## {label}", ""]
        body = []
        for name, r in items:
            body.append([name, _f(r["walked"], 0), _f(r["err"]), f"{100 * r['frac']:.1f} %", _f(r["err_aligned"]),
                         f"{100 * r['frac_aligned']:.1f} %", f"{100 * r['acc']:.1f} %", f"{100 * r['precision']:.0f} %",
                         f"{100 * r['recall']:.0f} %", f"{100 * r['planted_true']:.0f} / {100 * r['planted_est']:.0f} %",
                         _f(r["skate_before"], 2), _f(r["skate_after"], 2), _f(r["skate_before_own"], 2),
                         _f(r["skate_after_own"], 2), _f(r["skate_mocap"], 2), f"{r['sec']:.2f}"])
        mean = lambda k: float(np.nanmean([r[k] for _, r in items]))  # noqa: E731
        body.append(["**mean**", _f(mean("walked"), 0), _f(mean("err")), f"{100 * mean('frac'):.1f} %",
                     _f(mean("err_aligned")), f"{100 * mean('frac_aligned'):.1f} %", f"{100 * mean('acc'):.1f} %",
                     f"{100 * mean('precision'):.0f} %", f"{100 * mean('recall'):.0f} %",
                     f"{100 * mean('planted_true'):.0f} / {100 * mean('planted_est'):.0f} %", _f(mean("skate_before"), 2),
                     _f(mean("skate_after"), 2), _f(mean("skate_before_own"), 2), _f(mean("skate_after_own"), 2),
                     _f(mean("skate_mocap"), 2), ""])
        out += [md_table(head, body), ""]
    out += ["Skating: cm of horizontal ankle travel per frame on the frames the mocap has the foot planted (this "
            "frame and the one before); 'own labels' on the frames the detector has it planted (pinned there, so "
            "near 0 after); 'mocap's own': the true ankle's travel on the same frames (a planted ankle rolls a "
            "little from heel to toe). 'shape err': the path error after removing its mean offset.", "",
            "Reading: with the camera estimated, the absolute path error is mostly depth: the focal length is "
            "assumed (one image width, 656 px) where the suite's cameras have 760-934 px, and depth scales with it; "
            "the path's shape is within a few cm. Given the true camera (`--camera-focal-px`, `--camera-tilt-deg`, "
            "`--camera-height-cm`), what remains is the tracked subject's size (the registration scale is px per "
            "cm of the library's median body) and, in runs, the tracked pose's short steps. Contacts are found "
            "well on the true pose; on tracked poses the planted foot slides with the body, so fewer planted "
            "frames are found (recall), and skating on the mocap's planted frames falls less than on the "
            "detector's own (where pinning leaves none). The Blender table's largest planted-ankle deviation is "
            "the heel lifting at push-off (a foot the straight leg cannot reach rises rather than slides).", "",
            "## Camera estimated from the tracked person", ""]
    out += [md_table(["clip", "focal px (true)", "tilt deg (true)", "height cm (true)"],
                     [[n, f"{c.focal_px:.0f} ({t[0]:.0f})", f"{c.tilt_deg:.1f} ({t[1]:.1f})",
                       f"{c.height_cm:.0f} ({t[2]:.0f})"] for n, c, t in cams]), ""]
    out += ["## `track.bvh` in Blender", ""]
    if not blend:
        out += [f"Not run: {'--no-blender' if args.no_blender else 'no Blender found'}.", ""]
    else:
        out += [f"Blender {blend[0][1]['version']} (Debian's `blender`), `bpy.ops.import_anim.bvh` with its default "
                "axes and `global_scale=0.01`, read back frame by frame (pose-bone heads in world space).", ""]
        out += [md_table(["clip", "frames (track)", "bone length spread over time cm", "root travel cm (ours)",
                          "planted ankle height cm: mean, max dev (expected)", "left/right names", "import s"],
                         [[n, f"{b['frames']} ({b['n']})", f"{b['bone_spread']:.4f}", f"{b['travel']:.1f} ({b['travel_ours']:.1f})",
                           f"{b['foot_mean']:.2f}, {b['foot_dev']:.3f} ({b['ankle_h']:.2f})", "mirror" if b["names_ok"] else "NOT",
                           f"{b['sec']:.1f}"] for n, b in blend]), ""]
    write_bytes_atomic(Path(args.doc), "\n".join(out).encode("utf-8"))
    print(f"wrote {args.doc}")


if __name__ == "__main__":
    raise SystemExit(main())
