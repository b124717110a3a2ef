"""Tests of recogpose_core._proportions: a track written on one skeleton (the [output] step)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import recogpose_core as rc
from recogpose_core._proportions import (
    BodySkeleton,
    OutputProportions,
    apply_skeleton,
    library_skeleton,
    skeleton_from_joints,
)
from recogpose_core._skeleton import HUMANEVA_INDEX, HUMANEVA_PARENTS
from recogpose_core._trackio import read_track, write_track

_BONES = [(p, j) for j, p in enumerate(HUMANEVA_PARENTS) if p >= 0]


def _lengths(j3):
    return np.stack([np.linalg.norm(j3[..., j, :] - j3[..., p, :], axis=-1) for p, j in _BONES], axis=-1)


def _track(n=12, seed=0):
    """A walking-ish track on the BVH skeleton with bone lengths jittered per frame, and 2D
    the exact orthographic projection at a per-frame scale (as the chainer registers it)."""
    rng = np.random.default_rng(seed)
    rest = rc.STANDARD_REST_POSE[list(HUMANEVA_INDEX)] * rc.CM_PER_UNIT
    j3 = rest[None] + rng.normal(0, 3.0, (n, 15, 3))
    j3 -= j3[:, :1]
    s = rng.uniform(1.5, 2.5, n)  # px per cm
    j2 = np.stack([300 + s[:, None] * j3[..., 0], 200 - s[:, None] * j3[..., 1]], axis=-1)
    valid = np.ones(n, bool)
    valid[3] = False
    j3[3] = np.nan
    j2[3] = np.nan
    track = rc.PoseTrack(fps=60.0, frame_index=np.arange(n), valid=valid, joints_3d=j3, joints_2d=j2,
                         facing_deg=np.zeros(n))
    return track, s


def test_apply_skeleton_constant_bones_same_directions_and_2d_scale():
    track, s = _track()
    target = BodySkeleton(np.r_[0.0, rng_lengths := np.linspace(10, 40, 14)], "test")
    out = apply_skeleton(track, target)
    ok = track.valid
    got = _lengths(out.joints_3d[ok])
    np.testing.assert_allclose(got, np.broadcast_to(rng_lengths, got.shape), rtol=1e-9)  # constant over the track
    v_in = np.stack([track.joints_3d[ok][:, j] - track.joints_3d[ok][:, p] for p, j in _BONES], 1)
    v_out = np.stack([out.joints_3d[ok][:, j] - out.joints_3d[ok][:, p] for p, j in _BONES], 1)
    cos = (v_in * v_out).sum(-1) / np.linalg.norm(v_in, axis=-1) / np.linalg.norm(v_out, axis=-1)
    np.testing.assert_allclose(cos, 1.0)
    assert np.all(np.isnan(out.joints_3d[3])) and not out.valid[3]
    # 2D: the projection of the new pose at the frame's scale, shrunk to the registered height
    k = skeleton_from_joints(track.joints_3d[ok], source="t").stature_cm / target.stature_cm
    want_u = 300 + s[ok, None] * out.joints_3d[ok][..., 0] * k
    want_v = 200 - s[ok, None] * out.joints_3d[ok][..., 1] * k
    # ... shifted so that the joints' centroid stays where the registration put it
    want_u += (track.joints_2d[ok][..., 0] - want_u).mean(axis=1, keepdims=True)
    want_v += (track.joints_2d[ok][..., 1] - want_v).mean(axis=1, keepdims=True)
    np.testing.assert_allclose(out.joints_2d[ok][..., 0], want_u, atol=1e-6)
    np.testing.assert_allclose(out.joints_2d[ok][..., 1], want_v, atol=1e-6)
    assert out.skeleton["source"] == "test" and out.skeleton["bone_lengths_cm"]["l_knee"] == pytest.approx(rng_lengths[rc.HUMANEVA_JOINTS.index("l_knee") - 1], abs=1e-3)


def test_subject_height_scales_the_library_skeleton():
    lib = SimpleNamespace(skeleton="cmu_asf", cm_per_unit=0.6)
    base = library_skeleton(lib)
    assert base.source == "library:cmu_asf"
    want = rc.STANDARD_SKELETONS["cmu_asf"].bone_lengths[list(HUMANEVA_INDEX)] * 0.6
    np.testing.assert_allclose(base.bone_lengths_cm[[j for _, j in _BONES]],
                               [np.linalg.norm(rc.STANDARD_SKELETONS["cmu_asf"].rest_pose[HUMANEVA_INDEX[j]]
                                               - rc.STANDARD_SKELETONS["cmu_asf"].rest_pose[HUMANEVA_INDEX[p]]) * 0.6
                                for p, j in _BONES])
    assert want.shape == (15,)
    step = OutputProportions(subject_height_cm=181.0)
    tgt = step.target(lib)
    assert tgt.stature_cm == pytest.approx(181.0)
    np.testing.assert_allclose(tgt.bone_lengths_cm / tgt.bone_lengths_cm[1], base.bone_lengths_cm / base.bone_lengths_cm[1])
    track, _ = _track()
    out = step(track, lib)
    assert out.skeleton["stature_cm"] == pytest.approx(181.0, abs=0.01)
    with pytest.raises(ValueError, match="subject_height_cm"):
        OutputProportions(subject_height_cm=20.0)


def test_stature_of_a_real_skeleton_is_plausible():
    from recogpose_plugins.motion._asf_amc import read_asf_amc

    sk = skeleton_from_joints(read_asf_amc(rc.ASF_AMC_DIR / "07.asf").canonical, source="07")
    assert 160.0 < sk.stature_cm < 185.0  # a CMU adult, ankle height added
    with pytest.raises(ValueError):
        BodySkeleton(np.ones(14), "short")
    with pytest.raises(ValueError):
        skeleton_from_joints(np.full((2, 15, 3), np.nan), source="nan")


def test_track_file_records_the_skeleton(tmp_path):
    track, _ = _track()
    out = apply_skeleton(track, BodySkeleton(np.r_[0.0, np.full(14, 20.0)], "file:x.bvh"))
    write_track(tmp_path / "t.json", out)
    back = read_track(tmp_path / "t.json")
    assert back.skeleton == out.skeleton
    np.testing.assert_allclose(back.joints_3d[out.valid], out.joints_3d[out.valid])
    write_track(tmp_path / "plain.json", track)
    assert read_track(tmp_path / "plain.json").skeleton is None
    bad = (tmp_path / "t.json").read_text().replace('"bone_lengths_cm"', '"bones"')
    (tmp_path / "bad.json").write_text(bad)
    with pytest.raises(rc.InputError, match="skeleton"):
        read_track(tmp_path / "bad.json")
