"""End-to-end tracking benchmark: the paper's Tables 1 and 2, ablations and speed (section 3).

On the synthetic evaluation suite (:data:`recogpose_core.synth.SUITE`: real CMU motion, a
clothed actor that is not the library body model, a real background plate, lossy video),
every test clip is tracked against its own leave-one-clip-out library (built from the nine
other bundled clips) and scored with the section 3.1 measures
(:func:`recogpose_core._metrics.evaluate`).

* Table 1: presets ``howe2008`` (global retrieval, rank fusion) and ``howe2008-local``
  (local retrieval, section 3.5) on every suite clip: 2D px, 3D relative cm (mean, median),
  PA-MPJPE; per clip, per activity (walking, running) and overall, next to the paper's
  numbers. Per-frame error plot ``docs/img/tracking_errors.png`` (Figures 4 and 5 style).
* Table 2: presets ``table2-a`` ... ``table2-m`` on one suite clip (by default the clip
  whose Table 1 global 3D error is nearest the suite mean, as the paper chose its clip).
  Variants I and J change the library and get their own leave-one-out library.
  ``docs/img/tracking_table2.png``.
* Ablations on the same clip(s): no smoothing (smoother ``none``), lambda_2 = 0 (no flow
  term), no facing rule (``facing_limit_deg = None``), no mirror poses (retriever
  ``mirror = false``).
* Speed: frames per second end to end (video decoding + every stage, 656x490) and the share
  of each stage (``TrackingResult.timings``) for global and local retrieval.

Libraries are built with the fast ``raster`` renderer (not the preset's ``pyrender``), with
the library settings of ``--library-preset`` (default ``howe2008``: d_L = 4 units, 36 views)
or, with ``--fast``, of ``table2-i`` (d_L = 6 units, 24 views, like ``recogpose demo``).
They are cached by config key in ``--cache``/libraries (:func:`cached_library`); the suite
clips in ``--cache``/suite (``recogpose synth --suite``), tracking results in
``--cache``/bench_tracking. Everything is deterministic given the suite seeds.

Usage::

    python benchmarks/bench_tracking.py --fast                 # complete numbers, sparse library
    python benchmarks/bench_tracking.py                        # paper-density libraries
    python benchmarks/bench_tracking.py --fast --table2-clip walk_03_h180 --with-j

Writes ``docs/bench/tracking.md`` (or ``--doc``) and ``docs/img/tracking_*.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recogpose_core.evaluation import evaluate
from recogpose_core.io import write_bytes_atomic
from recogpose_core.synth import SUITE, SuiteEntry, load_ground_truth
from recogpose_registry._assemble import build_pipeline
from recogpose_registry._catalog import load_catalog
from recogpose_registry._config import PipelineConfig, StageTable, dumps_config, load_preset, resolve_config
from recogpose_registry._library_cache import cached_library, library_key
from recogpose_registry._tracking import run_tracking

REPO = Path(__file__).resolve().parents[1]

# Howe 2008 Table 1 (HumanEva II + S1-Walking-1), 3D relative cm and 2D px.
PAPER_T1 = {
    "overall_3d_global": 8.9,
    "overall_3d_local": 9.0,
    "overall_2d": 14.0,
    "median_3d_global": 7.9,
    "walk_3d_global": (9.3, 9.0),  # mean S2, mean S4 (walking, global)
    "jog_3d_global": (8.0, 9.6),
    "walk_3d_local": (9.5, 9.8),
    "jog_3d_local": (8.0, 9.5),
    "walk_2d_global": (17, 13),
    "jog_2d_global": (14, 12),
}
# Howe 2008 Table 2 (S4-Combo-4, relative 3D cm): (walk, jog); L has one number in the paper.
TABLE2 = {
    "a": ("lambda_1 = 0.001", (8.9, 14.3)),
    "b": ("lambda_1 = 0.1", (24.3, 15.1)),
    "c": ("lambda_2 = 10", (8.8, 9.8)),
    "d": ("lambda_2 = 1000", (9.0, 9.9)),
    "e": ("smaller pool N_L=(15,6,6), N_G=(6,3,3)", (24.2, 20.2)),
    "f": ("larger pool N_L=(32,16,16), N_G=(16,8,8)", (8.7, 14.0)),
    "g": ("all global N_L=(0,0,0), N_G=(35,15,15)", (24.5, 15.1)),
    "h": ("composite only N_L=(45,0,0), N_G=(20,0,0)", (8.7, 10.2)),
    "i": ("sparse library d_L=6, n_A=24", (9.0, 14.2)),
    "j": ("dense library d_L=2, n_A=48", (8.3, 9.5)),
    "k": ("poor segmentation Delta_FG=2.4", (24.3, 16.5)),
    "l": ("poor segmentation nu=6", (None, 16.5)),
    "m": ("no smoothing", (9.3, 10.5)),
}
LIBRARY_VARIANTS = ("i", "j")  # Table 2 variants that change the library
ABLATIONS = {
    "no smoothing": ("smoother", "none", {}),
    "lambda_2 = 0 (no flow term)": ("chainer", None, {"lambda_2": 0.0}),
    "no facing rule": ("chainer", None, {"facing_limit_deg": None}),
    "no mirror poses": ("retriever", None, {"mirror": False}),
}
STAGES = ("segment", "flow", "features", "retrieve", "chain", "smooth")
RASTER = {"plugin": "raster", "size": 128, "scale": 0.44}
ASF_RASTER = {**RASTER, "scale": 0.42, "pelvis_row": 0.40}
"""``RASTER`` for libraries on the taller ``cmu_asf`` standard skeleton (as the presets that use it)."""
"""The library renderer of every benchmark library: raster at 128 px with the body scaled by
0.44 (pinned, so that the cached libraries stay valid when the renderer's default changes;
0.44 is the former default, the current default size / 290 = 0.441 differs by 0.3 %)."""


# ------------------------------------------------------------------------- configs

def activity(entry: SuiteEntry) -> str:
    return "walking" if entry.clip.split(":", 1)[1].startswith("walk") else "running"


def with_library(cfg: PipelineConfig, lib_source: PipelineConfig, entry: SuiteEntry, catalog) -> PipelineConfig:
    """``cfg`` with the library settings of ``lib_source``, the entry's clips and ``raster``."""
    lib = lib_source.library.model_copy(update={
        "clips": tuple(entry.library_clips),
        "renderer": StageTable(**RASTER),
    })
    out = cfg.model_copy(update={"library": lib})
    out._source = cfg.source
    return resolve_config(out, catalog)


def with_stage(cfg: PipelineConfig, table: str, plugin: str | None, params: dict, catalog) -> PipelineConfig:
    """``cfg`` with one stage table changed (``plugin`` None keeps the plugin and its params)."""
    old: StageTable = getattr(cfg, table)
    new = StageTable(plugin=plugin) if plugin is not None else StageTable(plugin=old.plugin, **{**old.params, **params})
    out = cfg.model_copy(update={table: new})
    out._source = cfg.source
    return resolve_config(out, catalog)


# ------------------------------------------------------------------------- running

@dataclass
class RunRecord:
    """One tracked clip: its errors (smoothed and raw), speed, timings."""

    label: str
    clip: str
    config_key: str
    library_key: str
    n_entries: int
    seconds: float
    cpu_seconds: float
    n_frames: int
    timings: dict
    summary: dict
    summary_raw: dict
    err3d: list
    err2d: list
    err3d_raw: list
    loadavg: tuple = field(default=(0.0, 0.0, 0.0))
    mask_ratio: float = float("nan")
    facing_err: list = field(default_factory=list)

    @property
    def flipped_fraction(self) -> float:
        """Fraction of tracked frames whose facing is off by more than 90 degrees (the
        mirror / LOS-inverse local minimum of section 3.4)."""
        f = _arr(self.facing_err)
        f = f[np.isfinite(f)]
        return float(np.mean(f > 90.0)) if f.size else float("nan")


    @property
    def fps(self) -> float:
        return self.n_frames / max(self.seconds, 1e-9)


def _series(v: np.ndarray) -> list:
    return [None if not np.isfinite(x) else round(float(x), 4) for x in v]


class OracleSegmenter:
    """Benchmark-only stand-in for the segmenter: the clip's exact ground-truth masks.

    Tracking with it measures everything after segmentation (an upper bound for what a
    perfect segmenter would give); never part of the product pipeline.
    """

    def __init__(self, gt):
        self.gt = gt

    def segment(self, frames, background=None):
        del background  # exact masks need no background model
        for fr in frames:
            yield self.gt.mask(fr.index)


def mask_area_ratio(out_dir: Path, gt) -> float:
    """Median over frames of segmented area / exact ground-truth mask area (segmentation check)."""
    import csv

    path = Path(out_dir) / "diagnostics.csv"
    if not path.is_file():
        return float("nan")
    true_area = np.diff(np.asarray(gt.fg_offsets)).astype(float)
    ratios = []
    with path.open() as fh:
        for row in csv.DictReader(fh):
            i, a = int(row["index"]), row.get("mask_area")
            if a not in (None, "") and 0 <= i < true_area.size and true_area[i] > 0:
                ratios.append(float(a) / true_area[i])
    return float(np.median(ratios)) if ratios else float("nan")


def config_key(cfg: PipelineConfig, video: Path, *, extra: str = "") -> str:
    text = dumps_config(cfg, header="bench") + str(video) + extra
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _claim(out: Path, rec_path: Path) -> Path | None:
    """Lock ``out`` for this process, or wait while another live process computes the record.

    Returns the lock file to remove when done (None when the record already exists), so
    several benchmark processes can share one cache without tracking a clip twice.
    """
    out.mkdir(parents=True, exist_ok=True)
    lock = out / ".lock"
    while not rec_path.is_file():
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text() or 0)
                os.kill(pid, 0)
            except (ValueError, ProcessLookupError, FileNotFoundError):
                lock.unlink(missing_ok=True)  # stale lock of a dead process
                continue
            except PermissionError:
                pass
            time.sleep(5)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        return lock
    return None


class Runner:
    """Builds/reuses libraries and tracking results (all cached under ``cache``)."""

    def __init__(self, cache: Path, suite_dir: Path, *, workers: int, rerun: bool, progress: bool,
                 use_background: bool = True):
        self.cache = cache
        self.suite_dir = suite_dir
        self.workers = workers
        self.rerun = rerun
        self.progress = progress
        self.use_background = use_background
        self.catalog = load_catalog()
        self._libs: dict[str, object] = {}
        self.library_build_s: dict[str, float] = {}

    def library(self, cfg: PipelineConfig):
        key = library_key(cfg)
        if key not in self._libs:
            t0 = time.perf_counter()
            lib, reused = cached_library(cfg, self.cache, workers=self.workers, progress=self.progress,
                                         catalog=self.catalog)
            if not reused:
                self.library_build_s[key] = time.perf_counter() - t0
                print(f"  built library {key}: {lib.n_poses} poses x {lib.n_views} views = {lib.n_entries} entries "
                      f"in {self.library_build_s[key]:.0f} s")
            self._libs[key] = lib
        return self._libs[key]

    def track(self, label: str, cfg: PipelineConfig, entry: SuiteEntry, *, oracle_masks: bool = False) -> RunRecord:
        clip_dir = self.suite_dir / entry.name
        gt = load_ground_truth(clip_dir)
        bg = clip_dir / "background.mp4"
        bg = bg if self.use_background and bg.is_file() else None
        # the clip's content (gt.json holds its resolved spec and actor revision) is in the key,
        # so a re-rendered suite is never scored with results of an older one
        clip_id = hashlib.sha256((clip_dir / "gt.json").read_bytes()).hexdigest()[:16]
        ckey = config_key(cfg, gt.video_path, extra=f"{clip_id} bg={bg is not None}" + (" oracle masks" if oracle_masks else ""))
        out = self.cache / "bench_tracking" / ckey
        rec_path = out / "bench_record.json"
        lock = None if self.rerun else _claim(out, rec_path)
        if rec_path.is_file() and not self.rerun:
            d = json.loads(rec_path.read_text())
            d["loadavg"] = tuple(d.get("loadavg", (0, 0, 0)))
            if not np.isfinite(d.get("mask_ratio", float("nan"))):
                d["mask_ratio"] = mask_area_ratio(out, gt)
            if not d.get("facing_err") and (out / "track.json").is_file():
                from recogpose_core.pipeline import read_track

                d["facing_err"] = _series(evaluate(read_track(out / "track.json"), gt).facing_error_deg)
            return RunRecord(**{**d, "label": label})
        lib = self.library(cfg)
        pipe = build_pipeline(cfg, self.catalog)
        if oracle_masks:
            pipe = dataclasses.replace(pipe, segmenter=OracleSegmenter(gt))
        load0 = os.getloadavg()
        c0 = time.process_time()
        run = run_tracking(gt.video_path, pipe, lib, out, overlay=False, viewer=False, progress=False, background=bg)
        cpu = time.process_time() - c0
        res = evaluate(run.result.track, gt)
        raw = evaluate(run.result.raw_track, gt)
        rec = RunRecord(
            label=label, clip=entry.name, config_key=ckey, library_key=library_key(cfg), n_entries=int(lib.n_entries),
            seconds=run.seconds, cpu_seconds=cpu, n_frames=run.n_frames, timings=dict(run.result.timings),
            summary=res.summary(), summary_raw=raw.summary(), err3d=_series(res.error_3d_cm),
            err2d=_series(res.error_2d_px), err3d_raw=_series(raw.error_3d_cm), facing_err=_series(res.facing_error_deg),
            loadavg=tuple(round(x, 2) for x in load0), mask_ratio=mask_area_ratio(out, gt),
        )
        write_bytes_atomic(rec_path, (json.dumps(rec.__dict__)).encode("utf-8"))
        if lock is not None:
            lock.unlink(missing_ok=True)
        return rec


# ------------------------------------------------------------------------- summaries

def pooled(records: list[RunRecord], key: str = "err3d") -> np.ndarray:
    if not records:
        return np.zeros(0)
    v = np.concatenate([np.array([np.nan if x is None else x for x in getattr(r, key)], float) for r in records])
    return v[np.isfinite(v)]


def pooled_2d(records):
    return pooled(records, "err2d")


def _branch(records, flipped: bool, what: str = "3d") -> float:
    """Mean error over the pooled frames that are (not) on the flipped branch."""
    out = []
    for r in records:
        f = _arr(r.facing_err)
        e = _arr(r.err3d if what == "3d" else r.err2d)
        ok = np.isfinite(f) & np.isfinite(e) & ((f > 90.0) == flipped)
        out.append(e[ok])
    v = np.concatenate(out) if out else np.zeros(0)
    return float(np.mean(v)) if v.size else float("nan")


def _flip_share(records) -> float:
    f = pooled(records, "facing_err")
    return float(np.mean(f > 90.0)) if f.size else float("nan")


def _distinct(*groups) -> list:
    """Distinct run records (by config key) over nested dicts of records."""
    out = {}

    def walk(x):
        if isinstance(x, RunRecord):
            out[x.config_key] = x
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)

    for g in groups:
        walk(g)
    return list(out.values())


def fmt(x, nd=1) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def table1_rows(glob: dict, loc: dict) -> list[list[str]]:
    rows = []
    for e in SUITE:
        if e.name not in glob:
            continue
        g, l = glob[e.name].summary, loc[e.name].summary
        cov = f"{100 * g['coverage']:.0f}%"
        rows.append([e.name, activity(e), str(int(g["n_frames"])), fmt(glob[e.name].mask_ratio, 2),
                     cov, fmt(g["error_2d_px_mean"]), fmt(g["error_3d_cm_mean"]), fmt(g["error_3d_cm_median"]),
                     fmt(g["pa_mpjpe_cm_mean"]), f"{100 * glob[e.name].flipped_fraction:.0f}%",
                     f"{100 * l['coverage']:.0f}%", fmt(l["error_2d_px_mean"]), fmt(l["error_3d_cm_mean"]),
                     fmt(l["error_3d_cm_median"]), fmt(l["pa_mpjpe_cm_mean"]), f"{100 * loc[e.name].flipped_fraction:.0f}%"])
    groups = [("walking", [e for e in SUITE if activity(e) == "walking"]),
              ("running", [e for e in SUITE if activity(e) == "running"]), ("all", list(SUITE))]
    for name, ents in groups:
        gs = [glob[e.name] for e in ents if e.name in glob]
        ls = [loc[e.name] for e in ents if e.name in loc]
        if not gs:
            continue
        row = [f"**mean {name}** (frames pooled)", "", str(sum(r.n_frames for r in gs)),
               fmt(float(np.median([r.mask_ratio for r in gs])), 2)]
        for recs in (gs, ls):
            e3, e2 = pooled(recs), pooled_2d(recs)
            cov_w = [r.summary["n_valid"] for r in recs]
            pa_mean = float(np.average([r.summary["pa_mpjpe_cm_mean"] for r in recs], weights=cov_w)) if sum(cov_w) else np.nan
            fl = pooled(recs, "facing_err")
            vals = [fmt(np.mean(e2) if e2.size else np.nan), fmt(np.mean(e3) if e3.size else np.nan),
                    fmt(np.median(e3) if e3.size else np.nan), fmt(pa_mean),
                    f"{100 * np.mean(fl > 90):.0f}%" if fl.size else "n/a"]
            row.append(f"{100 * np.mean([r.summary['coverage'] for r in recs]):.0f}%")
            row += vals
        rows.append(row)
    return rows


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def speed_rows(records: dict[str, list[RunRecord]]) -> list[list[str]]:
    rows = []
    for label, recs in records.items():
        n = sum(r.n_frames for r in recs)
        wall = sum(r.seconds for r in recs)
        cpu = sum(r.cpu_seconds for r in recs)
        tim = {s: sum(r.timings.get(s, 0.0) for r in recs) for s in STAGES}
        staged = sum(tim.values())
        other = max(wall - staged, 0.0)
        row = [label, str(n), f"{n / wall:.2f}", f"{1000 * wall / n:.0f}", f"{1000 * cpu / n:.0f}", f"{n / cpu:.1f}"]
        row += [f"{1000 * tim[s] / n:.1f} ({100 * tim[s] / wall:.0f}%)" for s in STAGES]
        row.append(f"{1000 * other / n:.1f} ({100 * other / wall:.0f}%)")
        rows.append(row)
    return rows


# ------------------------------------------------------------------------- plots

def _arr(v):
    return np.array([np.nan if x is None else x for x in v], float)


def plot_name(stem: str, sfx: str, cname: str, clips: list) -> str:
    """PNG name of a per-clip plot: the first Table 2 clip gets the plain name."""
    return f"{stem}{sfx}.png" if cname == clips[0] else f"{stem}{sfx}_{cname}.png"


def plot_table1(glob: dict, loc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [e.name for e in SUITE if e.name in glob]
    n = len(names)
    cols = 4
    rows = 1 + (n + cols - 1) // cols
    fig = plt.figure(figsize=(15, 3.0 * rows))
    gs = fig.add_gridspec(rows, cols)
    ax = fig.add_subplot(gs[0, :])
    x = np.arange(n)
    for k, (d, lab, c) in enumerate(((glob, "global (howe2008)", "tab:blue"), (loc, "local (howe2008-local)", "tab:orange"))):
        m = [d[c_].summary["error_3d_cm_mean"] for c_ in names]
        s = [d[c_].summary["error_3d_cm_std"] for c_ in names]
        ax.bar(x + (k - 0.5) * 0.38, m, 0.38, yerr=s, capsize=3, color=c, label=lab)
    ax.axhline(8.9, color="k", ls="--", lw=0.8, label="paper mean (8.9 cm global / 9.0 local)")
    ax.axhline(5.0, color="tab:green", ls=":", lw=1.0, label="target 5 cm")
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylabel("3D relative error (cm)")
    ax.set_title("Mean 3D relative error per suite clip, framewise std as error bars (Figure 4 style)", fontsize=10)
    ax.legend(fontsize=8, ncol=4)
    ax.grid(axis="y", alpha=0.3)
    for i, name in enumerate(names):
        a = fig.add_subplot(gs[1 + i // cols, i % cols])
        for d, lab, c in ((glob, "global", "tab:blue"), (loc, "local", "tab:orange")):
            a.plot(_arr(d[name].err3d), color=c, lw=1.0, label=f"{lab} {d[name].summary['error_3d_cm_mean']:.1f} cm")
        a.set_title(name, fontsize=9)
        a.set_xlabel("frame (60 Hz)", fontsize=8)
        a.set_ylabel("3D error (cm)", fontsize=8)
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_variants(records: dict[str, RunRecord], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 7.5))
    cmap = plt.get_cmap("tab20")
    for k, (label, rec) in enumerate(records.items()):
        base = label.startswith("baseline")
        ax.plot(_arr(rec.err3d), lw=2.2 if base else 1.0, color="k" if base else cmap(k % 20),
                label=f"{label.split(' (= baseline')[0]}: {rec.summary['error_3d_cm_mean']:.1f} cm")
    ax.set_xlabel("frame (60 Hz)")
    ax.set_ylabel("3D relative error (cm)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------- main

def ensure_suite(suite_dir: Path, names: list[str]) -> None:
    """Render (or keep) the suite clips with ``recogpose synth --suite`` (seeded)."""
    exe = Path(sys.executable).with_name("recogpose")
    cmd = [str(exe), "synth", "--suite", str(suite_dir), "--quiet"]
    for n in names:
        cmd += ["--only", n]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def synth_commit() -> str:
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h %cd", "--date=format:%H:%M", "--", "recogpose_core/synth"],
                             cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "recogpose_core/synth"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
        return out + (" (plus uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, {platform.system()}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default="/work/cache", help="libraries, suite clips, tracking results (default /work/cache)")
    ap.add_argument("--library-preset", default="howe2008",
                    help="preset whose [library] settings (d_l, d_n, n_views, fps, n_points) every library uses; "
                    "clips are the entry's leave-one-out clips and the renderer is raster (default howe2008)")
    ap.add_argument("--fast", action="store_true", help="sparse libraries: --library-preset table2-i (d_L=6, 24 views)")
    ap.add_argument("--clips", nargs="*", help="suite entries for Table 1 (default: all)")
    ap.add_argument("--table2-clip", action="append", help="suite entry for Table 2 and ablations "
                    "(repeatable; default: the Table 1 clip nearest the global mean 3D error)")
    ap.add_argument("--variants", default="abcdefghiklm", help="Table 2 variants to run (letters; default all but j)")
    ap.add_argument("--with-j", nargs="*", metavar="CLIP", default=None,
                    help="also variant J (dense library d_L=2, 48 views: large), on the given Table 2 clips "
                    "(no names: all of them)")
    ap.add_argument("--with-paper-library", nargs="*", metavar="CLIP", default=None,
                    help="with --fast: Table 2 also tracks with the howe2008 library density (d_L=4, 36 views), "
                    "on the given Table 2 clips (no names: all of them)")
    ap.add_argument("--suite-ablations", action="store_true",
                    help="also run the 'no mirror poses' and 'oracle segmentation' ablations (global retrieval) on "
                    "every Table 1 clip")
    ap.add_argument("--skip-table2", action="store_true")
    ap.add_argument("--skip-ablations", action="store_true")
    ap.add_argument("--workers", type=int, default=2, help="processes for library builds")
    ap.add_argument("--rerun", action="store_true", help="re-track even if a cached result exists")
    ap.add_argument("--no-synth", action="store_true",
                    help="use the suite clips in CACHE/suite as they are (do not run `recogpose synth --suite`, "
                    "which re-renders clips whose spec or actor revision changed)")
    ap.add_argument("--no-background", action="store_true",
                    help="fit the segmenter's background model on the clip's own first frames instead of the "
                    "suite's empty-scene video background.mp4")
    ap.add_argument("--doc", default=str(REPO / "docs" / "bench" / "tracking.md"))
    ap.add_argument("--img-dir", default=str(REPO / "docs" / "img"))
    ap.add_argument("--img-suffix", default="", help="suffix of the PNG names (e.g. _fast)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    t_start = time.time()
    cache = Path(args.cache)
    suite_dir = cache / "suite"
    lib_preset = "table2-i" if args.fast else args.library_preset
    entries = [e for e in SUITE if not args.clips or e.name in args.clips]
    if not entries:
        ap.error(f"no suite entries match {args.clips}; entries: {', '.join(e.name for e in SUITE)}")
    print(f"suite: {len(entries)} clips in {suite_dir}; library settings from preset {lib_preset} "
          f"(raster renderer, leave-one-clip-out)")
    if not args.no_synth:
        ensure_suite(suite_dir, [e.name for e in entries])
    runner = Runner(cache, suite_dir, workers=args.workers, rerun=args.rerun, progress=not args.quiet,
                    use_background=not args.no_background)
    cat = runner.catalog
    lib_cfg = resolve_config(load_preset(lib_preset), cat)
    base = {p: resolve_config(load_preset(p), cat) for p in ("howe2008", "howe2008-local")}

    # ---- Table 1
    glob, loc = {}, {}
    bar = tqdm(total=2 * len(entries), desc="table 1", unit="run", disable=args.quiet)
    for e in entries:
        for preset, store in (("howe2008", glob), ("howe2008-local", loc)):
            cfg = with_library(base[preset], lib_cfg, e, cat)
            bar.set_postfix_str(f"{e.name} {preset}")
            store[e.name] = runner.track(preset, cfg, e)
            bar.update()
    bar.close()
    example_lib = runner.library(with_library(base["howe2008"], lib_cfg, entries[0], cat))
    rows = table1_rows(glob, loc)
    head = ["clip", "activity", "frames", "mask area / true", "global cov.", "2D px", "3D cm", "3D median", "PA-MPJPE",
            "flipped", "local cov.", "2D px", "3D cm", "3D median", "PA-MPJPE", "flipped"]
    t1_md = md_table(head, rows)
    print("\nTable 1 (global | local)\n" + t1_md)
    img = Path(args.img_dir)
    img.mkdir(parents=True, exist_ok=True)
    sfx = args.img_suffix
    plot_table1(glob, loc, img / f"tracking_errors{sfx}.png")

    # ---- Table 2 and ablations
    all3 = pooled(list(glob.values()))
    mean3 = float(np.mean(all3)) if all3.size else np.nan
    t2_clips = args.table2_clip or [min(glob, key=lambda k: abs(glob[k].summary["error_3d_cm_mean"] - mean3))]
    t2: dict[str, dict[str, RunRecord]] = {}
    ab: dict[str, dict[str, RunRecord]] = {}
    skipped: dict[str, list[str]] = {}
    letters = [c for c in args.variants.lower() if c in TABLE2]

    def wanted(option, cname):
        return option is not None and (not option or cname in option)
    for cname in t2_clips:
        e = next(x for x in SUITE if x.name == cname)
        if cname not in glob:
            cfg = with_library(base["howe2008"], lib_cfg, e, cat)
            glob[cname] = runner.track("howe2008", cfg, e)
        t2[cname] = {"baseline (howe2008)": glob[cname]}
        ab[cname] = {"baseline (howe2008)": glob[cname]}
        if not args.skip_table2:
            todo = letters + (["j"] if wanted(args.with_j, cname) and "j" not in letters else [])
            if "j" not in todo:
                skipped.setdefault(cname, []).append("J (dense library d_L = 2, 48 views): not run on this clip")
            for c in tqdm(todo, desc=f"table 2 {cname}", unit="variant", disable=args.quiet):
                pcfg = resolve_config(load_preset(f"table2-{c}"), cat)
                src = pcfg if c in LIBRARY_VARIANTS else lib_cfg
                cfg = with_library(pcfg, src, e, cat)
                same = " (= baseline: same library and pipeline in this mode)" if (
                    c == "i" and library_key(cfg) == library_key(with_library(base["howe2008"], lib_cfg, e, cat))) else ""
                t2[cname][f"{c.upper()}. {TABLE2[c][0]}{same}"] = runner.track(f"table2-{c}", cfg, e)
            if wanted(args.with_paper_library, cname) and lib_preset != "howe2008":
                cfg = with_library(base["howe2008"], base["howe2008"], e, cat)
                t2[cname]["howe2008 library density d_L=4, n_A=36"] = runner.track("howe2008 density", cfg, e)
        if not args.skip_ablations:
            b = with_library(base["howe2008"], lib_cfg, e, cat)
            for name, (table, plugin, params) in tqdm(ABLATIONS.items(), desc=f"ablations {cname}", unit="run",
                                                      disable=args.quiet):
                ab[cname][name] = runner.track(name, with_stage(b, table, plugin, params, cat), e)
            ab[cname]["oracle segmentation (exact GT masks)"] = runner.track("oracle", b, e, oracle_masks=True)
        if not args.skip_table2:
            plot_variants(t2[cname], img / plot_name("tracking_table2", sfx, cname, t2_clips),
                          f"Table 2 variants on {cname}: 3D relative error by frame (Figure 5 style)")
        if not args.skip_ablations:
            plot_variants(ab[cname], img / plot_name("tracking_ablations", sfx, cname, t2_clips),
                          f"Ablations on {cname}: 3D relative error by frame")

    # ---- suite-wide ablations
    suite_ab: dict[str, dict[str, RunRecord]] = {}
    if args.suite_ablations:
        bar = tqdm(total=2 * len(entries), desc="suite ablations", unit="run", disable=args.quiet)
        for e in entries:
            b = with_library(base["howe2008"], lib_cfg, e, cat)
            name, (table, plugin, params) = "no mirror poses", ABLATIONS["no mirror poses"]
            suite_ab.setdefault(name, {})[e.name] = runner.track(name, with_stage(b, table, plugin, params, cat), e)
            bar.update()
            suite_ab.setdefault("oracle segmentation", {})[e.name] = runner.track("oracle", b, e, oracle_masks=True)
            bar.update()
        bar.close()

    # ---- speed
    speed = {"global (howe2008)": list(glob.values()), "local (howe2008-local)": list(loc.values())}
    s_head = ["retrieval", "frames", "fps (wall)", "ms/frame wall", "CPU ms/frame", "fps per CPU-second"] + [f"{s} ms (%)" for s in STAGES] + ["decode+other ms (%)"]
    s_md = md_table(s_head, speed_rows(speed))
    print("\nSpeed\n" + s_md)

    write_doc(args, argv, lib_preset, lib_cfg, example_lib, runner, t1_md, glob, loc, t2, ab, s_md, skipped, t_start, sfx,
              suite_ab)
    return 0


def write_doc(args, argv, lib_preset, lib_cfg, example_lib, runner, t1_md, glob, loc, t2, ab, s_md, skipped, t_start, sfx,
              suite_ab=None):
    cmd = "python benchmarks/bench_tracking.py " + " ".join(sys.argv[1:] if argv is None else argv)
    L = lib_cfg.library
    example_name = next(iter(glob))
    g3, l3 = pooled(list(glob.values())), pooled(list(loc.values()))
    g2, l2 = pooled_2d(list(glob.values())), pooled_2d(list(loc.values()))
    walk = [r for k, r in glob.items() if k.startswith("walk")]
    run = [r for k, r in glob.items() if k.startswith("run")]
    lines = [
        "# Tracking benchmark (Tables 1 and 2, ablations, speed)",
        "",
        f"Command (from the repo root): `{cmd.strip()}`",
        "",
        f"Machine: {machine()}; shared with other engineers' jobs while it ran (load average at the "
        f"start of the tracking runs {min(r.loadavg[0] for r in glob.values()):.1f}-{max(r.loadavg[0] for r in glob.values()):.1f}), "
        "so wall-clock speed is pessimistic; CPU time per frame is given too.",
        f"Run finished {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} after {(time.time() - t_start) / 60:.0f} min; "
        f"it reused cached libraries and tracking results. The {len(_distinct(glob, loc, t2, ab, suite_ab))} tracking runs "
        f"behind these tables took {sum(r.seconds for r in _distinct(glob, loc, t2, ab, suite_ab)) / 60:.0f} min of wall "
        "time in total (several processes in parallel sharing one cache).",
        "",
        "## Setup",
        "",
        "- Test clips: the evaluation suite `recogpose_core.synth.SUITE` (`recogpose synth --suite`): real CMU "
        "motion, clothed actor that is not the library body model, real background plate, shadow, flicker, noise, "
        "mp4v, 656x490 at 60 Hz. Walking clips 120 frames, running clips the whole clip.",
        f"- Library per test clip: leave-one-clip-out (the nine other bundled clips), library settings of preset "
        f"`{lib_preset}`: d_L = {L.d_l:g} units, d_N = {L.d_n:g}, n_A = {L.n_views} views, fps {L.fps:g}, "
        f"n = {L.n_points} boundary points, rendered with the fast `raster` renderer (size {RASTER['size']}, scale {RASTER['scale']}; the paper presets name "
        f"`pyrender`; raster agrees with it closely, docs/bench/render.md). Example: the {example_name} library has "
        f"{example_lib.n_poses} poses x {example_lib.n_views} views = {example_lib.n_entries} entries"
        + " (the paper: over 60,000).",
        ("- Segmenter background model: fitted on the clip's own frames (`--no-background`)." if args.no_background else
         "- Segmenter background model: fitted on the suite's empty-scene video `background.mp4` (same camera, "
         "no person), as HumanEva supplies background frames; `--no-background` fits it on the clip itself."),
        f"- Suite clips rendered by the synth code of commit {synth_commit()} (gt.json of every clip is part of the "
        "tracking-result cache key).",
        "- Pipeline: presets `howe2008` (global = rank fusion of local + global pools) and `howe2008-local` "
        "(local retrieval, section 3.5), everything else the paper's settings.",
        "- Errors (section 3.1, `recogpose_core._metrics.evaluate`): 2D mean joint error (px) after the track's own "
        "registration; 3D relative error (cm), pelvis-relative, after the Figure 3 vertical-axis rotation from "
        "the camera; PA-MPJPE (Procrustes) as the modern convention. Suite means pool all frames. "
        "Untracked frames count in coverage, not in the means.",
        "",
        "## Table 1: mean tracking error, global and local retrieval",
        "",
        t1_md,
        "",
        "Paper (HumanEva II, Table 1 and sections 3.2, 3.5): 3D relative error 8.9 cm global, 9.0 cm local "
        "(mean by frame over all clips; median by frame 7.9 cm); 2D about 14 px. Walking means S2/S4 "
        "9.3/9.0 cm global, 9.5/9.8 local; jogging 8.0/9.6 global, 8.0/9.5 local.",
        "",
        f"Ours: 3D {fmt(np.mean(g3))} cm global (median {fmt(np.median(g3))}), {fmt(np.mean(l3))} cm local; "
        f"2D {fmt(np.mean(g2))} px global, {fmt(np.mean(l2))} px local. Walking {fmt(np.mean(pooled(walk)) if walk else np.nan)} cm, "
        f"running {fmt(np.mean(pooled(run)) if run else np.nan)} cm (global). Targets: <= 5 cm 3D, <= 8 px 2D.",
        "",
        "Split by branch ('flipped' = facing error > 90 degrees after the Figure 3 correction, i.e. the chain "
        "follows the mirror / line-of-sight inverse solution of section 3.4): "
        + "; ".join(f"{name}: {fmt(_branch(list(d.values()), False))} cm 3D / {fmt(_branch(list(d.values()), False, '2d'))} px "
                    f"on the {100 - 100 * _flip_share(list(d.values())):.0f}% unflipped frames, "
                    f"{fmt(_branch(list(d.values()), True))} cm on the flipped ones"
                    for name, d in (("global", glob), ("local", loc))) + ".",
        "",
        f"![per-clip errors](../img/tracking_errors{sfx}.png)",
        "",
    ]
    for cname, recs in t2.items():
        if len(recs) <= 1:
            continue
        e = next(x for x in SUITE if x.name == cname)
        col = 0 if activity(e) == "walking" else 1
        b = recs["baseline (howe2008)"].summary
        lines += [f"## Table 2: parameter variations on {cname} ({activity(e)})", "",
                  f"{cname}: Table 1 global 3D error {fmt(b['error_3d_cm_mean'])} cm, suite mean {fmt(np.mean(g3))} cm "
                  + ("(chosen with --table2-clip)." if args.table2_clip else "(the clip nearest the suite mean)."), "",
                  ]
        rows = []
        for label, r in recs.items():
            s = r.summary
            letter = label.split(".")[0].lower() if label[1:2] == "." else None
            paper = TABLE2[letter][1][col] if letter else None
            rows.append([label, str(r.n_entries), f"{100 * s['coverage']:.0f}%", fmt(s["error_2d_px_mean"]),
                         fmt(s["error_3d_cm_mean"]), fmt(s["error_3d_cm_median"]), fmt(s["pa_mpjpe_cm_mean"]),
                         f"{100 * r.flipped_fraction:.0f}%", f"{s['error_3d_cm_mean'] - b['error_3d_cm_mean']:+.1f}",
                         "n/a" if paper is None else f"{paper}"])
        lines += [md_table(["variant", "library entries", "coverage", "2D px", "3D cm", "3D median", "PA-MPJPE",
                            "flipped", "3D vs baseline", f"paper 3D ({'walk' if col == 0 else 'jog'}, S4-Combo-4)"], rows), ""]
        if skipped.get(cname):
            lines += ["Not run: " + "; ".join(skipped[cname]) + ".", ""]
        lines += [f"![table 2](../img/{plot_name('tracking_table2', sfx, cname, list(t2))})", ""]
    for cname, recs in ab.items():
        if len(recs) <= 1:
            continue
        b = recs["baseline (howe2008)"]
        rows = []
        for label, r in recs.items():
            s = r.summary
            rows.append([label, f"{100 * s['coverage']:.0f}%", fmt(s["error_2d_px_mean"]), fmt(s["error_3d_cm_mean"]),
                         fmt(s["error_3d_cm_median"]), fmt(s["pa_mpjpe_cm_mean"]), f"{100 * r.flipped_fraction:.0f}%",
                         f"{s['error_3d_cm_mean'] - b.summary['error_3d_cm_mean']:+.1f}"])
        lines += [f"## Ablations on {cname}", "",
                  md_table(["ablation", "coverage", "2D px", "3D cm", "3D median", "PA-MPJPE", "flipped", "3D vs baseline"], rows), "",
                  f"Before smoothing, the baseline's own raw track scores {fmt(b.summary_raw['error_3d_cm_mean'])} cm "
                  f"(smoothed {fmt(b.summary['error_3d_cm_mean'])} cm).", "",
                  f"![ablations](../img/{plot_name('tracking_ablations', sfx, cname, list(ab))})", ""]
    if suite_ab:
        names = [n for n in glob if all(n in d for d in suite_ab.values())]
        rows = []
        for n in names:
            row = [n, f"{fmt(glob[n].summary['error_3d_cm_mean'])} / {fmt(glob[n].summary['error_2d_px_mean'])} / "
                      f"{100 * glob[n].flipped_fraction:.0f}%"]
            for d in suite_ab.values():
                r = d[n]
                row.append(f"{fmt(r.summary['error_3d_cm_mean'])} / {fmt(r.summary['error_2d_px_mean'])} / "
                           f"{100 * r.flipped_fraction:.0f}%")
            rows.append(row)
        row = ["**all (frames pooled)**", f"{fmt(np.mean(pooled([glob[n] for n in names])))} / "
               f"{fmt(np.mean(pooled_2d([glob[n] for n in names])))} / {100 * _flip_share([glob[n] for n in names]):.0f}%"]
        for d in suite_ab.values():
            recs = [d[n] for n in names]
            row.append(f"{fmt(np.mean(pooled(recs)))} / {fmt(np.mean(pooled_2d(recs)))} / {100 * _flip_share(recs):.0f}%")
        rows.append(row)
        lines += ["## Suite-wide ablations (global retrieval)", "",
                  "Each cell: 3D cm / 2D px / flipped frames. 'oracle segmentation' replaces the segmenter by the "
                  "clip's exact ground-truth masks (benchmark only: it bounds what better segmentation could give).", "",
                  md_table(["clip", "baseline (howe2008)"] + list(suite_ab), rows), ""]
    lines += ["## Speed (end to end, 656x490)", "",
              "Wall time of `run_tracking` (video decoding, segmentation, flow, features, retrieval with "
              "registration, chaining, smoothing; output files not included) over all Table 1 clips; stage "
              "times from `TrackingResult.timings` (wall, so under load they are inflated in proportion); "
              "'decode+other' is the rest (video decoding, bookkeeping). CPU ms/frame is the process CPU time "
              "(all threads); 'fps per CPU-second' = frames / CPU seconds is what the pipeline would run at with "
              "the CPU to itself (one process).", "",
              s_md, "", "Target: >= 30 fps end to end.", ""]
    if runner.library_build_s:
        lines += ["Libraries built in this run: " + ", ".join(f"{k} {v:.0f} s" for k, v in runner.library_build_s.items()), ""]
    lines += ["## Notes", "", "NOTES_PLACEHOLDER", ""]
    doc = Path(args.doc)
    doc.parent.mkdir(parents=True, exist_ok=True)
    old = doc.read_text() if doc.is_file() else ""
    notes = ""
    if "## Notes" in old:
        notes = old.split("## Notes", 1)[1].strip()
    text = "\n".join(lines).replace("NOTES_PLACEHOLDER", notes or "(none yet)")
    write_bytes_atomic(doc, (text).encode("utf-8"))
    print(f"\nwrote {doc}")


if __name__ == "__main__":
    raise SystemExit(main())
