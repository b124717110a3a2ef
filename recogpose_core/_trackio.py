"""Reading and writing pose track files (JSON; format in docs/formats.md, "Track file").

A track file is plain JSON that any tool can read without recogpose::

    {"format": "recogpose-track", "version": 1,
     "joint_names": ["pelvis", "thorax", ...],          # the 15 HumanEva joints, in order
     "fps": 60.0,
     "frames": [{"index": 0, "valid": true,
                 "joints_3d": [[x, y, z], ...],          # 15x3 cm, pelvis-relative, camera axes
                 "joints_2d": [[u, v], ...],             # 15x2 px
                 "facing_deg": 12.5,
                 "root_world": [x, y, z],                # optional: pelvis on the ground frame, cm
                 "contact": [false, true]}, ...],        # optional: left, right foot planted
     "skeleton": {"source": "library:cmu_asf", "stature_cm": 172.4,
                  "bone_lengths_cm": {"thorax": 35.9, ...}},  # optional: constant bone lengths
     "extra": {...}}                                     # optional, free-form

Invalid frames have ``"valid": false`` and ``null`` joints (and ``null`` facing).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ._errors import InputError
from ._outdir import write_bytes_atomic
from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = ["TRACK_FORMAT", "TRACK_VERSION", "frame_record", "write_track", "read_track"]

TRACK_FORMAT = "recogpose-track"
TRACK_VERSION = 1


def _rows(a: np.ndarray) -> list:
    return [[float(x) for x in row] for row in a]


def frame_record(track: PoseTrack, i: int) -> dict[str, Any]:
    """Frame ``i`` of a track as a track file's frame (plain JSON: index, valid, joints_3d,
    joints_2d, facing_deg, and root_world and contact where the track has them); also a line
    of ``recogpose track --jsonl``."""
    ok = bool(track.valid[i]) and bool(np.all(np.isfinite(track.joints_3d[i])))
    rec = {
        "index": int(track.frame_index[i]),
        "valid": ok,
        "joints_3d": _rows(track.joints_3d[i]) if ok else None,
        "joints_2d": _rows(track.joints_2d[i]) if ok and np.all(np.isfinite(track.joints_2d[i])) else None,
        "facing_deg": float(track.facing_deg[i]) if ok and math.isfinite(track.facing_deg[i]) else None,
    }
    if track.root_world is not None:
        r = track.root_world[i]
        rec["root_world"] = [float(x) for x in r] if ok and np.all(np.isfinite(r)) else None
    if track.contacts is not None:
        rec["contact"] = [bool(x) for x in track.contacts[i]]
    return rec


def write_track(path, track: PoseTrack, *, extra: Mapping[str, Any] | None = None) -> None:
    """Write a track as a JSON track file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    track : PoseTrack
    extra : mapping, optional
        JSON-serializable metadata stored under ``"extra"`` (e.g. the resolved config).
        ``track.diagnostics`` are stored as ``extra["diagnostics"]`` (name -> list).
    """
    if not isinstance(track, PoseTrack):
        raise TypeError(f"write_track needs a PoseTrack, got {type(track).__name__}")
    frames = [frame_record(track, i) for i in range(len(track))]
    doc: dict[str, Any] = {
        "format": TRACK_FORMAT,
        "version": TRACK_VERSION,
        "joint_names": list(HUMANEVA_JOINTS),
        "fps": float(track.fps),
        "frames": frames,
    }
    if track.skeleton is not None:
        doc["skeleton"] = dict(track.skeleton)
    ext = dict(extra or {})
    if track.diagnostics:
        ext["diagnostics"] = {k: [None if not np.isfinite(x) else float(x) for x in np.asarray(v, float)]
                              for k, v in track.diagnostics.items()}
    if ext:
        doc["extra"] = ext
    try:
        text = json.dumps(doc, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f"cannot write track {str(path)!r}: extra metadata is not plain JSON ({exc})") from None
    write_bytes_atomic(path, text.encode("utf-8"))


def _array(where: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be a {'x'.join(map(str, shape))} list of numbers") from None
    if a.shape != shape:
        raise InputError(f"{where} must be a {'x'.join(map(str, shape))} list of numbers, got shape {a.shape}")
    return a


def read_track(path) -> PoseTrack:
    """Read a JSON track file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    PoseTrack
        Invalid frames have NaN joints and facing. ``extra["diagnostics"]`` series become
        ``diagnostics`` again.

    Raises
    ------
    InputError
        Missing or unreadable file, not JSON, wrong ``format``/``version``/``joint_names``,
        or a frame with missing or malformed fields (the message names the frame).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"track file {str(p)!r} does not exist; write one with `recogpose track` or write_track()")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"track file {str(p)!r} is not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != TRACK_FORMAT:
        raise InputError(f"{str(p)!r} is not a recogpose track file (top-level \"format\" must be {TRACK_FORMAT!r})")
    if doc.get("version") != TRACK_VERSION:
        raise InputError(f"track file {str(p)!r} has version {doc.get('version')!r}; this recogpose reads version "
                         f"{TRACK_VERSION} (re-run the tracker with this version)")
    if list(doc.get("joint_names", [])) != list(HUMANEVA_JOINTS):
        raise InputError(f"track file {str(p)!r}: joint_names must be the 15 HumanEva joints in order: "
                         f"{', '.join(HUMANEVA_JOINTS)}")
    fps = doc.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not fps > 0:
        raise InputError(f"track file {str(p)!r}: \"fps\" must be a positive number, got {fps!r}")
    frames = doc.get("frames")
    if not isinstance(frames, list):
        raise InputError(f"track file {str(p)!r}: \"frames\" must be a list")
    n, nj = len(frames), len(HUMANEVA_JOINTS)
    idx = np.zeros(n, np.int64)
    valid = np.zeros(n, bool)
    j3 = np.full((n, nj, 3), np.nan)
    j2 = np.full((n, nj, 2), np.nan)
    facing = np.full(n, np.nan)
    root = np.full((n, 3), np.nan)
    contacts = np.zeros((n, 2), bool)
    has_root = has_contact = False
    for k, fr in enumerate(frames):
        where = f"track file {str(p)!r}, frames[{k}]"
        if not isinstance(fr, dict) or not isinstance(fr.get("index"), int) or isinstance(fr.get("index"), bool):
            raise InputError(f"{where}: each frame must be an object with an integer \"index\"")
        idx[k] = fr["index"]
        if not isinstance(fr.get("valid"), bool):
            raise InputError(f"{where}: \"valid\" must be true or false")
        if not fr["valid"]:
            continue
        valid[k] = True
        j3[k] = _array(f"{where}.joints_3d", fr.get("joints_3d"), (nj, 3))
        if fr.get("joints_2d") is not None:
            j2[k] = _array(f"{where}.joints_2d", fr.get("joints_2d"), (nj, 2))
        if fr.get("facing_deg") is not None:
            facing[k] = _array(f"{where}.facing_deg", fr.get("facing_deg"), ())
        if "root_world" in fr:
            has_root = True
            if fr["root_world"] is not None:
                root[k] = _array(f"{where}.root_world", fr["root_world"], (3,))
        if "contact" in fr:
            has_contact = True
            c = fr["contact"]
            if not (isinstance(c, list) and len(c) == 2 and all(isinstance(x, bool) for x in c)):
                raise InputError(f"{where}.contact must be two booleans [left, right]")
            contacts[k] = c
    if n > 1 and np.any(np.diff(idx) <= 0):
        raise InputError(f"track file {str(p)!r}: frame indices must be strictly increasing")
    diags = {}
    extra = doc.get("extra")
    if isinstance(extra, dict) and isinstance(extra.get("diagnostics"), dict):
        for name, series in extra["diagnostics"].items():
            arr = np.array([np.nan if x is None else x for x in series], dtype=np.float64) if isinstance(series, list) else None
            if arr is None or arr.shape != (n,):
                raise InputError(f"track file {str(p)!r}: extra.diagnostics[{name!r}] must be a list of {n} numbers")
            diags[name] = arr
    skeleton = doc.get("skeleton")
    if skeleton is not None:
        from ._proportions import BodySkeleton

        try:
            skeleton = BodySkeleton.from_json(skeleton).to_json() if isinstance(skeleton, dict) else None
        except ValueError:
            skeleton = None
        if skeleton is None:
            raise InputError(f"track file {str(p)!r}: \"skeleton\" must be an object with \"source\" and "
                             f"\"bone_lengths_cm\" (a positive length for each joint but the pelvis)")
    return PoseTrack(fps=float(fps), frame_index=idx, valid=valid, joints_3d=j3, joints_2d=j2,
                     facing_deg=facing, diagnostics=diags, root_world=root if has_root else None,
                     contacts=contacts if has_contact else None, skeleton=skeleton)
