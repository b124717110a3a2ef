"""`recogpose track` with two people in view: the default target, --target, --all-people.

A tiny real video is made here (240x120 MJPG, 15 fps, 42 frames) from the bundled walk's
body model: a small person moves in place on the left for the whole clip (the man on the
box of the real demo clip), a larger one enters at the right border at frame 6 and walks
left. An empty-scene video gives the background model (the small person never leaves).
The tiny library of tests/test_track_cli.py, the paper's preset plus a ``[segmenter.target]``
table (the target selection of the default preset).
"""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from test_track_cli import TINY_CONFIG, _background, run_cli

W, H, FPS, N = 240, 120, 15.0, 42
ENTER = 6
CONFIG = TINY_CONFIG + "\n[segmenter.target]\nmin_presence_s = 0.5\n"


def _make_videos(root):
    from recogpose_core import bundled_clip_path, normalize_pose
    from recogpose_registry import load_catalog, motion_source_for

    rng = np.random.default_rng(3)
    coarse = _background(rng)
    bg = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR)
    catalog = load_catalog()
    clip_path = bundled_clip_path("walk_01")
    clip = motion_source_for(clip_path, catalog).read(clip_path)
    body, _ = normalize_pose(clip.canonical[::max(1, round(clip.fps / FPS))][:N])
    big, small = (catalog.get("library_renderer", "raster")(size=s) for s in (96, 56))
    colours = rng.integers(0, 256, (64, 3)).astype(np.uint8)
    truth = {"big": {}, "small": {}}

    def draw(img, renderer, pose, az, pelvis):
        view = renderer.render(pose, azimuth_deg=az)
        ys, xs = np.nonzero(view.silhouette)
        dx, dy = np.round(np.asarray(pelvis) - view.center).astype(int)
        yy, xx = ys + dy, xs + dx
        inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
        parts = view.part_id[ys, xs].astype(np.intp) % len(colours)
        img[yy[inside], xx[inside]] = colours[parts[inside]] // 2 + 20
        return view.center + (dx, dy)

    video, empty = root / "two.avi", root / "empty.avi"
    for path, people in ((video, True), (empty, False)):
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
        for i in range(N if people else 20):
            img = bg.copy()
            if people:
                truth["small"][i] = draw(img, small, body[i], 0.0, (28.0, 48.0))
                if i >= ENTER:
                    truth["big"][i] = draw(img, big, body[i], -90.0, (250.0 - 5.0 * (i - ENTER), 56.0))
            vw.write(img)
        vw.release()
    return video, empty, truth


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("people")
    cfg = root / "tiny.toml"
    cfg.write_text(CONFIG)
    lib = root / "lib"
    built = run_cli("library", "build", "--config", cfg, "--out", lib, "--quiet")
    assert built.returncode == 0, built.stderr
    video, empty, truth = _make_videos(root)
    return {"root": root, "cfg": cfg, "lib": lib, "video": video, "empty": empty, "truth": truth}


def _track(scene, out, *extra):
    res = run_cli("track", scene["video"], "--library", scene["lib"], "--out", out, "--config", scene["cfg"],
                  "--background", scene["empty"], "--quiet", "--no-viewer", *extra)
    assert res.returncode == 0, res.stderr
    return res


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _on(doc, truth, tol=12.0):
    """Valid frames whose pelvis lies within ``tol`` px of the person's true pelvis."""
    valid = [f for f in doc["frames"] if f["valid"]]
    return valid, [f for f in valid if f["index"] in truth and
                   np.linalg.norm(np.array(f["joints_2d"][0]) - truth[f["index"]]) < tol]


def test_default_rule_follows_the_larger_walker_only(scene):
    out = scene["root"] / "default"
    res = _track(scene, out)
    doc = json.loads((out / "track.json").read_text())
    valid, on = _on(doc, scene["truth"]["big"])
    assert len(valid) >= 20 and len(on) == len(valid), [f["index"] for f in valid if f not in on]
    assert doc["extra"]["target"].startswith("person ") and "default rule" in doc["extra"]["target"]
    assert "target: person" in res.stdout
    rows = _rows(out / "diagnostics.csv")
    assert all(r["status"] == "absent" and r["valid"] == "0" for r in rows[:ENTER])
    entering = next(r for r in rows if r["status"] != "absent")
    assert int(entering["index"]) <= ENTER + 2
    assert entering["status"] == "partial" and "right image border" in entering["reason"]


def test_target_point_follows_the_small_person(scene):
    out = scene["root"] / "point"
    _track(scene, out, "--target", "28,48@10")
    doc = json.loads((out / "track.json").read_text())
    valid, on = _on(doc, scene["truth"]["small"], tol=10.0)
    assert len(valid) >= N - 6 and len(on) == len(valid)


def test_all_people_writes_one_track_per_person(scene):
    out = scene["root"] / "all"
    res = _track(scene, out, "--all-people", "--no-overlay")
    assert "2 people" in res.stdout
    people = _rows(out / "people.csv")
    assert [p["person"] for p in people] == ["1", "2"]
    assert int(people[0]["first_frame"]) == 0 and ENTER <= int(people[1]["first_frame"]) <= ENTER + 2
    for k, who in ((1, "small"), (2, "big")):
        folder = out / f"person_{k}"
        assert {"track.json", "diagnostics.csv", "config.toml", "track_raw.json"} <= {p.name for p in folder.iterdir()}
        doc = json.loads((folder / "track.json").read_text())
        valid, on = _on(doc, scene["truth"][who], tol=12.0)
        assert len(valid) >= 15 and len(on) == len(valid), (who, len(valid), len(on))


def test_target_options_are_checked_before_anything_runs(scene):
    base = ["track", scene["video"], "--library", scene["lib"], "--out", scene["root"] / "bad"]
    for opts, msg in ((["--target", "12"], "--target must be X,Y"),
                      (["--target-box", "1,2,-3,4"], "width and height must be positive"),
                      (["--target", "1,2", "--all-people"], "not allowed with")):
        res = run_cli(*base, *opts)
        assert res.returncode != 0 and msg in res.stderr and "Traceback" not in res.stderr, res.stderr
    res = run_cli(*base, "--config", scene["cfg"], "--background", scene["empty"], "--quiet", "--target", "200,5@3")
    assert res.returncode == 3 and "no person at the point 200,5 in frame 3" in res.stderr, res.stderr
    assert not (scene["root"] / "bad").exists()
