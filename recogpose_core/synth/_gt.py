"""Ground truth of a synthetic clip: ``gt.json`` (metadata) + ``gt.npz`` (arrays).

The format is documented in docs/formats.md ("Synthetic ground truth"). Masks are bit-packed
(``np.packbits`` of the row-major flattened mask, big bit order); flow and part ids are stored
only at mask pixels, in row-major order, with CSR offsets per frame.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._errors import InputError
from .._skeleton import HUMANEVA_JOINTS
from .._outdir import write_bytes_atomic
from .._types import Flow, Mask
from ._camera import Camera

__all__ = ["GT_FORMAT", "GT_VERSION", "GroundTruth", "load_ground_truth", "write_ground_truth", "pack_masked"]

GT_FORMAT = "recogpose-synth-gt"
GT_VERSION = 1
_ARRAYS = ("joints_3d", "joints_2d", "canonical_3d", "facing_deg", "masks_packed",
           "fg_offsets", "flow_values", "part_values", "flow_valid")


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of one synthetic clip (section 3: what HumanEva provides for its clips).

    Attributes
    ----------
    directory : Path
        Folder holding ``gt.json``, ``gt.npz`` and the video.
    name : str
    fps : float
    image_size : (int, int)
        ``(width, height)``.
    camera : Camera
        ``K``, ``R``, ``t`` (OpenCV convention, world cm).
    joints_3d : ndarray (F, 15, 3) float64
        HumanEva joints (:data:`~recogpose_core.HUMANEVA_JOINTS`), world cm, y up.
    joints_2d : ndarray (F, 15, 2) float64
        Their projections with ``camera`` (pixels, integer = pixel centre).
    canonical_3d : ndarray (F, 20, 3) float64
        All canonical joints, world cm.
    facing_deg : ndarray (F,) float64
        World facing of the pelvis (yaw, the facing convention of ``_geometry``).
    masks_packed : ndarray (F, ceil(H*W/8)) uint8
        Bit-packed exact foreground masks (use :meth:`mask`).
    fg_offsets : ndarray (F + 1,) int64
        Start of frame ``i``'s foreground pixels in ``flow_values`` / ``part_values``.
    flow_values : ndarray (N, 2) float32
        Exact optical flow at the foreground pixels (row-major), ``Flow`` convention: the
        displacement since the previous frame; zeros in frame 0.
    part_values : ndarray (N,) int8
        Actor part id (:data:`~recogpose_core.synth.ACTOR_PART_NAMES`) at the foreground pixels.
    flow_valid : ndarray (F,) bool
        False for frame 0 (no previous frame).
    video : str
        File name of the video inside ``directory``.
    meta : Mapping
        The rest of ``gt.json`` (resolved spec, clip source, ...).
    """

    directory: Path
    name: str
    fps: float
    image_size: tuple[int, int]
    camera: Camera
    joints_3d: np.ndarray
    joints_2d: np.ndarray
    canonical_3d: np.ndarray
    facing_deg: np.ndarray
    masks_packed: np.ndarray
    fg_offsets: np.ndarray
    flow_values: np.ndarray
    part_values: np.ndarray
    flow_valid: np.ndarray
    video: str
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.joints_3d.shape[0])

    @property
    def video_path(self) -> Path:
        return self.directory / self.video

    def _check(self, i: int) -> int:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for a clip of {len(self)} frames")
        return i % len(self)

    def mask(self, i: int) -> Mask:
        """Exact foreground mask of frame ``i``."""
        i = self._check(i)
        w, h = self.image_size
        m = np.unpackbits(self.masks_packed[i], count=h * w).reshape(h, w).astype(bool)
        return Mask(index=i, mask=m)

    def masks(self) -> np.ndarray:
        """All masks, (F, H, W) bool."""
        w, h = self.image_size
        return np.unpackbits(self.masks_packed, axis=1, count=h * w).reshape(len(self), h, w).astype(bool)

    def _scatter(self, i: int, values: np.ndarray, fill) -> np.ndarray:
        m = self.mask(i).mask
        out = np.full(m.shape + values.shape[1:], fill, dtype=values.dtype)
        out[m] = values[self.fg_offsets[i]:self.fg_offsets[i + 1]]
        return out

    def flow(self, i: int) -> Flow | None:
        """Exact flow from frame ``i - 1`` to ``i`` (None for frame 0); valid on the mask."""
        i = self._check(i)
        if not self.flow_valid[i]:
            return None
        f = self._scatter(i, self.flow_values, 0.0)
        return Flow(index=i, field=f, valid=self.mask(i).mask)

    def part_id(self, i: int) -> np.ndarray:
        """Actor part id per pixel of frame ``i``, (H, W) int16, -1 on background."""
        i = self._check(i)
        return self._scatter(i, self.part_values, -1).astype(np.int16)


def pack_masked(masks: list[np.ndarray], values: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bit-pack masks and gather per-pixel values at their True pixels.

    Parameters
    ----------
    masks : list of (H, W) bool
    values : list of (H, W, ...) arrays

    Returns
    -------
    packed : (F, ceil(H*W/8)) uint8
    offsets : (F + 1,) int64
    gathered : (N, ...) the values at the mask pixels, row-major, frame after frame
    """
    packed = np.stack([np.packbits(m.reshape(-1)) for m in masks])
    counts = [int(m.sum()) for m in masks]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    gathered = np.concatenate([v[m] for m, v in zip(masks, values)])
    return packed, offsets, gathered


def write_ground_truth(directory, *, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write ``gt.npz`` then ``gt.json`` atomically (``gt.json`` last: it marks completion)."""
    d = Path(directory)
    missing = [k for k in _ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"ground truth arrays missing: {missing}")
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(arrays[k]) for k in _ARRAYS})
    write_bytes_atomic(d / "gt.npz", buf.getvalue())
    doc = {"format": GT_FORMAT, "version": GT_VERSION, **meta}
    write_bytes_atomic(d / "gt.json", json.dumps(doc, indent=1).encode("utf-8"))


def load_ground_truth(directory) -> GroundTruth:
    """Load the ground truth of a synthetic clip written by :func:`synthesize_clip`.

    Parameters
    ----------
    directory : str or os.PathLike
        Folder with ``gt.json`` and ``gt.npz``.

    Returns
    -------
    GroundTruth

    Raises
    ------
    InputError
        Missing files, wrong format or version, or arrays of inconsistent shapes.
    """
    d = Path(directory)
    jp, npz = d / "gt.json", d / "gt.npz"
    if not jp.is_file() or not npz.is_file():
        raise InputError(f"{str(d)!r} holds no synthetic ground truth (gt.json + gt.npz); "
                         f"make one with `recogpose synth CLIP.bvh --out {d}`")
    try:
        meta = json.loads(jp.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{str(jp)!r} is not valid JSON ({exc}); regenerate the clip") from None
    if not isinstance(meta, dict) or meta.get("format") != GT_FORMAT:
        raise InputError(f"{str(jp)!r} is not recogpose synthetic ground truth (\"format\" must be {GT_FORMAT!r})")
    if meta.get("version") != GT_VERSION:
        raise InputError(f"{str(jp)!r} has ground-truth version {meta.get('version')!r}; this recogpose reads "
                         f"version {GT_VERSION}: regenerate it with `recogpose synth`")
    try:
        with np.load(npz, allow_pickle=False) as z:
            arr = {k: z[k] for k in _ARRAYS}
        cam = meta["camera"]
        camera = Camera(K=cam["K"], R=cam["R"], t=cam["t"])
        w, h = (int(x) for x in meta["image_size"])
        fps = float(meta["fps"])
        name = str(meta["name"])
        video = str(meta["video"])
    except (KeyError, OSError, ValueError, TypeError) as exc:
        raise InputError(f"ground truth in {str(d)!r} is incomplete or corrupt ({exc!r}); regenerate it") from None
    f = arr["joints_3d"].shape[0]
    nj = len(HUMANEVA_JOINTS)
    expect = {"joints_3d": (f, nj, 3), "joints_2d": (f, nj, 2), "canonical_3d": (f, 20, 3), "facing_deg": (f,),
              "masks_packed": (f, (w * h + 7) // 8), "fg_offsets": (f + 1,), "flow_valid": (f,)}
    for k, shape in expect.items():
        if arr[k].shape != shape:
            raise InputError(f"ground truth in {str(d)!r}: {k} has shape {arr[k].shape}, expected {shape}; regenerate it")
    n = int(arr["fg_offsets"][-1])
    if arr["flow_values"].shape != (n, 2) or arr["part_values"].shape != (n,):
        raise InputError(f"ground truth in {str(d)!r}: flow/part values do not match the masks; regenerate it")
    for v in arr.values():
        v.flags.writeable = False
    return GroundTruth(directory=d, name=name, fps=fps, image_size=(w, h), camera=camera,
                       joints_3d=arr["joints_3d"], joints_2d=arr["joints_2d"], canonical_3d=arr["canonical_3d"],
                       facing_deg=arr["facing_deg"], masks_packed=arr["masks_packed"], fg_offsets=arr["fg_offsets"],
                       flow_values=arr["flow_values"], part_values=arr["part_values"],
                       flow_valid=arr["flow_valid"].astype(bool), video=video, meta=meta)
