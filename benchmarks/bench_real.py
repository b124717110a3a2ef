"""Real footage: the right person, coverage, facing and 2D agreement without 3D truth.

Writes docs/bench/real.md and contact sheets docs/bench/real_<clip>.jpg (JPEG: a photographic grid, a fifth of the PNG).

Clips (``CLIPS``; each one's source and licence in the fragment; a clip whose file is absent
is skipped, so research-only footage can sit outside the repository):

- ``sports2d_demo``: ``/work/shared/data/video/real/sports2d_demo.mp4`` (BSD-3-Clause), a
  woman walking right to left in profile, a man doing jumping jacks on a box in the upper
  left, swaying trees, sun flare. Annotated by eye (``WALKER``): her box centre and height at
  key frames, the frames she is in view and wholly in view.
- ``vtest``: ``/work/shared/data/video/vtest.avi`` (OpenCV sample, Apache-2.0/BSD-3), a busy
  street seen from above, pedestrians 70-90 px tall; no annotation: the people found and the
  default target's statuses.

Each clip is tracked at a working size (frames scaled by ``scale`` with INTER_AREA into a
lossless FFV1 file in the cache; the demo at half size, 884x497) with the default preset
``recogpose`` (target selection by the default rule), with ``howe2008`` (the paper: whole
mask; facing only), and with ``--all-people``. Measures:

- on the right person: valid frames whose pelvis lies within half a body height of the
  annotated walker (horizontally) and vertically inside her box; valid frames outside the
  frames she is in view;
- coverage: valid frames among those where she is wholly in view;
- facing: the walker is in profile, so her facing is -90 degrees when she travels image-left
  and +90 when image-right (the sign from the annotated travel); the share of valid frames
  within 45 degrees and the median absolute difference, for both presets;
- 2D agreement (optional: ``--reference-python PY``, an interpreter with MediaPipe, the
  ``bench-real`` extra): MediaPipe Pose on crops around the annotated walker (1.4 body
  heights square); per frame the mean distance over the 12 limb joints (shoulders, elbows,
  wrists, hips, knees, ankles) in body heights (the annotated height), as the joints are named
  and with left and right swapped (the better of the two, as a mirror-insensitive figure),
  and per frame which naming agrees best (as named, legs exchanged, arms exchanged, both);
  reference failures (no person, or mean visibility < 0.5) are left out and marked on the
  contact sheet.
- false foreground on frames with nobody in them (the demo's frames before the walker
  enters, with the man on the box left out by his annotated region): the segmenter's
  foreground fraction of the image there, for ``recogpose`` and ``howe2008`` segmenter params.

Usage::

    nice -n 10 python benchmarks/bench_real.py --cache /work/cache-real --library LIB \\
        [--reference-python /path/to/venv/bin/python] [--rerun] [--clips sports2d_demo,vtest]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from recogpose_core import Mask, Segmenter
from recogpose_core.library import PoseLibrary
from recogpose_core.io import write_bytes_atomic, write_figure_atomic
from recogpose_core.io import WorkingScale, read_video, video_info, working_shape
from recogpose_registry._assemble import build_pipeline
from recogpose_registry._catalog import load_catalog
from recogpose_registry._config import _resolve_extends, load_preset, loads_toml, parse_config, resolve_config
from recogpose_plugins.chaining._side_cue import edge_order_score, edge_sample, polyline_nearest
from recogpose_registry._tracking import run_people, run_tracking

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking import config_key  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "bench"
JOINTS = ["pelvis", "thorax", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow",
          "r_wrist", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle"]
LIMBS = ["l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist",
         "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle"]
# MediaPipe Pose landmark of each limb joint (the person's own left and right)
MP_INDEX = {"l_shoulder": 11, "r_shoulder": 12, "l_elbow": 13, "r_elbow": 14, "l_wrist": 15, "r_wrist": 16,
            "l_hip": 23, "r_hip": 24, "l_knee": 25, "r_knee": 26, "l_ankle": 27, "r_ankle": 28}
SWAP = {j: (j.replace("l_", "r_") if j.startswith("l_") else j.replace("r_", "l_")) for j in LIMBS}


@dataclass(frozen=True)
class Walker:
    """An annotated walker (full-resolution pixels of the source video).

    keys : ((frame, cx, cy, height), ...)
        Box centre and height at key frames, linearly interpolated between them.
    in_view : (first, last)
        Frames with any part of her in view.
    whole : ((first, last), ...)
        Frames where she is wholly in view (clear of the border and of occluders).
    """

    keys: tuple
    in_view: tuple
    whole: tuple

    def at(self, frame: float) -> tuple[float, float, float]:
        k = np.array(self.keys, float)
        return tuple(float(np.interp(frame, k[:, 0], k[:, c])) for c in (1, 2, 3))

    def travel(self, frame: float) -> float:
        """Horizontal velocity (px per frame) of the annotation at ``frame``."""
        a, b = self.at(frame - 1)[0], self.at(frame + 1)[0]
        return (b - a) / 2.0

    def wholly(self, frame: int) -> bool:
        return any(a <= frame <= b for a, b in self.whole)


@dataclass(frozen=True)
class RealClip:
    name: str
    path: Path
    source: str
    licence: str
    scale: float = 1.0
    walker: Walker | None = None
    empty_frames: tuple | None = None  # frames with nobody in view but the excluded region
    exclude_box: tuple | None = None   # (x0, y0, x1, y1) full-res region left out of the false-foreground measure
    max_frames: int | None = None      # the first frames only (time on this shared machine)
    presets: tuple = ("recogpose", "howe2008")
    track_people: bool = True          # --all-people: track every person (else only link and count them)
    people_in_view: str | None = None  # the people really in view, counted by eye on the people sheet


# The walker of the demo clip, full-resolution pixels. Her blob's box in the clean frames 85-178
# (segmenter masks at half size, checked by eye on the frames) lies on a straight line: centre
# x = 1194 - 10.44 (frame - 85), y = 726, height 410-422 (head at y 520, feet at 930). Her first
# parts emerge from behind the tree trunks at the right edge in frame 35, her back clears the
# trunk at frame 67, she touches the left border at frame 186 and is gone after frame 200.
DEMO_WALKER = Walker(keys=((35, 1716.0, 726.0, 410.0), (85, 1194.0, 726.0, 408.0), (178, 223.0, 729.0, 422.0),
                           (200, -7.0, 729.0, 422.0)),
                     in_view=(35, 200), whole=((67, 185),))

CLIPS = [
    RealClip("sports2d_demo", Path("/work/shared/data/video/real/sports2d_demo.mp4"),
             "Sports2D 0.8.34 demo clip (PyPI `Sports2D/Demo/demo.mp4`, repository davidpagnon/Sports2D)",
             "BSD-3-Clause, Copyright (c) 2022 perfanalytics", scale=0.5, walker=DEMO_WALKER,
             empty_frames=(0, 34), exclude_box=(480, 0, 740, 470), presets=("recogpose", "recogpose-side", "howe2008"),
             people_in_view="2, by eye on the frames (the walker; the man on the box, who flips off it at frame "
                            "184 and walks off right)"),
    RealClip("vtest", Path("/work/shared/data/video/vtest.avi"),
             "OpenCV sample video (Debian opencv-doc 4.6.0, examples/data/vtest.avi)",
             "Apache-2.0 and BSD-3-Clause (OpenCV)", scale=1.0, max_frames=300, presets=("recogpose",),
             track_people=False,
             people_in_view="not counted over the clip; on frames 0 / 100 / 200 / 299, 3 / 6 / 7 / 6 people in view "
                            "against 3 / 5 / 6 / 5 people tracks there (by eye on the full frames): two people walking "
                            "side by side are one blob and one track, and one passing behind the lamp post is hidden"),
]



def _write_sheet(tiles: list, path, *, cols: int = 4):
    """Tiles of one size as a JPEG contact sheet, ``cols`` per row (blank tiles pad the last)."""
    tiles = list(tiles)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    grid = cv2.vconcat([cv2.hconcat(tiles[i:i + cols]) for i in range(0, len(tiles), cols)])
    ok, buf = cv2.imencode(".jpg", grid, [cv2.IMWRITE_JPEG_QUALITY, 85])
    write_bytes_atomic(path, buf.tobytes())
    return path

def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime + c.ru_utime + c.ru_stime


def prepare(clip: RealClip, cache: Path) -> Path:
    """The clip at its working size (lossless FFV1 in the cache), or the file itself at scale 1."""
    if clip.scale == 1.0:
        return clip.path
    out = cache / "bench_real" / f"{clip.name}_x{clip.scale:g}.mkv"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.mkv")
    cap = cv2.VideoCapture(str(clip.path))
    fps = cap.get(cv2.CAP_PROP_FPS)
    vw = None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        img = cv2.resize(img, None, fx=clip.scale, fy=clip.scale, interpolation=cv2.INTER_AREA)
        if vw is None:
            vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"FFV1"), fps, (img.shape[1], img.shape[0]))
        vw.write(img)
    cap.release()
    vw.release()
    os.replace(tmp, out)
    return out


VARIANTS = {"recogpose-side": 'extends = "recogpose"\n[chainer]\nside_cue = true\nside_cue_model = "lines"\n',
            "recogpose-sidefit": 'extends = "recogpose"\n[chainer]\nside_cue = true\nside_cue_model = "fitted"\n',
            "recogpose-noside": 'extends = "recogpose"\n[chainer]\nside_cue = false\n',
            "recogpose-sidelegs": 'extends = "recogpose"\n[chainer]\nside_cue = true\nside_cue_arms = false\n'}
"""Runs that are a preset with one change (a name of ``--presets``): the TOML of each."""


def _config(preset: str):
    if preset not in VARIANTS:
        return load_preset(preset)
    data = loads_toml(VARIANTS[preset], source=f"variant {preset}")
    data = _resolve_extends(data, source=f"variant {preset}", base_dir=None, chain=(f"variant:{preset}",),
                            default_parent=None)
    return parse_config(data, source=f"variant {preset}")


def pipeline(preset: str):
    catalog = load_catalog()
    cfg = resolve_config(_config(preset), catalog)
    return build_pipeline(cfg, catalog)


def preset_config(preset: str):
    """The preset's (or variant's) resolved config (what :func:`pipeline` builds)."""
    return resolve_config(_config(preset), load_catalog())


_DIGESTS: dict = {}


def source_digest(*parts: str) -> str:
    """SHA-256 (16 hex digits) of the project's source under ``parts`` (folders or files
    relative to the repository root: every ``.py`` and ``.toml``, by path and content), so
    cached results are never read after the code that made them changed."""
    if parts not in _DIGESTS:
        h = hashlib.sha256()
        for part in parts:
            root = ROOT / part
            files = [root] if root.is_file() else sorted(f for f in root.rglob("*") if f.suffix in (".py", ".toml"))
            for f in files:
                h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
        _DIGESTS[parts] = h.hexdigest()[:16]
    return _DIGESTS[parts]


# what a result depends on: the segmenter's masks on the segmentation code and the frame
# reading/scaling; a track on every package of the project
MASK_SOURCES = ("plugins/segmentation", "recogpose_core/_video.py", "recogpose_core/_types.py",
                "recogpose_core/_stages.py")
TRACK_SOURCES = ("recogpose_core", "plugins", "registry")


class CachedSegmenter(Segmenter):
    """The preset's segmenter, its masks of one video computed once and kept in the cache.

    Every run of a clip with the same segmenter params (tracking, ``--all-people``, the false
    foreground) replays the same masks; ``params`` are the real segmenter's (its ``target``
    table included), so the tracking is exactly the preset's. Like ``track_frames``, it segments
    frames above the segmenter's ``max_pixels`` at the working size; masks are handed out at the
    size of the frames asked for (the working size inside ``track_frames``, the video's size,
    nearest neighbour, for the measures that read the masks directly).
    """

    name = "cached"

    def __init__(self, real: Segmenter, video: Path, cache: Path, *, rerun: bool, max_frames: int | None = None):
        self.params = real.params
        self._real = real
        self.max_frames = max_frames
        key = hashlib.sha256(("working size " + real.name + real.params.model_dump_json(exclude={"target"}) + str(max_frames)
                              + source_digest(*MASK_SOURCES)).encode()).hexdigest()[:12]
        self.path = cache / "bench_real" / "masks" / f"{Path(video).stem}_{key}.npz"
        self.seconds = (float("nan"), float("nan"))
        if rerun and self.path.is_file() and self.path not in _FRESH:
            self.path.unlink()
        self.video = video

    def _compute(self):
        t0, c0 = time.perf_counter(), _cpu()
        info = video_info(self.video)
        size = (info.height, info.width)
        scale = WorkingScale(size, working_shape(size, getattr(self.params, "max_pixels", None)))
        frames = (scale.frame(fr) for fr in read_video(self.video, max_frames=self.max_frames))
        masks = [np.packbits(m.mask) for m in self._real.segment(frames)]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(self.path, packed=np.stack(masks), shape=np.array(scale.working), video_shape=np.array(size),
                 wall=time.perf_counter() - t0, cpu=_cpu() - c0)
        _FRESH.add(self.path)

    def segment(self, frames, *, background=None):
        if not self.path.is_file():
            self._compute()
        z = np.load(self.path)
        h, w = (int(v) for v in z["shape"])
        self.seconds = (float(z["wall"]), float(z["cpu"]))
        packed = z["packed"]
        scale = WorkingScale(tuple(int(v) for v in z["video_shape"]), (h, w))
        for fr in frames:
            m = np.unpackbits(packed[fr.index], count=h * w).reshape(h, w).astype(bool)
            yield Mask(index=fr.index, mask=m if fr.shape == (h, w) else scale.mask(m))


_FRESH: set = set()


def cached_pipeline(preset: str, video: Path, cache: Path, *, rerun: bool, max_frames: int | None = None):
    """The preset's pipeline with its segmenter's masks of ``video`` cached (:class:`CachedSegmenter`)."""
    pipe = pipeline(preset)
    return dataclasses.replace(pipe, segmenter=CachedSegmenter(pipe.segmenter, video, cache, rerun=rerun,
                                                               max_frames=max_frames))


@dataclass
class Run:
    out: Path
    timing: dict


def track_key(clip: RealClip, video: Path, preset: str, library: PoseLibrary, *, all_people: bool) -> str:
    """Everything a cached track depends on: the preset's resolved config, the video and the
    frames tracked, the library (its manifest), ``--all-people`` and the project's source."""
    manifest = json.dumps(dict(library.manifest), sort_keys=True, default=str).encode()
    extra = (f"all={all_people} max_frames={clip.max_frames} code={source_digest(*TRACK_SOURCES)} "
             f"library={hashlib.sha256(manifest).hexdigest()[:16]}")
    return config_key(preset_config(preset), video, extra=extra)


def track(clip: RealClip, video: Path, preset: str, library: PoseLibrary, cache: Path, *, rerun: bool,
          all_people: bool = False) -> Run:
    """Track the clip with the preset (``--all-people`` with ``all_people``), cached under
    ``<cache>/bench_real/<clip>/<preset>[_all]_<key>`` (:func:`track_key`): a result is read
    only when nothing it depends on has changed."""
    tag = f"{preset}{'_all' if all_people else ''}_{track_key(clip, video, preset, library, all_people=all_people)}"
    out = cache / "bench_real" / clip.name / tag
    done = out / "timing.json"
    if done.is_file() and not rerun:
        return Run(out, json.loads(done.read_text()))
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    pipe = cached_pipeline(preset, video, cache, rerun=rerun, max_frames=clip.max_frames)
    t0, c0 = time.perf_counter(), _cpu()
    kw = dict(progress=False, overlay=True, viewer=False, max_frames=clip.max_frames)
    if all_people:
        run_people(video, pipe, library, out, **kw)
    else:
        run_tracking(video, pipe, library, out, **kw)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    timing = {"wall": wall, "cpu": cpu, "load": os.getloadavg()[0],
              "segment_wall": pipe.segmenter.seconds[0], "segment_cpu": pipe.segmenter.seconds[1]}
    done.write_text(json.dumps(timing))
    return Run(out, timing)


def read_track(folder: Path):
    doc = json.loads((folder / "track.json").read_text())
    with open(folder / "diagnostics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return doc, rows


def on_walker(doc, walker: Walker, scale: float) -> dict:
    """Right-person and coverage measures of one track against the annotation."""
    valid = [f for f in doc["frames"] if f["valid"]]
    right, outside, wrong = 0, 0, []
    for f in valid:
        i = f["index"]
        if not walker.in_view[0] <= i <= walker.in_view[1]:
            outside += 1
            wrong.append(i)
            continue
        cx, cy, hh = (v * scale for v in walker.at(i))
        px, py = f["joints_2d"][0]
        if abs(px - cx) <= 0.5 * hh and abs(py - cy) <= 0.5 * hh:
            right += 1
        else:
            wrong.append(i)
    whole = [i for i in range(len(doc["frames"])) if walker.wholly(i)]
    covered = sum(1 for i in whole if doc["frames"][i]["valid"])
    return {"n_valid": len(valid), "right": right, "outside": outside, "wrong": wrong,
            "whole": len(whole), "covered": covered}


def facing(doc, walker: Walker) -> dict:
    errs = []
    for f in doc["frames"]:
        if not f["valid"] or f["facing_deg"] is None:
            continue
        i = f["index"]
        if not walker.in_view[0] <= i <= walker.in_view[1]:
            continue
        v = walker.travel(i)
        if abs(v) < 1e-6:
            continue
        want = -90.0 if v < 0 else 90.0
        errs.append(abs((f["facing_deg"] - want + 180.0) % 360.0 - 180.0))
    e = np.array(errs)
    return {"n": len(e), "within45": float(np.mean(e <= 45)) if len(e) else float("nan"),
            "median": float(np.median(e)) if len(e) else float("nan"),
            "bias": float("nan")}


def _reference_npz(python: str, video, boxes: dict, folder: Path, stem: str, *, rerun: bool):
    """``_pose_reference.py`` run under ``python`` on the crops ``boxes`` ({frame: [x0, y0, x1, y1]})
    of ``video``, cached as ``folder/<stem>_<key>.npz``, keyed by the crops, the reference script and
    the video (path and size). Returns the loaded npz."""
    key = hashlib.sha256((json.dumps(boxes) + source_digest("benchmarks/_pose_reference.py") + str(video)
                          + str(Path(video).stat().st_size)).encode()).hexdigest()[:12]
    out = folder / f"{stem}_{key}.npz"
    if rerun or not out.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        bpath = out.with_suffix(".boxes.json")
        bpath.write_text(json.dumps(boxes))
        res = subprocess.run([python, str(Path(__file__).with_name("_pose_reference.py")), str(video), str(bpath),
                              str(out)], capture_output=True, text=True)
        if res.returncode != 0:
            raise SystemExit(f"reference detector failed: {res.stderr.strip().splitlines()[-1:]}")
    return np.load(out)


def reference(clip: RealClip, video: Path, python: str | None, cache: Path, *, rerun: bool) -> dict | None:
    """MediaPipe landmarks on crops around the annotated walker: {frame: (33x2, 33 vis)}."""
    if python is None or clip.walker is None:
        return None
    boxes = {}
    w = clip.walker
    for i in range(w.in_view[0], w.in_view[1] + 1):
        cx, cy, hh = (v * clip.scale for v in w.at(i))
        half = 0.7 * hh
        boxes[i] = [cx - half, cy - half, cx + half, cy + half]
    z = _reference_npz(python, video, boxes, cache / "bench_real" / clip.name, "reference", rerun=rerun)
    return {int(i): (z["landmarks"][k], z["visibility"][k]) for k, i in enumerate(z["frames"])}


def agreement(doc, ref: dict, walker: Walker, scale: float) -> dict:
    """Per-frame 2D distance (body heights) between the track and the reference, limb joints."""
    strict, mirror, hips, failed, per = [], [], [], [], {}
    sides = {"none": 0, "legs": 0, "arms": 0, "both": 0}
    idx = {j: JOINTS.index(j) for j in JOINTS}
    for f in doc["frames"]:
        i = f["index"]
        if i not in ref or not walker.wholly(i):
            continue
        lm, vis = ref[i]
        mp = np.array([lm[MP_INDEX[j]] for j in LIMBS])
        if not np.isfinite(mp).all() or np.mean([vis[MP_INDEX[j]] for j in LIMBS]) < 0.5:
            failed.append(i)
            continue
        if not f["valid"]:
            continue
        hh = walker.at(i)[2] * scale
        j2 = np.array(f["joints_2d"])
        ours = np.array([j2[idx[j]] for j in LIMBS])
        swapped = np.array([j2[idx[SWAP[j]]] for j in LIMBS])
        d1 = np.linalg.norm(ours - mp, axis=1) / hh
        d2 = np.linalg.norm(swapped - mp, axis=1) / hh
        e1, e2 = d1.mean(), d2.mean()
        strict.append(e1)
        mirror.append(min(e1, e2))
        # which sides agree best: as named, legs exchanged, arms exchanged, or both
        arm = np.array([j.split("_")[1] in ("shoulder", "elbow", "wrist") for j in LIMBS])
        by = {"none": e1, "legs": np.where(arm, d1, d2).mean(), "arms": np.where(arm, d2, d1).mean(), "both": e2}
        sides[min(by, key=by.get)] += 1
        mid_ref = (lm[23] + lm[24]) / 2.0
        mid_ours = (j2[idx["l_hip"]] + j2[idx["r_hip"]]) / 2.0
        hips.append((mid_ref[1] - mid_ours[1]) / hh)  # > 0: our hips sit higher than the reference's
        per[i] = e1
    f = lambda a: float(np.mean(a)) if a else float("nan")
    m = lambda a: float(np.median(a)) if a else float("nan")
    return {"n": len(strict), "strict_mean": f(strict), "strict_median": m(strict), "mirror_mean": f(mirror),
            "mirror_median": m(mirror), "hip_high": m(hips), "failed": failed, "per_frame": per,
            "sides": sides}


ARM = np.array([j.split("_")[1] in ("shoulder", "elbow", "wrist") for j in LIMBS])
LEG_FLIP = [LIMBS.index(j) for j in ("l_knee", "l_ankle", "r_knee", "r_ankle")]
ARM_FLIP = [LIMBS.index(j) for j in ("l_elbow", "l_wrist", "r_elbow", "r_wrist")]


def _group_sides(d1: np.ndarray, d2: np.ndarray, *, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, whether the legs' and the arms' sides are better exchanged (by more than ``margin``).

    d1, d2 : (F, 12) distances of the 12 limb joints as named and with left and right exchanged.
    Returns (legs (F,) bool, arms (F,) bool).
    """
    legs = d2[:, ~ARM].mean(1) < d1[:, ~ARM].mean(1) - margin
    arms = d2[:, ARM].mean(1) < d1[:, ARM].mean(1) - margin
    return legs, arms


def _flips(P: np.ndarray, frames: np.ndarray, scale: np.ndarray, cols, *, margin: float = 0.05) -> np.ndarray:
    """Frames where a 2D skeleton's left and right limbs change places from the frame before.

    P : (F, 12, 2) limb joints (LIMBS order), frames (F,) their indices, scale (F,) body heights in
    pixels, cols: the four joints compared (knees and ankles, or elbows and wrists: l, l, r, r).
    A frame flips when matching its left joints to the previous frame's right ones (and the right
    to the left) moves them less, by more than ``margin`` body heights summed, than keeping their
    names: a jump of one limb onto the other's place. Only successive frames count.
    Returns (F,) bool.
    """
    out = np.zeros(len(P), bool)
    l, r = cols[:2], cols[2:]
    for k in range(1, len(P)):
        if frames[k] != frames[k - 1] + 1:
            continue
        a, b = P[k - 1], P[k]
        keep = np.linalg.norm(b[l] - a[l], axis=1).sum() + np.linalg.norm(b[r] - a[r], axis=1).sum()
        swap = np.linalg.norm(b[l] - a[r], axis=1).sum() + np.linalg.norm(b[r] - a[l], axis=1).sum()
        out[k] = swap < keep - margin * scale[k]
    return out


def suite_reference(root: Path, python: str, cache: Path, *, rerun: bool) -> list[dict]:
    """MediaPipe on the rendered suite, against the truth: its joint definitions and its sides.

    Each clip of ``root`` (``recogpose synth --suite``) is run through ``_pose_reference.py`` on
    crops of 1.4 body heights around the true silhouette's box (as :func:`reference` does around
    the annotated walker). Returns per clip: name, frames, the reference's limb joints (F, 12, 2),
    their visibility (F, 12), the true 2D limb joints (F, 12, 2) and the silhouette height (F,) px.
    """
    from recogpose_core.synth import load_ground_truth

    items = []
    for d in sorted(x for x in root.iterdir() if (x / "gt.json").is_file()):
        gt = load_ground_truth(d)
        boxes, heights = {}, {}
        for i in range(len(gt)):
            m = gt.mask(i).mask
            ys, xs = np.nonzero(m)
            if len(ys) < 50:
                continue
            hh = float(ys.max() - ys.min() + 1)
            cx, cy, half = (xs.min() + xs.max()) / 2.0, (ys.min() + ys.max()) / 2.0, 0.7 * hh
            boxes[i], heights[i] = [float(cx - half), float(cy - half), float(cx + half), float(cy + half)], hh
        z = _reference_npz(python, gt.video_path, boxes, cache / "bench_real" / "suite_reference", d.name, rerun=rerun)
        fr = z["frames"]
        mp = z["landmarks"][:, [MP_INDEX[j] for j in LIMBS]]
        vis = z["visibility"][:, [MP_INDEX[j] for j in LIMBS]]
        truth = gt.joints_2d[fr][:, [JOINTS.index(j) for j in LIMBS]]
        items.append({"name": d.name, "frames": fr, "mp": mp, "vis": vis, "truth": truth,
                      "height": np.array([heights[int(i)] for i in fr])})
    return items


def suite_reference_stats(items: list[dict]) -> dict:
    """MediaPipe against the truth on the rendered suite (:func:`suite_reference`), in body heights.

    Returns per clip and pooled: frames compared, the mean limb-joint distance as named and with
    each limb group's sides chosen per frame, the share of frames whose legs (arms) it names the
    other way round by more than 0.02 body heights, the frames where it flips (:func:`_flips`),
    and pooled per joint the median offset (x, y) of the reference from the true joint (x signed
    toward the direction of travel, y down): the two joint definitions' difference.
    """
    rows, offs = [], []
    for it in items:
        ok = np.isfinite(it["mp"]).all(axis=(1, 2)) & (it["vis"].mean(1) >= 0.5)
        mp, tr, hh, fr = it["mp"][ok], it["truth"][ok], it["height"][ok], it["frames"][ok]
        sw = mp[:, [LIMBS.index(SWAP[j]) for j in LIMBS]]
        d1 = np.linalg.norm(mp - tr, axis=2) / hh[:, None]
        d2 = np.linalg.norm(sw - tr, axis=2) / hh[:, None]
        legs, arms = _group_sides(d1, d2, margin=0.02)
        best = np.where(np.where(ARM[None], arms[:, None], legs[:, None]), d2, d1)
        pick = np.where(np.where(ARM[None], arms[:, None], legs[:, None])[..., None], sw, mp)
        pelvis = tr[:, [LIMBS.index("l_hip"), LIMBS.index("r_hip")]].mean(1)
        travel = np.sign(np.polyfit(np.arange(len(pelvis)), pelvis[:, 0], 1)[0]) if len(pelvis) > 1 else 1.0
        o = (pick - tr) / hh[:, None, None]
        o[..., 0] *= travel if travel != 0 else 1.0
        offs.append(o)
        rows.append({"name": it["name"], "n": int(ok.sum()), "failed": int((~ok).sum()), "named": float(d1.mean()),
                     "best": float(best.mean()), "legs": float(legs.mean()), "arms": float(arms.mean()),
                     "flips_legs": int(_flips(mp, fr, hh, LEG_FLIP).sum()),
                     "flips_arms": int(_flips(mp, fr, hh, ARM_FLIP).sum())})
    o = np.concatenate(offs) if offs else np.zeros((0, 12, 2))
    return {"clips": rows, "offset": np.median(o, axis=0) if len(o) else np.zeros((12, 2))}


@dataclass(frozen=True)
class Breakdown:
    """Where the 2D disagreement with the reference comes from (:func:`error_breakdown`).

    Attributes
    ----------
    frames : ndarray (F,) int
    named, sides, defined, residual : ndarray (F, 12)
        Per frame and limb joint, body heights: as named; with each limb group's sides chosen
        per frame; then with the reference's joint-definition offset (measured on the suite)
        taken off; then with this clip's own remaining median offset taken off as well.
    legs, arms : ndarray (F,) bool
        The reference names the legs (arms) the other way round (by more than the margin).
    ref_flips, our_flips : ndarray (F,) bool
        Frames where the reference's (the track's) legs or arms jump onto each other's place.
    visibility : ndarray (F, 12)
        The reference's visibility of each limb joint.
    clip_offset : ndarray (12, 2)
        The median offset left after the definition offset (x toward travel, y down), body heights.
    """

    frames: np.ndarray
    named: np.ndarray
    sides: np.ndarray
    defined: np.ndarray
    residual: np.ndarray
    legs: np.ndarray
    arms: np.ndarray
    ref_flips: np.ndarray
    our_flips: np.ndarray
    visibility: np.ndarray
    clip_offset: np.ndarray


def error_breakdown(doc, ref: dict, walker: Walker, scale: float, definition: np.ndarray, *,
                    margin: float = 0.02) -> Breakdown:
    """Split the 2D disagreement of a track with the reference (as :func:`agreement` measures it)
    into side swaps, the reference's joint definitions, a constant offset and the rest.

    Parameters
    ----------
    definition : ndarray (12, 2)
        The reference's median offset from the true joints on the rendered suite
        (:func:`suite_reference_stats`), x toward the direction of travel, y down, body heights.
    margin : float
        A limb group counts as exchanged only when that brings it closer by more than this
        (body heights, mean over the group), so the reference's noise is not counted as swaps.
    """
    idx = {j: JOINTS.index(j) for j in JOINTS}
    fr, H, O, S, M, V = [], [], [], [], [], []
    for f in doc["frames"]:
        i = f["index"]
        if i not in ref or not walker.wholly(i) or not f["valid"]:
            continue
        lm, vis = ref[i]
        mp = np.array([lm[MP_INDEX[j]] for j in LIMBS])
        if not np.isfinite(mp).all() or np.mean([vis[MP_INDEX[j]] for j in LIMBS]) < 0.5:
            continue
        j2 = np.array(f["joints_2d"])
        fr.append(i)
        H.append(walker.at(i)[2] * scale)
        O.append([j2[idx[j]] for j in LIMBS])
        S.append([j2[idx[SWAP[j]]] for j in LIMBS])
        M.append(mp)
        V.append([vis[MP_INDEX[j]] for j in LIMBS])
    fr, H, O, S, M, V = (np.asarray(a, float) for a in (fr, H, O, S, M, V))
    d1 = np.linalg.norm(O - M, axis=2) / H[:, None]
    d2 = np.linalg.norm(S - M, axis=2) / H[:, None]
    legs, arms = _group_sides(d1, d2, margin=margin)
    choose = np.where(ARM[None], arms[:, None], legs[:, None])
    pick = np.where(choose[..., None], S, O)
    travel = np.array([walker.travel(i) for i in fr])
    sign = np.where(travel < 0, -1.0, 1.0)
    off = (M - pick) / H[:, None, None]  # the reference's joints from ours, x toward travel, y down
    off[..., 0] *= sign[:, None]
    sides = np.linalg.norm(off, axis=2)
    defined = np.linalg.norm(off - definition[None], axis=2)
    clip_offset = np.median(off - definition[None], axis=0)
    residual = np.linalg.norm(off - definition[None] - clip_offset[None], axis=2)
    fi = fr.astype(int)
    ref_flips = _flips(M, fi, H, LEG_FLIP) | _flips(M, fi, H, ARM_FLIP)
    our_flips = _flips(O, fi, H, LEG_FLIP) | _flips(O, fi, H, ARM_FLIP)
    return Breakdown(frames=fi, named=d1, sides=sides, defined=defined, residual=residual, legs=legs, arms=arms,
                     ref_flips=ref_flips, our_flips=our_flips, visibility=V, clip_offset=clip_offset)


def breakdown_lines(bd: Breakdown, suite: dict | None) -> list[str]:
    """The breakdown's tables (markdown lines)."""
    n = len(bd.frames)
    leg_gain = (bd.named - bd.sides)[:, ~ARM].sum() / (12 * n)
    arm_gain = (bd.named - bd.sides)[:, ARM].sum() / (12 * n)
    on_flip = bd.ref_flips & (bd.legs | bd.arms)
    lines = ["| stage | mean over the 12 limb joints, body heights |", "|---|---|",
             f"| as named (the page's figure) | {bd.named.mean():.3f} |",
             f"| legs' sides taken as the reference has them, on the {int(bd.legs.sum())} frames where that is closer by "
             f"more than 0.02 | {(bd.named.mean() - leg_gain):.3f} (legs' share {leg_gain:.3f}) |",
             f"| arms' sides too, on {int(bd.arms.sum())} frames | {bd.sides.mean():.3f} (arms' share {arm_gain:.3f}) |",
             f"| the reference's joint definitions taken off (its median offset from the truth on the rendered suite) | "
             f"{bd.defined.mean():.3f} |",
             f"| this clip's remaining constant offset taken off too (median per joint) | {bd.residual.mean():.3f} |", "",
             f"Frames where the reference's own legs or arms jump onto each other's place from the frame before (its "
             f"side flips): {int(bd.ref_flips.sum())} of {n}, of them {int(on_flip.sum())} among the frames whose sides "
             f"are counted as exchanged above; the track's own flips: {int(bd.our_flips.sum())}.", "",
             "| joint | as named | sides chosen | definitions off | constant off | remaining offset x, y (toward travel, down) "
             "| reference visibility |", "|---|---|---|---|---|---|---|"]
    for k, j in enumerate(LIMBS):
        lines.append(f"| {j} | {bd.named[:, k].mean():.3f} | {bd.sides[:, k].mean():.3f} | {bd.defined[:, k].mean():.3f} | "
                     f"{bd.residual[:, k].mean():.3f} | {bd.clip_offset[k, 0]:+.3f}, {bd.clip_offset[k, 1]:+.3f} | "
                     f"{bd.visibility[:, k].mean():.2f} |")
    lines.append("")
    if suite is not None:
        lines += ["The reference on the rendered suite against the truth (`suite_reference_stats`; crops of 1.4 body "
                  "heights around the true silhouette; legs / arms *named the other way*: the exchange is closer to "
                  "the truth by more than 0.02 body heights):", "",
                  "| clip | frames | failures | mean as named | sides chosen | legs named the other way | arms | its "
                  "leg / arm flips |", "|---|---|---|---|---|---|---|---|"]
        for r in suite["clips"]:
            lines.append(f"| {r['name']} | {r['n']} | {r['failed']} | {r['named']:.3f} | {r['best']:.3f} | "
                         f"{r['legs']:.2f} | {r['arms']:.2f} | {r['flips_legs']} / {r['flips_arms']} |")
        lines += ["", "Its joint definitions against ours (median offset of its joint from the true one, body heights, "
                  "x toward travel, y down): " + ", ".join(f"{j} {o[0]:+.3f}, {o[1]:+.3f}"
                                                          for j, o in zip(LIMBS, suite["offset"])) + ".", ""]
    return lines


def breakdown_figure(bd: Breakdown, path: Path) -> Path:
    """Per frame: the disagreement as named, with sides chosen, and what is left; exchanged and flipped frames marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    f = bd.frames
    ax[0].plot(f, bd.named.mean(1), ".-", label="as named")
    ax[0].plot(f, bd.sides.mean(1), ".-", label="sides as the reference's")
    ax[0].plot(f, bd.residual.mean(1), ".-", label="definitions and constant offset off")
    ax[0].axhline(0.08, color="k", lw=0.8, ls="--", label="target 0.08")
    for k, (m, c, y) in enumerate(((bd.legs, "tab:red", -0.01), (bd.arms, "tab:purple", -0.02))):
        ax[0].plot(f[m], np.full(m.sum(), y), "|", color=c, ms=8, label=("legs" if k == 0 else "arms") + " exchanged")
    ax[0].plot(f[bd.ref_flips], np.full(bd.ref_flips.sum(), -0.03), "x", color="k", label="reference flips")
    ax[0].set_ylabel("body heights")
    ax[0].legend(fontsize=7, ncol=3)
    for k, j in enumerate(("l_ankle", "r_ankle", "l_wrist", "r_wrist", "l_hip", "l_shoulder")):
        ax[1].plot(f, bd.residual[:, LIMBS.index(j)], lw=1, label=j)
    ax[1].set_ylabel("left after sides, offsets")
    ax[1].set_xlabel("frame")
    ax[1].legend(fontsize=7, ncol=6)
    fig.tight_layout()
    return write_figure_atomic(fig, path, dpi=90)


def sides_sheet(clip: RealClip, doc, ref: dict, frames: list, path: Path) -> Path:
    """Crops of the original video around the walker: the reference's limbs (left) and the track's
    (right) side by side, left limbs green, right limbs red."""
    idx = {j: JOINTS.index(j) for j in JOINTS}
    fr = {f["index"]: f for f in doc["frames"]}
    want = set(frames)
    imgs, k = {}, 0
    cap = cv2.VideoCapture(str(clip.path))
    while len(imgs) < len(want):
        ok, img = cap.read()
        if not ok:
            break
        if k in want:
            imgs[k] = img
        k += 1
    cap.release()
    bones = [("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle")]
    tiles = []
    for i in frames:
        if i not in imgs or i not in ref or not fr.get(i, {}).get("valid"):
            continue
        cx, cy, hh = clip.walker.at(i)
        pair = []
        for who in ("MediaPipe", "ours"):
            im = imgs[i].copy()
            for side, col in (("l", (0, 220, 0)), ("r", (0, 0, 255))):
                for a, b in bones:
                    if who == "ours":
                        j2 = np.array(fr[i]["joints_2d"]) / clip.scale
                        p, q = j2[idx[f"{side}_{a}"]], j2[idx[f"{side}_{b}"]]
                    else:
                        lm = ref[i][0] / clip.scale
                        p, q = lm[MP_INDEX[f"{side}_{a}"]], lm[MP_INDEX[f"{side}_{b}"]]
                    cv2.line(im, tuple(int(v) for v in p), tuple(int(v) for v in q), col, 3, cv2.LINE_AA)
            y0, y1 = int(max(0, cy - 0.6 * hh)), int(cy + 0.6 * hh)
            x0, x1 = int(max(0, cx - 0.33 * hh)), int(cx + 0.33 * hh)
            crop = np.ascontiguousarray(im[y0:y1, x0:x1])
            crop = cv2.resize(crop, (150, 270), interpolation=cv2.INTER_AREA)
            cv2.rectangle(crop, (0, 0), (150, 18), (0, 0, 0), -1)
            cv2.putText(crop, f"{i} {who}", (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
            pair.append(crop)
        tiles.append(cv2.hconcat(pair))
    return _write_sheet(tiles, path, cols=4)


def side_cue_study(clip: RealClip, video: Path, run: Run, ref: dict, cache: Path) -> dict:
    """Whether the optical flow where the two legs overlap tells which leg is in front.

    In a profile view the chained pose and its line-of-sight inverse (every limb's side
    exchanged) have the same silhouette; they differ in which leg is nearer the camera. Where
    the two legs' image regions overlap (within 0.09 leg lengths of both legs' hip-knee-ankle
    lines, away from the hips), the flow (the preset's flow estimator, frame f-1 to f, on the
    mask) should follow the near leg. Per frame: the median flow residual of the far leg's
    motion minus the near leg's (the track's 2D joints at f-1 and f, legs matched by proximity;
    near = larger camera z in ``joints_3d``); > 0 votes for the track's sides, < 0 for their
    exchange. Scored against the reference's verdict (as named vs all limbs exchanged).
    """
    doc, _ = read_track(run.out)
    fr = {f["index"]: f for f in doc["frames"]}
    pipe = cached_pipeline("recogpose", video, cache, rerun=False, max_frames=clip.max_frames)
    masks = {m.index: m for m in pipe.segmenter.segment(read_video(video, max_frames=clip.max_frames))}
    leg = {s: [JOINTS.index(f"{s}_{j}") for j in ("hip", "knee", "ankle")] for s in "lr"}
    w = clip.walker
    votes, prev = [], None
    t0, c0 = time.perf_counter(), _cpu()
    for frame in read_video(video, max_frames=clip.max_frames):
        i, last, prev = frame.index, prev, frame
        f0, f1 = fr.get(i - 1), fr.get(i)
        if last is None or not (f0 and f1 and f0["valid"] and f1["valid"]) or i not in ref or not w.wholly(i):
            continue
        lm, vis = ref[i]
        if not np.isfinite(lm).all() or np.mean([vis[MP_INDEX[j]] for j in LIMBS]) < 0.5:
            continue
        a0, a1, j3 = np.array(f0["joints_2d"]), np.array(f1["joints_2d"]), np.array(f1["joints_3d"])
        same = sum(np.linalg.norm(a0[leg[s]][1:] - a1[leg[s]][1:]) for s in "lr")
        cross = sum(np.linalg.norm(a0[leg["r" if s == "l" else "l"]][1:] - a1[leg[s]][1:]) for s in "lr")
        before = {s: a0[leg[s if same <= cross else ("r" if s == "l" else "l")]] for s in "lr"}
        near = max("lr", key=lambda s: j3[leg[s][1:], 2].mean())
        far = "r" if near == "l" else "l"
        length = sum(np.linalg.norm(a1[leg["l"]][k + 1] - a1[leg["l"]][k]) for k in range(2))
        m = masks[i].mask
        ys, xs = np.nonzero(m)
        pts = np.stack([xs, ys], 1).astype(float)
        dn, sn, tn = polyline_nearest(a1[leg[near]], pts)
        dfar, sf, tf = polyline_nearest(a1[leg[far]], pts)
        ov = (dn < 0.09 * length) & (dfar < 0.09 * length) & (np.linalg.norm(pts - a1[leg[near]][0], axis=1) > 0.25 * length)
        if ov.sum() < 10:
            continue
        flow = pipe.flow.estimate(last, frame, roi=masks[i]).field[ys[ov], xs[ov]]

        def moved(s, seg, par):
            d = a1[leg[s]] - before[s]
            return d[seg] * (1 - par)[:, None] + d[seg + 1] * par[:, None]

        cue = float(np.median(np.linalg.norm(flow - moved(far, sf[ov], tf[ov]), axis=1))
                    - np.median(np.linalg.norm(flow - moved(near, sn[ov], tn[ov]), axis=1)))
        e = [np.mean([np.linalg.norm(a1[JOINTS.index(k(j))] - lm[MP_INDEX[j]]) for j in LIMBS])
             for k in (lambda j: j, lambda j: SWAP[j])]
        votes.append((cue > 0, e[0] < e[1]))
    v = np.array(votes, bool).reshape(-1, 2)
    return {"n": len(v), "agree": int(np.sum(v[:, 0] == v[:, 1])), "ref_named": int(v[:, 1].sum()),
            "wall": time.perf_counter() - t0, "cpu": _cpu() - c0}


def false_foreground(clip: RealClip, video: Path, preset: str, cache: Path, *, rerun: bool) -> dict:
    """False foreground of this preset's segmenter, two ways (fractions of the image, per frame).

    ``empty``: on the clip's frames with nobody in view (``empty_frames``), outside
    ``exclude_box``. ``outside_people``: on every frame, the foreground outside the boxes
    (grown by a quarter of their height) of the moving people: tracklets of
    :class:`~recogpose_core._target.PersonLinker` present for 0.5 s or more whose centre
    travels at least one body height over their life (a swaying branch, a flare or a shadow
    does not travel; a person who stands still all along is counted as false foreground).
    """
    from recogpose_core.silhouette import PersonLinker, TargetParams

    seg = cached_pipeline(preset, video, cache, rerun=rerun, max_frames=clip.max_frames).segmenter
    out = cache / "bench_real" / clip.name / f"ff_{preset}_{seg.path.stem[-12:]}_{source_digest('recogpose_core')}.json"
    if out.is_file() and not rerun:
        return json.loads(out.read_text())
    fps = video_info(video).fps or 30.0
    linker = PersonLinker(TargetParams(), fps=fps)
    empty, links, packed = [], [], []
    first_centre: dict[int, np.ndarray] = {}
    travel: dict[int, float] = {}
    t0, c0 = time.perf_counter(), _cpu()
    frames = read_video(video, max_frames=clip.max_frames)
    shape = None
    for m in seg.segment(frames):
        shape = m.mask.shape
        if clip.empty_frames is not None and clip.empty_frames[0] <= m.index <= clip.empty_frames[1]:
            keep = np.ones(shape, bool)
            if clip.exclude_box is not None:
                x0, y0, x1, y1 = (int(round(v * clip.scale)) for v in clip.exclude_box)
                keep[y0:y1, x0:x1] = False
            empty.append(float(m.mask[keep].sum()) / m.mask.size)
        lk = linker.update(m.index, m.mask)
        boxes = {}
        for tid, j in lk.owner.items():
            b = lk.blobs[j]
            boxes[tid] = b.bbox
            c = b.centre
            first_centre.setdefault(tid, c)
            travel[tid] = max(travel.get(tid, 0.0), float(np.linalg.norm(c - first_centre[tid])) / max(b.height, 1))
        links.append(boxes)
        packed.append(np.packbits(m.mask))
    people = {t for t in linker.tracklets if linker.eligible(t) and travel.get(t, 0.0) >= 1.0}
    outside = []
    for boxes, pk in zip(links, packed):
        mask = np.unpackbits(pk, count=shape[0] * shape[1]).reshape(shape).astype(bool)
        for tid, (x0, y0, x1, y1) in boxes.items():
            if tid in people:
                g = (y1 - y0) // 4
                mask[max(0, y0 - g):y1 + g, max(0, x0 - g):x1 + g] = False
        outside.append(float(mask.mean()))
    res = {"empty_mean": float(np.mean(empty)) if empty else None, "empty_max": float(np.max(empty)) if empty else None,
           "n_empty": len(empty), "outside_mean": float(np.mean(outside)), "outside_p95": float(np.percentile(outside, 95)),
           "n": len(outside), "people": len(people), "wall": time.perf_counter() - t0, "cpu": _cpu() - c0}
    out.write_text(json.dumps(res))
    return res


def scale_check(clip: RealClip, video: Path, cache: Path, scales: list, *, masks_file: Path | None = None) -> list[str]:
    """The target selection at several mask sizes: the clip's ``recogpose`` masks (or the
    masks in ``masks_file``, a mask cache of :class:`CachedSegmenter`) resampled to ``scale``
    times the original video's size (area average, then > 0.5), each frame resized the same
    way, run through ``TargetSelector`` (the default rule) and ``link_people`` with the
    preset's ``[segmenter.target]``. This checks that the target rules are scale-free; the
    segmenter's own behaviour at each size is not part of it (one set of masks). Returns the
    fragment's lines (a table)."""
    from recogpose_core import Frame
    from recogpose_core.silhouette import TargetSelector, link_people

    params = pipeline("recogpose").segmenter.params.target
    if masks_file is None:
        seg = cached_pipeline("recogpose", video, cache, rerun=False, max_frames=clip.max_frames).segmenter
        list(seg.segment(iter(())))  # computes the masks when absent
        masks_file = seg.path
    z = np.load(masks_file)
    h0, w0 = (int(v) for v in z["shape"])
    base = [np.unpackbits(p, count=h0 * w0).reshape(h0, w0).astype(bool) for p in z["packed"]]
    frames = [fr.image for fr in read_video(video, max_frames=clip.max_frames)]
    full = cv2.VideoCapture(str(clip.path))
    W0, H0 = int(full.get(cv2.CAP_PROP_FRAME_WIDTH)), int(full.get(cv2.CAP_PROP_FRAME_HEIGHT))
    full.release()
    fps = video_info(video).fps or 30.0
    lines = [f"Target selection at several mask sizes (`scale_check`; masks `{Path(masks_file).name}`, {w0}x{h0}, "
             "resampled; the preset's `[segmenter.target]`):", "",
             "| masks | valid | on the walker | valid outside her frames | statuses | target | `--all-people` | CPU s |",
             "|---|---|---|---|---|---|---|---|"]
    for scale in scales:
        h, w = (h0, w0) if scale is None else (int(round(H0 * scale)), int(round(W0 * scale)))
        t0 = _cpu()

        def pairs():
            for i, m in enumerate(base):
                if (h, w) != (h0, w0):
                    m = cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA if h < h0 else
                                   cv2.INTER_LINEAR) > 0.5
                img = frames[i] if frames[i].shape[:2] == (h, w) else cv2.resize(frames[i], (w, h),
                                                                                  interpolation=cv2.INTER_AREA)
                yield Frame(index=i, image=img), Mask(index=i, mask=m)

        sel = TargetSelector(params, fps=fps)
        out = [tf for _, _, tf in sel.select(pairs())]
        people = link_people(pairs(), fps=fps, params=params)
        ok = [tf for tf in out if tf.ok]
        on = outside = 0
        if clip.walker is not None:
            k = w / W0
            for tf in ok:
                if not clip.walker.in_view[0] <= tf.index <= clip.walker.in_view[1]:
                    outside += 1
                    continue
                cx, cy, hh = (v * k for v in clip.walker.at(tf.index))
                bx, by = tf.blob.centre
                on += abs(bx - cx) <= 0.5 * hh and abs(by - cy) <= 0.5 * hh
        counts = ", ".join(f"{k} {v}" for k, v in sorted(status_counts([{"status": tf.status} for tf in out]).items()))
        label = f"{w}x{h}" + (" (as segmented)" if scale is None else f" ({scale:g} of the video)")
        lines.append(f"| {label} | {len(ok)} | {on} | {outside} | {counts} | {sel.describe()} | {len(people.persons)} | "
                     f"{_cpu() - t0:.0f} |")
    return lines + [""]


def link_clip_people(clip: RealClip, video: Path, cache: Path, *, rerun: bool):
    """``link_people`` (the ``--all-people`` step) on the cached ``recogpose`` masks: the people,
    the rejected tracklets and their rules, and the seconds it took (wall, CPU)."""
    from recogpose_core.silhouette import link_people

    pipe = cached_pipeline("recogpose", video, cache, rerun=rerun, max_frames=clip.max_frames)
    seg = pipe.segmenter
    frames = list(read_video(video, max_frames=clip.max_frames))
    t0, c0 = time.perf_counter(), _cpu()
    people = link_people(zip(frames, seg.segment(iter(frames))), fps=video_info(video).fps or 30.0,
                         params=seg.params.target)
    return people, frames, (time.perf_counter() - t0, _cpu() - c0)


def people_sheet(people, frames, path: Path, *, n: int = 12) -> Path:
    """Frames with every person's box and number (``--all-people``'s people), JPEG."""
    colours = [(0, 0, 255), (0, 200, 0), (255, 0, 0), (0, 220, 220), (255, 0, 255), (255, 255, 0),
               (128, 128, 255), (0, 128, 255), (255, 128, 0), (128, 0, 128)]
    number = {pid: k for k, pid in enumerate(people.persons, start=1)}
    tiles = []
    for i in np.linspace(0, len(frames) - 1, n).round().astype(int):
        img = frames[i].image.copy()
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        for pid in people.persons:
            tf = people.frames[pid][i]
            if tf.blob is None:
                continue
            x0, y0, x1, y1 = tf.blob.bbox
            c = colours[number[pid] % len(colours)]
            cv2.rectangle(img, (x0, y0), (x1, y1), c, 2)
            cv2.putText(img, str(number[pid]), (x0, max(12, y0 - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, c, 2, cv2.LINE_AA)
        scale = 200.0 / img.shape[0]
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        cv2.rectangle(img, (0, 0), (70, 22), (0, 0, 0), -1)
        cv2.putText(img, str(int(i)), (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    return _write_sheet(tiles, path)


def people_summary(folder: Path) -> list[dict]:
    with open(folder / "people.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def status_counts(rows) -> dict:
    out: dict[str, int] = {}
    for r in rows:
        out[r["status"]] = out.get(r["status"], 0) + 1
    return out


def contact_sheet(clip: RealClip, run: Run, ref: dict | None, agree: dict | None, path: Path, *, n: int = 12) -> Path:
    """Frames of the overlay (the track's mask and skeleton), the reference's limbs in yellow,
    its failures and the frame's status written on each."""
    doc, rows = read_track(run.out)
    total = len(rows)
    picks = np.linspace(0, total - 1, n).round().astype(int)
    cap = cv2.VideoCapture(str(run.out / "overlay.mp4"))
    tiles = []
    k = 0
    bones = [(11, 13), (13, 15), (12, 14), (14, 16), (11, 12), (23, 24), (11, 23), (12, 24), (23, 25), (25, 27),
             (24, 26), (26, 28)]
    wanted = set(int(p) for p in picks)
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if k in wanted:
            r = rows[k]
            txt = f"{k}: {r['status']}"
            if ref is not None and k in ref:
                lm, vis = ref[k]
                if np.isfinite(lm).all():
                    for a, b in bones:
                        cv2.line(img, tuple(int(v) for v in lm[a]), tuple(int(v) for v in lm[b]), (0, 255, 255), 1,
                                 cv2.LINE_AA)
                if agree is not None and k in agree["failed"]:
                    txt += " | reference failed"
                elif agree is not None and k in agree["per_frame"]:
                    txt += f" | {agree['per_frame'][k]:.2f} bh"
            scale = 200.0 / img.shape[0]
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            cv2.rectangle(img, (0, 0), (img.shape[1], 22), (0, 0, 0), -1)
            cv2.putText(img, txt, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        k += 1
    cap.release()
    return _write_sheet(tiles, path)


SHADOW_SHIPPED = {"shadow_value_ratio": (0.4, 0.95)}


def suite_shadow_check(root: Path, cache: Path, *, rerun: bool) -> list[str]:
    """Body area on the rendered suite with the saturation-drop bound of the shadow test, against
    the symmetric test (background model from each clip's ``background.mp4``, every third frame;
    :func:`bench_mask_additions.mask_errors`)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_mask_additions import mask_errors

    out = cache / "bench_real" / f"suite_shadow_{source_digest(*MASK_SOURCES, 'benchmarks/bench_mask_additions.py')}.json"
    if out.is_file() and not rerun:
        rows = json.loads(out.read_text())
    else:
        pipe_seg = pipeline("recogpose").segmenter.params
        drop = {**SHADOW_SHIPPED, "shadow_max_saturation_drop": pipe_seg.shadow_max_saturation_drop}
        clips = sorted(d for d in root.iterdir() if (d / "gt.json").is_file() and (d / "background.mp4").is_file())
        rows = {}
        t0, c0 = time.perf_counter(), _cpu()
        for name, params in (("symmetric (max_saturation 0.1 both ways)", SHADOW_SHIPPED),
                             (f"saturation drop up to {drop['shadow_max_saturation_drop']:g} (recogpose)", drop)):
            e = np.array([mask_errors(c, params, background=True) for c in clips])
            rows[name] = [float(v) for v in e.mean(axis=0)]
        rows["_clips"] = [c.name for c in clips]
        rows["_seconds"] = [time.perf_counter() - t0, _cpu() - c0]
        out.write_text(json.dumps(rows))
    lines = [f"Shadow test on the rendered suite ({', '.join(rows['_clips'])} in `{root}`; background model from each "
             "clip's background.mp4, every third frame; wall / CPU "
             f"{rows['_seconds'][0]:.0f} / {rows['_seconds'][1]:.0f} s):", "",
             "| shadow test | false foreground / body area | missed / body area | mislabelled % of the image |",
             "|---|---|---|---|"]
    for k, v in rows.items():
        if not k.startswith("_"):
            lines.append(f"| {k} | {100 * v[0]:.1f} % | {100 * v[1]:.2f} % | {100 * v[2]:.3f} |")
    return lines + [""]


def suite_target_check(roots: list, cache: Path) -> list[str]:
    """The shrink rule (``min_height_fraction``) on rendered clips, where nobody loses a body part:
    each clip of ``roots`` segmented with the ``recogpose`` segmenter (its background.mp4 given,
    as the tracking benchmarks do; masks cached), then the target selected with the rule off and
    on. Returns the fragment's lines: frames ok, and frames the rule marks ``partial``."""
    from recogpose_core.silhouette import TargetSelector
    from recogpose_core.synth import load_ground_truth

    seg = pipeline("recogpose").segmenter
    params = seg.params.target
    lines = ["| clip | fps | frames | ok, rule off | ok, rule on | marked partial by the rule | true silhouette: "
             "least height / median of the last 0.5 s |", "|---|---|---|---|---|---|---|"]
    for root in roots:
        for d in sorted(x for x in Path(root).iterdir() if (x / "gt.json").is_file()):
            gt = load_ground_truth(d)
            key = hashlib.sha256((seg.params.model_dump_json(exclude={"target"}) + str(d.resolve())
                                  + source_digest(*MASK_SOURCES)).encode()).hexdigest()[:12]
            out = cache / "bench_real" / "suite_masks" / f"{d.name}_{key}.npz"
            if not out.is_file():
                out.parent.mkdir(parents=True, exist_ok=True)
                bg = d / "background.mp4"
                masks = seg.segment(read_video(gt.video_path), background=read_video(bg) if bg.is_file() else None)
                packed = [np.packbits(m.mask) for m in masks]
                np.savez(out, packed=np.stack(packed), shape=np.array(gt.mask(0).mask.shape))
            z = np.load(out)
            h, w = (int(v) for v in z["shape"])
            frames = list(read_video(gt.video_path))

            def pairs():
                for fr, pk in zip(frames, z["packed"]):
                    yield fr, Mask(index=fr.index, mask=np.unpackbits(pk, count=h * w).reshape(h, w).astype(bool))

            res = {}
            for frac in (0.0, params.min_height_fraction):
                sel = TargetSelector(params.model_copy(update={"min_height_fraction": frac}), fps=gt.fps)
                res[frac] = [tf for _, _, tf in sel.select(pairs())]
            on = res[params.min_height_fraction]
            shrunk = [tf.index for tf in on if tf.status == "partial" and "missing from the mask" in tf.reason]
            hh = np.array([np.ptp(np.flatnonzero(gt.mask(i).mask.any(1))) + 1 for i in range(len(gt))], float)
            n = max(3, int(round(0.5 * gt.fps)))
            least = min(hh[i] / np.median(hh[i - n:i]) for i in range(n, len(hh)))
            lines.append(f"| {d.name} | {gt.fps:g} | {len(frames)} | {sum(tf.ok for tf in res[0.0])} | "
                         f"{sum(tf.ok for tf in on)} | {len(shrunk)}{' (' + ', '.join(map(str, shrunk[:8])) + ')' if shrunk else ''} "
                         f"| {least:.3f} |")
    return lines + [""]


def edge_order_cue(grey: np.ndarray, mask: np.ndarray, legs: np.ndarray, height: float) -> tuple[float, int] | None:
    """Which of two legs is in front, from the image edges where they cross
    (:func:`~recogpose_plugins.chaining._side_cue.edge_order_score`, the pipeline's side vote's
    cue) with the body height given: (score, samples) or None; score > 0: leg 0 in front."""
    sample = edge_sample(grey, mask)
    r = None if sample is None else edge_order_score(dataclasses.replace(sample, height=float(height)), legs)
    return None if r is None else (r[0], r[2])


def edge_cue_suite(roots: list, *, step: int = 2, noise: float = 0.0, seed: int = 0) -> dict:
    """:func:`edge_order_cue` on rendered clips against the truth: the true 2D legs (with
    Gaussian ``noise`` body heights added to each joint, a fitted pose's misplacement), the truth
    of which leg is in front from the ground truth's part map (the leg whose parts hold most of
    the overlap's pixels). Returns frames judged, agreeing, and per clip."""
    from recogpose_core.synth import load_ground_truth

    rng = np.random.default_rng(seed)
    leg_j = [[JOINTS.index(f"{s}_{j}") for j in ("hip", "knee", "ankle")] for s in "lr"]
    per, n_all, a_all = {}, 0, 0
    for root in roots:
        for d in sorted(x for x in Path(root).iterdir() if (x / "gt.json").is_file()):
            gt = load_ground_truth(d)
            names = list(gt.meta["part_names"])
            lparts = [names.index(p) for p in ("l_thigh", "l_shin")]
            rparts = [names.index(p) for p in ("r_thigh", "r_shin")]
            n = agree = 0
            for fr in read_video(gt.video_path):
                i = fr.index
                if i % step:
                    continue
                m = gt.mask(i).mask
                ys = np.flatnonzero(m.any(1))
                if len(ys) < 20:
                    continue
                hh = float(ys[-1] - ys[0] + 1)
                legs = gt.joints_2d[i][leg_j].astype(float) + rng.normal(0.0, noise * hh, (2, 3, 2))
                grey = cv2.cvtColor(fr.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
                cue = edge_order_cue(grey, m, legs, hh)
                if cue is None:
                    continue
                # the truth: which leg's parts are visible where the two true legs' bands overlap
                part = gt.part_id(i)
                yy, xx = np.nonzero(m)
                pts = np.stack([xx, yy], 1).astype(float)
                tl = gt.joints_2d[i][leg_j].astype(float)
                d0, _, _ = polyline_nearest(tl[0], pts)
                d1, _, _ = polyline_nearest(tl[1], pts)
                ov = (d0 < 0.035 * hh) & (d1 < 0.035 * hh)
                pv = part[yy[ov], xx[ov]]
                nl, nr = int(np.isin(pv, lparts).sum()), int(np.isin(pv, rparts).sum())
                if nl + nr < 20 or abs(nl - nr) < 0.2 * (nl + nr):
                    continue
                n += 1
                agree += int((cue[0] > 0) == (nl > nr))
            per[d.name] = (n, agree)
            n_all, a_all = n_all + n, a_all + agree
    return {"n": n_all, "agree": a_all, "clips": per}


def edge_cue_real(clip: RealClip, video: Path, run: Run, ref: dict, cache: Path, *, margin: float = 0.02) -> dict:
    """:func:`edge_order_cue` on the track's legs in the real clip, against the reference: in a
    profile view the near leg is the one on the near hip (the track's left, whose hip is nearer
    the camera in every frame here), so the cue's front outline should be the one the reference
    names on that side. Counted on frames whose legs the reference names clearly one way
    (as named or exchanged by more than ``margin`` body heights). Returns frames, agreeing."""
    doc, _ = read_track(run.out)
    fr = {f["index"]: f for f in doc["frames"]}
    pipe = cached_pipeline("recogpose", video, cache, rerun=False, max_frames=clip.max_frames)
    leg = {s: [JOINTS.index(f"{s}_{j}") for j in ("hip", "knee", "ankle")] for s in "lr"}
    leg_mp = {s: [MP_INDEX[f"{s}_{j}"] for j in ("hip", "knee", "ankle")] for s in "lr"}
    frames = read_video(video, max_frames=clip.max_frames)
    n = agree = 0
    t0, c0 = time.perf_counter(), _cpu()
    for frame, m in zip(read_video(video, max_frames=clip.max_frames), pipe.segmenter.segment(frames)):
        i = frame.index
        f = fr.get(i)
        if not (f and f["valid"]) or i not in ref or not clip.walker.wholly(i):
            continue
        lm, vis = ref[i]
        if not np.isfinite(lm).all() or np.mean([vis[MP_INDEX[j]] for j in LIMBS]) < 0.5:
            continue
        j2, j3 = np.array(f["joints_2d"]), np.array(f["joints_3d"])
        hh = clip.walker.at(i)[2] * clip.scale
        near = "l" if j3[leg["l"][0], 2] > j3[leg["r"][0], 2] else "r"
        far = "r" if near == "l" else "l"
        named = sum(np.linalg.norm(j2[leg[s][1:]] - lm[leg_mp[s][1:]], axis=1).sum() for s in "lr") / (4 * hh)
        exch = sum(np.linalg.norm(j2[leg[s][1:]] - lm[leg_mp["r" if s == "l" else "l"][1:]], axis=1).sum()
                   for s in "lr") / (4 * hh)
        if abs(named - exch) <= margin:
            continue
        grey = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY).astype(np.float32)
        cue = edge_order_cue(grey, m.mask, np.stack([j2[leg[near]], j2[leg[far]]]).astype(float), hh)
        if cue is None:
            continue
        n += 1
        agree += int((cue[0] > 0) == (named < exch))
    return {"n": n, "agree": agree, "wall": time.perf_counter() - t0, "cpu": _cpu() - c0}


def shrink_sheet(clip: RealClip, video: Path, run: Run, cache: Path, path: Path, *, n: int = 8) -> tuple[Path, list] | None:
    """The frames the shrink rule (``min_height_fraction``) made ``partial`` in a track, and the ok
    frame before the first of them: the segmenter's mask outlined (yellow) on crops around the
    annotated walker, JPEG. Returns (path, the frames) or None when the rule marked none."""
    _, rows = read_track(run.out)
    hit = [int(r["index"]) for r in rows if r["status"] == "partial" and "missing from the mask" in r["reason"]]
    if not hit or clip.walker is None:
        return None
    show = sorted({max(0, hit[0] - 1), *hit[:n - 1]})
    want = set(show)
    pipe = cached_pipeline("recogpose", video, cache, rerun=False, max_frames=clip.max_frames)
    frames = (fr for fr in read_video(video, max_frames=clip.max_frames))
    tiles = []
    for fr, m in zip(read_video(video, max_frames=clip.max_frames), pipe.segmenter.segment(frames)):
        if fr.index not in want:
            continue
        img = fr.image.copy()
        cs, _ = cv2.findContours(m.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (0, 255, 255), 2)
        cx, cy, hh = (v * clip.scale for v in clip.walker.at(fr.index))
        y0, y1, x0, x1 = int(max(0, cy - 0.6 * hh)), int(cy + 0.6 * hh), int(max(0, cx - 0.4 * hh)), int(cx + 0.4 * hh)
        crop = cv2.resize(np.ascontiguousarray(img[y0:y1, x0:x1]), (180, 270), interpolation=cv2.INTER_AREA)
        st = next(r["status"] for r in rows if int(r["index"]) == fr.index)
        cv2.rectangle(crop, (0, 0), (180, 18), (0, 0, 0), -1)
        cv2.putText(crop, f"{fr.index}: {st}", (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(crop)
    return _write_sheet(tiles, path, cols=len(tiles)), show


def _library_summary(path: Path) -> str:
    """Clips, skeleton, renderer and size of a library, from its manifest."""
    m = json.loads((path / "manifest.json").read_text())
    c, p = m.get("counts", {}), m.get("params", {})
    renderer = m.get("renderer")
    renderer = renderer.get("plugin", "?") if isinstance(renderer, dict) else renderer
    return (f"{len(m.get('clips', []))} clips, skeleton {p.get('skeleton', 'cmu_bvh')}, renderer {renderer}, "
            f"{c.get('n_poses', '?')} poses x {c.get('n_views', '?')} views")


NOTES = [
    "## Notes", "",
    "- **Library.** The default preset's library (15 CMU ASF/AMC trials of five subjects, their mean skeleton), "
    "built with the raster renderer at the preset's own view scale: `recogpose config show recogpose > cfg.toml`, "
    "`[library.renderer] plugin = \"raster\"`, then `nice -n 10 recogpose library build --config cfg.toml --out "
    "LIB --workers 2` (971 s wall, 429 s CPU, load average 3-9). The README's `--preset recogpose --renderer "
    "raster` stops with exit 4: `--renderer` takes the raster defaults (scale 0.44), at which the ASF skeleton's "
    "silhouette touches the 128 px view's edge.",
    "- **Against the previous page** (the DMGNN BVH library `22a9768b60773853`, same masks, same walker "
    "annotation and reference): 2D agreement 0.150 -> 0.117 body heights (left/right swap allowed 0.084 -> "
    "0.070), hips above the reference's 0.110 -> 0.050, facing within 45 degrees 0.932 -> 0.857 (median error "
    "29.9 -> 20.8 degrees), on the walker and the coverage unchanged; `--all-people` 11 -> 2 tracks (the "
    "person rules of `link_people`).",
    "- **Where the walker's 2D disagreement comes from** (the breakdown under the sports2d_demo section; "
    "`error_breakdown`). *Side swaps* are the largest part: with each limb group's sides taken as the "
    "reference has them, where that is closer by more than 0.02 body heights, the mean falls to less than "
    "half (legs' and arms' shares about equal; the table). Legs and arms are exchanged together, in long runs "
    "(the marks on the per-frame figure): the gait half a cycle off, the same profile silhouette with the "
    "other leg and arm in front. It is not the whole-body mirror: the track's left hip is the nearer one on "
    "every frame (as it must be for a walker going image-left), and so is the reference's left side (its "
    "visibility of her right elbow, wrist and knee is 0.46-0.80). Which half-cycle the chain takes is close "
    "to a coin toss: on main's code (the page before this one: the same masks, frames 150-155 still `ok`) it "
    "was off on 81-110 and 159-185 only, 0.122 as named and 0.069 with the sides chosen; with frames 150-155 "
    "`partial` (the shrink rule, first version) it was off on 81-149 and 165-185, 0.158 as named and 0.063 with "
    "the sides chosen: the two chains differ by where they are cut, not by what they see. *The reference's own side failures*: its "
    "legs or arms never jump onto each other's place from one frame to the next here; on the rendered suite, "
    "against the truth, it names the legs the other way on 4-9 % of the frames of the two oblique and side "
    "views (and on 76 % of the view from behind, which it takes for a front view), the arms on 18-45 %: in "
    "profile its legs are nearly always right, its arms less so, so part of the arms' share may be its "
    "error. *Joint definitions*: on the suite its hips sit 0.03 body heights below ours and its elbows 0.03 "
    "above, the rest within 0.02; taking that off changes the total by +0.003 (the elbows' offset on the "
    "real clip goes the other way). *A constant offset* remains: the track's shoulders and elbows sit "
    "0.06-0.08 body heights above the reference's, hips and knees 0.03-0.04, the ankles level with them: "
    "the track's upper body is stretched upward, its shoulders at her chin on the sides sheet (the library "
    "figure's head and neck are shorter than hers, and the registration fits the silhouette's height); "
    "taking the median offset off takes about 0.02 more (not fixed here: the subject's proportions). *The "
    "rest* (0.04-0.05, the reference's own noise of 0.01-0.03 in it) is genuine misfit. On main's code its "
    "largest part (0.050 there) was frames 147-158 at 0.15-0.30 body heights (ankles up to 0.6), where the "
    "mask loses her grey trousers against the grey-blue wall (150 px tall against 197): those frames are "
    "now `partial` (the shrink rule, `min_height_fraction`, docs/segmentation.md; the sheet above), so they "
    "carry no wrong pose. Left: single frames with an arm placed wrong (an arm behind the back, an arm out of "
    "the body near the border).",
    "- **Limb sides, the cues.** The leg-side repair (`swap_repair`, plugins/chaining/_swaps.py) cannot see "
    "the swaps: it scores momentum only, and both hypotheses are smooth gaits. The flow where the legs overlap "
    "(`side_cue_study`) agrees with the reference on about 0.6 of the frames: too weak. The image edges where "
    "the legs cross (`edge_order_cue`, the table above) agree with the truth on about 0.75 of the rendered "
    "frames on the true legs, and with the reference on 0.85 of the real clip's frames on the track's own "
    "legs before the vote (the page before this one; the table above now scores the voted track: 0.57): not "
    "enough per frame. *The depth-order side vote* (`side_cue`, opt-in, shipped off since it exchanged the held-out demo clip wrongly; "
    "plugins/chaining/_side_cue.py, docs/chaining.md) sums that cue over the gait half-cycles of each run of "
    "valid frames and exchanges a stretch's legs and arms only on 0.35 s of whole votes against it, at least "
    "0.8 of its vote weight against (the 2D agreement table: `recogpose-side` against `recogpose`, the "
    "same chain). Here it exchanges frames 81-145 (0.54 s of votes against, 0.85 of the weight): 2D "
    "agreement 0.156 -> 0.101 body heights, the track named as the reference has it on 38 of 98 frames "
    "instead of 2. Exchanging the legs alone (`recogpose-sidelegs`) gives 0.122: the arms go wrong with the "
    "legs. Left: after the exchange the arms alone are still the other way on 34 frames (the track's shoulders "
    "sit about 20 degrees off profile, so the mirrored arm is not the reference's other arm; and the "
    "reference's arms are its weaker side, see above), and the chain's second wrong run (frames 159-185) "
    "is cut into short runs by `partial` frames, each below the threshold. On the rendered suite and the "
    "second set the cue is at chance on the track's own legs (docs/bench/accuracy.md), and the threshold "
    "and the gate are set where it exchanges nothing there. The library's part/depth maps are right (the near "
    "leg is drawn over the far one in 371 of 387 profile entries sampled, its depth nearer in 392 of 400: a "
    "one-off check, not in this script).", ""]


def fmt(x, nd=2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cache", type=Path, default=Path("/work/cache"))
    ap.add_argument("--library", type=Path, default=None, help="pose library to track with (required but with --scale-check)")
    ap.add_argument("--reference-python", default=None,
                    help="interpreter with MediaPipe (the bench-real extra) for the 2D reference; off without it")
    ap.add_argument("--clips", default=",".join(c.name for c in CLIPS))
    ap.add_argument("--no-all-people", dest="all_people", action="store_false", help="skip the --all-people run")
    ap.add_argument("--presets", default=None, help="comma-separated presets instead of each clip's (recogpose first)")
    ap.add_argument("--rerun", action="store_true", help="track again instead of reading cached results")
    ap.add_argument("--side-cue", action="store_true",
                    help="also the study of the flow cue to which leg is in front (side_cue_study)")
    ap.add_argument("--out", type=Path, default=DOCS / "real.md")
    ap.add_argument("--suite", type=Path, default=None,
                    help="rendered clip set (recogpose synth --suite) for the shadow test's body-area check")
    ap.add_argument("--second-set", type=Path, action="append", default=None,
                    help="further rendered clip sets for the shrink-rule check and the edge-cue study (repeatable)")
    ap.add_argument("--scale-check", default=None, metavar="S1,S2,...",
                    help="only the target selection at these mask scales of the video's size (plus the masks' own), "
                         "written to --out (scale_check)")
    ap.add_argument("--scale-masks", type=Path, default=None, help="--scale-check: this mask cache file instead of the clip's")
    args = ap.parse_args(argv)
    if args.scale_check is not None:
        clip = next(c for c in CLIPS if c.name == args.clips.split(",")[0])
        video = prepare(clip, args.cache)
        cmd = "nice -n 10 python benchmarks/bench_real.py " + " ".join(sys.argv[1:] if argv is None else argv)
        lines = [f"# Real footage: the target at several mask sizes ({clip.name})", "", f"Command: `{cmd}` (load average "
                 f"{' / '.join(f'{x:.1f}' for x in os.getloadavg())}).", ""]
        lines += scale_check(clip, video, args.cache, [None] + [float(x) for x in args.scale_check.split(",")],
                             masks_file=args.scale_masks)
        write_bytes_atomic(args.out, ("\n".join(lines) + "\n").encode("utf-8"))
        print("\n".join(lines))
        return 0
    if args.library is None:
        ap.error("--library is required")
    library = PoseLibrary.open(args.library)
    wanted = args.clips.split(",")
    lines = ["# Real footage (bench_real.py)", "",
             "Command: `nice -n 10 python benchmarks/bench_real.py " + " ".join(sys.argv[1:] if argv is None else argv)
             + "` (`--reference-python`: a virtual environment with the `bench-real` extra)",
             f"(library `{args.library.name}`: {_library_summary(args.library)}; machine load average when this page was written "
             f"{' / '.join(f'{x:.1f}' for x in os.getloadavg())}, 2 cores shared by five engineers; the load at each "
             "run is in its timing row). Results are cached under `<cache>/bench_real/`, keyed by everything they depend on "
             "(the resolved config, the library's manifest, the frames, and a digest of the project's source: "
             "`track_key`, `source_digest`), so no stale result is read; `--rerun` computes them again.", "",
             "Measures (no 3D truth; docstring of benchmarks/bench_real.py):",
             "- *on the walker*: valid frames whose tracked pelvis lies within half a body height of the annotated "
             "walker's box centre, horizontally and vertically; *valid outside her frames*: valid frames before she "
             "enters or after she has left;",
             "- *coverage*: valid frames among those where she is wholly in view (annotated: clear of the border and "
             "of the tree trunks);",
             "- *facing*: against -90 degrees while she travels image-left (+90 image-right), the sign from the "
             "annotated travel;",
             "- *2D agreement*: MediaPipe Pose 0.10.21 (legacy Pose, model_complexity 1, static images) on square "
             "crops of 1.4 body heights around the annotated walker, mean over the 12 limb joints, in body heights.",
             "The demo walker's annotation is a straight-line fit to her blob's box in the clean frames 85-178, "
             "checked by eye on the frames (benchmarks/bench_real.py, `DEMO_WALKER`); it is not independent of the "
             "segmenter, but it does not use the tracker or the target selection.", ""]
    for clip in CLIPS:
        if clip.name not in wanted:
            continue
        if not clip.path.is_file():
            lines += [f"## {clip.name}", "", f"Skipped: {clip.path} is absent.", ""]
            continue
        if args.presets is not None:
            clip = dataclasses.replace(clip, presets=tuple(args.presets.split(",")))
        video = prepare(clip, args.cache)
        info = video_info(video)
        lines += [f"## {clip.name}", "", f"Source: {clip.source}; licence: {clip.licence}. Tracked at "
                  f"{info.width}x{info.height} (scale {clip.scale:g} of the original), {info.fps:g} fps, "
                  f"{info.n_frames} frames" + ("" if clip.max_frames is None else f", the first {clip.max_frames} tracked")
                  + ".", ""]
        runs = {"recogpose": track(clip, video, "recogpose", library, args.cache, rerun=args.rerun)}
        if args.all_people and clip.track_people:
            runs["all"] = track(clip, video, "recogpose", library, args.cache, rerun=args.rerun, all_people=True)
        runs.update({p: track(clip, video, p, library, args.cache, rerun=args.rerun) for p in clip.presets
                     if p != "recogpose"})
        lines += ["| run | wall s | CPU s | of which segmenting (once per preset, masks replayed after): wall / CPU s "
                  "| load average |", "|---|---|---|---|---|"]
        for k, r in runs.items():
            t = r.timing
            lines.append(f"| {k} | {t['wall']:.0f} | {t['cpu']:.0f} | {t['segment_wall']:.0f} / {t['segment_cpu']:.0f} | "
                         f"{t['load']:.1f} |")
        lines.append("")
        doc, rows = read_track(runs["recogpose"].out)
        people = people_summary(runs["all"].out) if "all" in runs else []
        linked, frames, link_s = link_clip_people(clip, video, args.cache, rerun=False)
        reasons: dict[str, int] = {}
        for r in linked.rejected.values():
            r = "fragment of a person" if r.startswith("fragment of") else ("stitched into a person" if
                                                                             r.startswith("stitched") else r)
            reasons[r] = reasons.get(r, 0) + 1
        psheet = people_sheet(linked, frames, DOCS / f"real_{clip.name}_people.jpg")
        del frames
        lines += [f"Default rule: {doc.get('extra', {}).get('target', '?')}; statuses "
                  + ", ".join(f"{k} {v}" for k, v in sorted(status_counts(rows).items())) + ".", "",
                  f"`--all-people`: **{len(linked.persons)} people** (tracks)"
                  + ("" if clip.people_in_view is None else f"; really in view: {clip.people_in_view}")
                  + f"; tracklets left out by the person rules (recogpose_core/_target.py, `link_people`): "
                  + (", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "none")
                  + f". Linking wall / CPU {link_s[0]:.0f} / {link_s[1]:.0f} s"
                  + ("" if "all" in runs else " (the people are linked, not each tracked)") + ".", "",
                  f"![{clip.name} people]({psheet.name})", ""]
        ref = agree = None
        if clip.walker is not None and clip.walker.keys:
            w = clip.walker
            lines += ["| preset | valid frames | on the walker | valid outside her frames | coverage (wholly in "
                      "view) | facing within 45 deg | median facing error deg |", "|---|---|---|---|---|---|---|"]
            for p in clip.presets:
                d, _ = read_track(runs[p].out)
                o, fa = on_walker(d, w, clip.scale), facing(d, w)
                lines.append(f"| {p} | {o['n_valid']} | {o['right']} ({fmt(o['right'] / max(o['n_valid'], 1), 3)}) | "
                             f"{o['outside']} | {o['covered']} of {o['whole']} ({fmt(o['covered'] / max(o['whole'], 1), 3)}) | "
                             f"{fmt(fa['within45'], 3)} | {fmt(fa['median'], 1)} |")
            lines.append("")
            ref = reference(clip, video, args.reference_python, args.cache, rerun=args.rerun)
            if ref is not None:
                agree = agreement(doc, ref, w, clip.scale)
                lines += ["2D agreement with MediaPipe Pose (crops around the annotated walker, frames she is "
                          "wholly in view; body heights = her annotated height; `recogpose-side`: the preset with "
                          "the depth-order side vote on, `[chainer] side_cue = true`):", "",
                          "| preset | frames compared | reference failures | mean | median | mean, left/right swap allowed | "
                          "hips higher than the reference's (median) | best naming: as named / legs exchanged / arms "
                          "exchanged / both | frames the side vote exchanged |", "|---|---|---|---|---|---|---|---|---|"]
                for p in clip.presets:
                    dp = doc if p == "recogpose" else read_track(runs[p].out)[0]
                    a = agree if p == "recogpose" else agreement(dp, ref, w, clip.scale)
                    n_ex = sum(1 for r in read_track(runs[p].out)[1] if r.get("side_exchanged") in ("1", "1.0"))
                    lines.append(f"| {p} | {a['n']} | {len(a['failed'])} | {fmt(a['strict_mean'], 3)} | "
                                 f"{fmt(a['strict_median'], 3)} | {fmt(a['mirror_mean'], 3)} | {fmt(a['hip_high'], 3)} | "
                                 + " / ".join(str(a["sides"][k]) for k in ("none", "legs", "arms", "both"))
                                 + f" | {n_ex} |")
                lines.append("")
                if args.suite is not None:
                    t0, c0 = time.perf_counter(), _cpu()
                    suite = suite_reference_stats(suite_reference(args.suite, args.reference_python, args.cache,
                                                                  rerun=args.rerun))
                    bd = error_breakdown(doc, ref, w, clip.scale, suite["offset"])
                    fig = breakdown_figure(bd, DOCS / f"real_{clip.name}_breakdown.png")
                    picks = [int(bd.frames[k]) for k in np.linspace(0, len(bd.frames) - 1, 12).round().astype(int)]
                    ss = sides_sheet(clip, doc, ref, picks, DOCS / f"real_{clip.name}_sides.jpg")
                    sh = shrink_sheet(clip, video, runs["recogpose"], args.cache, DOCS / f"real_{clip.name}_shrunk.jpg")
                    if sh is not None:
                        lines += [f"Frames the shrink rule made `partial` (the mask outlined; the first tile the ok "
                                  f"frame before): {', '.join(map(str, sh[1]))}.", "",
                                  f"![the mask loses her legs]({sh[0].name})", ""]
                    lines += [f"### Where the 2D disagreement comes from (`error_breakdown`; wall / CPU "
                              f"{time.perf_counter() - t0:.0f} / {_cpu() - c0:.0f} s, the reference on the suite "
                              "included when not cached)", ""] + breakdown_lines(bd, suite) + [
                              f"![per frame]({fig.name})", "",
                              f"![sides: MediaPipe left of each pair, ours right; left limbs green, right red]({ss.name})",
                              ""]
                if args.side_cue:
                    sc = side_cue_study(clip, video, runs["recogpose"], ref, args.cache)
                    lines += [f"Which leg is in front, from the flow where the legs overlap (`side_cue_study`; "
                              f"wall / CPU {sc['wall']:.0f} / {sc['cpu']:.0f} s): on {sc['n']} frames the cue "
                              f"agrees with the reference's verdict (the track's sides as named, on "
                              f"{sc['ref_named']} of them, or all exchanged) on {sc['agree']} "
                              f"({fmt(sc['agree'] / max(sc['n'], 1), 2)}); a cue to repair the sides needs well "
                              "above 0.5.", ""]
                    sets = [args.suite] + list(args.second_set or []) if args.suite is not None else []
                    er = edge_cue_real(clip, video, runs["recogpose"], ref, args.cache)
                    lines += ["Which leg is in front, from the image edges where the legs cross (`edge_order_cue`: "
                              "the near leg's outline runs on through the overlap, the far leg's does not; the cue of "
                              "the side vote, `side_cue`, per frame):", "",
                              "| set | legs | frames judged | agreeing | share | wall / CPU s |", "|---|---|---|---|---|---|",
                              f"| {clip.name} | the track's, against the reference's naming (frames it names clearly, "
                              f"0.02 body heights) | {er['n']} | {er['agree']} | {fmt(er['agree'] / max(er['n'], 1), 2)} | "
                              f"{er['wall']:.0f} / {er['cpu']:.0f} |"]
                    for noise in (0.0, 0.02):
                        if not sets:
                            break
                        t0, c0 = time.perf_counter(), _cpu()
                        es = edge_cue_suite(sets, step=3, noise=noise)
                        per = ", ".join(f"{k} {a}/{n}" for k, (n, a) in es["clips"].items())
                        lines.append(f"| rendered ({', '.join(Path(x).name for x in sets)}; every third frame) | the "
                                     f"true legs{'' if noise == 0 else f' + {noise:g} body heights of noise per joint'}"
                                     f", against the part map ({per}) | {es['n']} | {es['agree']} | "
                                     f"{fmt(es['agree'] / max(es['n'], 1), 2)} | {time.perf_counter() - t0:.0f} / "
                                     f"{_cpu() - c0:.0f} |")
                    lines.append("")
        ff = {p: false_foreground(clip, video, p, args.cache, rerun=args.rerun) for p in clip.presets
              if p not in VARIANTS}  # a variant's segmenter is its preset's
        lines += ["False foreground (fractions of the image; `empty`: frames "
                  f"{clip.empty_frames} with nobody in view, the region {clip.exclude_box} left out; `outside "
                  "moving people`: every frame, the foreground outside the boxes of the people who travel):", "",
                  "| segmenter params | empty: mean % | empty: worst % | outside moving people: mean % | p95 % | "
                  "moving people found | CPU s |", "|---|---|---|---|---|---|---|"]
        for p, v in ff.items():
            e = v["empty_mean"]
            lines.append(f"| {p} | {fmt(None if e is None else 100 * e, 3)} | "
                         f"{fmt(None if v['empty_max'] is None else 100 * v['empty_max'], 3)} | "
                         f"{fmt(100 * v['outside_mean'], 3)} | {fmt(100 * v['outside_p95'], 3)} | {v['people']} | "
                         f"{v['cpu']:.0f} |")
        lines.append("")
        sheet = contact_sheet(clip, runs["recogpose"], ref, agree, DOCS / f"real_{clip.name}.jpg")
        lines += [f"![{clip.name}]({sheet.name})", ""]
        if people:
            lines += ["| person | first | last | frames ok |", "|---|---|---|---|"]
            lines += [f"| {p['person']} | {p['first_frame']} | {p['last_frame']} | {p['frames_ok']} |" for p in people]
            lines.append("")
    lines += NOTES
    if args.suite is not None:
        t0, c0 = time.perf_counter(), _cpu()
        tc = suite_target_check([args.suite] + list(args.second_set or []), args.cache)
        lines += ["## The shrink rule on rendered clips (`min_height_fraction`)", "",
                  "Nobody in a rendered clip loses a body part from view, so every frame the rule marks `partial` "
                  "there is a loss (`suite_target_check`: the `recogpose` segmenter's masks, background video given, "
                  f"the target selected with the rule off and on; wall / CPU {time.perf_counter() - t0:.0f} / "
                  f"{_cpu() - c0:.0f} s, masks cached):", ""] + tc
        lines += ["## No loss of body area on the rendered suite", ""] + suite_shadow_check(args.suite, args.cache,
                                                                                              rerun=args.rerun)
    write_bytes_atomic(args.out, ("\n".join(lines) + "\n").encode("utf-8"))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
