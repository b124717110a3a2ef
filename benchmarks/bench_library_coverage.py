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

``--replay`` is the fast check of the chain's additions on the same unseen subjects: the
``preset`` library only, the front half of ``recogpose`` run once per test clip and cached
(``bench_refine.capture``), then the chain, the refiner and the smoother re-run for each of
:data:`REPLAY_VARIANTS` (candidate blending, docs/chaining.md). It writes
``docs/bench/library_coverage_replay.md`` (``--doc``).
"""

from __future__ import annotations

import argparse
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
#: ``--replay``: variant -> chainer param overrides of the ``recogpose`` preset (its refiner and smoother)
REPLAY_VARIANTS = {
    "no blend": {"blend_temperature": 0.0},
    "recogpose": {},
    "blend T300 r12": {"blend_temperature": 300.0, "blend_radius_cm": 12.0},
    "blend T1e6 r12": {"blend_temperature": 1e6, "blend_radius_cm": 12.0},
    "blend T1000 r8": {"blend_temperature": 1000.0, "blend_radius_cm": 8.0},
    "blend T1000 r20": {"blend_temperature": 1000.0, "blend_radius_cm": 20.0},
}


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


def replay(args, argv, *, runner: Runner, catalog, density, t0: float, load0) -> int:
    """``--replay``: the chain's variants on cached front halves of the held-out subjects' clips."""
    from bench_refine import Clip, capture, run_variant

    c0 = time.process_time()
    cols = [rc.HUMANEVA_JOINTS.index(j) for j in JOINTS]
    base = load_preset("recogpose")
    rows, pooled = [], {v: [] for v in REPLAY_VARIANTS}
    for subject in args.held_out:
        entries = ensure_test_clips(runner.suite_dir, TEST_TRIALS[subject])
        label, clips = library_rows(subject)[0]
        cfg = base.model_copy(update={"library": density.model_copy(
            update={"clips": clips, "renderer": StageTable(**ASF_RASTER), "skeleton": "cmu_asf"})})
        cfg._source = f"recogpose, library {label} without {subject}"
        cfg = resolve_config(cfg, catalog)
        res = {v: [] for v in REPLAY_VARIANTS}
        for e in entries:
            clip = Clip(e.name, runner.suite_dir / e.name, clips, "60")
            data, lib, gt = capture(runner, cfg, clip)
            chained: dict = {}
            for v, over in REPLAY_VARIANTS.items():
                out = run_variant(runner, cfg, data, lib, gt, over, None, chained)
                n = max(len(out.mirrored), 1)
                res[v].append((out.ev, 1000 * out.chain_cpu / n))
                print(f"{subject} {e.name} {v}: {np.nanmean(out.ev.error_3d_cm):.2f} cm", flush=True)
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
    cmd = "python benchmarks/bench_library_coverage.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    variants = "; ".join(f"`{v}` = {over or 'the preset as shipped'}" for v, over in REPLAY_VARIANTS.items())
    text = f"""# Candidate blending on unseen subjects (replay of the coverage benchmark's clips)

`{cmd}`: {(time.perf_counter() - t0) / 60:.1f} min wall, {(time.process_time() - c0) / 60:.1f} min CPU (this
process; front halves cached under `bench_refine/` are reused), load average {load0[0]:.2f} at the start and
{os.getloadavg()[0]:.2f} at the end; {machine()}.

The `preset` library of docs/bench/library_coverage.md (the `recogpose` trials without the held-out
subject; `raster`, d_L = {density.d_l:g} units, {density.n_views} views, `cmu_asf`), the held-out subject's
clips on its own skeleton. The front half of `recogpose` runs once per clip; the chain (one BLAS thread),
the refiner and the smoother re-run per variant. Errors after smoothing, frames pooled over the subject's
clips; per joint: mean of the clip means. Variants: {variants} (chainer params, docs/chaining.md).
## Summary

{summary}

## Per subject

{table}
"""
    write_bytes_atomic(Path(args.doc), text.encode("utf-8"))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
