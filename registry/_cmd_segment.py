"""``recogpose segment VIDEO --out DIR``: foreground masks of a video (section 2.1).

Writes into DIR:

- ``masks/NNNNNN.png``: one 8-bit mask per frame (255 = person), named by frame index;
- ``overlay.mp4``: the frames with the mask tinted and the largest component's boundary
  (``recogpose_core.extract_boundary``, the chain code retrieval uses) drawn in red;
- ``foreground.csv``: per frame ``index, time_s, fraction, area_px, components,
  boundary_px`` (foreground fraction of the image, connected components, chain-code length
  of the largest component's boundary);
- ``config.toml``: the resolved config that ran.

``--background VIDEO`` fits the background model on a recording of the empty scene instead of
the video's first frames (``Segmenter.segment(..., background=...)``).
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from recogpose_core import ConfigError, extract_boundary, read_video, video_info, write_image
from recogpose_core.io import OutputDir
from recogpose_core.pipeline import draw_mask
from recogpose_core.io import write_bytes_atomic
from recogpose_core.io import VideoWriter

from ._assemble import DEFAULT_PRESET, build_stage, write_resolved_config
from ._catalog import load_catalog
from ._config import StageTable, load_config_file, load_preset, loads_toml, resolve_config

__all__ = ["register", "run", "parse_param"]

_SQRT2 = float(np.sqrt(2.0))


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment a video into foreground masks",
        description="Separate the person from the static background in every frame (section 2.1: "
        "robust HSV background model + graph cut, or another segmenter plugin). Writes "
        "masks/NNNNNN.png, overlay.mp4, foreground.csv and config.toml into --out.",
    )
    p.add_argument("video", help="video file (any container/codec OpenCV reads) or an image pattern dir/%%04d.png")
    p.add_argument("--out", required=True, help="output folder (published whole when the run ends)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier recogpose output in --out (never a folder recogpose did not write)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--config", metavar="FILE", help="pipeline config (TOML); its [segmenter] table is used")
    group.add_argument("--preset", metavar="NAME", default=None, help=f"named preset (default: {DEFAULT_PRESET})")
    p.add_argument("--plugin", metavar="NAME", help="segmenter plugin (howe_graphcut, threshold, mog2, knn, ...); "
                   "other than the config's, it runs with its own defaults")
    p.add_argument("--param", metavar="KEY=VALUE", action="append", default=[],
                   help="override one segmenter param (TOML value), e.g. --param delta_fg=1.5; repeatable")
    p.add_argument("--background", metavar="VIDEO", default=None,
                   help="video of the empty scene (same camera): the background model is fitted on it instead "
                   "of the first frames (for a person who covers some pixels in more than 40 %% of the video)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--no-overlay", action="store_true", help="skip the overlay video")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_param(text: str) -> tuple[str, object]:
    """``"key=value"`` -> ``(key, value)`` with the value read as TOML (bare words as strings)."""
    if "=" not in text:
        raise ConfigError(f"--param {text!r}: expected KEY=VALUE, e.g. --param delta_fg=1.5")
    key, raw = (s.strip() for s in text.split("=", 1))
    if not key:
        raise ConfigError(f"--param {text!r}: empty key")
    if key == "plugin":
        raise ConfigError(f"--param {text!r}: the segmenter plugin is chosen with --plugin {raw or 'NAME'}, not --param")
    try:
        value = loads_toml(f"v = {raw}", source=f"--param {text!r}")["v"]
    except ConfigError:  # not a TOML value: a bare word
        value = raw
    return key, value


def _segmenter_config(args):
    if args.config is not None:
        cfg = load_config_file(args.config)
    else:
        cfg = load_preset(args.preset or DEFAULT_PRESET)
    table = cfg.segmenter
    params = table.params
    if args.plugin and args.plugin != table.plugin:
        table_plugin, params = args.plugin, {}
    else:
        table_plugin = table.plugin
    params.update(dict(parse_param(t) for t in args.param))
    cfg = cfg.model_copy(update={"segmenter": StageTable(plugin=table_plugin, **params)})
    catalog = load_catalog()
    resolved = resolve_config(cfg, catalog)
    return resolved, build_stage(catalog, "segmenter", resolved.segmenter, where="[segmenter]")


def _boundary_length(mask: np.ndarray) -> float:
    b = extract_boundary(mask, n_points=64)
    if b is None:
        return 0.0
    diagonal = int(np.count_nonzero(b.chain % 2))
    return float(len(b.chain) - diagonal + _SQRT2 * diagonal)


def _overlay(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    img = draw_mask(image, mask)
    b = extract_boundary(mask, n_points=64)
    if b is not None:
        cv2.polylines(img, [b.contour.reshape(-1, 1, 2)], True, (0, 0, 255), 1, cv2.LINE_AA)
    return img


def run(args: argparse.Namespace) -> int:
    outdir = OutputDir(args.out, command="segment", inputs=[args.video, args.config, args.background],
                       overwrite=args.overwrite)
    resolved, segmenter = _segmenter_config(args)
    info = video_info(args.video)
    with outdir as out:
        rows = _segment_into(out, args, segmenter, info)
        write_resolved_config(resolved, out, name=outdir.out.name)
    frac = np.array([r[2] for r in rows])
    empty = int(np.count_nonzero(frac == 0))
    print(
        f"segmented {len(rows)} frames of {info.width}x{info.height} with {segmenter.name}: "
        f"mean foreground {100 * frac.mean():.2f} % of the image, {empty} empty frames -> {outdir.out}"
    )
    return 0


def _segment_into(out: Path, args, segmenter, info) -> list[tuple]:
    """Masks, overlay and foreground.csv of ``args.video`` into ``out``; the CSV rows."""
    (out / "masks").mkdir()
    fps = info.fps or 10.0
    total = info.n_frames if info.n_frames > 0 else None
    if args.max_frames is not None and total is not None:
        total = min(total, args.max_frames)
    frames = {}

    def source():
        for f in read_video(args.video, max_frames=args.max_frames):
            if not args.no_overlay:
                frames[f.index] = f  # kept until its mask is out (<= n_model_frames at once)
            yield f

    rows = []
    writer = None if args.no_overlay else VideoWriter(out / "overlay.mp4", fps=fps)
    bar = tqdm(total=total, desc=f"segment ({segmenter.name})", unit="frame", disable=args.quiet)
    try:
        background = None
        if args.background is not None:
            background = read_video(args.background, max_frames=getattr(segmenter.params, "n_model_frames", None))
        for m in segmenter.segment(source(), background=background):
            mask = m.mask
            write_image(out / "masks" / f"{m.index:06d}.png", mask, params=(cv2.IMWRITE_PNG_COMPRESSION, 3))
            n_comp = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)[0] - 1
            rows.append((m.index, m.index / fps, mask.mean(), m.area, n_comp, _boundary_length(mask)))
            if writer is not None:
                writer.write(_overlay(frames.pop(m.index).image, mask))
            bar.update(1)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        bar.close()
    if writer is not None:
        writer.close()
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["index", "time_s", "fraction", "area_px", "components", "boundary_px"])
    for r in rows:
        w.writerow([r[0], f"{r[1]:.4f}", f"{r[2]:.6f}", r[3], r[4], f"{r[5]:.1f}"])
    write_bytes_atomic(out / "foreground.csv", buf.getvalue().encode("utf-8"))
    return rows
