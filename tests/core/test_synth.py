"""Synthetic evaluation clips: geometry, exact ground truth, file format (section 3)."""

import tomllib

import cv2
import numpy as np
import pydantic
import pytest

from recogpose_core import CANONICAL_JOINTS, InputError, rotation_y
from recogpose_core._data import bundled_clip_path
from recogpose_core._video import read_video
from recogpose_core.synth import (
    ACTOR_PART_NAMES,
    SynthSpec,
    camera_yaw_deg,
    load_ground_truth,
    look_at_camera,
    synthesize_clip,
)
from recogpose_core.synth._scene import bend_path
from recogpose_plugins.motion import BvhSource


@pytest.fixture(scope="module")
def run_clip():
    return BvhSource().read(bundled_clip_path("run_01"))


@pytest.fixture(scope="module")
def clean_clip(run_clip, tmp_path_factory):
    """Nine frames at 320x240 without sensor noise, flicker or blur (compression stays)."""
    spec = SynthSpec(seed=3, duration_s=0.15, image_size=(320, 240), noise_sigma=0.0, flicker=0.0, heading_deg=80.0,
                     optics_blur_px=0.0)
    out = tmp_path_factory.mktemp("synth_clean")
    res = synthesize_clip(run_clip, out, spec=spec)
    return res, load_ground_truth(out)


def test_files_and_video_are_readable(clean_clip):
    res, gt = clean_clip
    assert res.n_frames == len(gt) == 9
    assert {p.name for p in res.directory.iterdir()} == {"gt.json", "gt.npz", "video.mp4"}
    frames = list(read_video(gt.video_path))
    assert len(frames) == len(gt)
    assert frames[0].shape == (240, 320)
    assert gt.image_size == (320, 240)
    # the resolved spec is stored, so the clip is reproducible from its own files
    assert SynthSpec(**gt.meta["spec"]) == res.spec
    for i in range(len(gt)):
        m = gt.mask(i).mask
        assert m.sum() > 500
        pid = gt.part_id(i)
        assert np.array_equal(pid >= 0, m) and pid.max() < len(ACTOR_PART_NAMES)
    assert gt.flow(0) is None
    assert np.array_equal(gt.masks()[4], gt.mask(4).mask)


def test_projection_of_3d_joints_gives_stored_2d(clean_clip):
    _, gt = clean_clip
    K, R, t = gt.camera.K, gt.camera.R, gt.camera.t
    cam = gt.joints_3d @ R.T + t
    uv = cam[..., :2] / cam[..., 2:] * np.diag(K)[:2] + K[:2, 2]
    assert np.abs(uv - gt.joints_2d).max() < 0.01
    # and the projected pelvis lies on the rendered person
    for i in range(len(gt)):
        u, v = np.round(gt.joints_2d[i, 0]).astype(int)
        assert gt.mask(i).mask[v - 2:v + 3, u - 2:u + 3].any()


def test_camera_is_realistic(clean_clip):
    res, gt = clean_clip
    s = res.spec
    assert 3.0 <= s.distance_m <= 6.0 and 3.0 <= s.pitch_deg <= 10.0
    f = gt.camera.K[0, 0] * 656 / 320
    assert 750 <= f <= 950
    # the camera looks down: its optical axis has a negative y component
    assert gt.camera.R[2, 1] < 0
    assert abs(camera_yaw_deg(gt.camera.R) - (s.camera_yaw_deg + s.pan_deg)) < 1e-6


def test_stored_flow_warps_previous_frame_onto_current(clean_clip):
    """Colour at p in frame t matches frame t-1 at p - flow (inside the mask, same part)."""
    _, gt = clean_clip
    frames = [f.image.astype(np.float32) for f in read_video(gt.video_path)]
    h, w = frames[0].shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for i in range(1, len(gt)):
        flow = gt.flow(i)
        assert flow.index == i and flow.field.dtype == np.float32
        m = gt.mask(i).mask
        assert np.array_equal(flow.valid, m)
        assert np.all(flow.field[~m] == 0)
        mx, my = xx - flow.field[..., 0], yy - flow.field[..., 1]
        warped = cv2.remap(frames[i - 1], mx, my, cv2.INTER_LINEAR)
        # points visible in both frames (not disoccluded), away from the silhouette edge
        prev_pid = gt.part_id(i - 1)[np.clip(np.round(my).astype(int), 0, h - 1), np.clip(np.round(mx).astype(int), 0, w - 1)]
        inner = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & (prev_pid == gt.part_id(i))
        assert inner.sum() > 0.5 * m.sum()
        err_flow = np.abs(warped - frames[i]).mean(-1)[inner].mean()
        err_zero = np.abs(frames[i - 1] - frames[i]).mean(-1)[inner].mean()
        assert np.linalg.norm(flow.field[m], axis=1).mean() > 1.0  # the runner really moves
        assert err_flow < 9.0, err_flow          # compression and shading changes remain
        assert err_flow < 0.45 * err_zero, (err_flow, err_zero)


def test_same_spec_gives_same_clip(run_clip, tmp_path, clean_clip):
    _, gt = clean_clip
    spec = SynthSpec(**gt.meta["spec"])
    synthesize_clip(run_clip, tmp_path, spec=spec)
    again = load_ground_truth(tmp_path)
    assert np.array_equal(again.joints_2d, gt.joints_2d)
    assert np.array_equal(again.masks_packed, gt.masks_packed)
    assert np.array_equal(again.flow_values, gt.flow_values)


def test_actor_meshes_are_closed_and_outward(run_clip):
    import trimesh

    from recogpose_core.synth._person import Wardrobe, build_person

    rng = np.random.default_rng(0)
    person = build_person(run_clip.canonical[:20], Wardrobe.random(rng), rng=rng)
    assert len(person.vertices) == len(ACTOR_PART_NAMES)
    for v, f, c in zip(person.vertices, person.faces, person.colors):
        m = trimesh.Trimesh(v, f, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0
        assert c.shape == (v.shape[0], 4) and c.dtype == np.uint8
        assert c[:, :3].std() > 2.0        # textured: not a flat colour


def test_spec_validation():
    with pytest.raises(pydantic.ValidationError):
        SynthSpec(distance_m=8.0)
    with pytest.raises(pydantic.ValidationError):
        SynthSpec(image_size=(321, 240))
    with pytest.raises(pydantic.ValidationError):
        SynthSpec(colour="red")
    a, b = SynthSpec(seed=5).resolved(), SynthSpec(seed=5).resolved()
    assert a == b and a.focal_px is not None and a != SynthSpec(seed=6).resolved()
    assert SynthSpec(seed=5, focal_px=800.0).resolved().focal_px == 800.0


def test_bend_path_walks_on_a_circle():
    """A rigid pose sliding along +z ends up on the circle, turned by s / R."""
    f = 50
    rest = np.random.default_rng(0).normal(0, 20, size=(len(CANONICAL_JOINTS), 3))
    rest[0] = 0.0
    rest[12], rest[16] = (10.0, -5.0, 0.0), (-10.0, -5.0, 0.0)
    s = np.linspace(0.0, 300.0, f)
    joints = rest[None] + np.stack([np.zeros(f), np.full(f, 90.0), s], 1)[:, None]
    radius = 200.0
    out = bend_path(joints, heading_deg=30.0, radius_cm=radius, turn="left")
    th0 = np.deg2rad(30.0)
    centre = np.array([radius * np.cos(th0), -radius * np.sin(th0)])  # on the subject's left
    r = np.hypot(out[:, 0, 0] - centre[0], out[:, 0, 2] - centre[1])
    assert np.allclose(r, radius)
    # the body turns with the path: the hip axis rotates by s / R
    hip = out[:, 12] - out[:, 16]
    yaw = np.degrees(np.arctan2(-hip[:, 2], hip[:, 0]))
    assert np.allclose(np.unwrap(np.deg2rad(yaw - yaw[0])), s / radius)
    # the body shape is not deformed
    assert np.allclose(np.linalg.norm(out - out[:, :1], axis=2), np.linalg.norm(joints - joints[:, :1], axis=2))
    straight = bend_path(joints, heading_deg=90.0, radius_cm=None)
    assert np.allclose(straight[-1, 0], [300.0, 90.0, 0.0])


def test_look_at_camera_geometry():
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    cam = look_at_camera(target=[100.0, 90.0, -50.0], yaw_deg=120.0, pitch_deg=7.0, distance=450.0, K=K)
    assert np.allclose(cam.project([100.0, 90.0, -50.0]), [320, 240])
    assert np.allclose(cam.R @ cam.R.T, np.eye(3)) and np.isclose(np.linalg.det(cam.R), 1.0)
    assert np.isclose(camera_yaw_deg(cam.R), 120.0)
    # the camera's back direction with the pitch removed is rotation_y(yaw) @ +z
    back = -cam.R[2] * np.array([1, 0, 1])
    assert np.allclose(back / np.linalg.norm(back), rotation_y(120.0) @ [0, 0, 1])


def test_bad_inputs(tmp_path, run_clip):
    with pytest.raises(InputError, match="no synthetic ground truth"):
        load_ground_truth(tmp_path)
    (tmp_path / "gt.json").write_text("{\"format\": \"something-else\"}")
    (tmp_path / "gt.npz").write_bytes(b"")
    with pytest.raises(InputError, match="not recogpose synthetic ground truth"):
        load_ground_truth(tmp_path)
    with pytest.raises(InputError, match="start_s"):
        synthesize_clip(run_clip, tmp_path / "x", spec=SynthSpec(start_s=100.0))
    with pytest.raises(InputError, match="background plate"):
        synthesize_clip(run_clip, tmp_path / "y", spec=SynthSpec(background=str(tmp_path / "none.png"), duration_s=0.05))


def test_suite_definition():
    from recogpose_core import list_bundled_clips
    from recogpose_core.synth import SUITE

    bundled = {f"bundled:{c}" for c in list_bundled_clips(source="bvh")}
    assert len(bundled) == 10 and 6 <= len(SUITE) <= 8
    assert len({e.name for e in SUITE}) == len(SUITE)
    for e in SUITE:
        # leave-one-clip-out: the library is every bundled clip but the test clip's own
        assert e.clip in bundled and set(e.library_clips) == bundled - {e.clip}
        s = e.spec.resolved()
        assert 3.0 <= s.distance_m <= 6.0 and s.fps == 60.0 and s.image_size == (656, 490)
        assert s.duration_s is None or s.duration_s <= 3.0
        cfg = tomllib.loads(e.library_config_toml())
        assert cfg["extends"] == "howe2008" and cfg["library"]["clips"] == list(e.library_clips)
    kinds = {e.clip.split(":")[1].split("_")[0] for e in SUITE}
    assert kinds == {"walk", "run"}
    assert len({round(e.spec.heading_deg) % 360 for e in SUITE}) >= 3
    assert any(e.spec.turn_radius_m is not None for e in SUITE)


def test_suite_keeps_the_actor_in_view():
    """Every suite clip keeps the whole actor inside the 656x490 frame (checked without rendering)."""
    from recogpose_core.synth import SUITE
    from recogpose_core.synth._synthesize import prepare_scene, view_margins

    for e in SUITE:
        spec = e.spec.resolved()
        clip = BvhSource().read(bundled_clip_path(e.clip.split(":")[1]))
        scene = prepare_scene(clip, spec)
        margins = view_margins(scene, spec.image_size)
        assert margins.min() > 5.0, (e.name, margins.min(axis=0))
        # the subject really turns relative to the camera along the clip
        hip = scene.joints[:, 12] - scene.joints[:, 16]
        yaw = np.degrees(np.unwrap(np.arctan2(-hip[:, 2], hip[:, 0])))
        if spec.turn_radius_m is not None:
            assert abs(yaw[-10:].mean() - yaw[:10].mean()) > 20.0, e.name


def test_cli_synth_one_clip(tmp_path, capsys):
    from recogpose_registry.cli import main

    code = main(["synth", "bundled:run_02", "--out", str(tmp_path / "c"), "--duration", "0.05", "--size", "160x120",
                 "--seed", "4", "--quiet"])
    assert code == 0
    gt = load_ground_truth(tmp_path / "c")
    assert len(gt) == 3 and gt.image_size == (160, 120) and gt.meta["spec"]["seed"] == 4
    assert "3 frames" in capsys.readouterr().out
    assert main(["synth", "bundled:nope", "--out", str(tmp_path / "d")]) != 0
    assert main(["synth", "bundled:run_02", "--out", str(tmp_path / "d"), "--distance", "9"]) == 2
    err = capsys.readouterr().err
    assert "distance_m" in err and "Traceback" not in err


def test_actor_proportions_scale_trunk_arm_and_leg_bones():
    import recogpose_core as rc
    from recogpose_core import CANONICAL_PARENTS
    from recogpose_core.synth import SynthSpec as _Spec
    from recogpose_core.synth._synthesize import scale_proportions

    rng = np.random.default_rng(5)
    joints = rc.STANDARD_REST_POSE[None] * rc.CM_PER_UNIT + rng.normal(0, 2.0, (3, 20, 3))
    out = scale_proportions(joints, (0.9, 1.0, 1.1))
    par = np.maximum(np.array(CANONICAL_PARENTS), 0)
    ratio = np.linalg.norm(out - out[:, par], axis=-1)[:, 1:] / np.linalg.norm(joints - joints[:, par], axis=-1)[:, 1:]
    names = rc.CANONICAL_JOINTS[1:]
    want = np.array([0.9 if n in ("thorax", "neck", "head") else 1.1 if n[2:] in ("hip", "knee", "ankle", "toe")
                     else 1.0 for n in names])
    np.testing.assert_allclose(ratio, np.broadcast_to(want, ratio.shape), rtol=1e-9)
    np.testing.assert_array_equal(out[:, 0], joints[:, 0])
    drawn = _Spec(seed=3).resolved().proportions
    assert len(drawn) == 3 and all(0.93 <= x <= 1.07 for x in drawn) and len(set(drawn)) == 3
    with pytest.raises(pydantic.ValidationError, match="proportions"):
        _Spec(proportions=(1.0, 1.0, 1.3))
