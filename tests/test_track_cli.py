"""`recogpose track` end to end through the installed console script.

A tiny library (one bundled walk, d_l = 8, 8 views, raster renderer at 64 px) is built with
``recogpose library build``; a tiny real video (160x120 MJPG AVI, 40 frames) is made in the
test: a textured static background, empty for the first 20 frames (a clean background model,
and "no person" frames the tracker must mark missing), then the body model of the bundled
walk rendered by the raster renderer, walking across the image with coloured parts; the
person leaves for frames 30-33 (missing frames inside the track; tracking must resume).
``recogpose track`` runs on it as a user would, and every output is checked with plain
``json`` / ``csv`` / ``tomllib`` / OpenCV, without importing recogpose to read them.

The helpers here (:func:`run_cli`, :func:`write_tiny_config`, :func:`make_walk_video`) are
shared with tests/test_cli_errors.py.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

JOINTS = ["pelvis", "thorax", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow",
          "r_wrist", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle"]
"""The 15 HumanEva joints, in the order docs/formats.md fixes."""

TINY_CONFIG = """\
extends = "howe2008"

[library]
clips = ["bundled:walk_01"]
d_l = 8.0
n_views = 8

[library.renderer]
plugin = "raster"
size = 64
"""
"""A library of a few hundred entries (~50 poses x 8 views), built in a few seconds."""

W, H, FPS = 160, 120, 15.0
N_EMPTY, N_PERSON = 20, 20
GAP = range(30, 34)
"""Frames inside the person's span where the person is gone (left the scene): marked missing,
then tracking must resume."""


def console_script() -> str:
    """The installed ``recogpose`` entry point next to the test interpreter."""
    exe = Path(sys.executable).with_name("recogpose")
    found = str(exe) if exe.is_file() else shutil.which("recogpose")
    assert found, "the `recogpose` console script is not installed (pip install -e .)"
    return found


def run_cli(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    """Run ``recogpose ARGS...`` as a separate process; text stdout/stderr."""
    return subprocess.run([console_script(), *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def write_tiny_config(path) -> Path:
    path = Path(path)
    path.write_text(TINY_CONFIG)
    return path


def _background(rng) -> np.ndarray:
    """(H, W, 3) uint8: smooth colour blobs plus fine noise (texture for the flow)."""
    coarse = rng.integers(40, 200, (12, 16, 3)).astype(np.uint8)
    bg = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR).astype(np.int16)
    return np.clip(bg + rng.integers(-10, 11, (H, W, 3)), 0, 255).astype(np.uint8)


def make_walk_video(path, *, n_empty: int = N_EMPTY, n_person: int = N_PERSON, gap=(), seed: int = 0):
    """Write a real MJPG video of the bundled walk's body model crossing a static scene.

    Parameters
    ----------
    path : path
        Target ``.avi``.
    n_empty : int
        Leading frames without the person.
    n_person : int
        Frames after those with the person (walking sideways, ~80 px tall, 4 px per frame to
        the right).
    gap : collection of int
        Frame indices among those where the person is absent anyway (empty scene).

    Returns
    -------
    pelvis_px : dict of int to ndarray of shape (2,)
        True pelvis pixel ``(u, v)`` of every frame that shows the person.
    """
    from recogpose_core import bundled_clip_path, normalize_pose
    from recogpose_registry import load_catalog, motion_source_for

    rng = np.random.default_rng(seed)
    bg = _background(rng)
    pelvis_px: dict[int, np.ndarray] = {}
    renderer = None
    if n_person:
        catalog = load_catalog()
        clip_path = bundled_clip_path("walk_01")
        clip = motion_source_for(clip_path, catalog).read(clip_path)
        step = max(1, round(clip.fps / FPS))  # real-time speed at the video's frame rate
        body, _ = normalize_pose(clip.canonical[::step][:n_person])
        assert len(body) == n_person, "walk_01 is too short for this many person frames"
        renderer = catalog.get("library_renderer", "raster")(size=96)
        part_colours = rng.integers(0, 256, (64, 3)).astype(np.uint8)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert vw.isOpened()
    try:
        for i in range(n_empty + n_person):
            img = bg.copy()
            if i >= n_empty and i not in gap:
                k = i - n_empty
                view = renderer.render(body[k], azimuth_deg=90.0)
                ys, xs = np.nonzero(view.silhouette)
                pelvis = np.array([20.0 + 4 * k, 62.0])
                dx, dy = (np.round(pelvis - view.center)).astype(int)
                yy, xx = ys + dy, xs + dx
                inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
                parts = view.part_id[ys, xs].astype(np.intp) % len(part_colours)
                img[yy[inside], xx[inside]] = part_colours[parts[inside]] // 2 + 20  # dark, distinct parts
                pelvis_px[i] = view.center + (dx, dy)
            vw.write(img)
    finally:
        vw.release()
    return pelvis_px


def _spans_to_set(text: str) -> set[int]:
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part or part == "...":
            continue
        a, _, b = part.partition("-")
        out.update(range(int(a), int(b or a) + 1))
    return out


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    root = tmp_path_factory.mktemp("track_cli")
    cfg = write_tiny_config(root / "tiny.toml")
    lib = root / "lib"
    built = run_cli("library", "build", "--config", cfg, "--out", lib, "--quiet")
    assert built.returncode == 0, built.stderr
    video = root / "walk.avi"
    pelvis_px = make_walk_video(video, gap=GAP)
    out = root / "out"
    res = run_cli("track", video, "--library", lib, "--out", out, "--config", cfg, "--quiet")
    return {"res": res, "out": out, "video": video, "lib": lib, "pelvis_px": pelvis_px}


def test_track_exits_0_without_traceback(tracked):
    res = tracked["res"]
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr and "error" not in res.stderr.lower(), res.stderr


def test_track_json_is_plain_json_in_the_documented_format(tracked):
    doc = json.loads((tracked["out"] / "track.json").read_text())
    assert doc["format"] == "recogpose-track" and doc["version"] == 1
    assert doc["joint_names"] == JOINTS
    assert doc["fps"] == pytest.approx(FPS)
    frames = doc["frames"]
    assert [f["index"] for f in frames] == list(range(N_EMPTY + N_PERSON))
    for f in frames[:N_EMPTY] + [frames[i] for i in GAP]:  # no person: missing, every field null
        assert f == {"index": f["index"], "valid": False, "joints_3d": None, "joints_2d": None, "facing_deg": None,
                     "root_world": None, "contact": [False, False]}
    person = [f for f in frames[N_EMPTY:] if f["index"] not in GAP]
    valid = [f for f in person if f["valid"]]
    assert len(valid) >= len(person) - 4, f"only {len(valid)} of {len(person)} person frames tracked"
    assert any(f["valid"] for f in frames[GAP.stop:]), "tracking did not resume after the person came back"
    for f in valid:
        j3 = np.array(f["joints_3d"], dtype=float)
        j2 = np.array(f["joints_2d"], dtype=float)
        assert j3.shape == (15, 3) and j2.shape == (15, 2)
        assert np.isfinite(j3).all() and np.isfinite(j2).all() and math.isfinite(f["facing_deg"])
        assert np.allclose(j3[0], 0.0, atol=1e-6)  # root-relative
        assert j3[JOINTS.index("head"), 1] > 30.0  # cm, y up: the head is well above the pelvis
        assert j2[JOINTS.index("head"), 1] < j2[0, 1]  # image v down: the head is higher in the image
        # the 2D registration lands on the person: pelvis within 10 px of the true pelvis pixel
        assert np.linalg.norm(j2[0] - tracked["pelvis_px"][f["index"]]) < 10.0, (f["index"], j2[0])
        root = np.array(f["root_world"], dtype=float)  # on the ground frame: above the ground, in front of the camera
        assert root.shape == (3,) and 50 < root[1] < 150 and root[2] < 0
        assert len(f["contact"]) == 2 and all(isinstance(c, bool) for c in f["contact"])
    ground = doc["extra"]["ground"]
    assert {"focal_px", "tilt_deg", "height_cm", "principal_px", "estimated", "ankle_height_cm", "leg_cm"} <= set(ground)
    assert ground["height_cm"] > 0 and ground["focal_px"] == pytest.approx(W)


def test_summary_names_the_frames_not_tracked(tracked):
    out = tracked["res"].stdout
    doc = json.loads((tracked["out"] / "track.json").read_text())
    n_valid = sum(f["valid"] for f in doc["frames"])
    assert re.search(rf"tracked {n_valid} of {N_EMPTY + N_PERSON} frames", out), out
    m = re.search(r"not tracked \(no person or lost\): frames ([0-9, \-.]+)", out)
    assert m, out
    listed = _spans_to_set(m.group(1))
    assert set(range(N_EMPTY)) | set(GAP) <= listed
    assert listed == {f["index"] for f in doc["frames"] if not f["valid"]}


def test_diagnostics_csv_has_one_row_per_frame_and_unique_columns(tracked):
    with open(tracked["out"] / "diagnostics.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert len(header) == len(set(header)), f"duplicate columns in diagnostics.csv: {header}"
    with open(tracked["out"] / "diagnostics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == list(range(N_EMPTY + N_PERSON))
    assert all(r["status"] == "no_person" and r["valid"] == "0" for r in rows[:N_EMPTY] + [rows[i] for i in GAP])
    ok = [r for r in rows[N_EMPTY:] if r["status"] == "ok"]
    assert len(ok) >= N_PERSON - len(GAP) - 4
    assert all(int(r["pool_size"]) > 0 and int(r["mask_area"]) > 200 for r in ok)
    assert {"q_frame", "q_mom", "q_flow"} <= set(header)


def test_bvh_export_matches_the_track(tracked):
    import pybvh  # an independent BVH parser with its own forward kinematics (test extra)

    path = tracked["out"] / "track.bvh"
    text = path.read_text()
    assert text.startswith("HIERARCHY") and "MOTION" in text
    assert re.search(rf"Frames:\s*{N_EMPTY + N_PERSON}\b", text)
    frame_time = re.search(r"Frame Time:\s*([0-9.eE+-]+)", text)
    assert frame_time and float(frame_time.group(1)) == pytest.approx(1 / FPS, rel=1e-4)
    bvh = pybvh.read_bvh_file(path)
    names = [n.name for n in bvh.nodes]
    pos = bvh.node_positions()[:, [names.index(j) for j in JOINTS]]  # (F, 15, 3) cm, on the ground frame
    doc = json.loads((tracked["out"] / "track.json").read_text())
    valid = [f for f in doc["frames"] if f["valid"]]
    assert valid
    legs = [JOINTS.index(n) for n in ("l_knee", "l_ankle", "r_knee", "r_ankle")]
    for f in valid:  # the root walks root_world; fixed bone lengths: the track's joints within a couple of cm
        root = np.array(f["root_world"])
        assert np.linalg.norm(pos[f["index"], 0] - root) < 1e-3
        err = np.linalg.norm(pos[f["index"]] - root - np.array(f["joints_3d"]), axis=1)
        assert np.delete(err, legs).max() < 2.0, (f["index"], err)
        assert err[legs].max() < 25.0, (f["index"], err)  # knees and ankles: also moved to pin planted feet
    contact = np.array([f["contact"] for f in doc["frames"]])
    assert contact.any(), "no planted foot in a walk"
    for k, ankle in enumerate((JOINTS.index("l_ankle"), JOINTS.index("r_ankle"))):
        runs = np.flatnonzero(np.diff(np.concatenate([[0], contact[:, k].astype(int), [0]])))
        for a, b in zip(runs[::2], runs[1::2]):  # a planted foot stays at one place on the ground
            assert np.ptp(pos[a:b, ankle][:, [0, 2]], axis=0).max() < 0.01, (k, a, b)


def test_overlay_video_is_readable_and_shows_the_skeleton(tracked):
    cap = cv2.VideoCapture(str(tracked["out"] / "overlay.mp4"))
    assert cap.isOpened()
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    assert len(frames) == N_EMPTY + N_PERSON and frames[0].shape == (H, W, 3)
    src = cv2.VideoCapture(str(tracked["video"]))
    originals = [src.read()[1] for _ in range(N_EMPTY + N_PERSON)]
    src.release()
    diff = [np.abs(a.astype(int) - b.astype(int)).mean() for a, b in zip(frames, originals)]
    # empty frames: the input (up to compression); tracked frames: skeleton and mask drawn on top
    empty = [d for i, d in enumerate(diff) if i < N_EMPTY or i in GAP]
    person = [d for i, d in enumerate(diff) if i >= N_EMPTY and i not in GAP]
    assert max(empty) < 6.0
    assert np.median(person) > max(empty) + 1.0


def test_resolved_config_and_plot_are_written(tracked):
    out = tracked["out"]
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert "extends" not in cfg  # resolved, not a reference to the preset
    assert cfg["library"]["clips"] == ["bundled:walk_01"]
    assert cfg["segmenter"]["plugin"] == "howe_graphcut" and "delta_fg" in cfg["segmenter"]
    assert cfg["chainer"]["plugin"] == "momentum_viterbi" and cfg["chainer"]["lambda_2"] == 100.0
    img = cv2.imread(str(out / "skeleton_3d.png"))
    assert img is not None and img.std() > 5
    # atomic writes leave no temporary files behind
    leftovers = [p.name for p in out.iterdir() if (p.name.startswith(".") and p.name != ".recogpose-output.json")
                 or ".tmp" in p.name]
    assert not leftovers, leftovers


def test_raw_track_is_also_a_track_file(tracked):
    doc = json.loads((tracked["out"] / "track_raw.json").read_text())
    assert doc["format"] == "recogpose-track" and len(doc["frames"]) == N_EMPTY + N_PERSON
    assert [f["valid"] for f in doc["frames"][:N_EMPTY]] == [False] * N_EMPTY
