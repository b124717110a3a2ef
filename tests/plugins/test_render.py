"""Library renderers ``pyrender`` (real EGL) and ``raster``: outputs, flow, mirror, agreement."""

import pickle

import numpy as np
import pytest

from recogpose_core import (
    ConfigError,
    InputError,
    RenderedView,
    mirror_los,
    neutral_pose,
    rotation_y,
    to_camera,
)
from recogpose_core._data import bundled_clip_path
from recogpose_core._pose import normalize_pose
from recogpose_plugins.motion._bvh import BvhSource
from recogpose_plugins.render import PyrenderRenderer, RasterRenderer, register_stage_classes

RENDERERS = {"pyrender": PyrenderRenderer, "raster": RasterRenderer}


@pytest.fixture(scope="module")
def renderers():
    return {name: cls() for name, cls in RENDERERS.items()}


@pytest.fixture(scope="module")
def clip_poses():
    """Real normalized poses (body frame, units) from bundled CMU walk and run clips."""
    out = []
    for name in ("walk_01", "run_01"):
        clip = BvhSource().read(bundled_clip_path(name))
        body, _ = normalize_pose(clip.canonical)
        out.append(body)
    return out


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_hook_registers_both():
    classes = register_stage_classes()
    assert {(c.kind, c.name) for c in classes} == {("library_renderer", "pyrender"), ("library_renderer", "raster")}


@pytest.mark.parametrize("name", list(RENDERERS))
def test_shapes_dtypes_and_geometry(renderers, name, clip_poses):
    r = renderers[name]
    pose = clip_poses[0][10]
    v = r.render(pose, azimuth_deg=30.0, previous=clip_poses[0][9])
    assert isinstance(v, RenderedView)
    s = r.params.size
    assert v.silhouette.shape == (s, s) and v.silhouette.dtype == np.bool_
    assert v.part_id.dtype == np.int16 and v.depth.dtype == np.float32
    assert v.flow.shape == (s, s, 2) and v.flow.dtype == np.float32
    np.testing.assert_array_equal(v.silhouette, v.part_id >= 0)
    assert np.isnan(v.depth[~v.silhouette]).all() and np.isfinite(v.depth[v.silhouette]).all()
    assert set(np.unique(v.part_id)) <= set(range(-1, 16))
    assert (v.flow[~v.silhouette] == 0).all()
    assert v.scale == pytest.approx(0.44, rel=1e-3)  # default: size / 290
    assert RENDERERS[name](size=256).render(pose, azimuth_deg=0.0).silhouette.sum() > 3.5 * v.silhouette.sum()
    # the pelvis is at `center`; the head top and the feet are where the joints project
    cx, cy = v.center
    assert v.silhouette[int(round(cy)), int(round(cx))]
    head = to_camera(pose, 30.0)[3]
    assert v.part_id[int(round(cy - v.scale * head[1])) + 2, int(round(cx + v.scale * head[0]))] == 0
    # the whole body fits: nothing on the border
    assert not (v.silhouette[0].any() or v.silhouette[-1].any() or v.silhouette[:, 0].any() or v.silhouette[:, -1].any())
    # depth: front surface of the torso at azimuth 0 is in front of the pelvis by ~ its depth
    v0 = r.render(neutral_pose(), azimuth_deg=0.0)
    z = v0.depth[int(round(cy)) - 10, int(round(cx))]
    assert 12.0 < z < 25.0


def test_nothing_is_clipped_in_depth(renderers):
    """A limb reaching far towards (or away from) the camera is still drawn."""
    pose = neutral_pose()
    shoulder = pose[4]
    for j, length in ((5, 48.0), (6, 80.6), (7, 92.8)):  # left arm straight out along +z
        pose[j] = shoulder + [0.0, 0.0, length]
    for az in (0.0, 180.0):
        a = renderers["pyrender"].render(pose, azimuth_deg=az)
        b = renderers["raster"].render(pose, azimuth_deg=az)
        assert _iou(a.silhouette, b.silhouette) > 0.97
        hand = a.part_id == 6
        assert hand.any() == (az == 0.0)  # in front of the body at 0, hidden behind it at 180
        if az == 0.0:
            assert np.nanmax(a.depth) > 90.0


@pytest.mark.parametrize("name", list(RENDERERS))
def test_bad_input(renderers, name):
    r = renderers[name]
    with pytest.raises(InputError, match=r"\(20, 3\)"):
        r.render(np.zeros((15, 3)), azimuth_deg=0.0)
    with pytest.raises(InputError, match="previous"):
        r.render(neutral_pose(), azimuth_deg=0.0, previous=np.zeros(3))
    with pytest.raises(InputError, match="azimuth"):
        r.render(neutral_pose(), azimuth_deg=float("nan"))
    with pytest.raises(ConfigError, match="size"):
        RENDERERS[name](size=2)
    with pytest.raises(ConfigError, match="unknown key"):
        RENDERERS[name](body={"tail": {}})


@pytest.mark.parametrize("name", list(RENDERERS))
def test_body_params_change_the_silhouette(name):
    thin = RENDERERS[name](body={"thigh": {"proximal": {"width": 5.0, "depth": 5.0}, "distal": {"width": 4.0, "depth": 4.0}}})
    normal = RENDERERS[name]()
    pose = neutral_pose()
    assert thin.render(pose, azimuth_deg=0.0).silhouette.sum() < normal.render(pose, azimuth_deg=0.0).silhouette.sum() - 100


@pytest.mark.parametrize("name", list(RENDERERS))
def test_pickle_roundtrip_renders_the_same(renderers, name, clip_poses):
    r = renderers[name]
    pose = clip_poses[1][5]
    a = r.render(pose, azimuth_deg=100.0)
    r2 = pickle.loads(pickle.dumps(r))
    b = r2.render(pose, azimuth_deg=100.0)
    np.testing.assert_array_equal(a.part_id, b.part_id)


@pytest.mark.parametrize("name", list(RENDERERS))
@pytest.mark.parametrize("azimuth", [0.0, 50.0, 135.0, 270.0])
def test_mirror_los_inverse_gives_the_same_silhouette(renderers, name, azimuth, clip_poses):
    r = renderers[name]
    pose = clip_poses[1][40]
    # the mirror LOS-inverse in the camera frame, rendered as a body-frame pose at azimuth 0
    mirrored = mirror_los(to_camera(pose, azimuth))
    a = r.render(pose, azimuth_deg=azimuth).silhouette
    b = r.render(mirrored, azimuth_deg=0.0).silhouette
    assert _iou(a, b) >= 0.98


@pytest.mark.parametrize("name", list(RENDERERS))
def test_flow_of_a_translation_is_that_translation(renderers, name, clip_poses):
    r = renderers[name]
    pose = clip_poses[0][20]
    shift = np.array([3.0, -2.0, 4.0])  # body frame, units; previous = pose - shift
    az = 30.0
    v = r.render(pose, azimuth_deg=az, previous=pose - shift)
    t = rotation_y(az) @ shift
    want = np.array([v.scale * t[0], -v.scale * t[1]])
    np.testing.assert_allclose(v.flow[v.silhouette], np.broadcast_to(want, (v.silhouette.sum(), 2)), atol=1e-4)


@pytest.mark.parametrize("name", list(RENDERERS))
def test_flow_of_a_vertical_rotation_has_the_right_sign(renderers, name):
    r = renderers[name]
    pose = neutral_pose()
    delta = 3.0  # degrees: the body turned from facing the camera towards image right
    previous = pose @ rotation_y(-delta).T
    v = r.render(pose, azimuth_deg=0.0, previous=previous)
    torso = np.isin(v.part_id, [2, 3])
    # the front surface (towards the camera) moves to image right: flow_x > 0, ~ s * delta * z
    assert (v.flow[torso, 0] > 0).mean() > 0.95
    want = v.scale * np.deg2rad(delta) * v.depth[torso]
    np.testing.assert_allclose(v.flow[torso, 0], want, rtol=0.05, atol=0.02)
    assert np.abs(v.flow[torso, 1]).max() < 0.05


def test_pyrender_and_raster_agree(renderers, clip_poses):
    pr, ra = renderers["pyrender"], renderers["raster"]
    ious, agree, depth, flow = [], [], [], []
    for poses in clip_poses:
        for i in range(5, len(poses), max(len(poses) // 4, 1)):
            for az in (0.0, 60.0, 90.0, 210.0, 300.0):
                a = pr.render(poses[i], azimuth_deg=az, previous=poses[i - 1])
                b = ra.render(poses[i], azimuth_deg=az, previous=poses[i - 1])
                ious.append(_iou(a.silhouette, b.silhouette))
                both = a.silhouette & b.silhouette
                agree.append((a.part_id[both] == b.part_id[both]).mean())
                same = both & (a.part_id == b.part_id)
                depth.append(np.median(np.abs(a.depth[same] - b.depth[same])))
                flow.append(np.median(np.linalg.norm(a.flow[same] - b.flow[same], axis=-1)))
    assert min(ious) >= 0.97
    assert np.mean(agree) >= 0.93 and min(agree) >= 0.85
    assert np.mean(depth) < 1.0  # units; a part's depth extent is 5-40 units
    assert np.mean(flow) < 0.05  # px


def test_part_frames_follow_real_motion_without_flips(clip_poses):
    """On real mocap at 120 Hz a part frame turns by its bone's turn plus a small twist."""
    model = RasterRenderer().body_model
    for poses in clip_poses:
        r = model.part_frames(poses)[..., :3, :3]
        rel = np.einsum("tpji,tpjk->tpik", r[:-1], r[1:])
        turn = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
        y = r[..., :, 1]
        bone_turn = np.degrees(np.arccos(np.clip((y[:-1] * y[1:]).sum(-1), -1, 1)))
        assert (turn - bone_turn).max() < 10.0


@pytest.mark.parametrize("name", list(RENDERERS))
def test_render_views_equals_one_render_per_azimuth(renderers, name, clip_poses):
    r = renderers[name]
    pose, prev = clip_poses[1][30], clip_poses[1][29]
    azimuths = [0.0, 95.0, 180.0, 300.0]
    many = r.render_views(pose, azimuths, previous=prev)
    assert len(many) == len(azimuths)
    for az, v in zip(azimuths, many):
        one = r.render(pose, azimuth_deg=az, previous=prev)
        np.testing.assert_array_equal(v.part_id, one.part_id)
        np.testing.assert_allclose(v.depth, one.depth, atol=1e-4, equal_nan=True)
        np.testing.assert_allclose(v.flow, one.flow, atol=1e-4)


def test_pyrender_contexts_are_independent(renderers):
    """Closing one renderer, or pyrender's own delete() (which eglTerminates the shared
    display), does not break another live renderer."""
    from recogpose_core._gl import import_pyrender

    a = renderers["pyrender"]
    want = a.render(neutral_pose(), azimuth_deg=0.0).part_id
    other = PyrenderRenderer()
    other.render(neutral_pose(), azimuth_deg=0.0)
    other.close()
    np.testing.assert_array_equal(a.render(neutral_pose(), azimuth_deg=0.0).part_id, want)
    raw = import_pyrender().OffscreenRenderer(16, 16)
    raw.delete()
    np.testing.assert_array_equal(a.render(neutral_pose(), azimuth_deg=0.0).part_id, want)


def test_raster_render_views_is_bit_identical_to_render(renderers, clip_poses):
    """A library build renders each pose's views in one ``render_views`` call; the raster
    renderer's vectorized views must be the per-view renders bit for bit (chunks of views
    included), so the library does not depend on how its views were batched."""
    r = renderers["raster"]
    pose, prev = clip_poses[0][40], clip_poses[0][39]
    azimuths = np.linspace(0.0, 360.0, 9, endpoint=False).astype(np.float32)
    many = r.render_views(pose, azimuths, previous=prev)
    for az, v in zip(azimuths, many):
        one = r.render(pose, azimuth_deg=float(az), previous=prev)
        np.testing.assert_array_equal(v.part_id, one.part_id)
        np.testing.assert_array_equal(v.depth, one.depth)
        np.testing.assert_array_equal(v.flow, one.flow)
