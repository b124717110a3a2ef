"""Digests of tracking results, to show that a speed-up leaves them unchanged.

Tracks suite clips (``recogpose synth --suite DIR``) against one cached library and prints,
per clip, the SHA-256 of the masks, the candidate pools, the raw (chained) track and the
smoothed track as written to ``track.json`` (``write_track``, no metadata). ``--save FILE``
stores them with the arrays; ``--compare FILE`` prints, for every part that differs, the
largest absolute difference of the arrays, and exits 1.

    python benchmarks/track_digest.py --suite /work/cache/suite --save before.npz
    python benchmarks/track_digest.py --suite /work/cache/suite --compare before.npz
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_speed import library_config  # noqa: E402

CLIPS = ("walk_05_h045", "walk_01_h000", "run_01_h150")


def _sha(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def digest(video: Path, preset: str, cache: Path) -> dict[str, np.ndarray]:
    """Masks, pools and tracks of one clip as arrays (keys ``masks``, ``pools``, ``raw``,
    ``track``, ``track_json``)."""
    from recogpose_core.pipeline import track_frames
    from recogpose_core.pipeline import write_track
    from recogpose_core.io import read_video, video_info
    from recogpose_registry._assemble import build_pipeline
    from recogpose_registry._library_cache import cached_library

    cfg, catalog = library_config(preset, cache)
    lib, _ = cached_library(cfg, cache, progress=False, catalog=catalog)
    masks: list[np.ndarray] = []
    res = track_frames(read_video(video), build_pipeline(cfg, catalog), lib,
                       fps=video_info(video).fps or 30.0, on_mask=lambda fr, m: masks.append(np.packbits(m.mask)))
    pools = [np.r_[p.entries, p.mirrored, p.registration.ravel(), p.q_frame] if p is not None else np.zeros(0)
             for p in res.pools]
    with tempfile.TemporaryDirectory() as tmp:
        write_track(Path(tmp) / "track.json", res.track)
        js = (Path(tmp) / "track.json").read_bytes()
    return {
        "masks": np.stack(masks),
        "pools": np.concatenate([np.r_[len(p), p] for p in pools]),
        "raw": np.nan_to_num(res.raw_track.joints_3d, nan=-1e9),
        "track": np.nan_to_num(res.track.joints_3d, nan=-1e9),
        "track_json": np.frombuffer(js, np.uint8),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", required=True, help="suite folder (recogpose synth --suite)")
    ap.add_argument("--cache", default="/work/cache")
    ap.add_argument("--clips", nargs="*", default=list(CLIPS))
    ap.add_argument("--presets", nargs="*", default=["recogpose"])
    ap.add_argument("--save")
    ap.add_argument("--compare")
    args = ap.parse_args(argv)
    ref = dict(np.load(args.compare)) if args.compare else None
    out, differ = {}, False
    for preset in args.presets:
        for clip in args.clips:
            d = digest(Path(args.suite) / clip / "video.mp4", preset, Path(args.cache))
            line = [f"{preset} {clip}:"]
            for k, a in d.items():
                key = f"{preset}/{clip}/{k}"
                out[key] = a
                line.append(f"{k} {_sha(a)}")
                if ref is not None:
                    b = ref.get(key)
                    if b is None or b.shape != a.shape or b.dtype != a.dtype:
                        line.append("(DIFFERENT shape)")
                        differ = True
                    elif not np.array_equal(a, b):
                        diff = np.abs(a.astype(np.float64) - b.astype(np.float64)).max()
                        line.append(f"(DIFFERENT, max |diff| {diff:.3g})")
                        differ = True
            print(" ".join(line), flush=True)
    if args.save:
        np.savez(args.save, **out)
    if ref is not None:
        print("identical" if not differ else "results DIFFER")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
