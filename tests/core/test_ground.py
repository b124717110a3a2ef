"""Output steps: the path on the ground, foot contacts, leg IK pinning, and the T-pose BVH."""

from __future__ import annotations

import json

import numpy as np
import pytest

import recogpose_core as rc
from recogpose_core import HUMANEVA_JOINTS
from recogpose_core._blender import blender_import_bvh, find_blender
from recogpose_core._bvh_export import (TRACK_BVH_PARENTS, bone_lengths, constant_length_joints, tpose_offsets,
                                        track_bvh_text, write_track_bvh)
from recogpose_core._contact import LEGS, contact_runs, detect_contacts, pin_feet, two_bone_ik
from recogpose_core._skeleton import HUMANEVA_INDEX
from recogpose_core._trackio import read_track, write_track
from recogpose_core._trajectory import ANKLE_HEIGHT_PER_LEG, CameraHints, ground_track, registration_scale
from recogpose_core._types import PoseTrack
from recogpose_plugins.motion._bvh import parse_bvh, read_bvh

ANKLES = [a for _, _, a in LEGS]
W, H = 640, 480
FOCAL, TILT, HEIGHT = 800.0, 8.0, 150.0


def _project(world: np.ndarray, *, focal=FOCAL, tilt=TILT, height=HEIGHT) -> np.ndarray:
    """Pinhole projection of ground-frame points (x right, y up, z toward the camera; camera at (0, height, 0))."""
    th = np.radians(tilt)
    down, fwd = height - world[..., 1], -world[..., 2]
    y_cam = down * np.cos(th) - fwd * np.sin(th)
    z_cam = down * np.sin(th) + fwd * np.cos(th)
    return np.stack([focal * world[..., 0] / z_cam + (W - 1) / 2, focal * y_cam / z_cam + (H - 1) / 2], axis=-1)


@pytest.fixture(scope="module")
def walk():
    """A real walk (bundled CMU walk_01) on the ground frame, diagonal toward the camera, and its track."""
    clip = read_bvh(rc.bundled_clip_path("walk_01"))
    j = clip.canonical[:150][:, list(HUMANEVA_INDEX)].astype(np.float64)
    start = j[0, 0].copy()
    ang = np.radians(-40.0)  # turn the walk so it heads toward the camera and to the right
    rot = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    d = (j[-1, 0] - start) * (1, 0, 1)
    align = np.arctan2(d[0], d[2])  # walking direction -> +z first
    ra = np.array([[np.cos(-align), 0, np.sin(-align)], [0, 1, 0], [-np.sin(-align), 0, np.cos(-align)]])
    world = (j - start * (1, 0, 1)) @ ra.T @ rot.T + (-40.0, 0.0, -650.0)
    leg = float(np.median(np.linalg.norm(world[:, 9] - world[:, 10], axis=1) + np.linalg.norm(world[:, 10] - world[:, 11], axis=1)))
    low = np.percentile(world[:, ANKLES, 1].min(axis=1), 5)
    world[..., 1] += ANKLE_HEIGHT_PER_LEG * leg - low  # the floor where the method puts it
    n = world.shape[0]
    track = PoseTrack(fps=clip.fps, frame_index=np.arange(n), valid=np.ones(n, bool),
                      joints_3d=world - world[:, :1], joints_2d=_project(world), facing_deg=np.zeros(n))
    return world, track


def test_registration_scale_is_focal_over_depth(walk):
    world, track = walk
    s = registration_scale(track)
    th = np.radians(TILT)
    z_cam = (HEIGHT - world[:, 0, 1]) * np.sin(th) - world[:, 0, 2] * np.cos(th)
    np.testing.assert_allclose(s * z_cam / FOCAL, 1.0, atol=0.04)


@pytest.mark.parametrize("hints", [CameraHints(focal_px=FOCAL), CameraHints(focal_px=FOCAL, tilt_deg=TILT, height_cm=HEIGHT)])
def test_ground_track_recovers_the_path_and_the_camera(walk, hints):
    world, track = walk
    g = ground_track(track, image_size=(W, H), camera=hints)
    # (the mocap's floor drifts by 3 cm over the walk, which the tilt absorbs in part)
    assert abs(g.camera.tilt_deg - TILT) < 2.0 and abs(g.camera.height_cm - HEIGHT) < 20
    err = np.linalg.norm((g.root_world - world[:, 0])[:, [0, 2]], axis=1)
    walked = np.linalg.norm(np.diff(world[:, 0, [0, 2]], axis=0), axis=1).sum()
    assert walked > 100 and err.mean() < 0.06 * walked, (err.mean(), walked)
    assert set(g.camera.estimated) == {k for k in ("tilt_deg", "height_cm") if getattr(hints, k) is None}


def test_ground_track_default_focal_scales_depth_only(walk):
    world, track = walk
    g = ground_track(track, image_size=(W, H))
    assert g.camera.focal_px == pytest.approx(W) and "focal_px" in g.camera.estimated
    lateral = np.corrcoef(g.root_world[:, 0], world[:, 0, 0])[0, 1]
    depth = np.corrcoef(g.root_world[:, 2], world[:, 0, 2])[0, 1]
    assert lateral > 0.98 and depth > 0.98  # same path, depth scaled by W / FOCAL


def test_contacts_match_the_mocap_and_pinning_removes_skating(walk):
    world, track = walk
    g = ground_track(track, image_size=(W, H), camera=CameraHints(focal_px=FOCAL, tilt_deg=TILT, height_cm=HEIGHT))
    speed = np.linalg.norm(np.gradient(world[:, ANKLES][..., [0, 2]], axis=0), axis=-1) * track.fps
    truth = speed < 0.5 * g.leg_cm  # the mocap ankles: still means planted
    assert ((g.contacts == truth).mean()) > 0.8
    assert g.contacts.mean(axis=0).min() > 0.25  # both feet plant in a walk
    for k, a in enumerate(ANKLES):
        for s, e in contact_runs(g.contacts[:, k]):
            pinned = g.joints_world[s:e, a]
            assert np.ptp(pinned[:, [0, 2]], axis=0).max() < 1e-6  # one place on the ground per planted run
            assert pinned[:, 1].min() == pytest.approx(g.ankle_height_cm)  # on the ground, or the heel lifted
    on_ground = np.concatenate([g.joints_world[g.contacts[:, k], a, 1] for k, a in enumerate(ANKLES)])
    assert np.mean(on_ground < g.ankle_height_cm + 0.5) > 0.6  # mostly flat; the heel lifts at push-off
    # the pose is kept: only legs move, and bone lengths stay
    np.testing.assert_array_equal(np.delete(g.joints_world, [10, 11, 13, 14], axis=1),
                                  np.delete(g.joints_unpinned, [10, 11, 13, 14], axis=1))
    lengths = np.stack([np.linalg.norm(g.joints_world[:, i] - g.joints_world[:, p], axis=1)
                        for i, p in enumerate(TRACK_BVH_PARENTS) if p >= 0], axis=1)
    assert np.ptp(lengths, axis=0).max() < 1e-6


def test_detect_contacts_on_a_simple_gait():
    fps, leg = 60.0, 80.0
    t = np.arange(120)
    a = np.zeros((120, 2, 3))
    a[:, :, 1] = 11.6
    swing = (t >= 60)  # left planted then swinging, right the other way round
    a[:, 0, 2] = np.where(swing, (t - 60) * 3.0, 0.0)
    a[:, 0, 1] += np.where(swing, 10 * np.sin(np.pi * (t - 60) / 60), 0.0)
    a[:, 1, 2] = np.where(~swing, t * 3.0, 180.0)
    a[:, 1, 1] += np.where(~swing, 10 * np.sin(np.pi * t / 60), 0.0)
    c = detect_contacts(a, fps=fps, leg_cm=leg)
    assert c[5:55, 0].all() and not c[65:115, 0].any()
    assert c[65:, 1].all() and not c[5:55, 1].any()
    with pytest.raises(ValueError, match="shape"):
        detect_contacts(a[:, 0], fps=fps, leg_cm=leg)


def test_two_bone_ik_reaches_and_keeps_lengths():
    rng = np.random.default_rng(3)
    hip = rng.normal(0, 5, (50, 3))
    knee = hip + (0, -40, 5)
    ankle = knee + (0, -38, -3)
    target = hip + rng.normal(0, 1, (50, 3)) * (10, 5, 10) + (0, -55, 0)  # within reach
    k2, a2 = two_bone_ik(hip, knee, ankle, target, l1=40.0, l2=38.0)
    np.testing.assert_allclose(a2, target, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k2 - hip, axis=1), 40.0)
    np.testing.assert_allclose(np.linalg.norm(a2 - k2, axis=1), 38.0)
    axis = (target - hip) / np.linalg.norm(target - hip, axis=1, keepdims=True)
    side = lambda k: (k - hip) - np.sum((k - hip) * axis, axis=1, keepdims=True) * axis  # noqa: E731
    assert np.all(np.sum(side(k2) * side(knee), axis=1) > 0)  # the knee bends the way it did
    far = hip + (0, -200, 0)
    _, a3 = two_bone_ik(hip, knee, ankle, far, l1=40.0, l2=38.0)
    np.testing.assert_allclose(np.linalg.norm(a3 - hip, axis=1), 78.0, rtol=1e-3)


def test_pin_feet_moves_legs_only_near_planted_runs(walk):
    world, _ = walk
    rel = constant_length_joints(world - world[:, :1], tpose_offsets(world - world[:, :1])) + world[:, :1]
    c = np.zeros((len(world), 2), bool)
    c[40:70, 0] = True
    lengths = bone_lengths(rel)
    out = pin_feet(rel, c, fps=60.0, ankle_height_cm=11.0, lengths=tuple((lengths[k], lengths[a]) for _, k, a in LEGS))
    assert np.ptp(out[40:70, 11][:, [0, 2]], axis=0).max() < 1e-6 and out[40:70, 11, 1].min() == pytest.approx(11.0)
    np.testing.assert_array_equal(out[:, [0, 1, 2, 12, 13, 14]], rel[:, [0, 1, 2, 12, 13, 14]])
    np.testing.assert_array_equal(out[:30], rel[:30])  # beyond the 0.1 s fade
    with pytest.raises(ValueError, match="pin_feet"):
        pin_feet(rel[:, :3], c, fps=60.0, ankle_height_cm=11.0, lengths=((40, 40), (40, 40)))


def test_bvh_is_a_tpose_with_constant_bones_that_walks_the_path(walk):
    world, track = walk
    g = ground_track(track, image_size=(W, H), camera=CameraHints(focal_px=FOCAL))
    text = track_bvh_text(track, world_joints=g.joints_world, offsets=g.offsets)
    data = parse_bvh(text)
    names = [n for n, e in zip(data.names, data.is_end) if not e]
    assert names == list(HUMANEVA_JOINTS)
    joints = [i for i, e in enumerate(data.is_end) if not e]
    pos, _ = data.forward_kinematics()
    np.testing.assert_allclose(pos[:, joints], g.joints_world, atol=1e-3)  # what we computed, through a BVH reader
    off = np.asarray(data.offsets)[joints]
    # zero rotations: spine up, left arm along +x, right along -x, legs down
    assert off[1, 1] > 0 and off[1, 0] == 0 and off[2, 1] > 0
    assert off[4, 0] > 0 and off[5, 0] > 0 and off[7, 0] < 0 and off[8, 0] < 0
    assert np.all(off[[10, 11, 13, 14], 1] < 0) and np.all(off[[10, 11, 13, 14]][:, [0, 2]] == 0)
    assert off[3, 0] > 0 > off[6, 0] and off[9, 0] > 0 > off[12, 0]
    ends = np.asarray(data.offsets)[[i for i, e in enumerate(data.is_end) if e]]
    assert np.all(np.linalg.norm(ends, axis=1) > 1.0)  # no zero-length bone for an importer to drop
    lengths = np.linalg.norm(pos[:, joints][:, 1:] - pos[:, joints][:, [p for p in TRACK_BVH_PARENTS[1:]]], axis=-1)
    assert np.ptp(lengths, axis=0).max() < 1e-3


def test_track_file_keeps_root_world_and_contacts(tmp_path, walk):
    _, track = walk
    g = ground_track(track, image_size=(W, H))
    valid = track.valid.copy()
    valid[3] = False
    t = PoseTrack(fps=track.fps, frame_index=track.frame_index, valid=valid,
                  joints_3d=np.where(valid[:, None, None], track.joints_3d, np.nan), joints_2d=track.joints_2d,
                  facing_deg=track.facing_deg, root_world=np.where(valid[:, None], g.root_world, np.nan),
                  contacts=g.contacts & valid[:, None])
    write_track(tmp_path / "t.json", t)
    back = read_track(tmp_path / "t.json")
    np.testing.assert_allclose(back.root_world[valid], g.root_world[valid])
    assert np.isnan(back.root_world[3]).all()
    np.testing.assert_array_equal(back.contacts, g.contacts & valid[:, None])
    doc = json.loads((tmp_path / "t.json").read_text())
    doc["frames"][0]["contact"] = [1, 0]
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(rc.InputError, match=r"frames\[0\]\.contact must be two booleans"):
        read_track(tmp_path / "bad.json")
    plain = read_track_without(tmp_path, track)
    assert plain.root_world is None and plain.contacts is None


def read_track_without(tmp_path, track):
    write_track(tmp_path / "plain.json", track)
    return read_track(tmp_path / "plain.json")


def test_camera_hints_are_checked():
    with pytest.raises(ValueError, match="tilt_deg must be a number in"):
        CameraHints(tilt_deg=95.0)
    with pytest.raises(ValueError, match="height_cm must be a number > 0"):
        CameraHints(height_cm=0.0)
    with pytest.raises(ValueError, match="focal_px"):
        CameraHints(focal_px=float("nan"))


@pytest.mark.skipif(find_blender() is None, reason="Blender is not installed (Debian: apt-get install blender); "
                    "the BVH import check in the real client is skipped")
def test_blender_imports_the_bvh_cleanly(tmp_path, walk):
    """Blender's own importer (headless): frames, constant bones, root travel, planted feet on the ground."""
    world, track = walk
    g = ground_track(track, image_size=(W, H), camera=CameraHints(focal_px=FOCAL))
    bvh = write_track_bvh(tmp_path / "walk.bvh", track, world_joints=g.joints_world, offsets=g.offsets)
    imp = blender_import_bvh(bvh)
    assert imp.heads.shape == (len(track), len(HUMANEVA_JOINTS), 3)
    assert imp.fps == pytest.approx(track.fps, rel=1e-3)
    assert set(imp.names) == set(HUMANEVA_JOINTS)
    # left/right names Blender's mirroring tools pair up
    assert {n: f for n, f in zip(imp.names, imp.flipped)}["l_hip"] == "r_hip"
    h = imp.heads[:, [imp.names.index(n) for n in HUMANEVA_JOINTS]] * 100.0  # cm, Blender axes (z up, -y forward)
    ours = np.stack([g.joints_world[..., 0], -g.joints_world[..., 2], g.joints_world[..., 1]], axis=-1)
    np.testing.assert_allclose(h, ours, atol=0.05)
    lengths = np.stack([np.linalg.norm(h[:, i] - h[:, p], axis=1) for i, p in enumerate(TRACK_BVH_PARENTS) if p >= 0], 1)
    assert np.ptp(lengths, axis=0).max() < 0.01
    travel = np.linalg.norm(np.diff(h[:, 0, :2], axis=0), axis=1).sum()
    ours_travel = np.linalg.norm(np.diff(g.root_world[:, [0, 2]], axis=0), axis=1).sum()
    assert travel > 100 and travel == pytest.approx(ours_travel, rel=1e-3)
    for k, a in enumerate(ANKLES):  # planted feet: on the ground (the heel may lift), not sliding
        for s, e in contact_runs(g.contacts[:, k]):
            assert h[s:e, a, 2].min() == pytest.approx(g.ankle_height_cm, abs=0.01)
            assert np.ptp(h[s:e, a, :2], axis=0).max() < 0.01
    # the rest pose is the T-pose: arms out sideways (Blender x), legs straight down (Blender -z)
    rest = dict(zip(imp.names, imp.rest_tails - imp.rest_heads))
    assert rest["l_shoulder"][0] > 0.1 and abs(rest["l_shoulder"][2]) < 1e-4
    assert rest["l_hip"][2] < -0.3 and abs(rest["l_hip"][0]) < 1e-4
