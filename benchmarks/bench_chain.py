"""The chain and the refiner replayed on saved candidate pools: CPU ms per frame, a cProfile,
and digests of the results (bit for bit, else the largest difference and the chosen paths).

``--record`` tracks clips once (``track_frames`` with the preset and the benchmark library of
``bench_speed.library_config``) and pickles what the offline chainer and refiner were given
(every frame's pool, the chainer's and the refiner's kept samples, the fps) into ``--work``.
A replay then runs only ``chainer.chain`` and ``refiner.refine`` on them, so a change to the
chain or the refiner is timed and checked in seconds:

    python benchmarks/bench_chain.py --cache /work/cache --work /tmp/bc --preset recogpose \\
        --clip speed=/work/cache/bench_speed/clips/656x490_p200/video.mp4 --record
    python benchmarks/bench_chain.py --cache /work/cache --work /tmp/bc --preset recogpose --save before.npz
    python benchmarks/bench_chain.py ... --compare before.npz [--repeat 3] [--profile 25] [--stream]

Times are CPU (``time.process_time``) of this process. ``--repeat N`` replays each clip N
times and keeps each part's least CPU time (contention on a shared machine only adds time).
``--stream`` also replays the streamed chain (``ChainStream``, no lag: the offline track); with
``--interleave`` its rows are refined as they are decided, as the tracking process does (``refine_stream``).
``--param KEY=VALUE`` sets a chainer param over the preset's (an approximation's A/B on the same pools);
``--gt NAME=CLIP_DIR`` prints the 3D error of the clip's refined and smoothed track against its ground truth.
The load average (1 min) is printed before and after the replays.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pickle
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_speed import library_config  # noqa: E402


def _setup(preset: str, cache: Path):
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._library_cache import cached_library

    cfg, catalog = library_config(preset, cache)
    lib, _ = cached_library(cfg, cache, progress=False, catalog=catalog)
    return build_pipeline(cfg, catalog), lib


def record(video: Path, preset: str, cache: Path, out: Path) -> int:
    """Track ``video`` once (offline) and pickle the chainer's and refiner's inputs; the frame count."""
    from recogpose_core.io import read_video, video_info
    from recogpose_core.pipeline import track_frames

    pipe, lib = _setup(preset, cache)
    got: dict = {}
    chain, refine = pipe.chainer.chain, pipe.refiner.refine

    def keep_chain(pools, kept, library, *, fps):
        got["pools"], got["kept"], got["fps"] = list(pools), list(kept), fps
        return chain(pools, kept, library, fps=fps)

    def keep_refine(raw, kept, library, *, fps):
        got["refine_kept"] = list(kept)
        return refine(raw, kept, library, fps=fps)

    pipe.chainer.chain, pipe.refiner.refine = keep_chain, keep_refine
    pipe.chainer.stream = lambda *a, **k: None  # the offline pipeline then hands the chainer every pool at once
    track_frames(read_video(video), pipe, lib, fps=video_info(video).fps or 30.0)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as fh:
        pickle.dump(got, fh, protocol=pickle.HIGHEST_PROTOCOL)
    return len(got["pools"])


def replay(rec: dict, pipe, lib, *, stream: bool, refine: bool = True, profile: cProfile.Profile | None = None,
           interleave: bool = False):
    """The offline chain and the refiner (and the streamed chain) on the recorded inputs;
    ``(raw track, refined track (the raw one without ``refine``), streamed track or None, CPU s by part)``.
    With ``interleave`` (keyword-only) the streamed chain's rows are refined as they are decided, in the
    tracking process's order (``track_frames``), and the two are timed apart (``chain_stream``, ``refine_stream``)."""
    fps, cpu = rec["fps"], {}
    if profile is not None:
        profile.enable()
    c = time.process_time()
    raw = pipe.chainer.chain(rec["pools"], rec["kept"], lib, fps=fps)
    cpu["chain"] = time.process_time() - c
    refined = raw
    if refine:
        c = time.process_time()
        refined = pipe.refiner.refine(raw, rec["refine_kept"], lib, fps=fps)
        cpu["refine"] = time.process_time() - c
    streamed = None
    if stream:
        c = time.process_time()
        st = pipe.chainer.stream(lib, fps=fps)
        rows = []
        if not interleave:
            for i, (pool, smp) in enumerate(zip(rec["pools"], rec["kept"])):
                rows += st.push(pool, smp, index=i if pool is None else pool.index)
            rows += st.close()
        else:  # each decided row refined at once, as track_frames does between the chain's pushes
            rs, waiting, spent = pipe.refiner.start(lib, fps=fps), {}, [0.0]

            def refine_rows(new):
                r = time.process_time()
                for row in new:
                    rs.push(row, waiting.pop(int(row.frame_index[0]), None))
                spent[0] += time.process_time() - r
                rows.extend(new)  # the chain's rows (the digest's)

            for i, (pool, smp, rsmp) in enumerate(zip(rec["pools"], rec["kept"], rec["refine_kept"])):
                index = i if pool is None else pool.index
                waiting[index] = rsmp
                refine_rows(st.push(pool, smp, index=index))
            refine_rows(st.close())
            cpu["refine_stream"] = spent[0]
        streamed = _Rows(np.concatenate([r.joints_3d for r in rows]),
                         {k: np.concatenate([np.asarray(r.diagnostics[k]) for r in rows]) for k in rows[0].diagnostics})
        cpu["chain_stream"] = time.process_time() - c - cpu.get("refine_stream", 0.0)
    if profile is not None:
        profile.disable()
    return raw, refined, streamed, cpu


class _Rows:
    """The streamed rows' joints and diagnostics, frame after frame (what :func:`digest` compares)."""

    def __init__(self, joints_3d, diagnostics):
        self.joints_3d, self.diagnostics = joints_3d, diagnostics


def digest(raw, refined, streamed) -> dict[str, np.ndarray]:
    """The arrays compared: raw and refined joints, every chain diagnostic (the chosen entries among them)."""
    def diag(track):
        return np.stack([np.nan_to_num(np.asarray(track.diagnostics[k], np.float64), nan=-1e9)
                         for k in sorted(track.diagnostics)])

    out = {"raw_3d": np.nan_to_num(raw.joints_3d, nan=-1e9), "raw_2d": np.nan_to_num(raw.joints_2d, nan=-1e9),
           "diagnostics": diag(raw),
           "path": np.stack([np.asarray(raw.diagnostics["entry"]), np.asarray(raw.diagnostics["mirrored"])]),
           "refined_3d": np.nan_to_num(refined.joints_3d, nan=-1e9),
           "refined_2d": np.nan_to_num(refined.joints_2d, nan=-1e9)}
    if streamed is not None:
        out["stream_3d"] = np.nan_to_num(streamed.joints_3d, nan=-1e9)
        out["stream_diagnostics"] = diag(streamed)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", default="/work/cache", type=Path)
    ap.add_argument("--work", required=True, type=Path, help="folder of the recorded inputs")
    ap.add_argument("--preset", default="recogpose")
    ap.add_argument("--clip", action="append", default=[],
                    help="NAME=VIDEO to record (repeatable); replays use every NAME recorded for the preset")
    ap.add_argument("--clips", nargs="*", default=None, help="replay only these names")
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--stream", action="store_true", help="also replay the streamed chain")
    ap.add_argument("--interleave", action="store_true",
                    help="with --stream: refine each streamed row as it is decided (the tracking process's order), "
                         "timed apart as refine_stream")
    ap.add_argument("--frames", type=int, default=None,
                    help="replay only the first N frames of each clip (e.g. under valgrind --tool=callgrind)")
    ap.add_argument("--no-refine", action="store_true", help="replay the chain alone (no refiner)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", type=int, default=0, help="print the top N functions (tottime, CPU)")
    ap.add_argument("--sort", default="tottime", help="profile order (tottime, cumulative, ...)")
    ap.add_argument("--save")
    ap.add_argument("--compare")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="a chainer param over the preset's (repeatable; VALUE read as JSON)")
    ap.add_argument("--gt", action="append", default=[], metavar="NAME=CLIP_DIR",
                    help="a recorded clip's ground truth: its refined and smoothed track's 3D error is printed")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if args.record:
        for spec in args.clip:
            name, _, video = spec.partition("=")
            n = record(Path(video), args.preset, args.cache, args.work / f"{args.preset}__{name}.pkl")
            print(f"recorded {args.preset} {name}: {n} frames")
        return 0
    names = args.clips or sorted(p.name.split("__", 1)[1][:-4] for p in args.work.glob(f"{args.preset}__*.pkl"))
    if not names:
        ap.error(f"nothing recorded for {args.preset} in {args.work}")
    pipe, lib = _setup(args.preset, args.cache)
    if args.param:
        over = {k: json.loads(v) for k, _, v in (p.partition("=") for p in args.param)}
        pipe.chainer.params = pipe.chainer.params.model_copy(update=dict(pipe.chainer.Params(**{
            **pipe.chainer.params.model_dump(), **over})))
        print(f"chainer params over the preset's: {over}")
    gts = dict(g.split("=", 1) for g in args.gt)
    errors: list[np.ndarray] = []
    ref = dict(np.load(args.compare)) if args.compare else None
    prof = cProfile.Profile(time.process_time) if args.profile else None
    out, differ, total, frames = {}, False, {}, 0
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for name in names:
        with open(args.work / f"{args.preset}__{name}.pkl", "rb") as fh:
            rec = pickle.load(fh)
        if args.frames is not None:
            rec = {**rec, **{k: rec[k][:args.frames] for k in ("pools", "kept", "refine_kept")}}
        raw, refined, streamed, cpu = replay(rec, pipe, lib, stream=args.stream, refine=not args.no_refine, profile=prof,
                                             interleave=args.interleave)
        for _ in range(args.repeat - 1):
            again = replay(rec, pipe, lib, stream=args.stream, refine=not args.no_refine, profile=prof,
                           interleave=args.interleave)[3]
            cpu = {k: min(v, again[k]) for k, v in cpu.items()}
        n = len(rec["pools"])
        frames += n
        for k, v in cpu.items():
            total[k] = total.get(k, 0.0) + v
        sizes = [len(p) for p in rec["pools"] if p is not None]
        line = [f"{args.preset} {name} ({n} frames, pool {np.mean(sizes):.1f}): CPU ms/frame"]
        line += [f"{k} {1000 * v / n:.2f}" for k, v in cpu.items()]
        if name in gts:
            from recogpose_core.evaluation import evaluate
            from recogpose_core.synth import load_ground_truth

            e3 = evaluate(pipe.smoother.smooth(refined), load_ground_truth(Path(gts[name]))).error_3d_cm
            errors.append(e3[np.isfinite(e3)])
            line.append(f"3D error (smoothed) {errors[-1].mean():.3f} cm")
        for k, a in digest(raw, refined, streamed).items():
            out[f"{name}/{k}"] = a
            if ref is None:
                continue
            b = ref.get(f"{name}/{k}")
            if b is None or a.shape != b.shape:
                differ = True
                line.append(f"{k} DIFFERS (shape)")
            elif np.array_equal(a, b):
                line.append(f"{k} identical")
            else:
                differ = True
                line.append(f"{k} DIFFERS (max abs {np.max(np.abs(a - b)):.3g})")
        print(" ".join(line))
    print(f"all ({frames} frames), CPU ms/frame: " + ", ".join(f"{k} {1000 * v / frames:.2f}" for k, v in total.items()))
    if errors:
        e = np.concatenate(errors)
        print(f"3D error (smoothed), {e.size} frames of {len(errors)} clips pooled: mean {e.mean():.3f} cm, "
              f"median {np.median(e):.3f} cm, > 10 cm {100 * np.mean(e > 10):.1f} %")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.save:
        np.savez_compressed(args.save, **out)
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats(args.sort).print_stats(args.profile)
        print(s.getvalue())
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
