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
    ap.add_argument("--doc", default=str(REPO / "docs" / "bench" / "library_coverage.md"))
    args = ap.parse_args(argv)
    unknown = [s for s in args.held_out if s not in TEST_TRIALS]
    if unknown:
        ap.error(f"no test trials for subject(s) {', '.join(unknown)}; choose from {', '.join(TEST_TRIALS)}")
    t0, load0 = time.perf_counter(), os.getloadavg()
    cache = Path(args.cache)
    catalog = load_catalog()
    density = load_preset("table2-i").library
    runner = Runner(cache, cache / "mocap_sources", workers=args.workers, rerun=False, progress=False)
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


if __name__ == "__main__":
    raise SystemExit(main())
