"""Tracking speed: frames/s, CPU per stage, start-up cost, peak memory (docs/bench/speed.md).

Every run tracks one synthesized clip (:mod:`recogpose_core.synth`, the person walking at a
chosen image height) in a child process of its own, so peak RSS and start-up costs do not
mix between runs. Long videos loop the clip's frames through the pipeline (re-indexed, so
the tracker sees one long video) instead of rendering minutes of video.

Per run:

* end-to-end frames/s (wall) and CPU ms per frame of the whole run;
* CPU (``time.process_time``, all threads of the process) and wall ms per frame per stage:
  segment (per-frame masks), flow, features, retrieve, chain (``observe`` per frame plus the
  final ``chain``), smooth, and what remains (video decoding, boundary extraction);
* one-off start-up: library open, and the background fit with its refits;
* peak RSS of the child (``ru_maxrss``);
* the 1-minute load average sampled every second during the run. A run measured while the
  load exceeded what the run itself explains (its CPU time over its wall time) by more than
  ``--load-margin`` is repeated (``--retries``); the least loaded try is kept and marked
  *busy* in the table if even that one was.

``--chain-repeats N`` tracks the same clip N times and reports the spread of the chain's
CPU and wall ms per frame.

    python benchmarks/bench_speed.py                      # everything (hours: 20 min videos)
    python benchmarks/bench_speed.py --quick              # a few minutes
    python benchmarks/bench_speed.py --lengths 10s 2min   # skip the 20 min videos
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
STAGES = ("segment", "flow", "features", "retrieve", "chain", "smooth")

# person height (px at 656x490) -> focal length (px at 656 width) at distance 5.5 m
_DISTANCE_M = 5.5
_PX_PER_FOCAL = 1.62 / _DISTANCE_M  # measured: the suite actor's mask height / focal at 5.5 m


@dataclass(frozen=True)
class Case:
    """One clip: image size and the person's height in pixels at 656 px width."""

    width: int
    height: int
    person_px: int

    @property
    def name(self) -> str:
        return f"{self.width}x{self.height}_p{self.person_px}"

    def spec(self):
        from recogpose_core.synth import SynthSpec

        return SynthSpec(seed=7, duration_s=2.0, image_size=(self.width, self.height),
                         focal_px=self.person_px / _PX_PER_FOCAL, distance_m=_DISTANCE_M, heading_deg=45.0,
                         camera_yaw_deg=20.0, turn_radius_m=None, pan_deg=0.0, subject_scale=1.0)


def parse_case(text: str) -> Case:
    """``WxH@P`` (P = person height in px at 656 px width) -> Case."""
    size, _, person = text.partition("@")
    w, h = (int(x) for x in size.lower().split("x"))
    return Case(w, h, int(person or 200))


def parse_length(text: str) -> float:
    """``10s`` / ``2min`` / ``20min`` -> seconds."""
    t = text.strip().lower()
    if t.endswith("min"):
        return 60.0 * float(t[:-3])
    if t.endswith("s"):
        return float(t[:-1])
    return float(t)


def loop_frames(video: Path, n_frames: int):
    """The video's frames, repeated from the start until ``n_frames`` were yielded.

    Parameters
    ----------
    video : Path
    n_frames : int

    Yields
    ------
    Frame
        Indices 0 .. n_frames - 1 (times ``index / fps`` of the source).
    """
    from recogpose_core import Frame
    from recogpose_core.io import read_video, video_info

    fps = video_info(video).fps or 30.0
    i = 0
    while i < n_frames:
        n0 = i
        for fr in read_video(video, max_frames=n_frames - i):
            yield Frame(index=i, image=fr.image, time=i / fps)
            i += 1
        if i == n0:
            raise RuntimeError(f"{video} has no frames")


class StageMeter:
    """CPU and wall seconds per stage, outermost call only (nested calls count in their caller).

    ``wrap(obj, method, stage)`` replaces the bound method on the instance. CPU is the
    calling thread's (``time.thread_time``: the front half runs in another thread or process, so
    process time would count the other thread's work too), except for the stages of
    ``WHOLE_PROCESS`` (the start-up fit: process time plus ended children, since the fit runs
    threads and a helper of its own while the rest of its process waits); nesting is per thread. The sums live
    in shared memory, so the calls made in a forked front-half process (``front="process"``)
    count as well.
    """

    NAMES = STAGES + ("startup_fit",)
    # stages timed as the CPU of the whole process and its ended children (not the calling
    # thread's): the background fit runs its statistics in threads and half of its refit masks
    # in a forked helper, while nothing else of the front half runs
    WHOLE_PROCESS = ("startup_fit",)

    def __init__(self):
        import multiprocessing

        # cpu, wall, calls per stage, then the cpu of the calls made in another process (the fork)
        self._sums = multiprocessing.RawArray("d", 4 * len(self.NAMES))
        # per stage: perf_counter (CLOCK_MONOTONIC: one clock for both processes) at the start of
        # its first call and the end of its last (the timeline of the run)
        self._span = multiprocessing.RawArray("d", 2 * len(self.NAMES))
        self._pid = os.getpid()
        self._local = threading.local()

    @staticmethod
    def _cpu(whole: bool) -> float:
        if not whole:
            return time.thread_time()
        return time.process_time() + children_cpu_s()

    def _dict(self, k: int) -> dict[str, float]:
        n = len(self.NAMES)
        return {name: self._sums[k * n + i] for i, name in enumerate(self.NAMES) if self._sums[2 * n + i]}

    @property
    def cpu(self) -> dict[str, float]:
        return self._dict(0)

    @property
    def wall(self) -> dict[str, float]:
        return self._dict(1)

    @property
    def calls(self) -> dict[str, int]:
        return {k: int(v) for k, v in self._dict(2).items()}

    def span(self, origin: float) -> dict[str, tuple[float, float]]:
        """Per stage called: (start of its first call, end of its last) in seconds after ``origin``."""
        n = len(self.NAMES)
        return {name: (self._span[2 * i] - origin, self._span[2 * i + 1] - origin)
                for i, name in enumerate(self.NAMES) if self._sums[2 * n + i]}

    @property
    def cpu_elsewhere(self) -> dict[str, float]:
        """CPU seconds per stage of the calls made outside the process that made the meter."""
        return self._dict(3)

    def wrap(self, obj, method: str, stage: str) -> None:
        fn = getattr(obj, method)
        i, n = self.NAMES.index(stage), len(self.NAMES)
        whole = stage in self.WHOLE_PROCESS

        def timed(*a, **k):
            depth = getattr(self._local, "depth", 0)
            if depth:
                return fn(*a, **k)
            self._local.depth = 1
            c0, w0 = self._cpu(whole), time.perf_counter()
            if not self._sums[2 * n + i]:
                self._span[2 * i] = w0
            try:
                return fn(*a, **k)
            finally:
                spent = self._cpu(whole) - c0
                self._span[2 * i + 1] = time.perf_counter()
                self._sums[i] += spent
                if os.getpid() != self._pid:
                    self._sums[3 * n + i] += spent
                self._sums[n + i] += time.perf_counter() - w0
                self._sums[2 * n + i] += 1
                self._local.depth = 0

        setattr(obj, method, timed)


def instrumented_stages(pipe, meter: StageMeter):
    """The pipeline's stages with every stage method timed by ``meter`` (same objects)."""
    seg = pipe.segmenter
    for m in ("fit", "fit_video"):
        if hasattr(seg, m):
            meter.wrap(seg, m, "startup_fit")
    meter.wrap(seg, "mask_image", "segment")
    meter.wrap(pipe.flow, "estimate", "flow")
    for feat in pipe.features.values():
        meter.wrap(feat, "describe", "features")
    meter.wrap(pipe.retriever, "retrieve", "retrieve")
    meter.wrap(pipe.chainer, "observe", "chain")
    meter.wrap(pipe.chainer, "chain", "chain")
    stream = pipe.chainer.stream

    def metered_stream(*a, **k):  # track_frames chains frame by frame through the chainer's stream
        st = stream(*a, **k)
        if st is not None:
            for m in ("push", "close"):
                meter.wrap(st, m, "chain")
        return st

    pipe.chainer.stream = metered_stream
    meter.wrap(pipe.smoother, "smooth", "smooth")
    return pipe


def library_config(preset: str, cache: Path):
    """The preset with the benchmark library (the demo preset's library: raster renderer, d_L = 6,
    24 views, the bundled ASF/AMC trials without subject 07)."""
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    catalog = load_catalog()
    cfg = load_preset(preset)
    out = cfg.model_copy(update={"library": load_preset("demo").library})
    out._source = cfg.source
    return resolve_config(out, catalog), catalog


def run_one(job: dict) -> dict:
    """Track one clip in this process; the measurements as a JSON-able dict."""
    from recogpose_core.pipeline import track_frames
    from recogpose_core.io import video_info
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._library_cache import cached_library

    if "chain_blas_threads" in job:  # the spread experiment: the former unlimited BLAS threads
        from recogpose_core import _blas

        _blas.CHAIN_BLAS_THREADS = job["chain_blas_threads"]
    cache = Path(job["cache"])
    c0, w0 = time.process_time(), time.perf_counter()
    cfg, catalog = library_config(job["preset"], cache)
    lib, reused = cached_library(cfg, cache, progress=False, catalog=catalog)
    lib_cpu, lib_wall = time.process_time() - c0, time.perf_counter() - w0
    pipe = build_pipeline(cfg, catalog)
    meter = StageMeter()
    stages = instrumented_stages(pipe, meter)
    video = Path(job["video"])
    fps = video_info(video).fps or 30.0
    n = int(job["n_frames"])
    c1, w1 = time.process_time(), time.perf_counter()
    k1 = children_cpu_s()
    done_at: list[float] = []  # when the tracking process finished each frame's per-frame work
    # no target rule (the paper's whole mask): the looped clip's person jumps back at every loop,
    # which the default rule counts as another person (frames invalid from the second loop on)
    # streamed: as `recogpose track` runs (its checkpoints and --jsonl stream the chain): each row
    # handed out as it is decided and dropped here, no pools kept; else offline (every pool kept
    # in the result, as the API's offline track_frames returns them)
    on_row = (lambda row: None) if job.get("streamed") else None
    res = track_frames(loop_frames(video, n), stages, lib, fps=fps, front=job.get("front", "process"),
                       retrieval=job.get("retrieval", "balance"), progress=lambda _: done_at.append(time.perf_counter()),
                       on_row=on_row)
    main_cpu, front_cpu = time.process_time() - c1, children_cpu_s() - k1
    cpu, wall = main_cpu + front_cpu, time.perf_counter() - w1
    timeline = {"stages": meter.span(w1), "frames_done": [done_at[0] - w1, done_at[-1] - w1] if done_at else None,
                "end": wall}
    ru = resource.getrusage(resource.RUSAGE_SELF)
    rc = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = {
        "front": job.get("front", "process"), "max_rss_front_mb": rc.ru_maxrss / 1024.0, "streamed": bool(job.get("streamed")),
        "n_frames": res.n_frames, "cpu_s": cpu, "wall_s": wall, "main_cpu_s": main_cpu, "front_cpu_s": front_cpu, "library_reused": reused,
        "library_open_cpu_s": lib_cpu, "library_open_wall_s": lib_wall, "n_entries": int(lib.n_entries),
        "stage_cpu_s": dict(meter.cpu), "stage_wall_s": dict(meter.wall), "pipeline_wall_s": dict(res.timings),
        "stage_cpu_front_s": dict(meter.cpu_elsewhere), "retrieval": job.get("retrieval", "balance"),
        "retrieved_front_main": list(res.retrieved),
        "max_rss_mb": ru.ru_maxrss / 1024.0, "pool_mean": float(np.mean([r.pool_size for r in res.reports])),
        "working": working_size(pipe, video), "timeline": timeline,
    }
    if job.get("track_out"):
        np.savez(job["track_out"], joints_3d=res.track.joints_3d, joints_2d=res.track.joints_2d,
                 valid=res.track.valid, raw=res.raw_track.joints_3d)
    return out


def children_cpu_s() -> float:
    """CPU seconds of this process's ended children (the front-half process of ``front="process"``)."""
    rc = resource.getrusage(resource.RUSAGE_CHILDREN)
    return rc.ru_utime + rc.ru_stime


def working_size(pipe, video: Path) -> str:
    """``WxH`` the front half works at for this video (the segmenter's ``max_pixels``)."""
    from recogpose_core.io import video_info, working_shape

    info = video_info(video)
    h, w = working_shape((info.height, info.width), getattr(pipe.segmenter.params, "max_pixels", None))
    return f"{w}x{h}"


def run_child(job: dict, *, env: dict | None = None) -> dict:
    """:func:`run_one` in a fresh interpreter, with the load average sampled every second."""
    loads: list[float] = []
    stop = threading.Event()

    def sample():
        while not stop.wait(1.0):
            loads.append(os.getloadavg()[0])

    th = threading.Thread(target=sample, daemon=True)
    load0 = os.getloadavg()[0]
    th.start()
    try:
        proc = subprocess.run([sys.executable, __file__, "--run-one", json.dumps(job)], capture_output=True, text=True,
                              env={**os.environ, **(env or {})})
    finally:
        stop.set()
        th.join()
    if proc.returncode != 0:
        raise RuntimeError(f"run {job} failed:\n{proc.stderr[-3000:]}")
    rec = json.loads(proc.stdout.strip().splitlines()[-1])
    rec["load_start"] = load0
    rec["load_mean"] = float(np.mean(loads)) if loads else os.getloadavg()[0]
    rec["load_max"] = float(np.max(loads)) if loads else rec["load_mean"]
    rec["own_cores"] = rec["cpu_s"] / max(rec["wall_s"], 1e-9)
    return rec


def is_busy(rec: dict, margin: float) -> bool:
    """The load during the run exceeded what the run explains by more than ``margin``."""
    return rec["load_mean"] > rec["own_cores"] + margin


def measure(job: dict, *, margin: float, retries: int, env: dict | None = None) -> dict:
    """Run ``job``; repeat while busy (up to ``retries`` times); keep the least loaded try."""
    tries = []
    for _ in range(retries + 1):
        rec = run_child(job, env=env)
        tries.append(rec)
        if not is_busy(rec, margin):
            break
    best = min(tries, key=lambda r: r["load_mean"] - r["own_cores"])
    best["busy"] = is_busy(best, margin)
    best["tries"] = len(tries)
    return best


def ensure_clip(case: Case, cache: Path) -> Path:
    """Render the case's clip once (cached in ``cache/bench_speed/clips/<name>``)."""
    from recogpose_core.synth import synthesize_clip
    from recogpose_registry._cmd_synth import read_motion

    out = cache / "bench_speed" / "clips" / case.name
    if not (out / "video.mp4").is_file():
        synthesize_clip(read_motion("bundled:walk_05"), out, spec=case.spec())
    return out / "video.mp4"


def per_frame_ms(rec: dict, stage: str, kind: str = "cpu") -> float:
    return 1000.0 * rec[f"stage_{kind}_s"].get(stage, 0.0) / max(rec["n_frames"], 1)


# in the front process with front="process" (track_frames runs features and retrieval there too)
FRONT_STAGES = ("segment", "flow", "features", "retrieve", "startup_fit")


def other_cpu_ms(rec: dict, side: str = "all") -> float:
    """CPU ms per frame outside the stages and the start-up fit (decoding, boundaries, glue).

    ``side``: ``"all"`` (every process), or with the front half in a process (``front=
    "process"``) ``"main"`` (the tracking process: decoding in its reader thread, the hand-offs,
    the refiner, outputs) or ``"front"`` (the front process, which also describes and
    retrieves: boundaries, target selection, its hand-offs); NaN when the run has no such split.
    """
    st = rec["stage_cpu_s"]
    if side == "all":
        return 1000.0 * (rec["cpu_s"] - sum(st.values())) / max(rec["n_frames"], 1)
    if rec.get("front") != "process" or "main_cpu_s" not in rec:
        return float("nan")
    front = side == "front"
    if "stage_cpu_front_s" in rec:  # measured per process
        there = rec["stage_cpu_front_s"]
        inside = sum(there.values()) if front else sum(v - there.get(k, 0.0) for k, v in st.items())
    else:
        inside = sum(v for k, v in st.items() if (k in FRONT_STAGES) == front)
    return 1000.0 * (rec["front_cpu_s" if front else "main_cpu_s"] - inside) / max(rec["n_frames"], 1)


def process_cpu_ms(rec: dict, side: str) -> float:
    """CPU ms per frame of one process of a front-process run, the start-up fit left out
    (``side``: ``"main"``, the tracking process, or ``"front"``)."""
    if side == "front":
        return 1000.0 * (rec["front_cpu_s"] - rec["stage_cpu_s"].get("startup_fit", 0.0)) / max(rec["n_frames"], 1)
    return 1000.0 * rec["main_cpu_s"] / max(rec["n_frames"], 1)


def process_table(rows: list[dict]) -> str:
    """Per-process CPU of the front-process runs: where retrieval ran and each half's share."""
    lines = ["| clip | preset | retrieval | frames retrieved (front / main; balance: of the front's, kept by the contention guard) | frames/s (wall) | tracking process CPU ms/frame | "
             "front process CPU ms/frame (fit excluded) | fit + refits CPU s | own cores | wall s blocked: tracking waits "
             "for the front / front waits for frames / front waits to send / front waits for a pool (retrieval=balance) | load (mean / max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("front") != "process" or "retrieved_front_main" not in r:
            continue
        f, m = r["retrieved_front_main"]
        g = r["pipeline_wall_s"].get("balance_guarded")
        lines.append(f"| {r['clip']} | {r['preset']} | {r['retrieval']} | {f} / {m}{'' if g is None else f'; {int(g)}'} | {r['n_frames'] / r['wall_s']:.1f} | "
                     f"{process_cpu_ms(r, 'main'):.1f} | {process_cpu_ms(r, 'front'):.1f} | "
                     f"{r['stage_cpu_s'].get('startup_fit', 0):.1f} | {r['own_cores']:.2f} | "
                     + " / ".join(f"{r['pipeline_wall_s'].get(k, float('nan')):.1f}"
                                  for k in ("wait_front", "front_wait_input", "front_wait_output", "front_wait_pool"))
                     + f" | {r['load_mean']:.1f} / {r['load_max']:.1f} |")
    return "\n".join(lines)


def timeline_table(rows: list[dict]) -> str:
    """When each part of a run happened: seconds after ``track_frames`` was called (markdown table).

    *front busy*: the front half's CPU (its process, fit excluded) over the wall time from its
    first mask to its last retrieval; *tail*: from the front's last item to the end of the run
    (the chain's, the refiner's and the smoother's work that waited for the last frame).
    """
    lines = ["| clip | preset | retrieval | fit | masks (first - last) | last retrieval | tracking process: frames done "
             "(first - last) | chain's last call ends | end | tail after the front | front busy | load (mean / max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tl = r.get("timeline")
        if not tl:
            continue
        st = tl["stages"]
        span = lambda k: f"{st[k][0]:.1f} - {st[k][1]:.1f}" if k in st else "-"  # noqa: E731
        front_end = max((st[k][1] for k in ("segment", "flow", "features", "retrieve") if k in st), default=float("nan"))
        last = lambda k: f"{st[k][1]:.1f}" if k in st else "-"  # noqa: E731
        fr = tl["frames_done"]
        busy = ""
        if r.get("front") == "process" and "segment" in st:
            busy = f"{process_cpu_ms(r, 'front') * r['n_frames'] / 1000 / max(front_end - st['segment'][0], 1e-9):.2f}"
        lines.append(f"| {r['clip']} | {r['preset']} | {r.get('retrieval', '-')} | {span('startup_fit')} | {span('segment')} | "
                     f"{last('retrieve')} | " + (f"{fr[0]:.1f} - {fr[1]:.1f}" if fr else "-")
                     + f" | {last('chain')} | {tl['end']:.1f} | {tl['end'] - front_end:.1f} | {busy} | "
                     f"{r['load_mean']:.1f} / {r['load_max']:.1f} |")
    return "\n".join(lines)


def measured_height(video: Path) -> float:
    """Median height (px) of the ground-truth mask of the clip next to ``video``."""
    from recogpose_core.synth import load_ground_truth

    rows = load_ground_truth(video.parent).masks().any(axis=2)  # (F, H)
    hs = [np.flatnonzero(r)[-1] - np.flatnonzero(r)[0] + 1 for r in rows if r.any()]
    return float(np.median(hs)) if hs else float("nan")


def fmt_len(seconds: float) -> str:
    return f"{seconds / 60:g} min" if seconds >= 60 else f"{seconds:g} s"


def table(rows: list[dict]) -> str:
    head = ["clip", "working size", "person px", "preset", "front", "video", "frames", "frames/s (wall)", "CPU ms/frame (start-up included)",
            *STAGES, "other (main + front)",
            "start-up: library open", "start-up: fit + refits", "peak RSS MB", "load (mean / max)", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["clip"], r.get("working", r["clip"]), f"{r['person_measured']:.0f}", r["preset"], r.get("front", "thread"),
                 fmt_len(r["length_s"]), str(r["n_frames"]),
                 f"{r['n_frames'] / r['wall_s']:.1f}", f"{1000 * r['cpu_s'] / r['n_frames']:.1f}"]
        cells += [f"{per_frame_ms(r, s):.1f} ({per_frame_ms(r, s, 'wall'):.1f})" for s in STAGES]
        split = other_cpu_ms(r, "main")
        cells += [f"{other_cpu_ms(r):.1f}" + ("" if split != split else f" ({split:.1f} + {other_cpu_ms(r, 'front'):.1f})"),
                  f"{r['library_open_cpu_s']:.2f} s ({r['library_open_wall_s']:.2f} s)",
                  f"{r['stage_cpu_s'].get('startup_fit', 0):.1f} s ({r['stage_wall_s'].get('startup_fit', 0):.1f} s)",
                  f"{r['max_rss_mb']:.0f}" + (f" + {r['max_rss_front_mb']:.0f}" if r.get("front") == "process" else ""),
                  f"{r['load_mean']:.1f} / {r['load_max']:.1f}",
                  ", ".join(x for x in ("streamed" if r.get("streamed") else "", "busy" if r["busy"] else "",
                                        f"{r['tries']} tries" if r["tries"] > 1 else "") if x)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def spread_table(reps: dict[str, list[dict]]) -> str:
    lines = ["| setting | runs | chain CPU ms/frame (min - max, spread) | chain wall ms/frame (min - max, spread) | "
             "CPU/wall of the chain | loads (mean) |", "|---|---|---|---|---|---|"]
    for label, rs in reps.items():
        cpu = np.array([per_frame_ms(r, "chain") for r in rs])
        wall = np.array([per_frame_ms(r, "chain", "wall") for r in rs])
        loads = ", ".join(f"{r['load_mean']:.1f}" for r in rs)
        lines.append(f"| {label} | {len(rs)} | {cpu.min():.1f} - {cpu.max():.1f} ({cpu.max() / cpu.min():.2f}x) | "
                     f"{wall.min():.1f} - {wall.max():.1f} ({wall.max() / wall.min():.2f}x) | "
                     f"{cpu.sum() / wall.sum():.2f} | {loads} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4.5))
    labels = [f"{r['clip']}\n{r['preset']}, {fmt_len(r['length_s'])}" for r in rows]
    bottom = np.zeros(len(rows))
    for s in (*STAGES, "other"):
        v = np.array([other_cpu_ms(r) if s == "other" else per_frame_ms(r, s) for r in rows])
        ax.bar(range(len(rows)), v, bottom=bottom, label=s)
        bottom += v
    ax.axhline(1000 / 30, color="k", ls="--", lw=1, label="30 frames/s (33 ms)")
    ax.set_xticks(range(len(rows)), labels, fontsize=7, rotation=30, ha="right")
    ax.set_ylabel("CPU ms per frame")
    ax.set_title("Tracking CPU per frame by stage (start-up excluded)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


STREAM_LAGS = (0.1, 0.25, 0.5, 1.0, 2.0)


def stream_table(clip: Path, preset: str, cache: Path, lags=STREAM_LAGS) -> str:
    """Streamed against offline on one clip (with its background video): per lag, frames
    identical to offline, cm difference and read-to-line latency (markdown table)."""
    from recogpose_core.pipeline import track_frames
    from recogpose_core.io import read_video, video_info
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._library_cache import cached_library

    cfg, catalog = library_config(preset, cache)
    lib, _ = cached_library(cfg, cache, progress=False, catalog=catalog)
    fps = video_info(clip).fps or 30.0
    bg = clip.parent / "background.mp4"

    def run(**kw):
        c0, t0 = time.process_time(), time.perf_counter()
        res = track_frames(read_video(clip), build_pipeline(cfg, catalog), lib, fps=fps,
                           background=read_video(bg) if bg.exists() else None, **kw)
        return res, time.perf_counter() - t0, time.process_time() - c0

    loads = [os.getloadavg()[0]]
    ref, w_ref, c_ref = run()
    loads.append(os.getloadavg()[0])
    raw = ref.raw_track
    rows = [f"Clip `{clip.parent.name}` ({raw.frame_index.shape[0]} frames at {fps:g} frames/s, its background "
            f"video), preset `{preset}`, the benchmark library. Offline run: {w_ref:.1f} s wall, {c_ref:.1f} s CPU. "
            "*identical*: frames whose streamed row is the offline row (same candidate); *cm*: mean over "
            "valid frames of the mean joint distance (3D, pelvis-relative) to the offline raw track; latency: "
            "frame read to row handed out (an unpaced file, so it includes the processing of the frames waited for).",
            "", "| lag | lag frames | identical | cm (mean / max) | decided exactly | by the lag | horizon (frames) | "
            "latency p50 / p95 s | wall s | CPU s | load |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for lag in [None, *lags]:
        lf = None if lag is None else int(round(lag * fps))
        res, w, c = run(on_row=lambda r: None, lag_frames=lf)
        loads.append(os.getloadavg()[0])
        st, tr = res.stream, res.raw_track
        same = (tr.diagnostics["entry"] == raw.diagnostics["entry"]) & (
            (tr.diagnostics["mirrored"] == raw.diagnostics["mirrored"]) | ~raw.valid)
        ok = tr.valid & raw.valid
        d = np.linalg.norm(tr.joints_3d[ok] - raw.joints_3d[ok], axis=-1).mean(axis=-1) if ok.any() else np.zeros(1)
        rows.append(f"| {'exact (no --lag)' if lag is None else f'{lag:g} s'} | {'-' if lf is None else lf} | "
                    f"{100 * same.mean():.1f} % | {d.mean():.2f} / {d.max():.2f} | {st.n_exact} | {st.n_lagged} | "
                    f"{st.horizon} | {np.percentile(st.latency_s, 50):.2f} / {np.percentile(st.latency_s, 95):.2f} | "
                    f"{w:.1f} | {c:.1f} | {loads[-1]:.1f} |")
    rows.append("")
    rows.append(f"Peak RSS of the whole benchmark process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; "
                f"1-min load average {min(loads):.1f} - {max(loads):.1f} during it (2 cores).")
    return "\n".join(rows)


def stream_memory_table(cache: Path, *, preset: str = "recogpose", fps: float = 30.0, k: int = 12,
                        lengths_s=(10.0, 120.0, 1200.0), lag_s: float = 0.5) -> str:
    """The streamed chain's memory and CPU per frame against video length (markdown table).

    Pools of ``k`` random candidates of the benchmark library and the flow samples of a
    person crossing the image, pushed through :class:`ChainStream` (the part of the pipeline
    that kept every frame; the front half keeps only the previous frame). The rows are handed
    out and dropped, as a ``--jsonl`` consumer does; the process's resident memory is read
    before and after each length.
    """
    from recogpose_core import CandidatePool
    from recogpose_plugins.chaining import FlowSamples
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._library_cache import cached_library

    cfg, catalog = library_config(preset, cache)
    lib, _ = cached_library(cfg, cache, progress=False, catalog=catalog)
    chainer = build_pipeline(cfg, catalog).chainer
    rng = np.random.default_rng(0)
    pts = np.stack(np.meshgrid(np.arange(300, 340, 4.0), np.arange(150, 350, 10.0)), -1).reshape(-1, 2)
    def rss_mb() -> float:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    out = ["| video length | frames | CPU ms/frame (chain) | wall ms/frame | RSS before / after (MB) | "
           "growth per 1000 frames (kB) | load |", "|---|---|---|---|---|---|---|"]
    for length in lengths_s:
        n = int(round(length * fps))
        st = chainer.stream(lib, fps=fps, lag_frames=int(round(lag_s * fps)))
        r0, c0, w0 = rss_mb(), time.process_time(), time.perf_counter()
        for i in range(n):
            entries = rng.choice(lib.n_entries, size=k, replace=False).astype(np.int64)
            pool = CandidatePool(index=i, entries=entries, mirrored=rng.random(k) < 0.5,
                                 registration=np.tile((1.5, 320.0 + 0.5 * (i % 400), 250.0), (k, 1)),
                                 q_frame=rng.random(k) * 5, n_scored=lib.n_entries)
            flow = rng.normal(0, 1, size=pts.shape)
            st.push(pool, FlowSamples(i, pts, flow, 190.0, 320.0 + 0.5 * (i % 400)), index=i)
        cpu, wall, r1 = time.process_time() - c0, time.perf_counter() - w0, rss_mb()
        st.close()
        out.append(f"| {fmt_len(length)} | {n} | {1000 * cpu / n:.2f} | {1000 * wall / n:.2f} | {r0:.0f} / {r1:.0f} | "
                   f"{1024 * (r1 - r0) / n * 1000:.0f} | {os.getloadavg()[0]:.1f} |")
    return (f"The streamed chain (`{preset}`, lag {lag_s:g} s, {k} candidates per frame, {fps:g} frames/s), "
            "synthetic pools from the benchmark library; rows dropped as a `--jsonl` consumer would:\n\n"
            + "\n".join(out))


def refine_stride_table(suite: Path, clips, strides) -> str:
    """Accuracy and cost of the segmenter's ``refine_stride`` on suite clips without their
    background video: the ``recogpose`` segmenter's masks of every frame against the true
    masks, and the CPU of the fit with its refits (markdown table)."""
    from bench_segmentation import fit_variant

    from recogpose_core.io import read_video
    from recogpose_core.synth import load_ground_truth
    from recogpose_registry._catalog import load_catalog

    catalog = load_catalog()
    out = ["| clip | refine_stride | fit + refits, CPU ms per model frame | mislabelled % | boundary distance px | "
           "pixels differing from the first stride | load |", "|---|---|---|---|---|---|---|"]
    for clip in clips:
        d = suite / clip
        imgs = [f.image for f in read_video(d / "video.mp4")]
        gt = load_ground_truth(d).masks()
        ref = None
        for k in strides:
            r = fit_variant({"refine_stride": k}, imgs, gt, catalog, ref=ref, cap_model_frames=False)
            ref = r.masks if ref is None else ref
            out.append(f"| {clip} | {k} | {r.fit_ms:.0f} | {r.mislabelled_pct:.3f} | "
                       f"{r.boundary_px:.3f} | {r.differing_pct:.3f} % | {os.getloadavg()[0]:.1f} |")
            print(out[-1], flush=True)
    return "\n".join(out)


def front_profile(video: Path, n_frames: int, preset: str = "recogpose") -> str:
    """CPU per frame of the front half's parts on one clip (one line of text).

    Reads ``n_frames`` frames, resizes them to the working size (the segmenter's
    ``max_pixels``), fits the model on them (``fit_video``: the fit and its refits) and times
    (``process_time``) per frame: decoding, resizing, HSV codes, eq 1-5, the shadow test and
    its full-frame reference, the graph cut, the whole mask, and the flow.
    """
    from recogpose_core import Mask
    from recogpose_core.io import WorkingScale, read_video, working_shape
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    catalog = load_catalog()
    pipe = build_pipeline(resolve_config(load_preset(preset), catalog), catalog)
    seg = pipe.segmenter

    def per_frame(fn, items) -> float:
        c0 = time.process_time()
        out = [fn(x) for x in items]
        per_frame.out = out
        return 1000 * (time.process_time() - c0) / max(len(items), 1)

    ms = {}
    c0 = time.process_time()
    frames = list(read_video(video, max_frames=n_frames))
    ms["decode"] = 1000 * (time.process_time() - c0) / len(frames)
    ws = WorkingScale(frames[0].shape, working_shape(frames[0].shape, getattr(seg.params, "max_pixels", None)))
    ms["resize"] = per_frame(ws.frame, frames)
    small = per_frame.out
    imgs = [f.image for f in small]
    c0 = time.process_time()
    fitted = seg.fit_video(imgs)
    fit_ms = 1000 * (time.process_time() - c0) / len(imgs)
    ms["hsv"] = per_frame(lambda im: seg.codes(im, grey=fitted.grey), imgs)
    codes = per_frame.out
    ms["eq 1-5"] = per_frame(fitted.terms.apply, codes)
    if fitted.shadow is not None:
        ms["shadow"] = per_frame(fitted.shadow.apply, codes)
        ms["shadow (full-frame reference)"] = per_frame(fitted.shadow.apply_reference, codes)
    if hasattr(seg, "cut"):
        deltas = [seg._deviation_codes(fitted, c) for c in codes]
        ms["graph cut"] = per_frame(lambda i: seg.cut(fitted, deltas[i], codes[i]), range(len(codes)))
    ms["mask"] = per_frame(lambda im: seg.mask_image(fitted, im), imgs)
    masks = per_frame.out
    ms["flow"] = per_frame(lambda i: pipe.flow.estimate(small[i - 1], small[i], roi=Mask(index=i, mask=masks[i])),
                           range(1, len(small)))
    h0, w0 = frames[0].shape
    return (f"{video.parent.name} {w0}x{h0} -> {ws.working[1]}x{ws.working[0]}, `{preset}`, {len(frames)} frames: "
            + ", ".join(f"{k} {v:.1f}" for k, v in ms.items())
            + f" ms CPU per frame; fit + refits {fit_ms:.0f} ms per model frame; load {os.getloadavg()[0]:.1f}")


def write_section(doc: Path, name: str, title: str, command: str, body: str) -> None:
    """Put a section into ``doc`` between its ``<!-- name: begin/end -->`` markers (appended when missing)."""
    text = doc.read_text() if doc.exists() else "# Speed\n"
    b0, b1 = f"<!-- {name}: begin -->", f"<!-- {name}: end -->"
    section = f"{b0}\n## {title}\n\nCommand: `{command}`\n\n{body}\n{b1}"
    if b0 in text and b1 in text:
        text = text[:text.index(b0)] + section + text[text.index(b1) + len(b1):]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    doc.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run-one", help=argparse.SUPPRESS)
    ap.add_argument("--cache", default="/work/cache", help="library, clips (default /work/cache)")
    ap.add_argument("--cases", nargs="*", default=["656x490@100", "656x490@200", "656x490@300", "1280x720@200",
                                                   "1920x1080@200"],
                    help="WxH@P: image size and the person's height in px at 656 px width (scaled with the width)")
    ap.add_argument("--lengths", nargs="*", default=["10s", "2min", "20min"], help="video lengths (looped clip)")
    ap.add_argument("--long-cases", nargs="*", default=["656x490@200"],
                    help="cases also run at the lengths beyond the first (the others only at the first)")
    ap.add_argument("--presets", nargs="*", default=["recogpose", "howe2008"])
    ap.add_argument("--long-presets", nargs="*", default=["recogpose"],
                    help="presets also run at the lengths beyond the first (a 20 min video is 72,000 frames)")
    ap.add_argument("--fronts", nargs="*", default=["process"], choices=["process", "thread", "off"],
                    help="where the front half runs (track_frames front=): every case is run with each")
    ap.add_argument("--retrieval", nargs="*", default=["balance"], choices=["balance", "front", "main"],
                    help="with --fronts process: where features and retrieval run (track_frames(retrieval=...))")
    ap.add_argument("--streamed", action="store_true",
                    help="track as `recogpose track` does: rows handed out as the chain decides them, no pools kept "
                         "(the path whose memory must stay flat in the video's length); default: offline, every pool kept")
    ap.add_argument("--chain-repeats", type=int, default=5, help="repeated runs of one clip for the chain's spread")
    ap.add_argument("--chain-case", default="656x490@200")
    ap.add_argument("--chain-length", default="10s")
    ap.add_argument("--load-margin", type=float, default=1.5)
    ap.add_argument("--retries", type=int, default=2, help="reruns of a figure measured on a busy machine")
    ap.add_argument("--quick", action="store_true",
                    help="2 s videos (the clip once), 656x490@200 and 1920x1080@200, 3 chain repeats of 1 s, no retries")
    ap.add_argument("--doc", default=str(REPO / "docs" / "bench" / "speed.md"))
    ap.add_argument("--notes", default=str(REPO / "benchmarks" / "speed_notes.md"),
                    help="hand-written findings (profile, chain variation, speed-ups) appended to the doc")
    ap.add_argument("--stream-only", metavar="CLIP", default=None,
                    help="only the streaming table (lags %s s) on this suite clip's video.mp4; written into --doc"
                    % ", ".join(f"{x:g}" for x in STREAM_LAGS))
    ap.add_argument("--stream-preset", default="recogpose")
    ap.add_argument("--stream-memory", action="store_true",
                    help="only the streamed chain's memory and CPU against video length (10 s, 2 min, 20 min)")
    ap.add_argument("--stream-lengths", nargs="*", default=["10s", "2min", "20min"],
                    help="video lengths of --stream-memory")
    ap.add_argument("--refine-strides", nargs="*", type=int, default=None,
                    help="only the table of the segmenter's refine_stride (these strides) on --suite clips")
    ap.add_argument("--suite", default="/work/cache/suite", help="suite folder of --refine-strides")
    ap.add_argument("--suite-clips", nargs="*", default=["walk_05_h045", "walk_01_h000", "run_01_h150"])
    ap.add_argument("--front", metavar="VIDEO", default=None,
                    help="only the front half's CPU per frame by part on this video (--front-frames frames), printed")
    ap.add_argument("--front-frames", type=int, default=120)
    args = ap.parse_args(argv)
    cmd = "python benchmarks/bench_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.front:
        print(front_profile(Path(args.front), args.front_frames, args.stream_preset))
        return 0
    if args.refine_strides:
        text = refine_stride_table(Path(args.suite), args.suite_clips, args.refine_strides)
        write_section(Path(args.doc), "refine stride", "Segmenter: refine_stride (refits on every k-th model frame)",
                      cmd, text)
        return 0
    if args.stream_memory:
        text = stream_memory_table(Path(args.cache), lengths_s=[parse_length(x) for x in args.stream_lengths])
        write_section(Path(args.doc), "stream memory", "Streaming: memory and cost against video length", cmd, text)
        print(text)
        return 0
    if args.stream_only:
        text = stream_table(Path(args.stream_only) / "video.mp4", args.stream_preset, Path(args.cache))
        write_section(Path(args.doc), "streaming table", "Streaming: fixed lag against offline", cmd, text)
        print(text)
        return 0
    if args.run_one:
        print(json.dumps(run_one(json.loads(args.run_one))))
        return 0
    if args.quick:
        args.cases, args.lengths, args.long_cases = ["656x490@200", "1920x1080@200"], ["2s"], []
        args.chain_repeats, args.chain_length, args.retries = 3, "1s", 0
    cache = Path(args.cache)
    t_start = time.perf_counter()
    from recogpose_registry._library_cache import cached_library

    for preset in args.presets:  # build the library once, outside any timed run
        cfg, catalog = library_config(preset, cache)
        cached_library(cfg, cache, progress=False, catalog=catalog)
    cases = [parse_case(c) for c in args.cases]
    lengths = [parse_length(x) for x in args.lengths]
    rows = []
    for case in cases:
        video = ensure_clip(case, cache)
        height = measured_height(video)
        fps = 60.0
        for li, length in enumerate(lengths):
            if li > 0 and f"{case.width}x{case.height}@{case.person_px}" not in args.long_cases:
                continue
            for preset, front, where in ((p, f, w) for p in args.presets for f in args.fronts for w in args.retrieval):
                if li > 0 and (preset not in args.long_presets or front != args.fronts[0] or where != args.retrieval[0]):
                    continue
                job = {"cache": str(cache), "preset": preset, "video": str(video), "n_frames": int(round(length * fps)),
                       "front": front, "retrieval": where, "streamed": args.streamed}
                rec = measure(job, margin=args.load_margin, retries=args.retries)
                rec.update(clip=f"{case.width}x{case.height}", person_measured=height, preset=preset, length_s=length)
                rows.append(rec)
                split = ""
                if front == "process":
                    g = rec["pipeline_wall_s"].get("balance_guarded")
                    split = (f", retrieval={where} (front / main frames {rec['retrieved_front_main'][0]} / "
                             f"{rec['retrieved_front_main'][1]}{'' if g is None else f', the guard kept {int(g)}'}), process CPU ms/frame: tracking {process_cpu_ms(rec, 'main'):.1f}, "
                             f"front {process_cpu_ms(rec, 'front'):.1f} (+ fit {rec['stage_cpu_s'].get('startup_fit', 0):.1f} s); "
                             "blocked s: tracking waits for the front " + " / ".join(
                                 f"{rec['pipeline_wall_s'].get(k, float('nan')):.1f}"
                                 for k in ("wait_front", "front_wait_input", "front_wait_output", "front_wait_pool"))
                             + " front waits for frames / to send / for a pool")
                print(f"{case.name} {preset} {fmt_len(length)} front={front}: {rec['n_frames'] / rec['wall_s']:.1f} frames/s, "
                      f"{1000 * rec['cpu_s'] / rec['n_frames']:.1f} CPU ms/frame, load {rec['load_mean']:.1f}"
                      + (" (busy)" if rec["busy"] else "") + split, flush=True)
                print("record " + json.dumps(rec, default=float), flush=True)  # every measurement, for other tables
    reps: dict[str, list[dict]] = {}
    if args.chain_repeats > 0:
        case = parse_case(args.chain_case)
        video = ensure_clip(case, cache)
        job = {"cache": str(cache), "preset": "recogpose", "video": str(video),
               "n_frames": int(round(parse_length(args.chain_length) * 60.0))}
        reps["one BLAS thread in the chain (shipped)"] = [run_child(job) for _ in range(args.chain_repeats)]
        reps["BLAS default threads (before)"] = [run_child({**job, "chain_blas_threads": None})
                                                 for _ in range(args.chain_repeats)]
    doc = Path(args.doc)
    doc.parent.mkdir(parents=True, exist_ok=True)
    png = doc.with_suffix(".png")
    if rows:
        plot(rows, png)
    notes = Path(args.notes)
    cmd = "python benchmarks/bench_speed.py" + ("" if argv is None and len(sys.argv) <= 1 else " " + " ".join(
        argv if argv is not None else sys.argv[1:]))
    busy = [r for r in rows if r["busy"]]
    parts = [
        "# Speed\n",
        f"Command: `{cmd}` ({(time.perf_counter() - t_start) / 60:.0f} min). Machine: {os.cpu_count()} cores, shared; "
        f"frames/s and the CPU ms per frame of the whole run include the start-up (with a 2 s clip every frame is "
        f"a model frame of the background fit); the stage cells do not. Stage cells: CPU ms (wall ms) per frame, CPU = the thread time of "
        f"the stage's calls (the front half runs in the *front* column's worker: a forked process, a second thread, or in line). *peak RSS*: the tracking process (+ the front-half process, a fork sharing the library's pages). *other* = CPU outside the stages (video decoding, boundary extraction, glue), with the front process: (tracking process + front process). The *fit + refits* cell is the CPU of the front half's whole process and its helpers during the fit (its statistics threads and the refit helper included). Library: the demo "
        f"preset's (eight bundled ASF/AMC trials without subject 07, d_L = 6, 24 views, raster), opened memory-mapped. Clips: `walk_05` synthesized "
        f"at each size (2 s, looped for longer videos); *person px* is the median height of the true mask.\n",
        table(rows) if rows else "(no runs)",
        "",
        (f"{len(busy)} of {len(rows)} figures were taken on a busy machine (load above the run's own CPU use + "
         f"{args.load_margin} even after {args.retries} reruns): " + ", ".join(
             f"{r['clip']} p{r['person_measured']:.0f} {r['preset']} {fmt_len(r['length_s'])}" for r in busy) + ".")
        if busy else "No figure was taken on a busy machine.",
        "",
        f"![CPU per frame by stage]({png.name})\n" if rows else "",
    ]
    procs = process_table(rows)
    if procs.count("\n") > 1:
        parts += ["Per process (front-process runs): CPU ms per frame of each half, the start-up fit left out of the "
                  "front's (its own column); *retrieval*: `track_frames(retrieval=...)`, and how many person frames "
                  "each process described and retrieved.\n", procs, ""]
    timeline = timeline_table(rows)
    if timeline.count("\n") > 1:
        parts += ["Timeline (seconds after `track_frames` was called; wall clock, so inflated by the load): "
                  "*tail* is what ran after the front half's last item, *front busy* the front process's CPU "
                  "over its wall time from its first mask to its last retrieval.\n", timeline, ""]
    if reps:
        parts += ["## Chain: run-to-run spread\n",
                  f"The same clip ({args.chain_case}, {args.chain_length}, `recogpose`) tracked "
                  f"{args.chain_repeats} times, each in a fresh process:\n", spread_table(reps), ""]
    if notes.is_file():
        parts.append(notes.read_text().rstrip() + "\n")
    old = doc.read_text() if doc.exists() else ""
    for name in ("streaming table", "stream memory", "refine stride"):  # sections of --stream-only / --stream-memory runs stay
        b0, b1 = f"<!-- {name}: begin -->", f"<!-- {name}: end -->"
        if b0 in old and b1 in old:
            parts.append(old[old.index(b0):old.index(b1) + len(b1)] + "\n")
    doc.write_text("\n".join(parts))
    print(f"wrote {doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
