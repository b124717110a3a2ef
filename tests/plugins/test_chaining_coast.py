"""momentum_viterbi's coasting across short gaps (coast_gap_s) on a real (tiny) library."""

import dataclasses

import numpy as np
import pytest

from recogpose_core import CandidatePool
from recogpose_plugins.chaining import FlowSamples, MomentumViterbi

from test_chaining import _clip, _pool, _samples, _stream, library  # noqa: F401  (the module's library fixture)

FPS = 30.0


def _push_all(chainer, library, pools, samples, statuses):
    st = chainer.stream(library, fps=FPS)
    rows = []
    for i, (p, s) in enumerate(zip(pools, samples)):
        rows += st.push(p, s, index=i, status=statuses.get(i))
    return rows + st.close()


def _stand_ins(pools, samples, gap):
    """The clip with the gap's frames filled by hand as :meth:`ChainStream._coast` defines them:
    the last pool with Q_frame 0, no flow, height (geometric) and centroid interpolated; the frame
    after the gap without its flow."""
    pools, samples = list(pools), list(samples)
    a, b = min(gap) - 1, max(gap) + 1
    n = b - a
    for k, i in enumerate(sorted(gap), 1):
        t = k / n
        prev, smp, nxt = pools[a], samples[a], samples[b]
        pools[i] = CandidatePool(index=i, entries=prev.entries, mirrored=prev.mirrored, registration=prev.registration,
                                 q_frame=np.zeros(len(prev)), n_scored=0)
        samples[i] = FlowSamples(i, smp.points, None,
                                 float(np.exp((1 - t) * np.log(smp.height) + t * np.log(nxt.height))),
                                 (1 - t) * smp.centre_x + t * nxt.centre_x)
    samples[b] = dataclasses.replace(samples[b], flow=None)
    return pools, samples


@pytest.mark.parametrize("extras", [{}, {"swap_repair": True, "blend_temperature": 1000.0, "blend_chain_pairs": True}])
def test_a_short_gap_is_coasted_on_stand_ins_that_carry_no_observation(library, extras):
    """A 3-frame gap in a run: the chain equals the chain of the same clip whose gap frames are given
    stand-ins without information (coasting off), on every frame outside the gap; the gap's frames
    have no pose."""
    gap = {14, 15, 16}
    base = dict(travel_weight=30.0, travel_window_s=0.2, rate_normalize=True, velocity_weight=0.1, **extras)
    pools, samples = _clip(library, 36, k=6, gaps=gap, seed=4)
    coasted = _push_all(MomentumViterbi(coast_gap_s=0.1, **base), library, pools, samples, {i: "partial" for i in gap})
    filled_pools, filled_samples = _stand_ins(pools, samples, gap)
    ref, _, _ = _stream(MomentumViterbi(**base), library, filled_pools, filled_samples, lag=None)
    assert [int(r.frame_index[0]) for r in coasted] == list(range(36))
    for i, (r, q) in enumerate(zip(coasted, ref)):
        if i in gap:
            assert not r.valid[0] and np.isnan(r.joints_3d).all() and np.isnan(r.joints_2d).all()
            assert r.diagnostics["entry"][0] == -1
            continue
        assert r.valid[0]
        np.testing.assert_array_equal(r.joints_3d, q.joints_3d)
        np.testing.assert_array_equal(r.joints_2d, q.joints_2d)
        assert r.diagnostics["entry"][0] == q.diagnostics["entry"][0]
    # the offline chain is the stream (frames without a status are coasted as well)
    offline = MomentumViterbi(coast_gap_s=0.1, **base).chain(pools, samples, library, fps=FPS)
    np.testing.assert_array_equal(offline.valid, [r.valid[0] for r in coasted])
    np.testing.assert_array_equal(offline.joints_3d, np.concatenate([r.joints_3d for r in coasted]))


def test_a_long_gap_or_an_absent_person_restarts_the_chain(library):
    """A gap longer than coast_gap_s, or frames where the person is absent, end the run as before."""
    gap = {14, 15, 16}
    pools, samples = _clip(library, 30, k=5, gaps=gap, seed=2)
    plain, _, _ = _stream(MomentumViterbi(travel_weight=30.0, travel_window_s=0.2), library, pools, samples, lag=None)
    for coast, status in ((0.05, "partial"), (1.0, "absent")):  # 0.05 s = 1 frame at 30 fps
        rows = _push_all(MomentumViterbi(coast_gap_s=coast, travel_weight=30.0, travel_window_s=0.2), library, pools,
                         samples, {i: status for i in gap})
        assert len(rows) == len(plain)
        for r, q in zip(rows, plain):
            assert r.frame_index[0] == q.frame_index[0] and r.valid[0] == q.valid[0]
            np.testing.assert_array_equal(r.joints_3d, q.joints_3d)


def test_coasting_keeps_the_facing_across_the_gap(library):
    """Front (view 0) before a gap, a slight preference for the back view (180 degrees) after it: the
    restarted chain turns round, the coasted one keeps facing the front (the facing rule spans the gap)."""
    n, gap = 12, {5, 6, 7}
    front, back = 0 * 4 + 0, 0 * 4 + 2
    pools = [None if i in gap else _pool(i, [front, back], [0.0, 1.0] if i < 5 else [1.0, 0.9]) for i in range(n)]
    samples = [None if i in gap else s for i, s in enumerate(_samples(n))]
    restarted = MomentumViterbi(lambda_1=0.0, lambda_2=0.0).chain(pools, samples, library, fps=FPS)
    coasted = MomentumViterbi(lambda_1=0.0, lambda_2=0.0, coast_gap_s=0.1).chain(pools, samples, library, fps=FPS)
    assert restarted.diagnostics["entry"][8:].tolist() == [back] * 4
    assert coasted.diagnostics["entry"][8:].tolist() == [front] * 4
    assert coasted.valid.tolist() == restarted.valid.tolist() == [i not in gap for i in range(n)]


def test_bad_coast_gap_rejected():
    from recogpose_core import ConfigError

    with pytest.raises(ConfigError, match="coast_gap_s"):
        MomentumViterbi(coast_gap_s=-0.1)


def test_a_stream_pickled_inside_a_gap_resumes_to_the_same_rows(library):
    import pickle

    gap = {10, 11}
    pools, samples = _clip(library, 24, k=5, gaps=gap, seed=5)
    chainer = MomentumViterbi(coast_gap_s=0.1, travel_weight=30.0, travel_window_s=0.2)
    ref = _push_all(chainer, library, pools, samples, {})
    st, rows = chainer.stream(library, fps=FPS), []
    for i, (p, s) in enumerate(zip(pools, samples)):
        if i == 11:  # the gap's first frame held
            st = pickle.loads(pickle.dumps(st))
            st.attach(library)
        rows += st.push(p, s, index=i)
    rows += st.close()
    assert [int(r.frame_index[0]) for r in rows] == list(range(24))
    for a, b in zip(ref, rows):
        np.testing.assert_array_equal(a.joints_3d, b.joints_3d)
    assert not any(r.valid[0] for r in rows if int(r.frame_index[0]) in gap)
