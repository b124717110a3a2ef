"""Candidate blending after the chain (plugins/chaining/_blend.py): weights, consistency, T -> 0, streamed == offline."""

from types import SimpleNamespace

import numpy as np
import pytest

from recogpose_core import CANONICAL_JOINTS, CandidatePool
from recogpose_plugins.chaining import MomentumViterbi
from recogpose_plugins.chaining._blend import BlendStream, blend_frame, blend_weights, with_leg_swaps
from recogpose_plugins.chaining._swaps import leg_swap

from test_chaining import _clip, _same, _stream, library  # noqa: F401  (the tiny library fixture)

J = len(CANONICAL_JOINTS)


def _walker(rng, k):
    """``k`` random mid-stride poses (pelvis at the origin, left limbs at +x and the left leg forward, right at
    -x), (k, 20, 3)."""
    base = np.zeros((J, 3))
    for i, name in enumerate(CANONICAL_JOINTS):
        side = 1.0 if name.startswith("l_") else -1.0 if name.startswith("r_") else 0.0
        up = {"thorax": 20, "neck": 28, "head": 40, "shoulder": 26, "elbow": 14, "wrist": 2, "hand": -2,
              "hip": 0, "knee": -22, "ankle": -44, "toe": -46}
        key = name.split("_")[-1]
        leg = key in ("hip", "knee", "ankle", "toe")
        stride = side * {"knee": 8, "ankle": 16, "toe": 20}.get(key, 0)
        base[i] = (side * (8 if leg else 18), up.get(key, up.get(name, 0)), stride)
    out = base + rng.normal(0, 0.5, size=(k, J, 3))
    out[:, 0] = 0.0
    return out


class _Lib(SimpleNamespace):
    def joints_camera(self, entries, mirrored=None):
        return self.joints[np.asarray(entries)]


def test_two_candidates_blend_with_their_boltzmann_weights():
    rng = np.random.default_rng(0)
    joints = _walker(rng, 2)
    cost = np.array([3.0, 4.0])
    w = blend_weights(cost, joints, np.zeros(2, bool), 0, temperature=2.0, radius_cm=100.0, cm_per_unit=1.0)
    e = np.exp(-0.5)
    np.testing.assert_allclose(w, [1 / (1 + e), e / (1 + e)], rtol=1e-12)
    pool = CandidatePool(index=0, entries=np.arange(2), mirrored=np.zeros(2, bool),
                         registration=np.array([[2.0, 10.0, 20.0], [4.0, 30.0, 40.0]]), q_frame=cost)
    lib = _Lib(joints=joints, cm_per_unit=1.0)
    model = SimpleNamespace(library=lib, candidate_joints=lambda p: lib.joints_camera(p.entries, p.mirrored))
    b = blend_frame(model, pool, 0, cost, temperature=2.0, radius_cm=100.0)
    np.testing.assert_allclose(b.joints, w[0] * joints[0] + w[1] * joints[1], rtol=1e-12)
    np.testing.assert_allclose(b.registration, w @ pool.registration, rtol=1e-12)
    assert b.n_effective == pytest.approx(1 / (w @ w))
    assert b.shift_cm > 0


def test_zero_temperature_and_far_candidates_give_the_chosen_pose():
    rng = np.random.default_rng(1)
    joints = _walker(rng, 3)
    joints[2] += np.array([0.0, 0.0, 30.0]) * (np.arange(J) > 0)[:, None]  # 30 units away
    cost = np.array([5.0, 1.0, 0.0])  # the others are cheaper: only the temperature / radius keep them out
    w0 = blend_weights(cost, joints, np.zeros(3, bool), 0, temperature=0.0, radius_cm=100.0, cm_per_unit=1.0)
    assert w0.tolist() == [1.0, 0.0, 0.0]
    w = blend_weights(cost, joints, np.zeros(3, bool), 0, temperature=1.0, radius_cm=10.0, cm_per_unit=1.0)
    assert w[2] == 0.0 and w[0] > 0 and w[1] > w[0]
    with pytest.raises(ValueError, match="temperature"):
        blend_weights(cost, joints, np.zeros(3, bool), 0, temperature=-1.0, radius_cm=1.0, cm_per_unit=1.0)


def test_mirror_twins_and_exchanged_sides_are_never_mixed():
    rng = np.random.default_rng(2)
    j = _walker(rng, 1)[0]
    twin = j.copy()
    twin[:, 2] *= -1  # the same silhouette on the other mirror branch: a few units of depth away
    joints = np.stack([j, twin, leg_swap(j[None])[0], j + 0.1])
    mirrored = np.array([False, True, False, False])
    cost = np.array([1.0, 0.0, 0.0, 1.0])
    w = blend_weights(cost, joints, mirrored, 0, temperature=10.0, radius_cm=1e3, cm_per_unit=1.0)
    assert w[1] == 0.0  # other branch
    assert w[2] == 0.0  # legs exchanged
    assert w[0] > 0 and w[3] > 0 and w.sum() == pytest.approx(1.0)


def test_leg_swaps_are_applied_to_the_blend_where_the_repair_exchanged_the_legs():
    rng = np.random.default_rng(3)
    j = _walker(rng, 3)
    out = with_leg_swaps(j, np.array([0.0, 1.0, np.nan]))
    np.testing.assert_array_equal(out[[0, 2]], j[[0, 2]])
    np.testing.assert_allclose(out[1], leg_swap(j[1:2])[0])


def test_small_temperature_gives_the_viterbi_path_exactly(library):
    """The exact chain's choice minimizes the local cost, so a blend at T -> 0 is the chain's pose."""
    params = dict(travel_weight=30.0, travel_window_s=0.2)
    pools, samples = _clip(library, 30, gaps={12})
    plain = MomentumViterbi(**params).chain(pools, samples, library, fps=30.0)
    cold = MomentumViterbi(**params, blend_temperature=1e-9, blend_radius_cm=100.0).chain(pools, samples, library,
                                                                                          fps=30.0)
    ok = plain.valid
    np.testing.assert_allclose(cold.joints_3d[ok], plain.joints_3d[ok], atol=1e-9)
    np.testing.assert_allclose(cold.joints_2d[ok], plain.joints_2d[ok], atol=1e-9)
    assert np.nanmax(cold.diagnostics["blend_n"]) == pytest.approx(1.0)
    hot = MomentumViterbi(**params, blend_temperature=1e6, blend_radius_cm=100.0).chain(pools, samples, library,
                                                                                        fps=30.0)
    assert np.nanmax(hot.diagnostics["blend_n"]) > 1.5  # and a hot blend does mix candidates
    assert np.nanmax(np.abs(hot.joints_3d[ok] - plain.joints_3d[ok])) > 1e-3
    np.testing.assert_array_equal(hot.diagnostics["entry"], plain.diagnostics["entry"])  # the chain is unchanged


@pytest.mark.parametrize("repair, pairs", [(False, False), (True, False), (False, True), (True, True)])
def test_exact_stream_equals_offline_blend(library, repair, pairs):
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, swap_repair=repair, swap_penalty=0.5,
                              blend_temperature=50.0, blend_radius_cm=100.0, blend_chain_pairs=pairs)
    pools, samples = _clip(library, 40, gaps={17, 18, 30})
    offline = chainer.chain(pools, samples, library, fps=30.0)
    assert np.nanmax(offline.diagnostics["blend_n"]) > 1.2
    rows, _, st = _stream(chainer, library, pools, samples, lag=None)
    _same(rows, offline)
    assert st.n_lagged == 0
    rows, _, _ = _stream(chainer, library, pools, samples, lag=None, pickle_at=25)  # a checkpoint resumes
    _same(rows, offline)


def test_lagged_stream_with_the_blend_keeps_the_lag_and_equals_offline_beyond_the_horizon(library):
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, blend_temperature=50.0, blend_radius_cm=100.0)
    pools, samples = _clip(library, 60, k=6, seed=3)
    offline = chainer.chain(pools, samples, library, fps=30.0)
    _, _, exact = _stream(chainer, library, pools, samples, lag=None)
    lag = exact.horizon + 6  # chain horizon with the blend's two frames + the travel window's future half
    rows, waits, _ = _stream(chainer, library, pools, samples, lag=lag)
    _same(rows, offline)
    assert max(waits) <= lag
    for short in (0, 1, 3):
        for repair in (False, True):
            ch = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, blend_temperature=50.0,
                                 blend_radius_cm=100.0, swap_repair=repair)
            rows, waits, st = _stream(ch, library, pools, samples, lag=short)
            assert len(rows) == 60 and max(waits[:-short or None]) <= short
            assert np.isfinite(np.concatenate([r.diagnostics["blend_n"] for r in rows])).all()


def test_blend_stream_rejects_a_bad_lookahead():
    with pytest.raises(ValueError, match="lookahead"):
        BlendStream(None, fps=30.0, temperature=1.0, radius_cm=1.0, lookahead=3)


def test_blend_on_in_recogpose_and_off_in_howe2008():
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    cat = load_catalog()
    paper = resolve_config(load_preset("howe2008"), cat).chainer.params
    default = resolve_config(load_preset("recogpose"), cat).chainer.params
    assert paper.get("blend_temperature", 0.0) == 0.0
    assert default["blend_temperature"] > 0 and default["blend_radius_cm"] > 0
    with pytest.raises(ValueError):
        MomentumViterbi(blend_temperature=-1.0)
    with pytest.raises(ValueError):
        MomentumViterbi(blend_radius_cm=0.0)
