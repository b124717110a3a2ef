"""The ``[refiner]`` stage: ``silhouette_fit`` on rendered silhouettes, its params, the slot and presets."""

import dataclasses
import pickle

import numpy as np
import pytest

from recogpose_core import CANONICAL_JOINTS, ConfigError, Mask, Observation, STAGE_SLOTS, joint_index, to_camera
from recogpose_core._boundary import extract_boundary
from recogpose_core._data import bundled_clip_path
from recogpose_core._pose import normalize_pose
from recogpose_plugins.motion import BvhSource
from recogpose_plugins.refinement import NoRefiner, SilhouetteFit, SilhouetteFitParams, fit_limbs, sample_silhouette
from recogpose_plugins.refinement._silhouette_fit import MOVED, TRUNK_MOVED, _caps
from recogpose_plugins.render import RasterRenderer

AZ = 90.0  # side view: the legs apart


@pytest.fixture(scope="module")
def scene():
    """A walking pose rendered by the library renderer: its silhouette, the joints in the image."""
    clip = BvhSource().read(bundled_clip_path("walk_01"))
    body, _ = normalize_pose(clip.canonical[30])
    renderer = RasterRenderer({"size": 256, "scale": 1.0})
    view = renderer.render(body, azimuth_deg=AZ)
    cam = to_camera(body, AZ)
    pts = view.center + view.scale * np.stack([cam[:, 0], -cam[:, 1]], axis=1)
    mask = Mask(0, view.silhouette)
    obs = Observation(index=0, mask=mask, boundary=extract_boundary(view.silhouette, n_points=100))
    parts = np.array([[a, b] for a, b in __import__("recogpose_core").body.PART_JOINTS])
    lengths = np.linalg.norm(cam[parts[:, 1]] - cam[parts[:, 0]], axis=1)
    return {"pts": pts, "obs": obs, "scale": float(view.scale), "lengths": lengths}


def _perturb(pts, *, by):
    """Move the left ankle (and toe) and the top of the head by about ``by`` pixels."""
    out = pts.copy()
    for j in ("l_ankle", "l_toe"):
        out[joint_index(j)] += (by, -0.5 * by)
    out[joint_index("head")] += (0.0, -by)
    return out


def test_a_perturbed_pose_is_refined_back_toward_the_rendered_silhouette(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    caps = _caps(None)
    start = _perturb(scene["pts"], by=12.0)
    moved = [joint_index(j) for j in ("l_ankle", "head")]
    before = np.linalg.norm(start[moved] - scene["pts"][moved], axis=1)
    fit = fit_limbs(start, scene["lengths"], scene["scale"], sample, caps, SilhouetteFitParams(iterations=8))
    after = np.linalg.norm(fit.points[moved] - scene["pts"][moved], axis=1)
    assert np.all(after < 0.5 * before), (before, after)
    # the joints not moved by the fit stay where they were
    fixed = [joint_index(j) for j in ("pelvis", "thorax", "l_hip", "r_shoulder")]
    np.testing.assert_array_equal(fit.points[fixed], start[fixed])


def test_the_true_pose_stays_nearly_put(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    fit = fit_limbs(scene["pts"], scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams())
    shift = np.linalg.norm(fit.points - scene["pts"], axis=1)
    assert shift.max() < 0.03 * sample.height  # a few pixels at most: the model's capsules are not the mesh


def test_the_prior_and_the_temporal_term_hold_the_pose(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    start = _perturb(scene["pts"], by=12.0)
    free = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams())
    stiff = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams(prior_sigma=0.002))
    held = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams(),
                     previous=np.zeros((len(MOVED) + 1, 2)), temporal_sigma=0.002)
    assert np.abs(free.shift).max() > 0.02
    assert np.abs(stiff.shift).max() < 0.2 * np.abs(free.shift).max()
    assert np.abs(held.shift).max() < 0.2 * np.abs(free.shift).max()


def test_sample_keeps_a_small_coarse_mask_and_the_boundary(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=32)
    assert sample.mask().shape[0] <= 32 + 2 and sample.packed.nbytes < 400
    assert sample.boundary.shape == (100, 2)
    assert sample_silhouette(Observation(index=1, mask=Mask(1, np.zeros((8, 8), bool))), grid_rows=32) is None
    # the coarse mask covers the silhouette where it is: its cells map back onto the person
    m = sample.mask()
    ys, xs = np.nonzero(m)
    img = np.stack([sample.origin[0] + sample.step * xs, sample.origin[1] + sample.step * ys], 1).round().astype(int)
    full = scene["obs"].mask.mask
    assert full[img[:, 1].clip(0, full.shape[0] - 1), img[:, 0].clip(0, full.shape[1] - 1)].mean() > 0.9


@pytest.mark.parametrize("bad", [{"iterations": 0}, {"prior_sigma": 0.0}, {"lift": "guess"}, {"grid_rows": 4},
                                 {"huber": float("nan")}, {"unknown": 1}])
def test_bad_params_are_config_errors(bad):
    with pytest.raises(ConfigError, match="silhouette_fit"):
        SilhouetteFit(bad)


def test_the_slot_sits_between_chainer_and_smoother_and_defaults_to_none():
    names = [s.name for s in STAGE_SLOTS]
    assert names.index("chainer") < names.index("refiner") < names.index("smoother")
    slot = STAGE_SLOTS[names.index("refiner")]
    assert slot.default == ("none",) and slot.kind == "refiner"


def test_presets_recogpose_refines_and_howe2008_does_not():
    from recogpose_registry._config import load_preset, resolve_config
    from recogpose_registry import load_catalog

    cat = load_catalog()
    assert resolve_config(load_preset("howe2008"), cat).refiner.plugin == "none"
    assert resolve_config(load_preset("recogpose"), cat).refiner.plugin == "silhouette_fit"


def test_no_refiner_returns_the_track_itself():
    from recogpose_core import PoseTrack

    t = PoseTrack(fps=30.0, frame_index=np.arange(2), valid=np.ones(2, bool), joints_3d=np.zeros((2, 15, 3)),
                  joints_2d=np.zeros((2, 15, 2)), facing_deg=np.zeros(2))
    r = NoRefiner()
    assert r.refine(t, [None, None], None, fps=30.0) is t
    assert r.start(None, fps=30.0).push(t, None) is t


def test_translate_recovers_a_shifted_registration(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    start = scene["pts"] + np.array([6.0, -4.0])
    fit = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None),
                    SilhouetteFitParams(translate=True, iterations=8))
    off = fit.offset * sample.height
    assert np.linalg.norm(off - [-6.0, 4.0]) < 2.5, off
    still = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams(iterations=8))
    assert np.all(still.offset == 0.0)


def test_direction_lift_turns_the_bones_and_keeps_their_lengths():
    from recogpose_core import CANONICAL_PARENTS
    from recogpose_plugins.refinement._silhouette_fit import _turn_bones

    rng = np.random.default_rng(3)
    joints = rng.normal(0.0, 20.0, (len(CANONICAL_JOINTS), 3))
    points = np.stack([joints[:, 0], -joints[:, 1]], axis=1) * 2.0 + 100.0
    ankle, knee = joint_index("l_ankle"), joint_index("l_knee")
    target = points.copy()
    target[ankle] = target[knee] + 1.5 * np.array([[0.0, 1.0]]) * np.linalg.norm(points[ankle] - points[knee])
    out = _turn_bones(joints, target)
    bones = [(j, p) for j, p in enumerate(CANONICAL_PARENTS) if p >= 0]
    for j, p in bones:
        assert np.linalg.norm(out[j] - out[p]) == pytest.approx(np.linalg.norm(joints[j] - joints[p]))
    d = out[ankle, :2] - out[knee, :2]
    assert d[0] == pytest.approx(0.0, abs=1e-9) and d[1] < 0  # straight down the image: -y in 3D
    np.testing.assert_allclose(_turn_bones(joints, points), joints, atol=1e-9)  # the pose's own image: unchanged


def _lean(pts, *, deg):
    """The upper body (thorax and everything above it) turned by ``deg`` about the pelvis in the image."""
    out = pts.copy()
    upper = [joint_index(j) for j in ("thorax", "neck", "head", "l_shoulder", "l_elbow", "l_wrist", "l_hand",
                                      "r_shoulder", "r_elbow", "r_wrist", "r_hand")]
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    d = out[upper] - out[joint_index("pelvis")]
    out[upper] = out[joint_index("pelvis")] + d @ np.array([[c, s], [-s, c]])
    return out


def test_trunk_turns_a_leaning_upper_body_back_and_is_off_by_default(scene):
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    start = _lean(scene["pts"], deg=12.0)
    th = joint_index("thorax")
    before = np.linalg.norm(start[th] - scene["pts"][th])
    limbs = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams(iterations=8))
    trunk = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None),
                      SilhouetteFitParams(iterations=8, trunk=True))
    np.testing.assert_array_equal(limbs.points[th], start[th])  # without trunk the thorax stays
    assert trunk.shift.shape == (len(TRUNK_MOVED) + 1, 2)
    after = np.linalg.norm(trunk.points[th] - scene["pts"][th])
    assert after < 0.5 * before, (before, after)
    # the thorax moves across its bone only (a turn about the pelvis)
    up = start[th] - start[joint_index("pelvis")]
    assert abs(np.dot(trunk.points[th] - start[th], up)) < 1e-6 * np.linalg.norm(up) * max(after, 1.0)
    # a stiff prior holds it
    stiff = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None),
                      SilhouetteFitParams(iterations=8, trunk=True, trunk_sigma=1e-4))
    assert np.linalg.norm(stiff.points[th] - start[th]) < 0.1 * before


def test_trunk_lift_turns_the_shoulders_and_neck_with_the_thorax():
    from recogpose_plugins.refinement._silhouette_fit import _TRUNK, _turn_bones
    from recogpose_core import CANONICAL_PARENTS

    rng = np.random.default_rng(3)
    joints = rng.normal(size=(len(CANONICAL_JOINTS), 3)) * 20.0
    joints[0] = 0.0
    pts = np.stack([joints[:, 0], -joints[:, 1]], axis=1)      # image = camera x, -y at 1 px per cm
    th = joint_index("thorax")
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))
    turned = pts.copy()
    turned[th] = pts[th] @ np.array([[c, s], [-s, c]])           # the thorax turned about the pelvis
    out = _turn_bones(joints, turned, _TRUNK)
    turn = np.degrees(np.arctan2(out[th, 1], out[th, 0]) - np.arctan2(joints[th, 1], joints[th, 0]))
    assert abs((turn + 180) % 360 - 180) > 9.0   # the thorax's bone turned by the 10 degrees (camera y up: -10)
    for name in ("neck", "l_shoulder", "r_shoulder"):
        j = joint_index(name)
        p = CANONICAL_PARENTS[j]
        a, b = joints[j] - joints[p], out[j] - out[p]
        np.testing.assert_allclose(np.linalg.norm(b[:2]), np.linalg.norm(a[:2]))   # the same bone, turned
        np.testing.assert_allclose(b[2], a[2])
        ang = np.degrees(np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0]))
        np.testing.assert_allclose((ang - turn + 180) % 360 - 180, 0.0, atol=1e-9)
    np.testing.assert_allclose(out[th, 2], joints[th, 2])


def _bone_angles(points, names=MOVED):
    """Image direction (radians) of each named joint's bone (parent -> joint), (len(names),)."""
    from recogpose_core import CANONICAL_PARENTS
    j = np.array([joint_index(n) for n in names])
    d = points[j] - points[np.array([CANONICAL_PARENTS[i] for i in j])]
    return np.arctan2(d[:, 1], d[:, 0])


def test_the_turn_prior_holds_the_bones_directions_and_lets_them_slide(scene):
    from recogpose_plugins.refinement._silhouette_fit import _turn_rows, _LIMBS, _TURN_BONES
    limbs = _TURN_BONES["limbs"]
    sample = sample_silhouette(scene["obs"], grid_rows=96)
    start = _perturb(scene["pts"], by=12.0)
    free = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams())
    held = fit_limbs(start, scene["lengths"], scene["scale"], sample, _caps(None), SilhouetteFitParams(turn_sigma_deg=0.05))
    turn_free = np.abs(np.angle(np.exp(1j * (_bone_angles(free.points, limbs) - _bone_angles(start, limbs)))))
    turn_held = np.abs(np.angle(np.exp(1j * (_bone_angles(held.points, limbs) - _bone_angles(start, limbs)))))
    assert turn_free.max() > np.radians(3)
    assert turn_held.max() < 0.1 * turn_free.max()
    # the rows are the linearized turns: a small displacement of the left ankle across its shin
    nv = _LIMBS.n_var
    free_vars = np.arange(2 * nv - 2)
    rows = _turn_rows(start, _LIMBS, free_vars, sample.height)
    x = np.zeros((nv, 2))
    ank, knee = joint_index("l_ankle"), joint_index("l_knee")
    shin = start[ank] - start[knee]
    x[MOVED.index("l_ankle")] = 1e-4 * np.array([-shin[1], shin[0]]) / np.linalg.norm(shin)
    moved = start.copy()
    moved[ank] += sample.height * x[MOVED.index("l_ankle")]
    want = np.angle(np.exp(1j * (_bone_angles(moved, limbs) - _bone_angles(start, limbs))))
    np.testing.assert_allclose(rows @ x.ravel()[free_vars], want, atol=1e-9)


def test_the_turn_prior_is_off_by_default():
    assert SilhouetteFitParams().turn_sigma_deg is None
    with pytest.raises(ValueError):
        SilhouetteFitParams(turn_sigma_deg=0.0)
