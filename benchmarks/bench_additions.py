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

Writes ``docs/bench/additions.md`` and ``docs/img/additions.png``.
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

from recogpose_core._outdir import write_bytes_atomic, write_figure_atomic  # noqa: E402
from recogpose_core.synth import SUITE, library_clips_for  # noqa: E402
from recogpose_registry._config import load_preset, resolve_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TRAVEL_ONLY = "+ travel prior"
COLUMNS = ("howe2008", TRAVEL_ONLY, "recogpose", "howe2008-local", "recogpose-local")
NOBG_COLUMNS = ("howe2008", "recogpose")
VALID_CLIPS = ("walk_01", "walk_02", "walk_03", "walk_04", "walk_05", "run_01", "run_03", "run_05")
VALID_SEED = 7000


def valid_entries(directory: Path, *, quiet: bool) -> list[SimpleNamespace]:
    """The second clip set, synthesized with the CLI when missing (walks 2 s, runs whole)."""
    out = []
    for i, clip in enumerate(VALID_CLIPS):
        seed = VALID_SEED + i
        d = directory / f"{clip}_s{seed}"
        if not (d / "gt.json").is_file():
            cmd = [sys.executable, "-m", "recogpose_registry.cli", "synth", f"bundled:{clip}", "--out", str(d),
                   "--seed", str(seed), "--duration", "2" if clip.startswith("walk") else "0", "--quiet"]
            subprocess.run(cmd, check=True, stdout=None if not quiet else subprocess.DEVNULL)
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
    s = r.summary
    return f"{s['error_3d_cm_mean']:.1f} / {s['error_2d_px_mean']:.1f} / {100 * r.flipped_fraction:.0f}%"


def _pooled_cell(recs) -> str:
    e3, e2, fl = pooled(recs), pooled(recs, "err2d"), pooled(recs, "facing_err")
    return f"**{e3.mean():.1f} / {e2.mean():.1f} / {100 * np.mean(fl > 90):.0f}%**"


def table(name: str, entries, rec) -> list[str]:
    presets = list(rec)
    lines = [f"### {name}", "", "Each cell: 3D cm / 2D px / frames on the flipped (mirror) branch.", "",
             "| clip | frames | " + " | ".join(p if p == TRAVEL_ONLY else f"`{p}`" for p in presets) + " |",
             "|---|---|" + "---|" * len(presets)]
    for e in entries:
        r0 = rec[presets[0]][e.name]
        lines.append(f"| {e.name} | {r0.n_frames} | " + " | ".join(_cell(rec[p][e.name]) for p in presets) + " |")
    n = sum(rec[presets[0]][e.name].n_frames for e in entries)
    lines.append(f"| **all (frames pooled)** | {n} | " + " | ".join(_pooled_cell(list(rec[p].values())) for p in presets) + " |")
    return lines + [""]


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
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "bench" / "additions.md")
    ap.add_argument("--img", type=Path, default=REPO / "docs" / "img" / "additions.png")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    t0 = time.time()
    sets, nobg_sets = [], []
    if args.set in ("suite", "both"):
        runner = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet)
        entries = [e for e in SUITE if (args.cache / "suite" / e.name / "gt.json").is_file()]
        if len(entries) < len(SUITE):
            print(f"the suite is incomplete in {args.cache / 'suite'}; run `recogpose synth --suite {args.cache / 'suite'}`")
            return 1
        sets.append(("evaluation suite (recogpose synth --suite)", entries, run_set(runner, entries, quiet=args.quiet)))
        nobg = Runner(args.cache, args.cache / "suite", workers=1, rerun=False, progress=not args.quiet, use_background=False)
        nobg_sets.append(("evaluation suite, no background video", entries,
                          run_set(nobg, entries, quiet=args.quiet, columns=NOBG_COLUMNS)))
    if args.set in ("valid", "both"):
        vdir = args.cache / "valid"
        entries = valid_entries(vdir, quiet=args.quiet)
        runner = Runner(args.cache, vdir, workers=1, rerun=False, progress=not args.quiet)
        sets.append((f"second set (other cameras and paths, seeds {VALID_SEED}-{VALID_SEED + len(entries) - 1})", entries,
                     run_set(runner, entries, quiet=args.quiet)))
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
    for name, entries, rec in sets:
        lines += table(name, entries, rec)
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


if __name__ == "__main__":
    raise SystemExit(main())
