"""Tests of recogpose_core._pose: normalization, D_psi (eq 7), selection, neighbours, resampling."""

from __future__ import annotations

import numpy as np
import pytest

import recogpose_core as rc
from recogpose_core import CANONICAL_PARENTS, MotionClip, joint_index
from recogpose_plugins.motion._bvh import parse_bvh, read_bvh
from recogpose_plugins.motion._mapping import resolve_joint_map

BONES = [(p, j) for j, p in enumerate(CANONICAL_PARENTS) if p >= 0]


@pytest.fixture(scope="module")
def walk():
    return read_bvh(rc.bundled_clip_path("walk_01"))


@pytest.fixture(scope="module")
def run():
    return read_bvh(rc.bundled_clip_path("run_01"))


def _bone_vectors(p):
    return np.stack([p[..., j, :] - p[..., par, :] for par, j in BONES], axis=-2)


def _random_poses(n, seed=0, spread=15.0):
    rng = np.random.default_rng(seed)
    base = rc.STANDARD_REST_POSE
    return base + rng.normal(0, spread, (n, 20, 3))


# ---------------------------------------------------------------- standard skeleton

def test_standard_lengths_follow_the_bundled_skeleton():
    lengths = rc.STANDARD_BONE_LENGTHS
    assert lengths.shape == (20,) and not lengths.flags.writeable
    assert lengths[joint_index("thorax")] == pytest.approx(40.0)
    assert lengths[0] == 0
    swap = np.asarray(rc.LEFT_RIGHT_SWAP)
    np.testing.assert_allclose(lengths, lengths[swap])
    # recompute from the bundled BVH rest pose (all channels zero), left/right averaged
    path = rc.bundled_clip_path("walk_03")
    data = parse_bvh(path.read_text())
    pos, _ = data.forward_kinematics(np.zeros((1, data.n_channels)))
    canon = pos[0, resolve_joint_map(data.names)]
    bones = np.zeros((20, 3))
    for par, j in BONES:
        bones[j] = canon[j] - canon[par]
    sym = 0.5 * (bones + bones[swap] * [-1, 1, 1])
    np.testing.assert_allclose(np.linalg.norm(sym, axis=1) / np.linalg.norm(sym[1]) * 40.0, lengths, atol=1e-5)
    np.testing.assert_allclose(rc.STANDARD_REST_POSE, _chain(sym) / rc.CM_PER_UNIT, atol=1e-5)
    assert rc.CM_PER_UNIT == pytest.approx(np.linalg.norm(sym[1]) / 40.0, rel=1e-6)


def _chain(bones):
    pos = np.zeros_like(bones)
    for par, j in BONES:
        pos[j] = pos[par] + bones[j]
    return pos


def test_cm_per_unit_and_height(walk, run):
    assert rc.skeletal_height(rc.STANDARD_REST_POSE) == pytest.approx(rc.STANDARD_HEIGHT_UNITS)
    scale = rc.cm_per_unit([walk, run])
    assert scale == pytest.approx(rc.CM_PER_UNIT, rel=0.01)
    # a body twice as large gives twice the scale
    assert rc.cm_per_unit([walk.canonical * 2.0]) == pytest.approx(2 * rc.cm_per_unit([walk]))
    with pytest.raises(ValueError):
        rc.cm_per_unit([])


# ---------------------------------------------------------------- normalization

def _angles_between_adjacent_bones(p):
    vec = _bone_vectors(p)
    vec = vec / np.linalg.norm(vec, axis=-1, keepdims=True)
    idx = {j: k for k, (_par, j) in enumerate(BONES)}
    out = []
    for k, (par, j) in enumerate(BONES):
        if par in idx:  # bone parent(par)->par followed by par->j
            out.append(np.einsum("...a,...a->...", vec[..., idx[par], :], vec[..., k, :]))
    return np.arccos(np.clip(np.stack(out, -1), -1, 1))


def test_normalize_real_clip_standard_lengths_and_angles(walk):
    world = walk.canonical
    body, facing = rc.normalize_pose(world)
    assert body.shape == world.shape and facing.shape == (len(walk),) and body.dtype == np.float64
    np.testing.assert_allclose(body[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(_bone_vectors(body), axis=-1),
                               np.broadcast_to(rc.STANDARD_BONE_LENGTHS[[j for _p, j in BONES]], (len(walk), 19)),
                               atol=1e-9)
    np.testing.assert_allclose(_angles_between_adjacent_bones(body), _angles_between_adjacent_bones(world), atol=1e-7)
    # hip axis along +x, subject walks along +z in these clips: facing about 0
    hip = body[:, joint_index("l_hip")] - body[:, joint_index("r_hip")]
    np.testing.assert_allclose(hip[:, 2], 0.0, atol=1e-9)
    assert (hip[:, 0] > 0).all()
    assert np.abs(np.median(facing)) < 20


def test_only_yaw_is_removed_and_facing_is_recovered(walk):
    world = walk.canonical[::20]
    body, facing = rc.normalize_pose(world)
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-180, 180, len(world))
    turned = np.einsum("fab,fjb->fja", rc.rotation_y(yaw), world) + rng.normal(0, 100, (len(world), 1, 3))
    body2, facing2 = rc.normalize_pose(turned)
    np.testing.assert_allclose(body2, body, atol=1e-9)
    np.testing.assert_allclose(rc.wrap_degrees(facing2 - facing - yaw), 0.0, atol=1e-9)
    # lean is kept: a pose pitched forward stays pitched (thorax ahead of the pelvis)
    pose = rc.STANDARD_REST_POSE.copy()
    pitch = np.deg2rad(30)
    r = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    leaned = pose @ r.T
    b, f = rc.normalize_pose(leaned)
    np.testing.assert_allclose(b, leaned, atol=1e-9)
    assert f == pytest.approx(0.0)
    thorax = b[joint_index("thorax")]
    assert thorax[2] > 15 and thorax[1] > 25


def test_facing_convention_and_denormalize():
    pose = rc.STANDARD_REST_POSE
    turned = pose @ rc.rotation_y(90.0).T  # now faces +x (the old left)
    body, facing = rc.normalize_pose(turned)
    assert facing == pytest.approx(90.0)
    np.testing.assert_allclose(body, pose, atol=1e-9)
    back = rc.denormalize_pose(body, facing, pelvis=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(back, turned + [1.0, 2.0, 3.0], atol=1e-9)
    with pytest.raises(ValueError, match=r"\(\.\.\., 20, 3\)"):
        rc.normalize_pose(np.zeros((5, 15, 3)))


def test_zero_length_bone_takes_rest_direction():
    pose = rc.STANDARD_REST_POSE.copy()
    pose[joint_index("l_hand")] = pose[joint_index("l_wrist")]
    body, _ = rc.normalize_pose(pose)
    np.testing.assert_allclose(body, rc.STANDARD_REST_POSE, atol=1e-9)


# ---------------------------------------------------------------- D_psi

def test_pose_distance_properties():
    a, b, c = _random_poses(3, seed=2)
    d = rc.pose_distance
    assert d(a, a) == 0
    assert d(a, b) == pytest.approx(d(b, a))
    assert d(a, c) <= d(a, b) + d(b, c) + 1e-12
    moved = a.copy()
    moved[joint_index("r_toe")] += [3.0, 4.0, 0.0]
    moved[joint_index("head")] += [0.0, 1.0, 0.0]
    assert d(a, moved) == pytest.approx(5.0)  # the largest joint displacement, not a sum
    stack = _random_poses(7, seed=3)
    assert d(stack, a).shape == (7,)
    assert d(stack[:, None], stack[None]).shape == (7, 7)
    with pytest.raises(ValueError):
        d(np.zeros((20, 3)), np.zeros((15, 3)))


def test_pairwise_matches_broadcast_and_chunks():
    a, b = _random_poses(23, seed=4), _random_poses(17, seed=5)
    ref = rc.pose_distance(a[:, None], b[None])
    np.testing.assert_allclose(rc.pairwise_pose_distance(a, b), ref, rtol=1e-12)
    np.testing.assert_allclose(rc.pairwise_pose_distance(a, b, max_bytes=1), ref, rtol=1e-12)
    sq = rc.pairwise_pose_distance(a)
    assert sq.shape == (23, 23) and np.all(np.diag(sq) == 0)


# ---------------------------------------------------------------- selection and neighbours

def test_select_library_poses_rule():
    rng = np.random.default_rng(6)  # a random walk in pose space, like a motion
    poses = rc.STANDARD_REST_POSE + np.cumsum(rng.normal(0, 0.7, (200, 20, 3)), axis=0)
    kept = rc.select_library_poses(poses, d_l=4.0)
    assert kept[0] == 0 and np.all(np.diff(kept) > 0)
    d = rc.pairwise_pose_distance(poses)
    sub = d[np.ix_(kept, kept)]
    assert (sub[~np.eye(len(kept), dtype=bool)] > 4.0).all()
    rejected = np.setdiff1d(np.arange(200), kept)
    for i in rejected:  # each rejected pose is within d_l of a pose kept before it
        earlier = kept[kept < i]
        assert d[i, earlier].min() <= 4.0
    assert 40 < len(kept) < 200  # more than the 32 recent poses tested first
    naive = []
    for i in range(200):
        if all(d[i, k] > 4.0 for k in naive):
            naive.append(i)
    assert kept.tolist() == naive
    assert len(rc.select_library_poses(poses, d_l=0.0)) == 200
    assert len(rc.select_library_poses(poses, d_l=1e6)) == 1


def test_selection_on_bundled_clip(walk):
    body, _ = rc.normalize_pose(rc.resample_clip(walk, 60.0).canonical)
    kept = rc.select_library_poses(body, d_l=4.0)
    # 4 units = 2.3 cm on this skeleton: most 60 Hz frames differ by more
    assert 0.5 * len(body) < len(kept) <= len(body)
    # at the paper's 5.5 cm (~9.45 units) it keeps every third frame or so
    kept_paper = rc.select_library_poses(body, d_l=5.5 / rc.CM_PER_UNIT)
    assert len(body) / 8 < len(kept_paper) < len(body) / 2


def test_neighbour_lists_against_brute_force():
    for seed, n in ((7, 1), (8, 60), (9, 150)):
        poses = _random_poses(n, seed=seed, spread=4.0)
        nl = rc.neighbour_lists(poses, d_n=12.0, max_bytes=2000)
        d = rc.pairwise_pose_distance(poses)
        assert nl.indptr.shape == (n + 1,) and nl.indptr[-1] == len(nl.indices) == len(nl.distances)
        for i in range(n):
            row = nl.indices[nl.indptr[i]:nl.indptr[i + 1]]
            dist = nl.distances[nl.indptr[i]:nl.indptr[i + 1]]
            want = np.flatnonzero((d[i] < 12.0) & (np.arange(n) != i))
            assert sorted(row.tolist()) == want.tolist()
            np.testing.assert_allclose(dist, d[i, row], rtol=1e-12)
            assert np.all(np.diff(dist) >= 0)
        if n == 150:
            assert 0 < len(nl.indices) < n * (n - 1)
    empty = rc.neighbour_lists(np.zeros((0, 20, 3)))
    assert empty.indptr.tolist() == [0] and empty.indices.size == 0
    indptr, indices, distances = nl  # plain tuple unpacking works
    assert indices.dtype == np.int64 and indptr.dtype == np.int64


# ---------------------------------------------------------------- resampling

def test_resample_120_to_60(walk):
    half = rc.resample_clip(walk, 60.0)
    assert half.fps == 60.0 and len(half) == 172
    np.testing.assert_allclose(half.positions, walk.positions[::2], atol=1e-9)
    np.testing.assert_allclose(half.canonical, walk.canonical[::2], atol=1e-9)
    np.testing.assert_allclose(half.rotations, walk.rotations[::2], atol=1e-9)
    assert rc.resample_clip(walk, 120.0) is walk


def test_resample_interpolates_positions_linearly_and_rotations_by_slerp():
    rot = np.stack([rc.rotation_y(0.0), rc.rotation_y(120.0)])[:, None]
    pos = np.array([[[0.0, 0.0, 0.0]], [[3.0, 6.0, 9.0]]])
    clip = MotionClip(name="t", fps=1.0, joint_names=("a",), parents=(-1,), positions=pos,
                      rotations=rot, canonical=np.repeat(pos, 20, axis=1))
    up = rc.resample_clip(clip, 3.0)
    assert len(up) == 4
    np.testing.assert_allclose(up.positions[:, 0], [[0, 0, 0], [1, 2, 3], [2, 4, 6], [3, 6, 9]], atol=1e-12)
    np.testing.assert_allclose(up.canonical[:, 5], up.positions[:, 0])
    for k, ang in enumerate((0.0, 40.0, 80.0, 120.0)):
        np.testing.assert_allclose(up.rotations[k, 0], rc.rotation_y(ang), atol=1e-12)
    with pytest.raises(ValueError):
        rc.resample_clip(clip, 0.0)


# ---------------------------------------------------------------- mirror

def test_mirror_los_view_matches_camera_frame_mirror(walk):
    body, _ = rc.normalize_pose(walk.canonical[::40])
    for az in (0.0, 30.0, 90.0, -130.0):
        cam = rc.to_camera(body, az)
        mb, maz = rc.mirror_los_view(body, az)
        np.testing.assert_allclose(rc.to_camera(mb, maz), rc.mirror_los(cam), atol=1e-9)
        # still a normalized body pose
        b2, f2 = rc.normalize_pose(mb)
        np.testing.assert_allclose(b2, mb, atol=1e-9)
        np.testing.assert_allclose(f2, 0.0, atol=1e-9)
    np.testing.assert_allclose(rc.mirror_body(rc.mirror_body(body)), body)


# ---------------------------------------------------------------- the ASF standard skeleton

def test_asf_skeleton_is_the_mean_of_the_bundled_asf_subjects():
    from recogpose_plugins.motion._asf_amc import read_asf_amc

    subjects = ("02", "05", "07", "09", "127")
    bones = np.mean([_bone_vectors(read_asf_amc(rc.ASF_AMC_DIR / f"{s}.asf").canonical[0]) for s in subjects], axis=0)
    lengths_cm = np.linalg.norm(bones, axis=-1)
    # left/right averaged, like the standard skeleton
    swap = [BONES.index((rc.LEFT_RIGHT_SWAP[p], rc.LEFT_RIGHT_SWAP[j])) for p, j in BONES]
    sym = 0.5 * (lengths_cm + lengths_cm[swap])
    asf = rc.standard_skeleton("cmu_asf")
    want = np.array([asf.bone_lengths[j] for _, j in BONES]) * rc.CM_PER_UNIT
    np.testing.assert_allclose(want, sym, atol=0.02)
    thorax = BONES.index((joint_index("pelvis"), joint_index("thorax")))
    assert 34.5 < want[thorax] < 36.0  # the real torso: base of the neck, not mid-chest (23.3 cm)


def test_normalize_pose_to_either_skeleton_same_unit(walk):
    default, _ = rc.normalize_pose(walk.canonical[:20])
    bvh, _ = rc.normalize_pose(walk.canonical[:20], skeleton="cmu_bvh")
    np.testing.assert_array_equal(default, bvh)  # the default is the paper preset's skeleton
    asf, facing = rc.normalize_pose(walk.canonical[:20], skeleton="cmu_asf")
    np.testing.assert_allclose(np.linalg.norm(_bone_vectors(asf), axis=-1),
                               np.broadcast_to([rc.STANDARD_SKELETONS["cmu_asf"].bone_lengths[j] for _, j in BONES],
                                               (20, len(BONES))), atol=1e-9)
    # the unit is the same: the legs (nearly equal in cm) stay nearly equal in units
    leg = joint_index("l_knee")
    assert abs(rc.STANDARD_SKELETONS["cmu_asf"].bone_lengths[leg] - rc.STANDARD_BONE_LENGTHS[leg]) < 0.06 * rc.STANDARD_BONE_LENGTHS[leg]
    # cm_per_unit measures the clips against the skeleton it normalizes to
    assert rc.cm_per_unit([walk], skeleton="cmu_asf") < rc.cm_per_unit([walk])
    with pytest.raises(ValueError, match="unknown standard skeleton"):
        rc.normalize_pose(walk.canonical[:2], skeleton="nope")


def test_set_bone_lengths_keeps_directions():
    rng = np.random.default_rng(3)
    p = rng.normal(0, 10, (4, 20, 3))
    lengths = rng.uniform(1, 5, 20)
    out = rc.set_bone_lengths(p, lengths, CANONICAL_PARENTS)
    v_in, v_out = _bone_vectors(p), _bone_vectors(out)
    np.testing.assert_allclose(np.linalg.norm(v_out, axis=-1), np.broadcast_to([lengths[j] for _, j in BONES], (4, 19)))
    cos = (v_in * v_out).sum(-1) / np.linalg.norm(v_in, axis=-1) / np.linalg.norm(v_out, axis=-1)
    np.testing.assert_allclose(cos, 1.0)
    np.testing.assert_array_equal(out[:, 0], p[:, 0])
    with pytest.raises(ValueError):
        rc.set_bone_lengths(p[:, :5], lengths, CANONICAL_PARENTS)
