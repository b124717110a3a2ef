"""The leg-order flow cue of the leg-side repair (plugins/chaining/_leg_order.py) on a synthetic gait."""

import numpy as np
import pytest

from recogpose_core._body import BodyModel
from recogpose_plugins.chaining._leg_order import LEG_BONES, leg_order_cost
from recogpose_plugins.chaining._momentum_viterbi import FlowSamples
from recogpose_plugins.chaining._swaps import SwapStream, leg_swap, repair_leg_swaps

from test_chaining_swaps import _gait

REG = np.array([2.0, 200.0, 300.0])


def _image(j):
    return np.stack([REG[1] + REG[0] * j[..., 0], REG[2] - REG[0] * j[..., 1]], axis=-1)


def _observed(prev, cur, n_per_bone=7):
    """P* on the near leg's bones of pose ``cur`` (the leg nearer the camera, larger z), with the
    flow those body points really have since pose ``prev``: what a camera sees of a side view."""
    near = int(np.argmax([cur[LEG_BONES[s, 0, 0], 2] for s in (0, 1)]))
    t = np.linspace(0.05, 0.95, n_per_bone)[:, None]
    pts, flow = [], []
    for a, b in LEG_BONES[near]:
        p1 = _image(cur[a]) * (1 - t) + _image(cur[b]) * t
        p0 = _image(prev[a]) * (1 - t) + _image(prev[b]) * t
        pts.append(p1)
        flow.append(p1 - p0)
    return np.concatenate(pts), np.concatenate(flow)


def _height(j):
    y = _image(j)[:, 1]
    return float(y.max() - y.min())


def test_the_true_depth_order_costs_nothing_and_the_exchanged_one_does():
    g = _gait(61, facing_deg=90.0, speed=80.0)
    crossing = []
    for f in range(1, 61):
        pts, flow = _observed(g[f - 1], g[f])
        hyp_prev = np.stack([g[f - 1], leg_swap(g[f - 1])])
        hyp = np.stack([g[f], leg_swap(g[f])])
        q = leg_order_cost(pts, flow, _height(g[f]), joints_prev=hyp_prev, reg_prev=REG, joints_cur=hyp,
                           reg_cur=REG, radius=0.05)
        assert q.shape == (2, 2) and (q >= 0).all()
        assert q[0, 0] < 1e-9  # the truth: the near leg moves as seen
        crossing.append(q[1, 1])
    crossing = np.array(crossing)
    # where the legs overlap (the thighs below the hips always, the shanks at mid-stance) the exchanged
    # hypothesis shows the other leg's motion; most at mid-stance, where the swing leg passes the standing one
    assert (crossing > 1e-4).mean() > 0.5
    assert crossing.max() > 10 * np.median(crossing)


def test_no_flow_or_no_overlap_costs_nothing_and_bad_input_is_refused():
    g = _gait(3, facing_deg=90.0)
    hyp = np.stack([g[1], leg_swap(g[1])])
    pts = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert not leg_order_cost(pts, None, 100.0, joints_prev=hyp, reg_prev=REG, joints_cur=hyp, reg_cur=REG,
                              radius=0.05).any()
    far = leg_order_cost(pts - 1e4, np.ones((2, 2)), 100.0, joints_prev=hyp, reg_prev=REG, joints_cur=hyp,
                         reg_cur=REG, radius=0.05)
    assert not far.any()
    with pytest.raises(ValueError, match="radius"):
        leg_order_cost(pts, None, 100.0, joints_prev=hyp, reg_prev=REG, joints_cur=hyp, reg_cur=REG, radius=0.0)
    with pytest.raises(ValueError, match="shape"):
        leg_order_cost(pts, None, 100.0, joints_prev=hyp[:, :5], reg_prev=REG, joints_cur=hyp, reg_cur=REG,
                       radius=0.05)


def _inputs():
    body = BodyModel()
    return dict(part_frames=body.part_frames, com_local=body.centres_of_mass, masses=body.masses,
                inertia_sqrt=np.linalg.cholesky(body.inertias + 1e-12 * np.eye(3)), lambda_1=0.01)


def _order(g):
    """Per frame the (samples, registration) of a camera watching the true gait ``g``."""
    out = [(FlowSamples(0, *_observed(g[0], g[0]), _height(g[0])), REG)]
    out[0] = (FlowSamples(0, out[0][0].points, None, out[0][0].height), REG)
    for f in range(1, len(g)):
        out.append((FlowSamples(f, *_observed(g[f - 1], g[f]), _height(g[f])), REG))
    return out


def test_the_cue_repairs_a_chain_that_followed_the_exchanged_legs_throughout():
    """A whole run on the exchanged legs has no entry or exit for the momentum term to see:
    momentum alone keeps it, the observed flow where the legs overlap puts it back."""
    g = _gait(60, facing_deg=90.0, speed=80.0)
    bad = leg_swap(g)
    order = _order(g)
    alone = repair_leg_swaps(bad, **_inputs())
    assert not alone.swapped.any()
    cued = repair_leg_swaps(bad, **_inputs(), order=order, order_weight=1e4, order_radius=0.05)
    assert cued.swapped.mean() > 0.9  # (kept: frames 0 and 30, legs side by side, both hypotheses the same pose)
    np.testing.assert_allclose(cued.joints, g, atol=1e-6)
    # a chain on the true legs stays as it is with the cue
    assert not repair_leg_swaps(g, **_inputs(), order=order, order_weight=1e4, order_radius=0.05).swapped.any()
    with pytest.raises(ValueError, match="order"):
        repair_leg_swaps(bad, **_inputs(), order=order[:5], order_weight=1.0)


@pytest.mark.parametrize("lag", [None, 6])
def test_stream_with_the_cue_equals_the_offline_repair(lag):
    g = _gait(50, facing_deg=90.0, speed=80.0)
    bad = g.copy()
    bad[10:40] = leg_swap(g[10:40])
    order = _order(g)
    kw = dict(order_weight=300.0, order_radius=0.05)
    offline = repair_leg_swaps(bad, **_inputs(), order=order, **kw)
    st = SwapStream(**_inputs(), lag_frames=lag, **kw)
    out = []
    for f in range(len(bad)):
        out += st.push(bad[f], order[f])
    out += st.finish()
    assert [o[0] for o in out] == list(range(len(bad)))
    got = np.array([o[2] for o in out])
    if lag is None:
        np.testing.assert_array_equal(got, offline.swapped)
        np.testing.assert_array_equal(np.array([o[1] for o in out]), offline.joints)
    else:
        assert (got == offline.swapped).mean() > 0.9
    with pytest.raises(ValueError, match="order_weight"):
        SwapStream(**_inputs(), **kw).push(bad[0])


def test_min_contrast_keeps_only_the_points_that_tell_the_depth_order():
    """Where the two legs' predicted flows agree (the thighs just below the hips) a point cannot
    tell which leg is in front; with ``min_contrast`` only the others count."""
    g = _gait(61, facing_deg=90.0, speed=80.0)
    f = 15  # legs apart at full stride: the thighs overlap below the hips only
    pts, flow = _observed(g[f - 1], g[f])
    flow = flow + 3.0  # the same error everywhere, so every counted point costs
    hyp_prev, hyp = np.stack([g[f - 1], leg_swap(g[f - 1])]), np.stack([g[f], leg_swap(g[f])])
    kw = dict(joints_prev=hyp_prev, reg_prev=REG, joints_cur=hyp, reg_cur=REG, radius=0.05)
    h = _height(g[f])
    all_points = leg_order_cost(pts, flow, h, **kw)
    gated = leg_order_cost(pts, flow, h, **kw, min_contrast=0.01)
    huge = leg_order_cost(pts, flow, h, **kw, min_contrast=1.0)
    assert (gated <= all_points + 1e-15).all() and gated[0, 0] < all_points[0, 0]
    assert not huge.any()
    with pytest.raises(ValueError, match="min_contrast"):
        leg_order_cost(pts, flow, h, **kw, min_contrast=-1.0)


def test_chain_stream_with_the_cue_equals_the_offline_chain(tmp_path_factory):
    """The chainer keeps each frame's samples until the chain decides it, so the streamed repair
    with the cue (and a checkpoint in the middle) is the offline one."""
    import test_chaining as tc
    from recogpose_plugins.chaining import MomentumViterbi

    library = tc.library.__wrapped__(tmp_path_factory)
    pools, samples = tc._clip(library, 40, gaps={17, 18, 30})
    dense = np.stack(np.meshgrid(np.linspace(60, 160, 9), np.linspace(60, 220, 12)), -1).reshape(-1, 2)
    rng = np.random.default_rng(1)
    samples = [None if s is None else FlowSamples(s.index, dense, None if s.flow is None else
                                                   rng.normal(0, 2, dense.shape), s.height, s.centre_x)
               for s in samples]
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, swap_repair=True, swap_penalty=0.5,
                              swap_order_weight=1e4, swap_order_radius=0.2)
    offline = chainer.chain(pools, samples, library, fps=30.0)
    plain = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, swap_repair=True,
                            swap_penalty=0.5).chain(pools, samples, library, fps=30.0)
    ok = np.isfinite(plain.diagnostics["leg_swap"])
    # the cue changes the repair's decisions here
    assert (offline.diagnostics["leg_swap"][ok] != plain.diagnostics["leg_swap"][ok]).any()
    rows, _, st = tc._stream(chainer, library, pools, samples, lag=None)
    tc._same(rows, offline)
    rows, _, _ = tc._stream(chainer, library, pools, samples, lag=None, pickle_at=25)
    tc._same(rows, offline)
