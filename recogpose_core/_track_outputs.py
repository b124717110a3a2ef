"""Write what ``recogpose track`` produces: track file, diagnostics, BVH, overlay, plots, viewer."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable

import numpy as np

from ._bvh_export import write_track_bvh
from ._overlay import draw_mask, draw_skeleton, plot_skeleton_3d
from ._pipeline import TrackingResult
from ._outdir import write_bytes_atomic
from ._types import Frame, PoseTrack
from ._viewer import VIEWER_FILE, FrameStrip, FrameTable, read_frame_table, write_viewer

__all__ = ["TrackOutputs", "MaskRecorder", "write_tracking_outputs", "write_diagnostics_csv", "viewer_labels",
           "draw_overlay_frames"]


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
    viewer: Path | None = None


class MaskRecorder:
    """Keeps every frame's mask bit-packed (H*W/8 bytes) for the overlay video.

    In memory by default. With ``spool`` (a file path), :meth:`sync` (a checkpoint) moves the
    masks so far into that file and later ones are appended to it, one fixed-size record per
    frame in arrival order (memory stays flat on long videos; a resumed run keeps the first
    ``keep`` records of the file). When the spool cannot be written (a full disk), its masks
    move back to memory, the file is removed and ``on_spool_error`` (if given) is called with
    the error.
    """

    def __init__(self, spool=None, *, keep: int = 0, on_spool_error=None):
        self.shape: tuple[int, int] | None = None
        self.packed: dict[int, np.ndarray] = {}
        self.on_spool_error = on_spool_error
        self.spool = None if spool is None else Path(spool)
        self._slot: dict[int, int] = {}
        self._spooling = False
        if self.spool is not None and keep:
            meta = self.spool.with_suffix(".json")
            if meta.exists() and self.spool.exists():
                import json

                m = json.loads(meta.read_text())
                self.shape, order = tuple(m["shape"]), m["index"][:keep]
                self._slot = {int(i): k for k, i in enumerate(order)}
                with open(self.spool, "r+b") as fh:
                    fh.truncate(len(order) * self._record_bytes())
                self._spooling = True

    def _record_bytes(self) -> int:
        return (self.shape[0] * self.shape[1] + 7) // 8

    def __call__(self, frame: Frame, mask) -> None:
        self.shape = mask.mask.shape
        packed = np.packbits(mask.mask, axis=None)
        if not self._spooling:
            self.packed[frame.index] = packed
            return
        try:
            with open(self.spool, "ab") as fh:
                fh.write(packed.tobytes())
        except OSError as exc:
            self._to_memory(exc)
            self.packed[frame.index] = packed
            return
        self._slot[frame.index] = len(self._slot)

    def sync(self) -> None:
        """Spool the masks so far (when a spool is set) and record which frames it holds
        (beside it, as JSON), for a resumed run."""
        if self.spool is None or self.shape is None:
            return
        import json

        try:
            with open(self.spool, "ab") as fh:
                for index, packed in self.packed.items():
                    fh.write(packed.tobytes())
                    self._slot[index] = len(self._slot)
            self.packed.clear()
            self._spooling = True
            order = sorted(self._slot, key=self._slot.get)
            write_bytes_atomic(self.spool.with_suffix(".json"),
                               json.dumps({"shape": list(self.shape), "index": order}).encode())
        except OSError as exc:
            self._to_memory(exc)

    def _to_memory(self, exc: OSError) -> None:
        n = self._record_bytes()
        data = np.fromfile(self.spool, np.uint8) if self.spool.exists() else np.zeros(0, np.uint8)
        for index, k in self._slot.items():
            if (k + 1) * n <= data.shape[0] and index not in self.packed:
                self.packed[index] = data[k * n:(k + 1) * n].copy()
        spool, self.spool, self._slot, self._spooling = self.spool, None, {}, False
        spool.unlink(missing_ok=True)
        if self.on_spool_error is not None:
            self.on_spool_error(exc)

    def get(self, index: int) -> np.ndarray | None:
        if self.shape is None:
            return None
        n = self.shape[0] * self.shape[1]
        p = self.packed.get(index)
        if p is None and index in self._slot:
            p = np.fromfile(self.spool, np.uint8, count=self._record_bytes(), offset=self._slot[index] * self._record_bytes())
        if p is None:
            return None
        return np.unpackbits(p, count=n).reshape(self.shape).astype(bool)


def write_diagnostics_csv(path, result: TrackingResult) -> Path:
    """Per-frame diagnostics (status, mask area, pool size, scored entries, Q terms; the
    target selector's ``reason`` last, when one ran)."""
    track = result.raw_track
    fixed = ["index", "status", "valid", "mask_area", "pool_size", "n_scored"]
    keys = [k for k in sorted(track.diagnostics) if k not in fixed]  # the chainer's pool_size repeats the column
    reason = [] if result.target is None else ["reason"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*fixed, *keys, *reason])
    for i, rep in enumerate(result.reports):
        row = [rep.index, rep.status, int(bool(track.valid[i])), rep.mask_area, rep.pool_size, rep.n_scored]
        row += ["" if not np.isfinite(track.diagnostics[k][i]) else f"{track.diagnostics[k][i]:.6g}" for k in keys]
        row += [rep.reason] if reason else []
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
    overlay: bool = True,
    viewer: bool = True,
    ground_truth=None,
    image_size: tuple[int, int] | None = None,
    camera=None,
) -> TrackOutputs:
    """Write the track (JSON), the raw track, diagnostics CSV, BVH, overlay video, plot and viewer.

    Parameters
    ----------
    result : TrackingResult
    out_dir : path
    frames : iterable of Frame, optional
        A second pass over the video for the overlay (skeleton drawn on each frame) and the
        viewer's images; neither without it.
    masks : MaskRecorder, optional
        Masks recorded during tracking, tinted into the overlay.
    fps : float
    extra : dict, optional
        Extra top-level fields for the track file (e.g. source video, library).
    overlay : bool, keyword-only
        Write ``overlay.mp4`` (when ``frames`` are given).
    viewer : bool, keyword-only
        Write ``view.html`` (:mod:`recogpose_core._viewer`), with the overlay's frames as its
        images when ``frames`` are given.
    ground_truth : GroundTruth, optional, keyword-only
        The clip's ground truth (a synthetic clip): the 3D plot shows it beside the track and
        the viewer charts the errors.
    image_size : (int, int), optional, keyword-only
        The video's ``(width, height)``: the track is then placed on the ground
        (:func:`~recogpose_core._trajectory.ground_track`): ``track.json`` gets each frame's
        ``root_world`` and ``contact`` (and the camera under ``extra.ground``), and
        ``track.bvh`` walks the path with the planted feet pinned. Without it the BVH stays
        at the origin.
    camera : CameraHints, optional, keyword-only
        What is known of the camera (focal, tilt, height); the rest is estimated.
    """
    from ._trackio import write_track

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    track_path, raw_path = out / "track.json", out / "track_raw.json"
    grounded = None
    if image_size is not None and result.track.valid.any():
        from ._trajectory import CameraHints, ground_track

        try:
            grounded = ground_track(result.track, image_size=image_size, camera=camera or CameraHints())
        except ValueError as exc:  # e.g. no frame with 2D joints: the outputs stay pelvis-relative
            import warnings

            warnings.warn(f"no path on the ground for this track ({exc}); track.bvh stays at the origin", stacklevel=2)
    if grounded is not None:
        tracked = replace(result.track, root_world=np.where(result.track.valid[:, None], grounded.root_world, np.nan),
                          contacts=grounded.contacts)
        ground = {**grounded.camera.as_dict(), "ankle_height_cm": grounded.ankle_height_cm, "leg_cm": grounded.leg_cm}
        write_track(track_path, tracked, extra={**(extra or {}), "ground": ground})
    else:
        write_track(track_path, result.track, extra=extra)
    write_track(raw_path, result.raw_track, extra=extra)
    diag = write_diagnostics_csv(out / "diagnostics.csv", result)
    errors = truth = None
    if ground_truth is not None:
        from ._metrics import evaluate, ground_truth_track

        scored = evaluate(result.track, ground_truth)
        errors = FrameTable(scored.frame_index, {k: getattr(scored, k) for k in
                                                 ("error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg")})
        truth = ground_truth_track(ground_truth)
    bvh = plot = overlay_path = view = None
    if result.track.valid.any():
        bvh = write_track_bvh(out / "track.bvh", result.track,
                              world_joints=None if grounded is None else grounded.joints_world,
                              offsets=None if grounded is None else grounded.offsets)
        plot = plot_skeleton_3d(result.track, out / "skeleton_3d.png", truth=truth,
                                title="recogpose track (cm)" if truth is None else "")
    strip = FrameStrip(len(result.track)) if viewer and frames is not None else None
    if frames is not None and (overlay or strip is not None):
        overlay_path = draw_overlay_frames(result.track, frames, masks=masks, video=out / "overlay.mp4" if overlay
                                           else None, fps=fps, strip=strip)
    if viewer:
        view = write_viewer(out / VIEWER_FILE, result.track, frames=strip,
                            diagnostics=read_frame_table(diag, index_column="index"), errors=errors,
                            **viewer_labels((extra or {}).get("source")))
    return TrackOutputs(out, track_path, raw_path, diag, bvh, overlay_path, plot, view)


def viewer_labels(source) -> dict:
    """``title`` and ``notes`` of a track's viewer from the track file's ``extra.source``."""
    if not isinstance(source, dict) or not source.get("video"):
        return {"title": "recogpose track", "notes": {}}
    notes = {k: str(source[k]) for k in ("video", "library", "background") if source.get(k)}
    return {"title": f"recogpose track of {Path(str(source['video'])).name}", "notes": notes}


def draw_overlay_frames(track: PoseTrack, frames: Iterable[Frame], *, masks: MaskRecorder | None = None,
                        video=None, fps: float = 30.0, strip: FrameStrip | None = None) -> Path | None:
    """Draw the mask and the skeleton on video frames: into an overlay video, and a viewer's strip.

    Parameters
    ----------
    track : PoseTrack
        Its ``joints_2d`` are drawn on the frames it has valid.
    frames : iterable of Frame
    masks : MaskRecorder, optional, keyword-only
        Masks tinted into the frames.
    video : path, optional, keyword-only
        The overlay video to write (every frame); none when None.
    fps : float, keyword-only
        Its frame rate.
    strip : FrameStrip, optional, keyword-only
        Receives the drawn frames it wants (only those are drawn when there is no video).

    Returns
    -------
    Path or None
        ``video``.
    """
    from contextlib import nullcontext

    from ._video import VideoWriter

    row = {int(i): k for k, i in enumerate(track.frame_index)}
    with (VideoWriter(video, fps=fps) if video is not None else nullcontext()) as vw:
        for fr in frames:
            wanted = strip is not None and strip.wants(fr.index)
            if vw is None and not wanted:
                continue
            img = fr.image
            m = masks.get(fr.index) if masks is not None else None
            if m is not None:
                img = draw_mask(img, m)
            k = row.get(fr.index)
            if k is not None and track.valid[k]:
                img = draw_skeleton(img, track.joints_2d[k])
            if vw is not None:
                vw.write(img)
            if wanted:
                strip.add(fr.index, img)
    return None if video is None else Path(video)
