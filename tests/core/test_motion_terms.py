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
    a = momentum_features(v1, w1, mid_rot=kins[1].rot, mid_axis=1, masses=body.masses, inertia_sqrt=c)
    b = momentum_features(v2, w2, mid_rot=kins[1].rot, mid_axis=0, masses=body.masses, inertia_sqrt=c)
    return float(momentum_cost(a, b)[0, 0, 0])


def test_q_mom_zero_for_constant_velocity(body):
    p = neutral_pose()
    v = np.array([1.5, 0.0, 2.0])
    assert _q_mom(body, p, p + v, p + 2 * v) == pytest.approx(0.0, abs=1e-8)


def test_q_mom_rotational_term_zero_for_constant_angular_velocity(body):
    # spinning at a constant rate: the rotational term vanishes, and what remains is exactly
    # the translational change of the part centres of mass (centripetal), sum M |dv|^2
    p = neutral_pose()
    rot = [p @ rotation_y(a).T for a in (0.0, 7.0, 14.0)]
    com = [part_kinematics(body.part_frames(q[None]), body.centres_of_mass).com[0] for q in rot]
    dv = (com[2] - com[1]) - (com[1] - com[0])
    expected = float((body.masses[:, None] * dv**2).sum())
    assert _q_mom(body, *rot) == pytest.approx(expected, rel=1e-6)


def test_q_mom_grows_with_acceleration(body):
    p = neutral_pose()
    v = np.array([1.0, 0.0, 0.0])
    costs = [_q_mom(body, p, p + v, p + (2 + a) * v) for a in (0.5, 1.0, 2.0)]
    assert 0 < costs[0] < costs[1] < costs[2]
    # translational part is quadratic in the velocity change: M_total * a^2
    assert costs[1] == pytest.approx(4 * costs[0], rel=1e-6)
    assert costs[1] == pytest.approx(body.masses.sum() * 1.0, rel=1e-6)


def test_q_mom_rotation_term_uses_inertia(body):
    p = neutral_pose()
    rot = [p @ rotation_y(a).T for a in (0.0, 5.0, 20.0)]
    assert _q_mom(body, *rot) > 0


def test_rotation_log_roundtrip():
    from scipy.spatial.transform import Rotation

    r = Rotation.random(200, random_state=3)
    np.testing.assert_allclose(rotation_log(r.as_matrix()), r.as_rotvec(), atol=1e-8)


def test_facing_from_joints_matches_view_azimuth():
    p = neutral_pose()
    lh, rh = CANONICAL_JOINTS.index("l_hip"), CANONICAL_JOINTS.index("r_hip")
    for a in (-170.0, -90.0, 0.0, 45.0, 90.0, 135.0):
        assert facing_from_joints(p @ rotation_y(a).T, l_hip=lh, r_hip=rh) == pytest.approx(a, abs=1e-6)
