"""Library coverage: does a library with more subjects and trials track unseen people better?

Leave-one-subject-out on the bundled CMU ASF/AMC trials. For each held-out subject, two
libraries at the same density (``table2-i``: d_L = 6 units, 24 views, ``raster``), both on the
``cmu_asf`` standard skeleton and both without any trial of the held-out subject:

* ``preset``: the trials of the ``recogpose`` preset's ``[library] clips``;
* ``all bundled``: every bundled ASF/AMC trial (``list_bundled_clips(source="asf_amc")``).

Test clips: trials of the held-out subject rendered by
:func:`recogpose_core.synth.synthesize_clip` on that subject's own skeleton
(``subject_scale = 1``), tracked with preset ``recogpose`` (with the clip's
``background.mp4``) and scored with the section 3.1 measures, plus the *nearest pose* floor
(D_psi, eq 7, of each ground-truth pose to the closest library pose, cm) and the retrieval
stage's time per frame (``TrackingResult.timings``, wall) (it grows with the library).

    python benchmarks/bench_library_coverage.py [--cache /work/cache] [--held-out 07 02 127]

Writes ``docs/bench/library_coverage.md`` (``--doc``).

``--replay`` is the fast check of the back half (chain, refiner, smoother) on the same unseen subjects: the
``preset`` library only, the front half of ``recogpose`` run once per test clip and cached
(``bench_refine.capture``), then the chain, the refiner and the smoother re-run for each of
:data:`REPLAY_VARIANTS` (candidate blending, docs/chaining.md; the refiner's trunk lean,
docs/refinement.md), and the error is decomposed stage by stage (:func:`decompose`). It writes
``docs/bench/library_coverage_replay.md`` (``--doc``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_mocap_sources import ensure_test_clips, nearest_pose_cm  # noqa: E402
from bench_tracking import ASF_RASTER, Runner, machine, md_table  # noqa: E402

import recogpose_core as rc  # noqa: E402
from recogpose_core.evaluation import evaluate, pooled_summary  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.pipeline import read_track  # noqa: E402
from recogpose_core.synth import load_ground_truth  # noqa: E402
from recogpose_registry._catalog import load_catalog  # noqa: E402
from recogpose_registry._config import StageTable, load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# held-out subject -> its test trials (trial, seed, start s, duration s)
TEST_TRIALS = {
    "07": (("07_02", 31, 0.3, 2.0), ("07_06", 32, 0.5, 2.0)),
    "02": (("02_02", 21, 0.2, 2.0), ("02_03", 22, 0.0, 1.4)),
    "127": (("127_03", 24, 0.3, 2.0), ("127_04", 25, 1.0, 2.0)),
}
JOINTS = ("head", "l_wrist", "r_wrist", "l_knee", "r_knee", "l_ankle", "r_ankle")
#: ``--replay``: variant -> chainer param overrides of the ``recogpose`` preset (its refiner and smoother);
#: a ``"refiner"`` key holds params over the preset's ``[refiner]`` table instead
REPLAY_VARIANTS = {
    "no blend": {"blend_temperature": 0.0},
    "no trunk": {"refiner": {"trunk": False}},
    "recogpose": {},
    "trunk s0.04": {"refiner": {"trunk": True, "trunk_sigma": 0.04}},
    "trunk s0.01": {"refiner": {"trunk": True, "trunk_sigma": 0.01}},
    "blend T1000 r12": {"blend_temperature": 1000.0, "blend_radius_cm": 12.0},
    "balance before": {"lambda_1": 0.01, "facing_limit_deg": 90.0, "travel_weight": 30.0, "rate_momentum_power": 3.0},
}
#: ``--replay``'s decomposition: the stages of the back half, each scored against the truth per frame
#: (:func:`decompose`)
STAGES = ("proportions floor", "nearest library pose", "pool oracle", "pool oracle, chosen branch",
          "chosen", "blended", "refined", "smoothed", "smoothed, sides by truth", "smoothed, best scale")


def subject_of(clip: str) -> str:
    """``bundled:cmu_07_02`` -> ``07``."""
    return clip.split(":", 1)[-1].split("_")[1]


def library_rows(subject: str) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """(label, clips) of the two libraries without ``subject``."""
    preset = tuple(c for c in load_preset("recogpose").library.clips if subject_of(c) != subject)
    every = tuple(f"bundled:{n}" for n in rc.list_bundled_clips(source="asf_amc") if subject_of(n) != subject)
    return (("preset", preset), ("all bundled", every))


def measure(subject: str, *, density, runner: Runner, catalog, cache: Path) -> dict[str, SimpleNamespace]:
    entries = ensure_test_clips(runner.suite_dir, TEST_TRIALS[subject])
    base = load_preset("recogpose")
    out = {}
    for label, clips in library_rows(subject):
        cfg = base.model_copy(update={"library": density.model_copy(
            update={"clips": clips, "renderer": StageTable(**ASF_RASTER), "skeleton": "cmu_asf"})})
        cfg._source = f"recogpose, library {label} without {subject}"
        cfg = resolve_config(cfg, catalog)
        lib = runner.library(cfg)
        tracked, near, retrieve_ms = [], [], []
        for e in entries:
            rec = runner.track(label, cfg, e)
            gt = load_ground_truth(runner.suite_dir / e.name)
            tracked.append(evaluate(read_track(cache / "bench_tracking" / rec.config_key / "track.json"), gt))
            near.append(nearest_pose_cm(lib, gt))
            t = rec.timings.get("retrieve")
            if t is not None:
                retrieve_ms.append(1000.0 * float(t) / max(rec.n_frames, 1))
        err = np.concatenate([r.error_3d_cm[np.isfinite(r.error_3d_cm)] for r in tracked])
        out[label] = SimpleNamespace(
            clips=clips, lib=lib, entries=entries, summary=pooled_summary(tracked), near=np.concatenate(near),
            above10=float(np.mean(err > 10.0)), per_clip=[r.summary()["error_3d_cm_mean"] for r in tracked],
            per_joint=np.nanmean([r.per_joint_3d_cm for r in tracked], axis=0),
            retrieve_ms=float(np.mean(retrieve_ms)) if retrieve_ms else float("nan"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="/work/cache", help="libraries, test clips, tracking results")
    ap.add_argument("--held-out", nargs="+", default=list(TEST_TRIALS), metavar="SUBJECT",
                    help=f"subjects to test on, one at a time (default {' '.join(TEST_TRIALS)})")
    ap.add_argument("--workers", type=int, default=2, help="processes for library builds")
    ap.add_argument("--doc", default=None, help="output page (default docs/bench/library_coverage.md, "
                    "or library_coverage_replay.md with --replay)")
    ap.add_argument("--replay", action="store_true", help="the preset library only; the chain's variants replayed "
                    "on cached front halves (REPLAY_VARIANTS)")
    args = ap.parse_args(argv)
    args.doc = args.doc or str(REPO / "docs" / "bench" / ("library_coverage_replay.md" if args.replay else "library_coverage.md"))
    unknown = [s for s in args.held_out if s not in TEST_TRIALS]
    if unknown:
        ap.error(f"no test trials for subject(s) {', '.join(unknown)}; choose from {', '.join(TEST_TRIALS)}")
    t0, load0 = time.perf_counter(), os.getloadavg()
    cache = Path(args.cache)
    catalog = load_catalog()
    density = load_preset("table2-i").library
    runner = Runner(cache, cache / "mocap_sources", workers=args.workers, rerun=False, progress=False)
    if args.replay:
        return replay(args, argv, runner=runner, catalog=catalog, density=density, t0=t0, load0=load0)
    results = {s: measure(s, density=density, runner=runner, catalog=catalog, cache=cache) for s in args.held_out}
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
    write_doc(args, argv, results, density, wall=time.perf_counter() - t0, cpu=cpu, load0=load0, load1=os.getloadavg())
    return 0


def write_doc(args, argv, results, density, *, wall, cpu, load0, load1) -> None:
    cols = [rc.HUMANEVA_JOINTS.index(j) for j in JOINTS]
    sections, pooled = [], {}
    for subject, res in results.items():
        rows = []
        for label, r in res.items():
            s = r.summary
            rows.append([label, str(len(r.clips)), str(r.lib.n_poses), str(r.lib.n_entries),
                         f"{s['error_3d_cm_mean']:.2f}", f"{s['error_3d_cm_median']:.2f}", f"{100 * r.above10:.0f}%",
                         f"{s['error_2d_px_mean']:.2f}", f"{s['pa_mpjpe_cm_mean']:.2f}", f"{np.mean(r.near):.2f}",
                         f"{r.retrieve_ms:.1f}"] + [f"{x:.2f}" for x in r.per_clip])
            pooled.setdefault(label, []).append(r)
        entries = next(iter(res.values())).entries
        table = md_table(["library", "trials", "poses", "entries", "3D cm mean", "median", "> 10 cm", "2D px",
                          "PA-MPJPE cm", "nearest pose cm", "retrieve ms/frame (wall)"]
                         + [f"cmu_{e.trial} cm" for e in entries], rows)
        pj = md_table(["library"] + list(JOINTS),
                      [[label] + [f"{r.per_joint[c]:.1f}" for c in cols] for label, r in res.items()])
        lists = "\n".join(f"- {label}: {', '.join(c.split(':')[1] for c in r.clips)}" for label, r in res.items())
        sections.append(f"## Held-out subject {subject}\n\n{lists}\n\n{table}\n\nPer joint (3D cm, mean of the clip means):\n\n{pj}\n")
    summary = md_table(["library", "held-out subjects", "mean of subject means, 3D cm", "2D px", "> 10 cm"],
                       [[label, str(len(rs)), f"{np.mean([r.summary['error_3d_cm_mean'] for r in rs]):.2f}",
                         f"{np.mean([r.summary['error_2d_px_mean'] for r in rs]):.2f}",
                         f"{100 * np.mean([r.above10 for r in rs]):.0f}%"] for label, rs in pooled.items()])
    cmd = "python benchmarks/bench_library_coverage.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    text = f"""# Library coverage: the preset's trials vs every bundled trial, on unseen subjects

`{cmd}`: {wall / 60:.1f} min wall, {cpu / 60:.1f} min CPU (this process and its library-build
workers), load average {load0[0]:.2f} at the start and {load1[0]:.2f} at the end; {machine()}.
Libraries: `raster`, d_L = {density.d_l:g} units, {density.n_views} views, `cmu_asf` skeleton, each
without any trial of the held-out subject. Test clips: the held-out subject's trials on its own
skeleton (`synthesize_clip`, `subject_scale = 1`), tracked with preset `recogpose` and the clip's
`background.mp4`; errors after smoothing, frames pooled over the subject's clips.

## Summary

{summary}

{chr(10).join(sections)}
"""
    write_bytes_atomic(Path(args.doc), text.encode("utf-8"))
    print(f"wrote {args.doc}")


def joint_errors(track, gt) -> np.ndarray:
    """Per-frame, per-joint 3D relative errors of ``track`` (section 3.1), (F_gt, 15) cm, NaN where not valid."""
    from recogpose_core.evaluation import evaluation_rotation_deg, relative_errors_3d

    out = np.full((len(gt), len(rc.HUMANEVA_JOINTS)), np.nan)
    ok = np.asarray(track.valid) & np.isfinite(track.joints_3d).all(axis=(1, 2))
    fi = np.asarray(track.frame_index)[ok]
    out[fi] = relative_errors_3d(track.joints_3d[ok], gt.joints_3d[fi], evaluation_rotation_deg(gt)[fi])
    return out


def decompose(runner: Runner, cfg, data, lib, gt, chained: dict) -> dict[str, np.ndarray]:
    """Where one clip's error comes from: :data:`STAGES` -> per-frame, per-joint 3D errors (F, 15) cm
    (``nearest library pose``: (F, 1), D_psi of eq 7, the largest joint distance), on the frames
    the final track and the front half both cover.

    * ``proportions floor``: the truth on the library's skeleton (its bones at its ``cm_per_unit``,
      directions kept): what the library's proportions alone cost;
    * ``pool oracle``: the candidate of the frame's pool closest to the truth (the chain's choice at
      best); ``, chosen branch``: among the candidates on the chosen one's mirror branch;
    * ``chosen``: the chain's candidates (no blending, refiner or smoother); ``blended``: the preset's
      chain; ``refined``: and its refiner; ``smoothed``: the preset's track;
    * ``smoothed, sides by truth``: per frame the better of the track and its limbs-exchanged copy;
    * ``smoothed, best scale``: the track times the one scale that fits it best to the truth (the
      subject's stature known).
    """
    from bench_refine import NONE, run_variant
    from recogpose_core import CANONICAL_PARENTS, HUMANEVA_INDEX, rotation_y, set_bone_lengths, standard_skeleton
    from recogpose_core.evaluation import evaluation_rotation_deg
    from recogpose_plugins.chaining._side_cue import exchange_sides

    idx, cm = list(HUMANEVA_INDEX), float(lib.cm_per_unit)
    chosen = run_variant(runner, cfg, data, lib, gt, {"blend_temperature": 0.0}, NONE, chained)
    final = run_variant(runner, cfg, data, lib, gt, {}, None, chained)
    rcls = runner.catalog.get("refiner", cfg.refiner.plugin)
    refined = rcls(rcls.Params(**cfg.refiner.params)).refine(final.raw_track, data["refine_kept"], lib, fps=data["fps"])
    smoothed = final.track
    e = {"chosen": joint_errors(chosen.raw_track, gt), "blended": joint_errors(final.raw_track, gt),
         "refined": joint_errors(refined, gt), "smoothed": joint_errors(smoothed, gt)}
    ok = np.asarray(smoothed.valid)
    x3, x2 = np.array(smoothed.joints_3d), np.array(smoothed.joints_2d)
    x3[ok], x2[ok] = exchange_sides(x3[ok], x2[ok])
    ex = joint_errors(dataclasses.replace(smoothed, joints_3d=x3, joints_2d=x2), gt)
    e["smoothed, sides by truth"] = np.where((ex.mean(1) < e["smoothed"].mean(1))[:, None], ex, e["smoothed"])
    g = gt.joints_3d - gt.joints_3d[:, :1]
    rot = rotation_y(evaluation_rotation_deg(gt))
    fi = np.asarray(smoothed.frame_index)[ok]
    t = np.full_like(g, np.nan)
    t[fi] = np.einsum("fij,fkj->fki", rot[fi], smoothed.joints_3d[ok] - smoothed.joints_3d[ok][:, :1])
    good = np.isfinite(t).all(axis=(1, 2))
    scale = float(np.sum(t[good] * g[good]) / max(np.sum(t[good] ** 2), 1e-12))
    e["smoothed, best scale"] = np.linalg.norm(scale * t - g, axis=-1)
    bones = np.asarray(standard_skeleton(lib.skeleton).bone_lengths) * cm
    floor = set_bone_lengths(gt.canonical_3d, bones, CANONICAL_PARENTS)[:, idx]
    e["proportions floor"] = np.linalg.norm(floor - floor[:, :1] - g, axis=-1)
    e["nearest library pose"] = nearest_pose_cm(lib, gt)[:, None]
    oracle, branch = np.full_like(g[..., 0], np.nan), np.full_like(g[..., 0], np.nan)
    mirrored = np.asarray(chosen.raw_track.diagnostics["mirrored"])
    row_of = {int(f): r for r, f in enumerate(chosen.raw_track.frame_index)}
    for f, pool in enumerate(data["pools"]):
        if pool is None or len(pool) == 0 or f not in row_of:
            continue
        j = lib.joints_camera(pool.entries, pool.mirrored)[:, idx] * cm
        err = np.linalg.norm((j - j[:, :1]) @ rot[f].T - g[f], axis=-1)
        k = int(np.argmin(err.mean(axis=1)))
        oracle[f] = err[k]
        m = mirrored[row_of[f]]
        same = pool.mirrored == (m > 0.5) if np.isfinite(m) else np.ones(len(pool), bool)
        branch[f] = err[same][int(np.argmin(err[same].mean(axis=1)))]
    e["pool oracle"], e["pool oracle, chosen branch"] = oracle, branch
    keep = np.isfinite(e["smoothed"]).all(axis=1) & np.isfinite(oracle).all(axis=1)
    return {k: e[k][keep] for k in STAGES}


def replay(args, argv, *, runner: Runner, catalog, density, t0: float, load0) -> int:
    """``--replay``: the chain's variants on cached front halves of the held-out subjects' clips."""
    from bench_refine import Clip, capture, run_variant

    c0 = time.process_time()
    cols = [rc.HUMANEVA_JOINTS.index(j) for j in JOINTS]
    base = load_preset("recogpose")
    rows, pooled, decomposition = [], {v: [] for v in REPLAY_VARIANTS}, []
    for subject in args.held_out:
        entries = ensure_test_clips(runner.suite_dir, TEST_TRIALS[subject])
        label, clips = library_rows(subject)[0]
        cfg = base.model_copy(update={"library": density.model_copy(
            update={"clips": clips, "renderer": StageTable(**ASF_RASTER), "skeleton": "cmu_asf"})})
        cfg._source = f"recogpose, library {label} without {subject}"
        cfg = resolve_config(cfg, catalog)
        res = {v: [] for v in REPLAY_VARIANTS}
        parts = []
        for e in entries:
            clip = Clip(e.name, runner.suite_dir / e.name, clips, "60")
            data, lib, gt = capture(runner, cfg, clip)
            chained: dict = {}
            parts.append(decompose(runner, cfg, data, lib, gt, chained))
            for v, over in REPLAY_VARIANTS.items():
                over = dict(over)
                refiner = (cfg.refiner.plugin, {**cfg.refiner.params, **over.pop("refiner")}) if "refiner" in over else None
                out = run_variant(runner, cfg, data, lib, gt, over, refiner, chained)
                n = max(len(out.mirrored), 1)
                res[v].append((out.ev, 1000 * out.chain_cpu / n))
                print(f"{subject} {e.name} {v}: {np.nanmean(out.ev.error_3d_cm):.2f} cm", flush=True)
        stages = {k: np.concatenate([p[k] for p in parts]) for k in STAGES}
        decomposition.append((subject, stages))
        for v, evs in res.items():
            e3 = np.concatenate([ev.error_3d_cm[np.isfinite(ev.error_3d_cm)] for ev, _ in evs])
            e2 = np.concatenate([ev.error_2d_px[np.isfinite(ev.error_2d_px)] for ev, _ in evs])
            pj = np.nanmean([ev.per_joint_3d_cm for ev, _ in evs], axis=0)
            ms = float(np.mean([m for _, m in evs]))
            pooled[v].append((e3.mean(), e2.mean(), float(np.mean(e3 > 10)), pj))
            rows.append([subject, v, f"{e3.mean():.2f}", f"{np.median(e3):.2f}", f"{100 * np.mean(e3 > 10):.0f}%",
                         f"{e2.mean():.2f}", f"{pj.max():.1f}", f"{ms:.1f}"] + [f"{pj[c]:.1f}" for c in cols])
    summary = md_table(["variant", "mean of subject means, 3D cm", "2D px", "> 10 cm", "worst joint (mean over subjects) cm"],
                       [[v, f"{np.mean([p[0] for p in ps]):.2f}", f"{np.mean([p[1] for p in ps]):.2f}",
                         f"{100 * np.mean([p[2] for p in ps]):.0f}%", f"{np.mean([p[3] for p in ps], axis=0).max():.1f}"]
                        for v, ps in pooled.items()])
    table = md_table(["subject", "variant", "3D cm mean", "median", "> 10 cm", "2D px", "worst joint cm",
                      "chain CPU ms/frame"] + list(JOINTS), rows)
    dec = md_table(["stage"] + [f"{s} cm" for s, _ in decomposition] + [f"{s} > 10 cm" for s, _ in decomposition],
                   [[k] + [f"{np.mean(st[k].mean(axis=1)):.2f}" for _, st in decomposition]
                    + [f"{100 * np.mean(st[k].mean(axis=1) > 10):.0f}%" if st[k].shape[1] > 1 else "-" for _, st in decomposition]
                    for k in STAGES])
    trunk = ("thorax", "l_shoulder", "r_shoulder")
    dec_cols = [rc.HUMANEVA_JOINTS.index(j) for j in trunk] + cols
    dec_joints = md_table(["subject", "stage"] + list(trunk + JOINTS),
                          [[s, k] + [f"{st[k][:, c].mean():.1f}" for c in dec_cols] for s, st in decomposition
                           for k in STAGES if st[k].shape[1] > 1])
    cmd = "python benchmarks/bench_library_coverage.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    variants = "; ".join(f"`{v}` = {over or 'the preset as shipped'}" for v, over in REPLAY_VARIANTS.items())
    text = f"""# The back half on unseen subjects (replay of the coverage benchmark's clips)

`{cmd}`: {(time.perf_counter() - t0) / 60:.1f} min wall, {(time.process_time() - c0) / 60:.1f} min CPU (this
process; front halves cached under `bench_refine/` are reused), load average {load0[0]:.2f} at the start and
{os.getloadavg()[0]:.2f} at the end; {machine()}.

The `preset` library of docs/bench/library_coverage.md (the `recogpose` trials without the held-out
subject; `raster`, d_L = {density.d_l:g} units, {density.n_views} views, `cmu_asf`), the held-out subject's
clips on its own skeleton. The front half of `recogpose` runs once per clip; the chain (one BLAS thread),
the refiner and the smoother re-run per variant. Errors after smoothing, frames pooled over the subject's
clips; per joint: mean of the clip means. Variants: {variants} (chainer params, docs/chaining.md; `refiner`:
params of `silhouette_fit`, docs/refinement.md).
## Summary

{summary}

## Per subject

{table}

## Decomposition (`recogpose` as shipped)

Each stage of the back half scored against the truth on the frames that have both a pool and a final
pose (3D relative error, mean over the frames pooled over the subject's clips; `nearest library pose` is
D_psi of eq 7, the largest joint distance, so not comparable with the others; :func:`decompose`):
the proportions' floor (the truth on the library's skeleton), the candidate closest to the truth in the
frame's pool (on any branch, and on the chosen candidate's mirror branch), the chain's candidates, the
blend, the refiner, the smoother, and two oracles of the final track: the limb sides chosen by the truth
per frame and the one scale that fits the track best to the truth.

{dec}

Per joint (cm):

{dec_joints}
"""
    write_bytes_atomic(Path(args.doc), text.encode("utf-8"))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
