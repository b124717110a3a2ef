"""Leg-side repair after the chain (plugins/chaining/_swaps.py) on a synthetic gait."""

import numpy as np
import pytest

from recogpose_core import rotation_y
from recogpose_core._body import BodyModel, neutral_pose
from recogpose_plugins.chaining._swaps import LEFT_LEG, RIGHT_LEG, leg_swap, repair_leg_swaps


@pytest.fixture(scope="module")
def body():
    return BodyModel()


def _gait(n, *, fps=60.0, facing_deg=90.0, amp_deg=25.0, period_s=1.0, speed=0.0):
    """A neutral body whose legs swing in antiphase about the hips (sagittal plane), seen at
    ``facing_deg`` (90 = side view), optionally translating; (n, 20, 3)."""
    p = neutral_pose()
    out = []
    for f in range(n):
        a = np.radians(amp_deg) * np.sin(2 * np.pi * f / (fps * period_s))
        q = p.copy()
        for leg, ang in ((LEFT_LEG, a), (RIGHT_LEG, -a)):
            hip = p[leg[0]]
            c, s = np.cos(ang), np.sin(ang)
            rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
            q[list(leg)] = hip + (p[list(leg)] - hip) @ rx.T
        q = q @ rotation_y(facing_deg).T
        q[:, 0] += speed * f / fps
        out.append(q)
    return np.array(out)


def _repair(body, joints, **kw):
    c = np.linalg.cholesky(body.inertias + 1e-12 * np.eye(3))
    return repair_leg_swaps(joints, part_frames=body.part_frames, com_local=body.centres_of_mass,
                            masses=body.masses, inertia_sqrt=c, lambda_1=0.01, **kw)


def test_leg_swap_exchanges_the_legs_and_is_an_involution():
    g = _gait(20)
    s = leg_swap(g)
    np.testing.assert_allclose(leg_swap(s), g, atol=1e-9)
    others = [i for i in range(20) if i not in LEFT_LEG + RIGHT_LEG]
    np.testing.assert_array_equal(s[:, others], g[:, others])
    # the hips stay put (the body is symmetric), the left ankle takes the right one's phase
    np.testing.assert_allclose(s[:, LEFT_LEG[0]], g[:, LEFT_LEG[0]], atol=1e-9)
    f = 5  # legs apart: in the side view the left ankle is now where the right one was, in x and y
    np.testing.assert_allclose(s[f, LEFT_LEG[2], :2], g[f, RIGHT_LEG[2], :2], atol=1e-6)
    assert np.linalg.norm(s[f, LEFT_LEG[2]] - g[f, LEFT_LEG[2]]) > 20
    with pytest.raises(ValueError, match="shape"):
        leg_swap(np.zeros((4, 3)))


@pytest.mark.parametrize("facing", [90.0, 0.0, 45.0])
def test_repair_puts_back_a_swapped_run_and_keeps_a_clean_gait(body, facing):
    g = _gait(60, facing_deg=facing, speed=80.0)
    clean = _repair(body, g)
    assert not clean.swapped.any()
    np.testing.assert_array_equal(clean.joints, g)
    bad = g.copy()
    bad[8:22] = leg_swap(g[8:22])  # the chain followed the exchanged legs for 14 frames
    rep = _repair(body, bad)
    assert rep.swapped.tolist() == [8 <= f < 22 for f in range(60)]
    np.testing.assert_allclose(rep.joints, g, atol=1e-9)


def test_repair_penalty_and_short_runs(body):
    g = _gait(40)
    bad = g.copy()
    bad[10:20] = leg_swap(g[10:20])
    # an exchange that costs more than the momentum it removes is not made
    assert not _repair(body, bad, penalty=1e9).swapped.any()
    assert not _repair(body, g[:2]).swapped.any()  # fewer than three frames: no momentum term
    with pytest.raises(ValueError, match="penalty"):
        _repair(body, g, penalty=-1.0)
