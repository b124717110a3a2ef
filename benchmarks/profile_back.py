"""The back half of the pipeline (features, retrieval with registration, chain) replayed on
recorded front-half outputs: CPU per frame, a cProfile, and a digest of the results.

``--record`` tracks suite clips once (``track_frames``, the benchmark library of
``bench_speed.library_config``) and stores every frame's observation (mask, boundary, flow)
in ``--work``. A replay then runs only the back half on them, so a change to features,
retrieval or chain is timed and checked in seconds instead of re-segmenting the video:

    python benchmarks/profile_back.py --suite /work/cache/suite --cache /work/cache --work /tmp/pb --record
    python benchmarks/profile_back.py --suite /work/cache/suite --cache /work/cache --work /tmp/pb --save before.npz
    python benchmarks/profile_back.py ... --compare before.npz [--profile 25]

``--compare`` prints, per clip and part (pools, raw track), whether the results are identical
to the saved ones, else the largest absolute difference, and exits 1 when any differ.
``--tile N`` repeats the library's descriptor and boundary arrays N times (a larger library
of the same poses, for timing retrieval at that size; the results then differ from the
untiled ones only by ties). Times are CPU (``time.process_time``) of this process;
``--repeat N`` replays each clip N times and keeps each part's least CPU time (contention on
a shared machine only adds time, so the least is the steadiest figure).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import json
import pickle
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_speed import library_config  # noqa: E402

CLIPS = ("walk_05_h045", "walk_01_h000", "run_01_h150")


def _setup(preset: str, cache: Path, library: Path | None = None, retriever: dict | None = None):
    """The preset's pipeline and its library: ``library`` if given (any library the preset's
    features were built with), else the benchmark library of ``bench_speed`` in ``cache``.
    ``retriever``: a ``[retriever]`` table (plugin and params) instead of the preset's."""
    from recogpose_core import PoseLibrary
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config
    from recogpose_registry._library_cache import cached_library

    from recogpose_registry._config import StageTable

    if library is not None:
        catalog = load_catalog()
        cfg = load_preset(preset)
        lib = PoseLibrary.open(library)
    else:
        cfg, catalog = library_config(preset, cache)
        lib, _ = cached_library(cfg, cache, progress=False, catalog=catalog)
    if retriever is not None:
        cfg = cfg.model_copy(update={"retriever": StageTable(**retriever)})
    return build_pipeline(resolve_config(cfg, catalog), catalog), lib


def record(video: Path, preset: str, cache: Path, out: Path, library: Path | None = None) -> None:
    """Track ``video`` once and pickle every frame's observation (mask, boundary, flow)."""
    from recogpose_core.io import read_video, video_info
    from recogpose_core.pipeline import track_frames

    pipe, lib = _setup(preset, cache, library)
    obs = []
    observe = pipe.chainer.observe

    def keep(o):
        obs.append((o.index, o.mask, o.boundary, o.flow))
        return observe(o)

    pipe.chainer.observe = keep
    fps = video_info(video).fps or 30.0
    track_frames(read_video(video), pipe, lib, fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as fh:
        pickle.dump({"fps": fps, "obs": obs}, fh, protocol=pickle.HIGHEST_PROTOCOL)


class _Tiled:
    """A library whose retrieval arrays are repeated ``n`` times (entries ``e`` and ``e + k E``
    are the same pose and view); everything else is the wrapped library's."""

    def __init__(self, lib, n: int):
        self._lib, self._n = lib, n
        self.descriptors = {k: np.concatenate([np.asarray(v)] * n) for k, v in lib.descriptors.items()}
        self.boundary_points = np.concatenate([np.asarray(lib.boundary_points)] * n)
        self.n_entries = lib.n_entries * n

    def entries_of(self, pose_ids) -> np.ndarray:
        """Every copy of the poses' entries (the local set of a library ``n`` times as dense)."""
        e = self._lib.entries_of(pose_ids)
        return np.concatenate([e + k * self._lib.n_entries for k in range(self._n)])

    def __getattr__(self, name):
        return getattr(self._lib, name)


def replay(rec: dict, pipe, lib, *, profile: cProfile.Profile | None = None):
    """Features, retrieval and chain over the recorded observations; (pools, raw track, CPU s by part)."""
    from recogpose_core import Flow, Observation

    cpu = defaultdict(float)
    fps = rec["fps"]
    rate = fps / lib.fps
    pools, kept, prev = [], [], None
    if profile is not None:
        profile.enable()
    for index, mask, boundary, flow in rec["obs"]:
        if boundary is None:
            obs = Observation(index=index, mask=mask)
            pool = None
            c = time.process_time()
            sample = pipe.chainer.observe(obs)
            cpu["observe"] += time.process_time() - c
            prev = None
        else:
            c = time.process_time()
            lib_flow = flow
            if flow is not None and abs(rate - 1.0) > 1e-9:
                lib_flow = Flow(index=flow.index, field=flow.field * np.float32(rate), valid=flow.valid)
            base = Observation(index=index, mask=mask, boundary=boundary, flow=lib_flow)
            desc = {name: feat.describe(base) for name, feat in pipe.features.items()}
            obs = Observation(index=index, mask=mask, boundary=boundary, flow=flow, descriptors=desc)
            c1 = time.process_time()
            pool = pipe.retriever.retrieve(obs, lib, features=pipe.features, previous=prev)
            if isinstance(lib, _Tiled):  # the chain sees the entries of the wrapped library
                pool = dataclasses.replace(pool, entries=pool.entries % lib._lib.n_entries)
            c2 = time.process_time()
            sample = pipe.chainer.observe(obs)
            c3 = time.process_time()
            cpu["features"] += c1 - c
            cpu["retrieve"] += c2 - c1
            cpu["observe"] += c3 - c2
            for k, v in pipe.retriever.last_timings.items():
                if k.endswith("_cpu"):
                    cpu["retrieve." + k[:-4]] += v
            prev = pool if len(pool) else None
        pools.append(pool)
        kept.append(sample)
    c = time.process_time()
    raw = pipe.chainer.chain(pools, kept, lib._lib if isinstance(lib, _Tiled) else lib, fps=fps)
    cpu["chain"] += time.process_time() - c
    if profile is not None:
        profile.disable()
    return pools, raw, dict(cpu)


def digest(pools, raw) -> dict[str, np.ndarray]:
    arr = [np.r_[p.entries, p.mirrored, p.registration.ravel(), p.q_frame] if p is not None else np.zeros(0)
           for p in pools]
    diag = np.stack([np.nan_to_num(np.asarray(raw.diagnostics[k], np.float64), nan=-1e9)
                     for k in sorted(raw.diagnostics)])
    return {"pools": np.concatenate([np.r_[len(a), a] for a in arr]),
            "raw": np.nan_to_num(raw.joints_3d, nan=-1e9),
            "raw_2d": np.nan_to_num(raw.joints_2d, nan=-1e9),
            "diagnostics": diag}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", required=True, type=Path)
    ap.add_argument("--cache", default="/work/cache", type=Path)
    ap.add_argument("--work", required=True, type=Path, help="folder of the recorded observations")
    ap.add_argument("--library", type=Path, default=None,
                    help="library folder to use (default: the bench_speed library in --cache)")
    ap.add_argument("--clips", nargs="*", default=list(CLIPS))
    ap.add_argument("--preset", default="recogpose")
    ap.add_argument("--record", action="store_true", help="track the clips and record their observations")
    ap.add_argument("--retriever", default=None,
                    help='a [retriever] table as JSON instead of the preset\'s, e.g. \'{"plugin": "ann", "cache": false}\'')
    ap.add_argument("--tile", type=int, default=1, help="repeat the library's retrieval arrays this many times")
    ap.add_argument("--warm", action="store_true", help="replay the first clip once untimed first (library preparation)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="replay each clip this many times and report each part's least CPU time (a busy machine only adds time)")
    ap.add_argument("--profile", type=int, default=0, help="print the top N functions (tottime, CPU)")
    ap.add_argument("--save")
    ap.add_argument("--compare")
    args = ap.parse_args(argv)
    if args.tile < 1:
        ap.error("--tile must be >= 1")
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    if args.record:
        for clip in args.clips:
            record(args.suite / clip / "video.mp4", args.preset, args.cache, args.work / f"{clip}.pkl", args.library)
            print(f"recorded {clip}")
        return 0
    pipe, lib = _setup(args.preset, args.cache, args.library, json.loads(args.retriever) if args.retriever else None)
    if args.tile > 1:
        lib = _Tiled(lib, args.tile)
    ref = dict(np.load(args.compare)) if args.compare else None
    prof = cProfile.Profile(time.process_time) if args.profile else None
    out, differ, total, frames = {}, False, defaultdict(float), 0
    if args.warm:  # the first retrieval prepares the library (and builds ANN indexes): not timed
        with open(args.work / f"{args.clips[0]}.pkl", "rb") as fh:
            c = time.process_time()
            replay(pickle.load(fh), pipe, lib)
            print(f"warm-up replay of {args.clips[0]} (library preparation included): {time.process_time() - c:.1f} s CPU")
    for clip in args.clips:
        with open(args.work / f"{clip}.pkl", "rb") as fh:
            rec = pickle.load(fh)
        pools, raw, cpu = replay(rec, pipe, lib, profile=prof)
        for _ in range(args.repeat - 1):  # the least CPU time of each part over the repeats
            again = replay(rec, pipe, lib, profile=prof)[2]
            cpu = {k: min(v, again.get(k, v)) for k, v in cpu.items()}
        n = len(rec["obs"])
        frames += n
        for k, v in cpu.items():
            total[k] += v
        sizes = [len(p) for p in pools if p is not None]
        line = [f"{args.preset} {clip} ({n} frames, pool {np.mean(sizes):.1f}):"]
        line += [f"{k} {1000 * v / n:.1f}" for k, v in sorted(cpu.items())]
        d = digest(pools, raw)
        for k, a in d.items():
            out[f"{clip}/{k}"] = a
            if ref is not None:
                b = ref.get(f"{clip}/{k}")
                if b is None or a.shape != b.shape or not np.array_equal(a, b):
                    differ = True
                    gap = "shape" if b is None or a.shape != b.shape else f"{np.max(np.abs(a - b)):.3g}"
                    line.append(f"{k} DIFFERS ({gap})")
                else:
                    line.append(f"{k} identical")
        print(" ".join(line))
    print("all clips, CPU ms/frame: " + ", ".join(f"{k} {1000 * v / frames:.2f}" for k, v in sorted(total.items())))
    if args.save:
        np.savez_compressed(args.save, **out)
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(args.profile)
        print(s.getvalue())
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
