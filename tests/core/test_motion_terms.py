import numpy as np
import pytest

from recogpose_core import rotation_y
from recogpose_core._body import BodyModel, neutral_pose
from recogpose_core._motion_terms import (
    facing_from_joints,
    momentum_cost,
    momentum_features,
    pair_velocities,
    part_kinematics,
    rotation_log,
)
from recogpose_core._skeleton import CANONICAL_JOINTS


@pytest.fixture(scope="module")
def body():
    return BodyModel()


def _q_mom(body, p0, p1, p2):
    kins = [part_kinematics(body.part_frames(p[None]), body.centres_of_mass) for p in (p0, p1, p2)]
    c = np.linalg.cholesky(body.inertias + 1e-12 * np.eye(3))
    v1, w1 = pair_velocities(kins[0], kins[1])
    v2, w2 = pair_velocities(kins[1], kins[2])
    a = momentum_features(v1, w1, masses=body.masses, inertia_sqrt=c)
    b = momentum_features(v2, w2, masses=body.masses, inertia_sqrt=c)
    return float(momentum_cost(a, b)[0, 0, 0])


def test_q_mom_zero_for_constant_velocity(body):
    p = neutral_pose()
    v = np.array([1.5, 0.0, 2.0])
    assert _q_mom(body, p, p + v, p + 2 * v) == pytest.approx(0.0, abs=1e-3)


def test_q_mom_rotational_term_zero_for_constant_angular_velocity(body):
    # spinning at a constant rate: the rotational term vanishes, and what remains is exactly
    # the translational change of the part centres of mass (centripetal), sum M |dv|^2
    p = neutral_pose()
    rot = [p @ rotation_y(a).T for a in (0.0, 7.0, 14.0)]
    com = [part_kinematics(body.part_frames(q[None]), body.centres_of_mass).com[0] for q in rot]
    dv = (com[2] - com[1]) - (com[1] - com[0])
    expected = float((body.masses[:, None] * dv**2).sum())
    assert _q_mom(body, *rot) == pytest.approx(expected, rel=1e-4)


def test_q_mom_grows_with_acceleration(body):
    p = neutral_pose()
    v = np.array([1.0, 0.0, 0.0])
    costs = [_q_mom(body, p, p + v, p + (2 + a) * v) for a in (0.5, 1.0, 2.0)]
    assert 0 < costs[0] < costs[1] < costs[2]
    # translational part is quadratic in the velocity change: M_total * a^2
    assert costs[1] == pytest.approx(4 * costs[0], rel=1e-4)
    assert costs[1] == pytest.approx(body.masses.sum() * 1.0, rel=1e-4)


def test_q_mom_rotation_term_uses_inertia(body):
    p = neutral_pose()
    rot = [p @ rotation_y(a).T for a in (0.0, 5.0, 20.0)]
    assert _q_mom(body, *rot) > 0


def test_relative_rotations_match_matmul():
    from scipy.spatial.transform import Rotation

    from recogpose_core._motion_terms import relative_rotations

    a = Rotation.random(4 * 3, random_state=0).as_matrix().reshape(4, 3, 3, 3)
    b = Rotation.random(5 * 3, random_state=1).as_matrix().reshape(5, 3, 3, 3)
    want = np.matmul(np.swapaxes(a, -1, -2)[:, None], b[None])
    np.testing.assert_allclose(relative_rotations(a, b), want, atol=1e-12)


def test_rotation_log_roundtrip():
    from scipy.spatial.transform import Rotation

    r = Rotation.random(200, random_state=3)
    np.testing.assert_allclose(rotation_log(r.as_matrix()), r.as_rotvec(), atol=1e-8)


def test_facing_from_joints_matches_view_azimuth():
    p = neutral_pose()
    lh, rh = CANONICAL_JOINTS.index("l_hip"), CANONICAL_JOINTS.index("r_hip")
    for a in (-170.0, -90.0, 0.0, 45.0, 90.0, 135.0):
        assert facing_from_joints(p @ rotation_y(a).T, l_hip=lh, r_hip=rh) == pytest.approx(a, abs=1e-6)


def test_flow_match_cost_matches_direct_evaluation():
    from recogpose_core._motion_terms import flow_match_cost
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    kj, kk, n, parts = 3, 4, 7, 5
    frames = np.tile(np.eye(4), (kj, parts, 1, 1))
    frames[:, :, :3, :3] = Rotation.random(kj * parts, random_state=1).as_matrix().reshape(kj, parts, 3, 3)
    frames[:, :, :3, 3] = rng.normal(size=(kj, parts, 3)) * 10
    reg = np.c_[rng.uniform(1, 3, kj), rng.uniform(100, 200, kj), rng.uniform(100, 200, kj)]
    local = rng.normal(size=(kk, n, 3)) * 5
    part = rng.integers(0, parts, size=(kk, n))
    valid = rng.random((kk, n)) > 0.2
    pts = rng.uniform(0, 300, size=(n, 2))
    obs = rng.normal(size=(n, 2))
    got = flow_match_cost(pts, obs, 150.0, local_cur=local, part_cur=part, valid_cur=valid,
                          frames_prev=frames, reg_prev=reg)
    want = np.zeros((kj, kk))
    for j in range(kj):
        for k in range(kk):
            errs = []
            for i in range(n):
                if not valid[k, i]:
                    continue
                x = frames[j, part[k, i], :3, :3] @ local[k, i] + frames[j, part[k, i], :3, 3]
                prev = np.array([reg[j, 1] + reg[j, 0] * x[0], reg[j, 2] - reg[j, 0] * x[1]])
                errs.append(np.linalg.norm((pts[i] - prev) - obs[i]))
            want[j, k] = np.mean(errs) / 150.0 if errs else 0.0
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-9)  # float32 pixel arithmetic


def test_flow_match_cost_when_no_candidate_shows_body_at_any_point():
    """Every grid point falls outside every candidate's body (a tiny silhouette): zero cost,
    not an IndexError."""
    from recogpose_core._motion_terms import flow_match_cost

    kj, kk, n, parts = 2, 3, 5, 4
    got = flow_match_cost(np.zeros((n, 2)), np.zeros((n, 2)), 40.0, local_cur=np.zeros((kk, n, 3)),
                          part_cur=np.zeros((kk, n), int), valid_cur=np.zeros((kk, n), bool),
                          frames_prev=np.tile(np.eye(4), (kj, parts, 1, 1)), reg_prev=np.ones((kj, 3)))
    assert got.shape == (kj, kk) and not got.any()


def test_limit_blas_threads_limits_inside_and_restores_after():
    from threadpoolctl import threadpool_info

    from recogpose_core._blas import limit_blas_threads

    before = [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]
    with limit_blas_threads(1):
        assert all(d["num_threads"] == 1 for d in threadpool_info() if d["user_api"] == "blas")
    assert [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"] == before
    with limit_blas_threads(None):
        assert [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"] == before


def test_motion_rate_scales_make_q_mom_independent_of_the_frame_rate(body):
    """A uniformly accelerated body sampled at 60 and at 30 fps: the raw Q_mom differs 16-fold,
    the rate-scaled one is the same."""
    from recogpose_core._motion_terms import motion_rate_scales

    p = neutral_pose()
    v, a = np.array([90.0, 0.0, 30.0]), np.array([-120.0, 20.0, 60.0])  # units/s, units/s^2

    def at(fps):
        t = np.arange(3) / fps
        return [p + v * ti + 0.5 * a * ti * ti for ti in t]

    q60, q30 = _q_mom(body, *at(60.0)), _q_mom(body, *at(30.0))
    assert q30 == pytest.approx(16 * q60, rel=1e-3)
    mom30, flow30 = motion_rate_scales(30.0, 60.0)
    assert mom30 * q30 == pytest.approx(q60, rel=1e-3)
    assert flow30 == pytest.approx(0.5)
    assert motion_rate_scales(60.0, 60.0) == (1.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        motion_rate_scales(0.0, 60.0)
