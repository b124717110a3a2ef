"""Mask errors of the segmenter's two additions: the cast-shadow test and the model refits.

For every clip of a clip set (directories with ``video.mp4``, ``gt.json`` and, for the
background-video rows, ``background.mp4``: the suite of ``recogpose synth --suite`` or the
second set of ``bench_additions.py``), ``howe_graphcut`` segments the clip and every third
frame is compared with the exact mask:

* with the empty-scene video: the paper (shadow test off), the colour test alone (texture
  test disabled), colour + texture (shipped);
* without it (model fitted on the clip): shadow test on, ``refine_rounds`` 0, 1, 2 (shipped).

Reported per set: false foreground and missed pixels as fractions of the true body area,
and mislabelled pixels as a percentage of the image.

    python benchmarks/bench_mask_additions.py --sets /work/cache/suite /work/cache/valid

Prints a Markdown table (and writes it to ``--out`` when given).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from recogpose_core import read_video
from recogpose_core.io import write_bytes_atomic
from recogpose_core.synth import load_ground_truth
from recogpose_plugins.segmentation import HoweGraphCut

SHADOW = {"shadow_value_ratio": (0.4, 0.95)}
WITH_BACKGROUND = (
    ("off (`howe2008`)", {}),
    ("colour test only", {**SHADOW, "shadow_min_correlation": -1.0, "shadow_min_texture": 0.0}),
    ("colour + texture (shipped)", SHADOW),
)
WITHOUT_BACKGROUND = tuple((f"shadow test, refine_rounds = {r}" + (" (shipped)" if r == 2 else ""),
                            {**SHADOW, "refine_rounds": r}) for r in (0, 1, 2))


def mask_errors(clip: Path, params: dict, *, background: bool, step: int = 3) -> tuple[float, float, float]:
    """``(false fg / body area, missed / body area, mislabelled fraction of the image)``."""
    gt = load_ground_truth(clip)
    frames = read_video(clip / "video.mp4")
    bg = read_video(clip / "background.mp4") if background else None
    fp = fn = area = 0
    mis = []
    for m in HoweGraphCut(**params).segment(frames, background=bg):
        if m.index % step:
            continue
        g = gt.mask(m.index).mask
        fp += int((m.mask & ~g).sum())
        fn += int((g & ~m.mask).sum())
        area += int(g.sum())
        mis.append(float((m.mask != g).mean()))
    return fp / area, fn / area, float(np.mean(mis))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=Path, nargs="+", required=True, help="clip-set directories")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    cmd = "python benchmarks/bench_mask_additions.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [f"Command: `{cmd}`", "",
             "| set | background video | segmenter | false foreground / body area | missed / body area | mislabelled % |",
             "|---|---|---|---|---|---|"]
    for root in args.sets:
        clips = sorted(d for d in root.iterdir() if (d / "gt.json").is_file())
        for background, variants in ((True, WITH_BACKGROUND), (False, WITHOUT_BACKGROUND)):
            for name, params in variants:
                errs = np.array([mask_errors(c, params, background=background)
                                 for c in tqdm(clips, desc=f"{root.name} {name}", leave=False)])
                fp, fn, mis = errs.mean(axis=0)
                lines.append(f"| {root.name} | {'yes' if background else 'no'} | {name} | {100 * fp:.1f} % | "
                             f"{100 * fn:.1f} % | {100 * mis:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        write_bytes_atomic(args.out, text.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
