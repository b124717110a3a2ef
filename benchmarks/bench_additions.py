"""recogpose's two additions to the paper, measured: the paper's pipeline vs the default.

Tracks every clip with

* ``howe2008`` / ``howe2008-local``: the paper's method;
* ``+ travel prior``: ``howe2008`` plus the chainer's forward-travel prior
  (``recogpose_core._travel``; the ``recogpose`` preset without its shadow test);
* ``recogpose`` / ``recogpose-local``: the defaults, travel prior plus the segmenter's
  cast-shadow test (``recogpose_plugins.segmentation._shadow``) and, without an empty-scene
  video, its model refits (``refine_rounds``; a second table tracks without ``background.mp4``),

on

* the evaluation suite (``recogpose synth --suite``: 8 clips), and
* a second set rendered from the same mocap with other random cameras, headings, paths,
  distances and start times (``recogpose synth bundled:<clip> --seed 7000+i``), which was not
  looked at while the prior was designed; the prior's weight was then chosen on both sets (3
  to 100 all help; 30 is the round value that does best on both), and the shadow test's
  thresholds were set on both sets' mask errors (its colour thresholds are the usual ones of
  Cucchiara et al. 2003; the texture test was added after the colour test alone ate grey
  trousers on the second set).

Libraries, caches and metrics are those of ``bench_tracking.py --fast`` (leave-one-clip-out,
Table 2 I density, raster, background model from each clip's ``background.mp4``); tracking
results are cached by config, so the ``howe2008`` runs are shared with that benchmark.

    python benchmarks/bench_additions.py [--cache /work/cache] [--set suite|valid|both]

Writes ``docs/bench/additions.md`` and ``docs/img/additions.png``. Every table reports the
mean 3D error, its median and the fraction of frames above 10 cm, per clip and pooled, and
the mean error of each joint (pooled over the frames).

``--part proportions`` measures the standard skeleton of the library and the subject
proportions at output instead (docs/library.md, docs/formats.md ``[output]``), with the
``recogpose`` preset on the same leave-one-clip-out BVH clips:

* ``before``: the library normalized to the DMGNN BVH skeleton (``cmu_bvh``), the track as
  chained and smoothed (``[output] bone_lengths = "as_chained"``): the code before the change;
* ``BVH, constant``: the same track on the library skeleton, constant bone lengths;
* ``ASF``: the library normalized to the ASF mean skeleton (``cmu_asf``), constant bones;
* ``ASF + height``: and the actor's standing height given (``--subject-height``);
* ``ASF + rig``: and the actor's own skeleton given (``--skeleton``, its ground-truth bones).

The output step is a pure function of the smoothed track (``OutputProportions``), so the
last four columns apply it to the tracks of two runs (one per library) read back from the
cache, instead of tracking every clip five times. Writes ``docs/bench/proportions.md``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tracking import Runner, pooled, with_library, with_stage  # noqa: E402

from bench_tracking import ASF_RASTER, RASTER  # noqa: E402

from recogpose_core.evaluation import evaluate  # noqa: E402
from recogpose_core.io import write_bytes_atomic, write_figure_atomic  # noqa: E402
from recogpose_core.body import OutputProportions, skeleton_from_joints  # noqa: E402
from recogpose_core.body import HUMANEVA_JOINTS  # noqa: E402
from recogpose_core.pipeline import read_track  # noqa: E402
from recogpose_core.synth import ACTOR_REVISION, SUITE, library_clips_for, load_ground_truth  # noqa: E402
from recogpose_core import InputError  # noqa: E402
from recogpose_registry._config import StageTable, load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TRAVEL_ONLY = "+ travel prior"
COLUMNS = ("howe2008", TRAVEL_ONLY, "recogpose", "howe2008-local", "recogpose-local")
NOBG_COLUMNS = ("howe2008", "recogpose")
VALID_CLIPS = ("walk_01", "walk_02", "walk_03", "walk_04", "walk_05", "run_01", "run_03", "run_05")
VALID_SEED = 7000


def clip_is_current(directory: Path) -> bool:
    """True when ``directory`` holds a synthesized clip of the current actor revision.

    A clip of an older revision (``gt.json``'s ``actor_revision``; revision 3 drew the actor's
    trunk, arm and leg proportions) is another clip under the same name and seed: it is rendered
    again, never reused.
    """
    try:
        gt = load_ground_truth(directory)
    except (InputError, OSError):
        return False
    return gt.meta.get("actor_revision") == ACTOR_REVISION and gt.video_path.is_file()


def synth_valid_clip(directory: Path, clip: str, seed: int, *, quiet: bool) -> None:
    """Synthesize one second-set clip with the CLI (walks 2 s, runs whole) unless it is current."""
    if clip_is_current(directory):
        return
    cmd = [sys.executable, "-m", "recogpose_registry.cli", "synth", f"bundled:{clip}", "--out", str(directory),
           "--seed", str(seed), "--duration", "2" if clip.startswith("walk") else "0", "--quiet"]
    cmd += ["--overwrite"] if directory.exists() else []
    subprocess.run(cmd, check=True, stdout=None if not quiet else subprocess.DEVNULL)


def valid_entries(directory: Path, *, quiet: bool) -> list[SimpleNamespace]:
    """The second clip set, synthesized with the CLI when missing or of an older actor revision."""
    out = []
    for i, clip in enumerate(VALID_CLIPS):
        seed = VALID_SEED + i
        d = directory / f"{clip}_s{seed}"
        synth_valid_clip(d, clip, seed, quiet=quiet)
        out.append(SimpleNamespace(name=d.name, library_clips=library_clips_for(f"bundled:{clip}")))
    return out


def run_set(runner: Runner, entries, *, quiet: bool, columns=COLUMNS) -> dict[str, dict[str, object]]:
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    base = {p: resolve_config(load_preset(p), cat) for p in columns if p != TRAVEL_ONLY}
    if TRAVEL_ONLY in columns:
        base[TRAVEL_ONLY] = with_stage(resolve_config(load_preset("recogpose"), cat), "segmenter", None,
                                       {"shadow_value_ratio": None, "refine_rounds": 0}, cat)
    rec: dict[str, dict[str, object]] = {p: {} for p in columns}
    with tqdm(total=len(entries) * len(columns), desc="tracking", unit="run", disable=quiet) as bar:
        for e in entries:
            for p in columns:
                bar.set_postfix_str(f"{e.name} {p}")
                rec[p][e.name] = runner.track(p, with_library(base[p], lib_cfg, e, cat), e)
                bar.update()
    return rec


def _cell(r) -> str:
    s, e3 = r.summary, pooled([r])
    return (f"{s['error_3d_cm_mean']:.1f} / {np.median(e3):.1f} / {100 * np.mean(e3 > 10):.0f}% / "
            f"{s['error_2d_px_mean']:.1f} / {100 * r.flipped_fraction:.0f}%")


def _pooled_cell(recs) -> str:
    e3, e2, fl = pooled(recs), pooled(recs, "err2d"), pooled(recs, "facing_err")
    return (f"**{e3.mean():.1f} / {np.median(e3):.1f} / {100 * np.mean(e3 > 10):.0f}% / {e2.mean():.1f} / "
            f"{100 * np.mean(fl > 90):.0f}%**")


CELL_KEY = "Each cell: 3D cm mean / median / frames above 10 cm / 2D px / frames on the flipped (mirror) branch."


def track_result(runner: Runner, rec, entry):
    """(smoothed track, its EvaluationResult) of a cached run (``track.json`` beside its record)."""
    track = read_track(runner.cache / "bench_tracking" / rec.config_key / "track.json")
    return track, evaluate(track, load_ground_truth(runner.suite_dir / entry.name))


def pooled_per_joint(results) -> np.ndarray:
    """Mean 3D error of each HumanEva joint over the pooled valid frames of several clips, (15,)."""
    n = np.array([np.sum(r.valid & np.isfinite(r.error_3d_cm)) for r in results], float)
    pj = np.array([r.per_joint_3d_cm for r in results])
    return (pj * n[:, None]).sum(axis=0) / max(n.sum(), 1.0)


def joint_table(columns: dict[str, list]) -> list[str]:
    """Per-joint mean 3D error (cm, frames pooled) of each column's results; the worst marked."""
    lines = ["Per-joint mean 3D error (cm, frames of all clips pooled); joints above the 8 cm target in bold.", "",
             "| joint | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    pj = {c: pooled_per_joint(rs) for c, rs in columns.items()}
    for j, name in enumerate(HUMANEVA_JOINTS):
        lines.append(f"| {name} | " + " | ".join(f"**{pj[c][j]:.1f}**" if pj[c][j] > 8 else f"{pj[c][j]:.1f}"
                                                  for c in columns) + " |")
    lines.append("| **joints above 8 cm** | " + " | ".join(str(int(np.sum(pj[c] > 8))) for c in columns) + " |")
    return lines + [""]


def table(name: str, entries, rec, runner: Runner | None = None) -> list[str]:
    presets = list(rec)
    lines = [f"### {name}", "", CELL_KEY, "",
             "| clip | frames | " + " | ".join(p if p == TRAVEL_ONLY else f"`{p}`" for p in presets) + " |",
             "|---|---|" + "---|" * len(presets)]
    for e in entries:
        r0 = rec[presets[0]][e.name]
        lines.append(f"| {e.name} | {r0.n_frames} | " + " | ".join(_cell(rec[p][e.name]) for p in presets) + " |")
    n = sum(rec[presets[0]][e.name].n_frames for e in entries)
    lines.append(f"| **all (frames pooled)** | {n} | " + " | ".join(_pooled_cell(list(rec[p].values())) for p in presets) + " |")
    lines.append("")
    if runner is not None:
        lines += joint_table({p if p == TRAVEL_ONLY else f"`{p}`": [track_result(runner, rec[p][e.name], e)[1]
                                                                   for e in entries] for p in presets})
    return lines


# ----------------------------------------------------------------- standard skeleton and output proportions

PROP_COLUMNS = ("before", "BVH, constant", "ASF", "ASF + height", "ASF + rig")


def _library_cfg(base, lib_source, entry, cat, *, skeleton: str):
    lib = lib_source.library.model_copy(update={
        "clips": tuple(entry.library_clips), "skeleton": skeleton,
        "renderer": StageTable(**(RASTER if skeleton == "cmu_bvh" else ASF_RASTER))})
    out = base.model_copy(update={"library": lib, "output": base.output.model_copy(update={"bone_lengths": "as_chained"})})
    out._source = base.source
    return resolve_config(out, cat)


def run_proportions(runner: Runner, entries, *, quiet: bool) -> tuple[dict[str, list], list]:
    """EvaluationResults per column (in entry order) and the actors' skeletons."""
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset("table2-i"), cat)
    base = resolve_config(load_preset("recogpose"), cat)
    out: dict[str, list] = {c: [] for c in PROP_COLUMNS}
    actors = []
    for e in tqdm(entries, desc="proportions", unit="clip", disable=quiet):
        gt = load_ground_truth(runner.suite_dir / e.name)
        actor = skeleton_from_joints(gt.canonical_3d, source=f"ground truth of {e.name}")
        actors.append(actor)
        for skeleton in ("cmu_bvh", "cmu_asf"):
            cfg = _library_cfg(base, lib_cfg, e, cat, skeleton=skeleton)
            rec = runner.track(f"recogpose {skeleton}", cfg, e)
            track, res = track_result(runner, rec, e)
            lib = runner.library(cfg)
            steps = {"BVH, constant": OutputProportions()} if skeleton == "cmu_bvh" else {
                "ASF": OutputProportions(), "ASF + height": OutputProportions(subject_height_cm=actor.stature_cm),
                "ASF + rig": OutputProportions(skeleton=actor)}
            if skeleton == "cmu_bvh":
                out["before"].append(res)
            for col, step in steps.items():
                out[col].append(evaluate(step(track, lib), gt))
    return out, actors


def _stats(results) -> str:
    e3 = np.concatenate([r.error_3d_cm[np.isfinite(r.error_3d_cm)] for r in results])
    e2 = np.concatenate([r.error_2d_px[np.isfinite(r.error_2d_px)] for r in results])
    return f"{e3.mean():.2f} / {np.median(e3):.2f} / {100 * np.mean(e3 > 10):.0f}% / {e2.mean():.1f}"


def proportions_lines(entries, cols: dict[str, list], actors) -> list[str]:
    lines = ["Each cell: 3D cm mean / median / frames above 10 cm / 2D px (smoothed track, section 3.1 metrics).", "",
             "| clip | actor stature cm | actor (trunk, arm, leg) | " + " | ".join(cols) + " |",
             "|---|---|---|" + "---|" * len(cols)]
    for i, e in enumerate(entries):
        spec = getattr(e, "spec", None)
        prop = "-" if spec is None else ", ".join(f"{x:.3f}" for x in spec.resolved().proportions)
        lines.append(f"| {e.name} | {actors[i].stature_cm:.1f} | {prop} | "
                     + " | ".join(_stats([cols[c][i]]) for c in cols) + " |")
    lines.append("| **all (frames pooled)** | | | " + " | ".join(f"**{_stats(cols[c])}**" for c in cols) + " |")
    return lines + [""] + joint_table(cols)


def plot(sets, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sets), figsize=(7 * len(sets), 3.8), squeeze=False)
    for ax, (name, entries, rec) in zip(axes[0], sets):
        x = np.arange(len(entries))
        bars = (("howe2008", "tab:gray", "howe2008 (paper)"), (TRAVEL_ONLY, "tab:cyan", "howe2008 + travel prior"),
                ("recogpose", "tab:blue", "recogpose (travel prior + shadow test)"))
        for k, (p, c, lab) in enumerate(bars):
            ax.bar(x + (k - 1) * 0.28, [rec[p][e.name].summary["error_3d_cm_mean"] for e in entries], 0.28,
                   color=c, label=lab)
        ax.axhline(8.9, color="k", ls="--", lw=0.8, label="paper 8.9 cm")
        ax.axhline(5.0, color="tab:green", ls=":", lw=1.0, label="target 5 cm")
        ax.set_xticks(x, [e.name for e in entries], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("3D relative error (cm)")
        ax.set_title(name, fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_figure_atomic(fig, path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"),
                    help="cache of bench_tracking.py (suite/, valid/, libraries/, bench_tracking/)")
    ap.add_argument("--set", choices=("suite", "valid", "both"), default="both")
    ap.add_argument("--part", choices=("additions", "proportions"), default="additions",
                    help="additions: the presets' additions (additions.md); proportions: the library skeleton and "
                    "the output proportions (proportions.md)")
    ap.add_argument("--out", type=Path, default=None, help="default docs/bench/<part>.md")
    ap.add_argument("--clips", default=None, metavar="A,B,...",
                    help="proportions: only these suite clips, with one library for all of them (the bundled BVH "
                    "clips but their motions) instead of one leave-one-clip-out library each")
    ap.add_argument("--img", type=Path, default=REPO / "docs" / "img" / "additions.png")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = REPO / "docs" / "bench" / f"{args.part}.md"
    if args.part == "proportions":
        return main_proportions(args, argv)
    t0 = time.time()
    sets, nobg_sets, runners = [], [], []
    if args.set in ("suite", "both"):
        runner = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet)
        entries = [e for e in SUITE if (args.cache / "suite" / e.name / "gt.json").is_file()]
        if len(entries) < len(SUITE):
            print(f"the suite is incomplete in {args.cache / 'suite'}; run `recogpose synth --suite {args.cache / 'suite'}`")
            return 1
        sets.append(("evaluation suite (recogpose synth --suite)", entries, run_set(runner, entries, quiet=args.quiet)))
        runners.append(runner)
        nobg = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet, use_background=False)
        nobg_sets.append(("evaluation suite, no background video", entries,
                          run_set(nobg, entries, quiet=args.quiet, columns=NOBG_COLUMNS)))
    if args.set in ("valid", "both"):
        vdir = args.cache / "valid"
        entries = valid_entries(vdir, quiet=args.quiet)
        runner = Runner(args.cache, vdir, workers=1, rerun=False, progress=not args.quiet)
        sets.append((f"second set (other cameras and paths, seeds {VALID_SEED}-{VALID_SEED + len(entries) - 1})", entries,
                     run_set(runner, entries, quiet=args.quiet)))
        runners.append(runner)
        nobg = Runner(args.cache, vdir, workers=1, rerun=False, progress=not args.quiet, use_background=False)
        nobg_sets.append(("second set, no background video", entries,
                          run_set(nobg, entries, quiet=args.quiet, columns=NOBG_COLUMNS)))
    cmd = "python benchmarks/bench_additions.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# recogpose's additions to the paper (recogpose vs howe2008)", "", f"Command: `{cmd}`", "",
             "Presets `howe2008` / `howe2008-local` are the paper's method; '+ travel prior' adds the chainer's "
             "forward-travel prior (`travel_weight = 30`, docs/chaining.md); `recogpose` / `recogpose-local` (the "
             "defaults) add the segmenter's cast-shadow test as well (`shadow_value_ratio = [0.4, 0.95]`, "
             "docs/segmentation.md). Libraries: "
             "leave-one-clip-out, Table 2 I density (d_L = 6, 24 views), raster renderer; background model from each "
             "clip's `background.mp4`; errors after smoothing (section 3.1 metrics, frames pooled in the last row). "
             "'Flipped' = facing error > 90 degrees after the Figure 3 correction.", ""]
    for (name, entries, rec), runner in zip(sets, runners):
        lines += table(name, entries, rec, runner)
    lines += ["## Without the empty-scene video", "",
              "The same clips tracked without `background.mp4`: the background model is fitted on the clip's own "
              "frames, where the person is (section 2.1's 40 % assumption; it breaks when the person walks along "
              "the line of sight of a 1.3-2 s clip). `recogpose` refits the model twice without what each round "
              "segments (`refine_rounds = 2`, docs/segmentation.md); `howe2008` fits it once.", ""]
    for name, entries, rec in nobg_sets:
        lines += table(name, entries, rec)
    lines += ["![3D error per clip](../img/additions.png)", "",
              f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} in {(time.time() - t0) / 60:.0f} min "
              f"(cached runs reused); load average {os.getloadavg()[0]:.1f} on 2 cores.", ""]
    text = "\n".join(lines)
    print(text)
    plot(sets, args.img)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


def main_proportions(args, argv) -> int:
    t0, c0, load0 = time.time(), time.process_time(), os.getloadavg()
    cmd = "python benchmarks/bench_additions.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# Standard skeleton and subject proportions at output", "", f"Command: `{cmd}`", "",
             "Preset `recogpose` (travel prior, shadow test, ...) on leave-one-clip-out libraries of the ten BVH "
             "clips at Table 2 I density (d_L = 6, 24 views, raster); background model from each clip's "
             "`background.mp4`. The actors vary in trunk, arm and leg proportions (`SynthSpec.proportions`, "
             "U(0.93, 1.07) each, on top of `subject_scale`), on the BVH skeleton they were rendered from. "
             "Columns: `before` = library on the DMGNN BVH skeleton (`[library] skeleton = \"cmu_bvh\"`), track "
             "as chained (`[output] bone_lengths = \"as_chained\"`), what the code did before; `BVH, constant` = "
             "the same track on one skeleton (constant bones); `ASF` = library normalized to the ASF mean skeleton "
             "(`cmu_asf`), constant bones; `+ height` = the actor's stature given (`--subject-height`); `+ rig` = "
             "the actor's own bones given (`--skeleton`). The last four apply the `[output]` step "
             "(`OutputProportions`) to the cached smoothed tracks of the two runs.", ""]
    for which in ([("suite", args.cache / "suite")] if args.set in ("suite", "both") else []) + (
            [("valid", args.cache / "valid")] if args.set in ("valid", "both") else []):
        name, folder = which
        runner = Runner(args.cache, folder, workers=1, rerun=False, progress=not args.quiet)
        if name == "suite":
            chosen = [e for e in SUITE if args.clips is None or e.name in args.clips.split(",")]
            entries = [e for e in chosen if (folder / e.name / "gt.json").is_file()]
            if len(entries) < len(chosen) or not entries:
                only = "" if args.clips is None else " ".join(f"--only {n}" for n in args.clips.split(","))
                print(f"the suite is incomplete in {folder}; run `recogpose synth --suite {folder} {only}`")
                return 1
            if args.clips is not None:  # one library for the chosen clips: every bundled clip but their motions
                held = {e.clip for e in entries}
                shared = tuple(c for c in library_clips_for(entries[0].clip) if c not in held)
                entries = [SimpleNamespace(name=e.name, clip=e.clip, spec=e.spec, library_clips=shared) for e in entries]
            title = "evaluation suite (recogpose synth --suite)" + (
                "" if args.clips is None else f", clips {', '.join(e.name for e in entries)}; library: "
                + ", ".join(c.split(":")[1] for c in entries[0].library_clips))
        else:
            entries = valid_entries(folder, quiet=args.quiet)
            title = f"second set (seeds {VALID_SEED}-{VALID_SEED + len(entries) - 1})"
        cols, actors = run_proportions(runner, entries, quiet=args.quiet)
        lines += [f"## {title}", ""] + proportions_lines(entries, cols, actors)
    lines += [f"Finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {(time.time() - t0) / 60:.1f} min wall, "
              f"{(time.process_time() - c0) / 60:.1f} min CPU in this process (cached runs reused); load average "
              f"{load0[0]:.1f} at the start and {os.getloadavg()[0]:.1f} at the end, 2 cores.", ""]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
