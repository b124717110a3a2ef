"""Write what ``recogpose track`` produces: track file, diagnostics, BVH, overlay, plots."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from ._bvh_export import write_track_bvh
from ._overlay import draw_mask, draw_skeleton, plot_skeleton_3d
from ._pipeline import TrackingResult
from ._outdir import write_bytes_atomic
from ._types import Frame

__all__ = ["TrackOutputs", "MaskRecorder", "write_tracking_outputs", "write_diagnostics_csv"]


@dataclass(frozen=True)
class TrackOutputs:
    """Paths of the files written for one tracked video."""

    out_dir: Path
    track: Path
    raw_track: Path
    diagnostics: Path
    bvh: Path | None
    overlay: Path | None
    skeleton_plot: Path | None


class MaskRecorder:
    """Keeps every frame's mask bit-packed (H*W/8 bytes) for the overlay video."""

    def __init__(self):
        self.shape: tuple[int, int] | None = None
        self.packed: dict[int, np.ndarray] = {}

    def __call__(self, frame: Frame, mask) -> None:
        self.shape = mask.mask.shape
        self.packed[frame.index] = np.packbits(mask.mask, axis=None)

    def get(self, index: int) -> np.ndarray | None:
        p = self.packed.get(index)
        if p is None or self.shape is None:
            return None
        n = self.shape[0] * self.shape[1]
        return np.unpackbits(p, count=n).reshape(self.shape).astype(bool)


def write_diagnostics_csv(path, result: TrackingResult) -> Path:
    """Per-frame diagnostics (status, mask area, pool size, scored entries, Q terms)."""
    track = result.raw_track
    fixed = ["index", "status", "valid", "mask_area", "pool_size", "n_scored"]
    keys = [k for k in sorted(track.diagnostics) if k not in fixed]  # the chainer's pool_size repeats the column
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*fixed, *keys])
    for i, rep in enumerate(result.reports):
        row = [rep.index, rep.status, int(bool(track.valid[i])), rep.mask_area, rep.pool_size, rep.n_scored]
        row += ["" if not np.isfinite(track.diagnostics[k][i]) else f"{track.diagnostics[k][i]:.6g}" for k in keys]
        w.writerow(row)
    path = Path(path)
    write_bytes_atomic(path, buf.getvalue().encode("utf-8"))
    return path


def write_tracking_outputs(
    result: TrackingResult,
    out_dir,
    *,
    frames: Iterable[Frame] | None = None,
    masks: MaskRecorder | None = None,
    fps: float,
    extra: dict | None = None,
) -> TrackOutputs:
    """Write the track (JSON), the raw track, diagnostics CSV, BVH, overlay video and plot.

    Parameters
    ----------
    result : TrackingResult
    out_dir : path
    frames : iterable of Frame, optional
        A second pass over the video for the overlay (skeleton drawn on each frame); no
        overlay when None.
    masks : MaskRecorder, optional
        Masks recorded during tracking, tinted into the overlay.
    fps : float
    extra : dict, optional
        Extra top-level fields for the track file (e.g. source video, library).
    """
    from ._trackio import write_track

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    track_path, raw_path = out / "track.json", out / "track_raw.json"
    write_track(track_path, result.track, extra=extra)
    write_track(raw_path, result.raw_track, extra=extra)
    diag = write_diagnostics_csv(out / "diagnostics.csv", result)
    bvh = plot = overlay = None
    if result.track.valid.any():
        bvh = write_track_bvh(out / "track.bvh", result.track)
        plot = plot_skeleton_3d(result.track, out / "skeleton_3d.png", title="recogpose track (cm)")
    if frames is not None:
        from ._video import VideoWriter

        overlay = out / "overlay.mp4"
        row = {int(i): k for k, i in enumerate(result.track.frame_index)}
        with VideoWriter(overlay, fps=fps) as vw:
            for fr in frames:
                img = fr.image
                m = masks.get(fr.index) if masks is not None else None
                if m is not None:
                    img = draw_mask(img, m)
                k = row.get(fr.index)
                if k is not None and result.track.valid[k]:
                    img = draw_skeleton(img, result.track.joints_2d[k])
                vw.write(img)
    return TrackOutputs(out, track_path, raw_path, diag, bvh, overlay, plot)
