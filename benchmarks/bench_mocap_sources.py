"""The two bundled mocap sources measured against each other: DMGNN BVH clips vs CMU ASF/AMC.

* Skeletons: torso (pelvis -> base of the neck), its height, and the limb lengths (cm) of
  every bundled ASF subject's rest pose and of the BVH skeleton; mean and std across the
  ASF subjects.
* Two small libraries with the fast ``raster`` renderer at the same density (``d_l``,
  ``n_views``; default those of ``table2-i``, d_L = 6 units and 24 views): the nine BVH
  clips other than ``walk_01`` (the motion of ``cmu_02_01``, see
  ``recogpose_core/data/mocap/cmu_asfamc/README.md``), and the ASF/AMC trials of every
  subject but the held-out one.
* Held-out test clips rendered with :func:`recogpose_core.synth.synthesize_clip` from the
  AMC trials of a held-out ASF subject (02, then 127; the ASF library is rebuilt without it), so the synthetic actor has that
  subject's real proportions (``subject_scale = 1``). Each is tracked with the default preset
  ``recogpose`` against each library (with the clip's ``background.mp4``) and scored with the
  section 3.1 measures: 3D relative error (cm), 2D (px), per-joint 3D error. Two floors that
  need no tracking: the *representation* error (the ground truth normalized to the library's
  standard skeleton and scaled by its ``cm_per_unit``:
  :func:`recogpose_core._metrics.representation_track`) and the *nearest pose* (D_psi, eq 7,
  of each ground-truth pose to the closest library pose, in cm).

Libraries, clips and tracking results are cached under ``--cache``.

    python benchmarks/bench_mocap_sources.py [--quick] [--cache /work/cache]

Writes ``docs/bench/mocap_sources.md`` (``--doc``).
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

from bench_tracking import ASF_RASTER, RASTER, Runner, machine, md_table  # noqa: E402

import recogpose_core as rc  # noqa: E402
from recogpose_core.evaluation import evaluate, pooled_summary, representation_track  # noqa: E402
from recogpose_core.io import write_bytes_atomic  # noqa: E402
from recogpose_core.body import OutputProportions, skeleton_from_joints  # noqa: E402
from recogpose_core.pipeline import read_track  # noqa: E402
from recogpose_core.synth import SynthSpec, load_ground_truth, synthesize_background, synthesize_clip  # noqa: E402
from recogpose_plugins.motion import AsfAmcSource  # noqa: E402
from recogpose_registry._catalog import load_catalog  # noqa: E402
from recogpose_registry._config import StageTable, load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BVH_LIBRARY = tuple(f"bundled:{n}" for n in rc.list_bundled_clips(source="bvh") if n != "walk_01")
# held-out subject -> its test trials (trial, seed, start s, duration s); --quick: the first one
TEST_TRIALS = {
    "02": (("02_02", 21, 0.2, 2.0), ("02_03", 22, 0.0, 1.4), ("02_01", 23, 0.5, 2.0)),
    "127": (("127_03", 24, 0.3, 2.0), ("127_04", 25, 1.0, 2.0)),
}
JOINTS = ("thorax", "l_shoulder", "r_shoulder", "l_wrist", "r_wrist", "l_ankle", "r_ankle")

# canonical bones reported, (label, parent, child); limbs are averaged over the two sides
BONES = (
    ("torso", "pelvis", "thorax"), ("neck", "thorax", "neck"), ("head", "neck", "head"),
    ("shoulder", "thorax", "{s}_shoulder"), ("upper arm", "{s}_shoulder", "{s}_elbow"),
    ("forearm", "{s}_elbow", "{s}_wrist"), ("hand", "{s}_wrist", "{s}_hand"), ("hip", "pelvis", "{s}_hip"),
    ("thigh", "{s}_hip", "{s}_knee"), ("shin", "{s}_knee", "{s}_ankle"), ("foot", "{s}_ankle", "{s}_toe"),
)


def bone_lengths(rest: np.ndarray) -> dict[str, float]:
    """Bone lengths (cm) of a canonical rest pose (20, 3) cm, the two sides averaged, plus the
    height of the base of the neck above the pelvis (``neck base height``)."""
    out = {}
    for label, a, b in BONES:
        sides = ("l", "r") if "{s}" in a + b else ("l",)
        out[label] = float(np.mean([np.linalg.norm(rest[rc.joint_index(b.format(s=s))] - rest[rc.joint_index(a.format(s=s))])
                                    for s in sides]))
    out["neck base height"] = float(rest[rc.joint_index("thorax"), 1] - rest[rc.joint_index("pelvis"), 1])
    return out


def skeleton_table() -> tuple[str, dict[str, dict[str, float]]]:
    """Markdown table of the bone lengths of every ASF subject, their mean/std, and the BVH skeleton."""
    rows = {}
    for asf in sorted(rc.ASF_AMC_DIR.glob("*.asf"), key=lambda p: int(p.stem)):
        rows[f"ASF {asf.stem}"] = bone_lengths(AsfAmcSource().read(asf).canonical[0])
    vals = np.array([list(r.values()) for r in rows.values()])
    keys = list(next(iter(rows.values())))
    mean, std = dict(zip(keys, vals.mean(0))), dict(zip(keys, vals.std(0)))
    # the standard skeletons in their T-pose (left/right averaged), units to cm
    bvh = bone_lengths(rc.STANDARD_REST_POSE * rc.CM_PER_UNIT)
    asf = bone_lengths(rc.STANDARD_SKELETONS["cmu_asf"].rest_pose * rc.CM_PER_UNIT)
    header = ["skeleton"] + keys
    body = [[k] + [f"{r[c]:.1f}" for c in keys] for k, r in rows.items()]
    body.append(["**ASF mean ± std**"] + [f"**{mean[c]:.1f} ± {std[c]:.1f}**" for c in keys])
    body.append(["BVH (DMGNN) = standard `cmu_bvh`"] + [f"{bvh[c]:.1f}" for c in keys])
    body.append(["standard `cmu_asf`"] + [f"{asf[c]:.1f}" for c in keys])
    return md_table(header, body), {"mean": mean, "std": std, "bvh": bvh}


def ensure_test_clips(suite_dir: Path, trials) -> list[SimpleNamespace]:
    """Render the held-out trials (kept when already there); entries with a ``name``."""
    entries = []
    for trial, seed, start, duration in trials:
        name = f"asf_{trial}_s{seed}"
        out = suite_dir / name
        if not (out / "gt.json").is_file():
            clip = AsfAmcSource().read(rc.bundled_clip_path(f"cmu_{trial}"))
            spec = SynthSpec(seed=seed, start_s=start, duration_s=duration, subject_scale=1.0)
            res = synthesize_clip(clip, out, spec=spec, name=name)
            synthesize_background(out, spec=res.spec, seconds=2.0)
        entries.append(SimpleNamespace(name=name, trial=trial))
    return entries


def nearest_pose_cm(lib, gt) -> np.ndarray:
    """D_psi (cm) of every ground-truth pose to its nearest library pose."""
    body, _ = rc.normalize_pose(gt.canonical_3d, skeleton=lib.skeleton)
    d = rc.pairwise_pose_distance(body, np.asarray(lib.poses, np.float64))
    return d.min(axis=1) * lib.cm_per_unit


def measure(subject: str, trials, *, density, runner, catalog, cache: Path,
            skip_asf_on_bvh: bool = False) -> dict[str, SimpleNamespace]:
    """Both libraries (the ASF one without ``subject``) and their accuracy on ``subject``'s trials."""
    asf_clips = tuple(f"bundled:{n}" for n in rc.list_bundled_clips(source="asf_amc") if n.split("_")[1] != subject)
    entries = ensure_test_clips(runner.suite_dir, trials)
    base = load_preset("recogpose")
    results = {}
    rows = (("BVH (DMGNN), cmu_bvh", BVH_LIBRARY, "cmu_bvh"), ("ASF/AMC, cmu_bvh", asf_clips, "cmu_bvh"),
            ("ASF/AMC, cmu_asf", asf_clips, "cmu_asf"))
    for label, clips, skeleton in rows:
        if skip_asf_on_bvh and label == "ASF/AMC, cmu_bvh":
            continue
        renderer = StageTable(**(RASTER if skeleton == "cmu_bvh" else ASF_RASTER))
        cfg = base.model_copy(update={"library": density.model_copy(
            update={"clips": clips, "renderer": renderer, "skeleton": skeleton})})
        cfg._source = f"recogpose, library {label}"
        cfg = resolve_config(cfg, catalog)
        lib = runner.library(cfg)
        variants = {label: None}
        if skeleton == "cmu_asf":  # the [output] step with what a user can give (the actor's height, its rig)
            variants |= {f"{label} + height": "height", f"{label} + rig": "rig"}
        got = {v: [] for v in variants}
        raw, floor, near = [], [], []
        for e in entries:
            rec = runner.track(label, cfg, e)
            gt = load_ground_truth(runner.suite_dir / e.name)
            track = read_track(cache / "bench_tracking" / rec.config_key / "track.json")
            actor = skeleton_from_joints(gt.canonical_3d, source=e.name)
            for v, kind in variants.items():
                step = (None if kind is None else OutputProportions(subject_height_cm=actor.stature_cm)
                        if kind == "height" else OutputProportions(skeleton=actor))
                got[v].append(evaluate(track if step is None else step(track, lib), gt))
            raw.append(rec.summary_raw)
            floor.append(evaluate(representation_track(gt, cm_per_unit=lib.cm_per_unit, skeleton=lib.skeleton), gt))
            near.append(nearest_pose_cm(lib, gt))
        for v, tracked in got.items():
            results[v] = SimpleNamespace(
                lib=lib, clips=clips, entries=entries, tracked=pooled_summary(tracked), floor=pooled_summary(floor),
                raw3d=float(np.mean([r["error_3d_cm_mean"] for r in raw])), near=np.concatenate(near),
                per_clip=[r.summary()["error_3d_cm_mean"] for r in tracked],
                per_joint=np.nanmean([r.per_joint_3d_cm for r in tracked], axis=0),
                above10=float(np.mean(np.concatenate([r.error_3d_cm[np.isfinite(r.error_3d_cm)] for r in tracked]) > 10)))
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="/work/cache", help="libraries, test clips, tracking results")
    ap.add_argument("--quick", action="store_true",
                    help="one test clip of the first held-out subject, libraries at d_L = 9 units, 12 views")
    ap.add_argument("--held-out", nargs="+", default=list(TEST_TRIALS), metavar="SUBJECT",
                    help=f"ASF subjects to test on, one at a time (default {' '.join(TEST_TRIALS)})")
    ap.add_argument("--workers", type=int, default=2, help="processes for library builds")
    ap.add_argument("--max-clips", type=int, default=None, metavar="N", help="only the first N test trials of each subject")
    ap.add_argument("--skip-asf-on-bvh", action="store_true",
                    help="leave out the ASF/AMC library on the cmu_bvh skeleton (one library build less)")
    ap.add_argument("--doc", default=str(REPO / "docs" / "bench" / "mocap_sources.md"))
    args = ap.parse_args(argv)
    unknown = [s for s in args.held_out if s not in TEST_TRIALS]
    if unknown:
        raise ValueError(f"no test trials for subject(s) {', '.join(unknown)}; choose from {', '.join(TEST_TRIALS)}")
    subjects = args.held_out[:1] if args.quick else args.held_out
    t_start, load0 = time.perf_counter(), os.getloadavg()
    cache = Path(args.cache)
    catalog = load_catalog()
    density = load_preset("table2-i").library
    if args.quick:
        density = density.model_copy(update={"d_l": 9.0, "n_views": 12})
    runner = Runner(cache, cache / "mocap_sources", workers=args.workers, rerun=False, progress=False)
    results = {}
    for subject in subjects:
        trials = TEST_TRIALS[subject][: 1 if args.quick else args.max_clips]
        results[subject] = measure(subject, trials, density=density, runner=runner, catalog=catalog, cache=cache,
                                   skip_asf_on_bvh=args.skip_asf_on_bvh)
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
    write_doc(args, argv, results, density, wall=time.perf_counter() - t_start, cpu=cpu, load0=load0,
              load1=os.getloadavg())
    return 0


def write_doc(args, argv, results, density, *, wall, cpu, load0, load1) -> None:
    skel_md, skel = skeleton_table()
    joint_cols = [rc.HUMANEVA_JOINTS.index(j) for j in JOINTS]
    sections = []
    for subject, res in results.items():
        rows = []
        for label, r in res.items():
            lib = r.lib
            rows.append([label, str(len(r.clips)), str(lib.n_poses), str(lib.n_entries), f"{lib.cm_per_unit:.4f}",
                         f"{r.tracked['error_3d_cm_mean']:.2f}", f"{r.tracked['error_3d_cm_median']:.2f}",
                         f"{100 * r.above10:.0f}%",
                         f"{r.raw3d:.2f}", f"{r.tracked['error_2d_px_mean']:.2f}",
                         f"{r.tracked['pa_mpjpe_cm_mean']:.2f}", f"{r.floor['error_3d_cm_mean']:.2f}",
                         f"{np.mean(r.near):.2f}"])
        main_md = md_table(["library", "clips", "poses", "entries", "cm/unit", "3D rel cm (mean)", "median", "> 10 cm", "raw 3D",
                            "2D px", "PA-MPJPE", "representation floor 3D", "nearest pose D_psi cm"], rows)
        pj = md_table(["library"] + list(JOINTS),
                      [[label] + [f"{r.per_joint[c]:.1f}" for c in joint_cols] for label, r in res.items()])
        entries = next(iter(res.values())).entries
        per_clip = md_table(["library"] + [f"cmu_{e.trial}" for e in entries],
                            [[label] + [f"{x:.2f}" for x in r.per_clip] for label, r in res.items()])
        clip_lists = "\n".join(f"- {label}: {', '.join(c.split(':')[1] for c in r.clips)}" for label, r in res.items())
        sections.append(f"""## Held-out subject {subject}

Test clips: {', '.join(f'cmu_{t} ({d:g} s from {s0:g} s, seed {seed})' for t, seed, s0, d in
                       TEST_TRIALS[subject][:len(entries)])}.

{clip_lists}

{main_md}

Per-joint 3D error (cm, smoothed track, mean over clips):

{pj}

Per clip, 3D relative error (cm):

{per_clip}
""")
    cmd = "python benchmarks/bench_mocap_sources.py" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    mean, bvh = skel["mean"], skel["bvh"]
    body = "\n".join(sections)
    text = f"""# Mocap sources: DMGNN BVH clips vs CMU ASF/AMC subjects

`{cmd}`: {wall / 60:.1f} min wall, {cpu / 60:.1f} min CPU (this process and its library-build
workers), load average {load0[0]:.2f} at the start and {load1[0]:.2f} at the end (other work
shared the machine); {machine()}. Libraries: `raster` renderer, d_L = {density.d_l:g} units,
{density.n_views} views, {density.fps:g} Hz. Test clips: AMC trials of a held-out ASF subject,
rendered by `synthesize_clip` with `subject_scale = 1` (the actor has that subject's own
proportions) and tracked with preset `recogpose` (with `background.mp4`); the ASF/AMC library
leaves that subject out, the BVH library leaves out `walk_01` (the motion of `cmu_02_01`).

## Skeletons (cm, rest pose; limbs averaged over both sides)

{skel_md}

The ASF subjects' base of the neck is {mean['torso']:.1f} cm from the pelvis
({mean['torso'] - bvh['torso']:+.1f} cm against the BVH skeleton); their forearm (`lradius` +
`lwrist`) is {mean['forearm']:.1f} cm against {bvh['forearm']:.1f} cm: the DMGNN conversion set
the `thorax` and `lwrist` bones to zero length. Apart from those two bones the BVH skeleton is
subject 02's.

{body}
Rows: the library's clips and its standard skeleton (`[library] skeleton`, docs/library.md);
every track is written on the library skeleton with constant bones (`[output]`, the `recogpose`
default); `+ height` / `+ rig`: the `[output]` step given the actor's standing height
(`--subject-height`) or its own ground-truth bones (`--skeleton`), applied to the same track.
3D relative error, 2D and PA-MPJPE: smoothed track, frames of all test clips pooled; raw 3D: the
chained track before smoothing (mean of the clip means). Representation floor: the ground truth
normalized to the library's standard skeleton and scaled by its cm/unit (no recognizer can do
better with that library). Nearest pose: D_psi (largest joint distance, eq 7) from each
ground-truth pose to its nearest library pose, cm.

## Reading

A library stores its poses **normalized to one standard skeleton** (`normalize_pose` keeps each
bone's direction and sets its length). On `cmu_bvh` (the BVH proportions) the ASF/AMC source
changes the library's motions and its cm/unit, not its proportions: the short torso and forearm
stay, and since the ASF skeletal height includes the longer torso, every standard bone, the
legs included, is scaled up when its poses are turned back into cm. On `cmu_asf` (the ASF
subjects' mean bones, the default) the library has real proportions.
"""
    write_bytes_atomic(Path(args.doc), text.encode("utf-8"))
    print(f"wrote {args.doc}")


if __name__ == "__main__":
    raise SystemExit(main())
