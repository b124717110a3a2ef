"""The track viewer: one self-contained HTML page (``view.html``) that works offline.

The page shows the video frames (downscaled JPEGs, the overlay with the skeleton drawn) beside
the 3D skeleton, on one timeline (play, scrub, keyboard), with the per-frame diagnostics and,
where ground truth exists, the error curves as small charts. Everything is inlined: the data
as JSON (joints and series as base64 little-endian typed arrays), the script and the style
(``recogpose_core/data/viewer/``; plain canvas and vanilla JavaScript, nothing to build).

Size is bounded whatever the video's length: at most ``max_images`` JPEGs and
:data:`IMAGE_BYTES_CAP` bytes of them (a stride over the frames, doubled while over either
cap), and at most :data:`MAX_SAMPLES` skeleton samples (a stride over the track beyond that).
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import cv2
import numpy as np

from ._errors import InputError
from ._outdir import write_bytes_atomic
from ._overlay import SKELETON_BONES, _bone_colour
from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = [
    "VIEWER_FILE",
    "VIEWER_SIGNATURE",
    "IMAGE_BYTES_CAP",
    "MAX_SAMPLES",
    "FrameStrip",
    "FrameTable",
    "read_frame_table",
    "viewer_html",
    "write_viewer",
]

VIEWER_FILE = "view.html"
"""Name of the viewer page in a track's output folder."""

VIEWER_SIGNATURE = '<meta name="generator" content="recogpose viewer">'
"""A line every viewer page holds in its head (how ``recogpose view`` recognises its own page)."""

IMAGE_BYTES_CAP = 20_000_000
"""Most base64 characters of embedded JPEGs in one page (the rest of a page is below 10 MB)."""

MAX_SAMPLES = 40_000
"""Most skeleton samples in one page (a 20-minute video at 30 frames/s fits whole)."""

_INVALID = -32768  # int16 code of a missing joint coordinate
_ASSETS = Path(__file__).parent / "data" / "viewer"

_SERIES_LABELS: dict[str, tuple[str, str]] = {
    "valid": ("tracked", ""),
    "pool_size": ("pool size", "candidates"),
    "mask_area": ("mask area", "px"),
    "n_scored": ("scored entries", ""),
    "q_frame": ("Q_frame cost", ""),
    "q_mom": ("Q_mom cost", ""),
    "q_flow": ("Q_flow cost", ""),
    "q_travel": ("Q_travel cost", ""),
    "facing_deg": ("facing", "deg"),
    "error_2d_px": ("2D joint error", "px"),
    "error_3d_cm": ("3D relative error", "cm"),
    "pa_mpjpe_cm": ("PA-MPJPE", "cm"),
    "facing_error_deg": ("facing error", "deg"),
}
"""Chart labels and units of the known series (others are charted under their own name)."""

_SKIPPED = {"index", "frame", "entry", "rotation_deg"}


@dataclass(frozen=True)
class FrameTable:
    """Per-frame numeric columns of a CSV file (``diagnostics.csv``, ``errors.csv``).

    Attributes
    ----------
    frame_index : ndarray (N,) int64
        Video frame of each row.
    columns : dict of str to ndarray (N,) float64
        Numeric columns by name (NaN where a cell is empty).
    """

    frame_index: np.ndarray
    columns: dict[str, np.ndarray]


def read_frame_table(path, *, index_column: str) -> FrameTable:
    """Read the numeric columns of a per-frame CSV file.

    Parameters
    ----------
    path : path
    index_column : str, keyword-only
        The column holding the frame number (``"index"`` in diagnostics.csv, ``"frame"`` in
        errors.csv).

    Returns
    -------
    FrameTable
        Columns with a cell that is neither empty nor a number (e.g. ``status``) are left out.

    Raises
    ------
    InputError
        The file cannot be read or has no ``index_column``.
    """
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read {str(path)!r} ({exc})") from None
    if rows and index_column not in rows[0]:
        raise InputError(f"{str(path)!r} has no {index_column!r} column; write it again with recogpose")
    try:
        idx = np.array([int(r[index_column]) for r in rows], dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(f"{str(path)!r}: column {index_column!r} must hold frame numbers") from None
    columns: dict[str, np.ndarray] = {}
    for name in (rows[0] if rows else {}):
        if name == index_column:
            continue
        try:
            columns[name] = np.array([float(r[name]) if r[name] not in ("", None) else np.nan for r in rows])
        except (TypeError, ValueError):
            continue  # a text column
    return FrameTable(idx, columns)


class FrameStrip:
    """Downscaled JPEG images of a video's frames for the viewer, with a stride and size caps.

    Frames are kept every ``stride`` frames (frame index a multiple of it). The first stride
    keeps about ``max_images`` of ``n_frames``; whenever the images kept exceed ``max_images``
    or ``max_bytes``, the stride doubles and the frames off it are dropped, so any length of
    video gives a bounded page.

    Parameters
    ----------
    n_frames : int
        Frames expected (for the first stride; 0 when unknown).
    max_width : int, keyword-only
        Width of the images (narrower frames are kept at their size).
    quality : int, keyword-only
        JPEG quality, 1-100.
    max_images : int, keyword-only
        Most images kept.
    max_bytes : int, keyword-only
        Most base64 characters kept.
    """

    def __init__(self, n_frames: int, *, max_width: int = 480, quality: int = 75, max_images: int = 500,
                 max_bytes: int = IMAGE_BYTES_CAP):
        if max_width < 16:
            raise ValueError(f"max_width must be >= 16 px, got {max_width}")
        if not 1 <= quality <= 100:
            raise ValueError(f"quality must be in 1..100, got {quality}")
        if max_images < 1:
            raise ValueError(f"max_images must be >= 1, got {max_images}")
        if max_bytes < 1:
            raise ValueError(f"max_bytes must be >= 1, got {max_bytes}")
        self.max_width, self.quality = int(max_width), int(quality)
        self.max_images, self.max_bytes = int(max_images), int(max_bytes)
        self.stride = max(1, math.ceil(max(int(n_frames), 0) / self.max_images))
        self.images: dict[int, str] = {}
        self.size: tuple[int, int] | None = None
        self.source_size: tuple[int, int] | None = None
        self._bytes = 0

    def wants(self, index: int) -> bool:
        """Whether frame ``index`` is on the current stride (worth drawing and adding)."""
        return int(index) % self.stride == 0

    def add(self, index: int, image: np.ndarray) -> None:
        """Keep frame ``index`` (a BGR image) if it is on the stride; thin the strip if over a cap."""
        if not self.wants(index):
            return
        h, w = image.shape[:2]
        self.source_size = (w, h)
        scale = min(1.0, self.max_width / w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        small = image if scale == 1.0 else cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:  # pragma: no cover - OpenCV always encodes a uint8 BGR image
            raise ValueError(f"cannot encode frame {index} as JPEG")
        text = base64.b64encode(buf.tobytes()).decode("ascii")
        self.size = size
        self._bytes += len(text) - len(self.images.get(int(index), ""))
        self.images[int(index)] = text
        while (len(self.images) > self.max_images or self._bytes > self.max_bytes) and len(self.images) > 1:
            self.stride *= 2
            self.images = {i: t for i, t in self.images.items() if i % self.stride == 0}
            self._bytes = sum(map(len, self.images.values()))

    def to_json(self) -> dict:
        """The strip as the page reads it."""
        order = sorted(self.images)
        w, h = self.size or (0, 0)
        return {"stride": self.stride, "width": w, "height": h, "source_size": list(self.source_size or (0, 0)),
                "frames": order, "data": [self.images[i] for i in order]}


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes()).decode("ascii")


def _joints_b64(j3: np.ndarray) -> str:
    mm = np.round(np.clip(np.nan_to_num(j3, nan=0.0), -3276.0, 3276.0) * 10.0)
    codes = np.where(np.isfinite(j3), mm, _INVALID).astype(np.int16)
    return _b64(codes)


def _series_entry(name: str, values: np.ndarray, group: str) -> dict | None:
    v = np.asarray(values, dtype=np.float64)
    if not np.isfinite(v).any():
        return None
    label, unit = _SERIES_LABELS.get(name, (name.replace("_", " "), ""))
    return {"name": name, "label": label, "unit": unit, "group": group, "values": _b64(v.astype(np.float32))}


def _aligned(table: FrameTable, frames: np.ndarray) -> dict[str, np.ndarray]:
    row = {int(f): k for k, f in enumerate(table.frame_index)}
    pick = np.array([row.get(int(f), -1) for f in frames], dtype=np.int64)
    have = pick >= 0
    out = {}
    for name, col in table.columns.items():
        v = np.full(frames.shape[0], np.nan)
        v[have] = col[pick[have]]
        out[name] = v
    return out


def viewer_html(
    track: PoseTrack,
    *,
    frames: FrameStrip | None = None,
    diagnostics: FrameTable | None = None,
    errors: FrameTable | None = None,
    title: str = "recogpose track",
    notes: Mapping[str, str] | None = None,
) -> str:
    """The viewer page of a track, as one self-contained HTML document.

    Parameters
    ----------
    track : PoseTrack
    frames : FrameStrip, optional, keyword-only
        Video images (the overlay); the page says "no video" without them.
    diagnostics : FrameTable, optional, keyword-only
        Per-frame diagnostics (``diagnostics.csv``); the track's own ``diagnostics`` otherwise.
    errors : FrameTable, optional, keyword-only
        Per-frame errors against ground truth (``errors.csv``), charted as a second group.
    title : str, keyword-only
    notes : mapping of str to str, optional, keyword-only
        Extra lines for the page's header (e.g. ``{"video": path}``).

    Returns
    -------
    str
    """
    n = len(track)
    if n == 0:
        raise ValueError("the track has no frame to view")
    rows = np.arange(0, n, max(1, math.ceil(n / MAX_SAMPLES)))
    idx = np.asarray(track.frame_index)[rows]
    j3 = np.where(np.asarray(track.valid)[rows, None, None], track.joints_3d[rows], np.nan)
    series = [_series_entry("facing_deg", track.facing_deg[rows], "track")]
    diag = _aligned(diagnostics, idx) if diagnostics is not None else {
        k: np.asarray(v, float)[rows] for k, v in track.diagnostics.items()}
    diag["valid"] = np.asarray(track.valid, float)[rows]
    order = [k for k in _SERIES_LABELS if k in diag] + sorted(k for k in diag if k not in _SERIES_LABELS)
    series += [_series_entry(k, diag[k], "diagnostics") for k in order if k not in _SKIPPED]
    if errors is not None:
        err = _aligned(errors, idx)
        series += [_series_entry(k, err[k], "errors") for k in _SERIES_LABELS if k in err and k != "valid"]
    data = {
        "title": title,
        "notes": dict(notes or {}),
        "fps": float(track.fps),
        "n_frames": n,
        "sample_stride": int(rows[1] - rows[0]) if rows.size > 1 else 1,
        "frames": [int(f) for f in idx],
        "joint_names": list(HUMANEVA_JOINTS),
        "bones": [list(b) for b in SKELETON_BONES],
        "bone_colours": ["#%02x%02x%02x" % _bone_colour(c)[::-1] for _, c in SKELETON_BONES],
        "joints": _joints_b64(j3),
        "series": [s for s in series if s is not None],
        "images": frames.to_json() if frames is not None and frames.images else None,
    }
    blob = json.dumps(data, allow_nan=False, separators=(",", ":")).replace("<", "\\u003c")
    page = (_ASSETS / "view.html").read_text(encoding="utf-8")
    script = (_ASSETS / "view.js").read_text(encoding="utf-8")
    page = page.replace("/*@SCRIPT@*/", script).replace("@TITLE@", html.escape(title)).replace("@SIGNATURE@",
                                                                                                  VIEWER_SIGNATURE)
    return page.replace("@DATA@", blob)  # last: nothing is replaced inside the data


def write_viewer(path, track: PoseTrack, **options) -> Path:
    """Write :func:`viewer_html` of ``track`` to ``path`` atomically; ``options`` as there."""
    write_bytes_atomic(path, viewer_html(track, **options).encode("utf-8"))
    return Path(path)
