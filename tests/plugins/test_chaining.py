"""momentum_viterbi on a real (tiny) library: facing rule, output geometry, observe(), the streamed chain."""

import dataclasses
import pickle

import numpy as np
import pytest

from recogpose_core import CandidatePool, HUMANEVA_INDEX, Mask, Observation, Flow
from recogpose_core._data import bundled_clip_path
from recogpose_core._library_build import build_library
from recogpose_plugins.chaining import FlowSamples, MomentumViterbi


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle
    from recogpose_plugins.motion import BvhSource
    from recogpose_plugins.render import RasterRenderer

    clip = BvhSource().read(bundled_clip_path("walk_01"))
    n = 24
    clip = dataclasses.replace(clip, positions=clip.positions[:n], rotations=clip.rotations[:n],
                               canonical=clip.canonical[:n])
    feats = {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer(), "flow_moments": FlowMoments()}
    out = tmp_path_factory.mktemp("chainlib") / "lib"
    return build_library([clip], renderer=RasterRenderer({"size": 64, "scale": 0.19}), features=feats,
                         out=out, n_views=4, n_points=40, progress=False)


def _pool(index, entries, q, reg=(2.0, 100.0, 100.0)):
    k = len(entries)
    return CandidatePool(index=index, entries=np.asarray(entries, np.int64), mirrored=np.zeros(k, bool),
                         registration=np.tile(reg, (k, 1)), q_frame=np.asarray(q, np.float64), n_scored=k)


def _samples(n):
    pts = np.array([[100.0, 100.0], [100.0, 80.0], [104.0, 60.0]])
    return [FlowSamples(i, pts, None, 100.0) for i in range(n)]


def test_facing_rule_forbids_a_180_degree_flip(library):
    # two candidates per frame: the same pose seen from the front (view 0) and the back
    # (view 2, 180 degrees); Q_frame prefers them alternately
    n = 8
    front, back = 0 * 4 + 0, 0 * 4 + 2
    pools = [_pool(i, [front, back], [0.0, 1.0] if i % 2 == 0 else [1.0, 0.0]) for i in range(n)]
    free = MomentumViterbi(lambda_1=0.0, lambda_2=0.0, facing_limit_deg=None)
    ruled = MomentumViterbi(lambda_1=0.0, lambda_2=0.0)
    t_free = free.chain(pools, _samples(n), library, fps=60.0)
    t_ruled = ruled.chain(pools, _samples(n), library, fps=60.0)
    jumps_free = np.abs(np.diff(np.unwrap(np.radians(t_free.facing_deg))))
    jumps_ruled = np.abs(np.diff(np.unwrap(np.radians(t_ruled.facing_deg))))
    assert np.degrees(jumps_free).max() > 170  # flips every frame
    assert np.degrees(jumps_ruled).max() < 1e-6  # one facing throughout
    assert t_free.diagnostics["entry"].tolist() == [front, back] * (n // 2)


def test_track_geometry_follows_the_chosen_candidate(library):
    n = 4
    reg = (2.5, 200.0, 150.0)
    pools = [_pool(i, [i % library.n_poses * 4 + 1], [0.0], reg=reg) for i in range(n)]
    track = MomentumViterbi().chain(pools, _samples(n), library, fps=60.0)
    assert track.valid.all() and len(track) == n
    for f in range(n):
        j = library.joints_camera(pools[f].entries, pools[f].mirrored)[0]
        idx = list(HUMANEVA_INDEX)
        np.testing.assert_allclose(track.joints_3d[f], (j - j[0])[idx] * library.cm_per_unit, atol=1e-9)
        np.testing.assert_allclose(track.joints_2d[f, :, 0], reg[1] + reg[0] * j[idx, 0], atol=1e-9)
        np.testing.assert_allclose(track.joints_2d[f, :, 1], reg[2] - reg[0] * j[idx, 1], atol=1e-9)
        assert track.joints_3d[f, 0] == pytest.approx([0, 0, 0])


def test_missing_frames_split_the_chain(library):
    pools = [_pool(0, [0, 1], [0, 1]), None, _pool(2, [0, 1], [1, 0]), _pool(3, [0, 1], [1, 0])]
    samples = _samples(4)
    samples[1] = None
    track = MomentumViterbi().chain(pools, samples, library, fps=60.0)
    assert track.valid.tolist() == [True, False, True, True]
    assert np.isnan(track.joints_3d[1]).all()


def test_observe_keeps_flow_at_grid_points():
    mask = np.zeros((60, 40), bool)
    mask[10:50, 10:30] = True
    field = np.zeros((60, 40, 2), np.float32)
    field[..., 0] = 1.5
    obs = Observation(index=3, mask=Mask(3, mask), flow=Flow(3, field),
                      boundary=__import__("recogpose_core").extract_boundary(mask, n_points=20))
    s = MomentumViterbi(n_grid=50).observe(obs)
    assert 30 <= s.points.shape[0] <= 80
    assert mask[s.points[:, 1].astype(int), s.points[:, 0].astype(int)].all()
    np.testing.assert_allclose(s.flow, np.tile([1.5, 0.0], (s.points.shape[0], 1)))
    assert s.height == pytest.approx(40, abs=1)
    assert MomentumViterbi().observe(Observation(index=0, mask=Mask(0, np.zeros((5, 5), bool)))) is None


def test_bad_params_rejected():
    from recogpose_core import ConfigError

    with pytest.raises(ConfigError, match="lambda_1"):
        MomentumViterbi(lambda_1=-1)
    with pytest.raises(ConfigError, match="facing_limit_deg"):
        MomentumViterbi(facing_limit_deg=270)


def test_travel_prior_picks_the_mirror_branch_that_faces_the_way_the_person_moves(library):
    """A candidate and its mirror LOS-inverse tie on every term; the silhouette grows (the
    person approaches): with the travel prior the chain follows the branch facing the camera."""
    n = 30
    pose_view = 3 * 4 + 0
    pools = [CandidatePool(index=i, entries=np.array([pose_view, pose_view]), mirrored=np.array([False, True]),
                           registration=np.tile((2.0, 100.0, 100.0), (2, 1)), q_frame=np.zeros(2), n_scored=2)
             for i in range(n)]
    joints = library.joints_camera(pools[0].entries, pools[0].mirrored)
    from recogpose_core import CANONICAL_JOINTS
    from recogpose_core._motion_terms import facing_from_joints

    hips = dict(l_hip=CANONICAL_JOINTS.index("l_hip"), r_hip=CANONICAL_JOINTS.index("r_hip"))
    facing = facing_from_joints(joints, **hips)
    toward = int(np.argmax(np.cos(np.radians(facing))))
    assert np.cos(np.radians(facing[toward])) > 0.5 > np.cos(np.radians(facing[1 - toward]))  # the pair disagrees
    pts = np.array([[100.0, 100.0], [100.0, 80.0], [104.0, 60.0]])
    grows = [FlowSamples(i, pts, None, 100.0 * 1.01 ** i, 100.0) for i in range(n)]
    shrinks = [FlowSamples(i, pts, None, 100.0 * 0.99 ** i, 100.0) for i in range(n)]
    prior = MomentumViterbi(lambda_1=0.0, lambda_2=0.0, travel_weight=10.0)
    for samples, want in ((grows, toward), (shrinks, 1 - toward)):
        track = prior.chain(pools, samples, library, fps=60.0)
        assert (track.diagnostics["mirrored"] == float(pools[0].mirrored[want])).all()
        assert (track.diagnostics["approach"] > 0).all() == (samples is grows)
        assert np.nanmax(track.diagnostics["q_travel"]) == pytest.approx(0.0, abs=1e-12)
    # the paper's objective (weight 0) has no preference: it reports the rates but no cost
    paper = MomentumViterbi(lambda_1=0.0, lambda_2=0.0).chain(pools, grows, library, fps=60.0)
    assert np.isnan(paper.diagnostics["q_travel"]).all() and (paper.diagnostics["approach"] > 0).all()


def test_mass_properties_come_from_the_library_manifest(library):
    """The build stores the body model's mass properties; the chainer uses them (no 0.7 s of
    convex hulls per run) and they equal a fresh computation."""
    from recogpose_plugins.chaining._momentum_viterbi import _body_model, _mass_properties
    import json

    rec = library.manifest["mass_properties"]
    body = _body_model(json.dumps(library.manifest["body_model"], sort_keys=True))
    np.testing.assert_allclose(rec["masses"], body.masses, rtol=1e-12)
    np.testing.assert_allclose(rec["inertias"], body.inertias, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rec["centres_of_mass"], body.centres_of_mass, rtol=1e-12, atol=1e-12)

    class NoHulls:  # a body model whose mass properties must not be computed
        part_names = body.part_names

        @property
        def masses(self):
            raise AssertionError("recomputed")

    m, i, c = _mass_properties(library.info.mass_properties, NoHulls())
    assert m.shape == (len(body.part_names),) and i.shape[1:] == (3, 3) and c.shape[1:] == (3,)
    np.testing.assert_allclose(_mass_properties(None, body)[0], body.masses)  # a library built before


# ---------------------------------------------------------------- the streamed chain (ChainStream)


def _clip(library, n, *, k=5, gaps=(), seed=0):
    """Pools of ``k`` random candidates, flow samples of a person walking right and growing."""
    rng = np.random.default_rng(seed)
    pools, samples = [], []
    pts = np.array([[100.0, 100.0], [100.0, 80.0], [104.0, 60.0], [96.0, 120.0]])
    for i in range(n):
        if i in gaps:
            pools.append(None)
            samples.append(None)
            continue
        entries = rng.choice(library.n_entries, size=k, replace=False)
        pools.append(CandidatePool(index=i, entries=entries.astype(np.int64), mirrored=rng.random(k) < 0.5,
                                   registration=np.tile((2.0 + 0.01 * i, 100.0 + i, 100.0), (k, 1)),
                                   q_frame=rng.random(k) * 5, n_scored=k))
        flow = None if i == 0 else rng.normal(0, 1, size=(len(pts), 2))
        samples.append(FlowSamples(i, pts + [i, 0], flow, 100.0 + 0.5 * i + rng.normal(0, 0.3),
                                   100.0 + 2 * i + rng.normal(0, 1.0)))
    return pools, samples


def _stream(chainer, library, pools, samples, *, lag, fps=30.0, pickle_at=None):
    st = chainer.stream(library, fps=fps, lag_frames=lag)
    rows, waits = [], []
    for i, (p, s) in enumerate(zip(pools, samples)):
        if i == pickle_at:
            st = pickle.loads(pickle.dumps(st))
            st.attach(library)
        out = st.push(p, s, index=i)
        waits += [i - int(r.frame_index[0]) for r in out]
        rows += out
    rows += st.close()
    return rows, waits, st


def _same(rows, track, skip=()):
    assert [int(r.frame_index[0]) for r in rows] == track.frame_index.tolist()
    for f, r in enumerate(rows):
        assert bool(r.valid[0]) == bool(track.valid[f])
        np.testing.assert_array_equal(r.joints_3d[0], track.joints_3d[f])
        np.testing.assert_array_equal(r.joints_2d[0], track.joints_2d[f])
        for k, v in track.diagnostics.items():
            if k not in skip:
                np.testing.assert_array_equal(r.diagnostics[k][0], v[f], err_msg=f"{k} at {f}")


@pytest.mark.parametrize("travel", [30.0, 0.0])
def test_exact_stream_equals_offline_chain(library, travel):
    chainer = MomentumViterbi(travel_weight=travel, travel_window_s=0.2)
    pools, samples = _clip(library, 40, gaps={17, 18, 30})
    offline = chainer.chain(pools, samples, library, fps=30.0)
    rows, waits, st = _stream(chainer, library, pools, samples, lag=None)
    _same(rows, offline)
    assert st.n_lagged == 0 and st.n_exact == 37
    assert max(waits) <= st.horizon + 6


def test_lag_at_least_the_horizon_gives_the_offline_path_and_bounds_the_wait(library):
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2)
    pools, samples = _clip(library, 60, k=6, seed=3)
    offline = chainer.chain(pools, samples, library, fps=30.0)
    _, _, exact = _stream(chainer, library, pools, samples, lag=None)
    lag = exact.horizon + 6  # the chain's decision horizon + the travel window's future half
    rows, waits, _ = _stream(chainer, library, pools, samples, lag=lag)
    _same(rows, offline)
    assert max(waits) <= lag
    for short in (0, 2):
        rows, waits, st = _stream(chainer, library, pools, samples, lag=short)
        assert len(rows) == 60 and max(waits[:-short or None]) <= short
        assert st.n_lagged > 0


def test_a_pickled_stream_resumes_to_the_same_rows(library):
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2)
    pools, samples = _clip(library, 30, gaps={12})
    ref, _, _ = _stream(chainer, library, pools, samples, lag=3)
    rows, _, _ = _stream(chainer, library, pools, samples, lag=3, pickle_at=20)
    for a, b in zip(ref, rows):
        np.testing.assert_array_equal(a.joints_3d, b.joints_3d)
        assert a.diagnostics["entry"][0] == b.diagnostics["entry"][0]


def test_additions_off_in_howe2008_and_on_in_recogpose():
    from recogpose_registry._catalog import load_catalog
    from recogpose_registry._config import load_preset, resolve_config

    cat = load_catalog()
    paper = resolve_config(load_preset("howe2008"), cat).chainer.params
    default = resolve_config(load_preset("recogpose"), cat).chainer.params
    assert not paper.get("rate_normalize", False) and not paper.get("swap_repair", False)
    assert default["rate_normalize"] is True and default["swap_repair"] is True


def test_rate_normalize_scales_the_motion_terms_by_the_frame_rate(library):
    """At the library's own rate the normalized terms are the paper's, bit for bit; at half the
    rate Q_mom is scaled by 1/16 and Q_flow by 1/2 (diagnostics of the chosen path)."""
    n = 6
    pools = [_pool(i, [(i % library.n_poses) * 4 + 1, ((i + 3) % library.n_poses) * 4 + 1], [0.0, 0.5])
             for i in range(n)]
    pts = np.array([[100.0, 100.0], [100.0, 80.0], [104.0, 60.0]])
    samples = [FlowSamples(i, pts, np.full((3, 2), 0.7), 100.0) for i in range(n)]
    lib_fps = float(library.manifest["params"]["fps"])
    off = MomentumViterbi(lambda_1=0.0, lambda_2=0.0)
    on = MomentumViterbi(lambda_1=0.0, lambda_2=0.0, rate_normalize=True)
    a = off.chain(pools, samples, library, fps=lib_fps)
    b = on.chain(pools, samples, library, fps=lib_fps)
    np.testing.assert_array_equal(a.joints_3d, b.joints_3d)
    np.testing.assert_array_equal(a.diagnostics["q_mom"], b.diagnostics["q_mom"])
    half = on.chain(pools, samples, library, fps=lib_fps / 2)
    raw = off.chain(pools, samples, library, fps=lib_fps / 2)
    np.testing.assert_allclose(half.diagnostics["q_mom"][2:], raw.diagnostics["q_mom"][2:] / 16, rtol=1e-12)
    np.testing.assert_allclose(half.diagnostics["q_flow"][2:], raw.diagnostics["q_flow"][2:] / 2, rtol=1e-12)
    assert np.nanmax(raw.diagnostics["q_mom"]) > 0


def test_swap_repair_reports_the_exchanged_frames(library):
    n = 6
    pools = [_pool(i, [(i % library.n_poses) * 4 + 1], [0.0]) for i in range(n)]
    track = MomentumViterbi(swap_repair=True).chain(pools, _samples(n), library, fps=60.0)
    assert track.diagnostics["leg_swap"].shape == (n,)
    assert set(np.unique(track.diagnostics["leg_swap"])) <= {0.0, 1.0}
    plain = MomentumViterbi().chain(pools, _samples(n), library, fps=60.0)
    assert "leg_swap" not in plain.diagnostics
    keep = track.diagnostics["leg_swap"] == 0
    np.testing.assert_allclose(track.joints_3d[keep], plain.joints_3d[keep], atol=1e-9)


@pytest.mark.parametrize("rate", [False, True])
def test_exact_stream_equals_offline_chain_with_the_leg_side_repair(library, rate):
    """The recogpose preset's additions stream too: the leg-side repair decides its frames
    after the chain (exactly where its own two-state programme agrees), the frame-rate
    normalization scales the streamed terms as the offline ones."""
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, swap_repair=True, swap_penalty=0.5,
                              rate_normalize=rate)
    pools, samples = _clip(library, 40, gaps={17, 18, 30})
    offline = chainer.chain(pools, samples, library, fps=30.0)
    assert np.nansum(offline.diagnostics["leg_swap"]) > 0  # the repair exchanged some frames
    rows, waits, st = _stream(chainer, library, pools, samples, lag=None)
    _same(rows, offline)
    assert st.n_lagged == 0
    rows, _, _ = _stream(chainer, library, pools, samples, lag=None, pickle_at=25)
    _same(rows, offline)


def test_lagged_stream_with_the_repair_keeps_the_lag(library):
    chainer = MomentumViterbi(travel_weight=30.0, travel_window_s=0.2, swap_repair=True)
    pools, samples = _clip(library, 60, k=6, seed=3)
    for lag in (0, 3, 8):
        rows, waits, st = _stream(chainer, library, pools, samples, lag=lag)
        assert len(rows) == 60 and max(waits[:-lag or None]) <= lag
        assert set(np.unique(np.concatenate([r.diagnostics["leg_swap"] for r in rows]))) <= {0.0, 1.0}


def test_geometry_with_kept_candidate_rows_equals_a_fresh_model(library):
    """The chain model keeps the rows of the last candidates asked for; a pool that mixes kept and
    new candidates gets the geometry a fresh model computes, bit for bit, and old rows go."""
    from recogpose_plugins.chaining._momentum_viterbi import _ChainModel

    chainer = MomentumViterbi()
    warm = _ChainModel(library, chainer.params)
    warm.keep_rows = 30
    smp = _samples(1)[0]
    n = library.n_entries
    pools = [_pool(i, (np.arange(6) + i) % n, np.ones(6)) for i in range(18)]
    assert n > 18 + 6  # no wrap-around: the first pool's candidates do not come back
    pools = [dataclasses.replace(p, mirrored=np.arange(6) % 2 == 1) for p in pools]
    for pool in pools:
        got = warm.geometry(pool, smp)
        want = _ChainModel(library, chainer.params).geometry(pool, smp)
        for name in ("joints", "frames", "facing", "local", "part", "valid"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        np.testing.assert_array_equal(got.kin.com, want.kin.com)
        np.testing.assert_array_equal(got.kin.rot, want.kin.rot)
        assert len(warm._rows) <= 30  # bounded
    last = {int(e) * 2 + int(m) for e, m in zip(pools[-1].entries, pools[-1].mirrored)}
    assert last <= set(warm._rows)  # the last pool's rows are kept
    first = {int(e) * 2 + int(m) for e, m in zip(pools[0].entries, pools[0].mirrored)}
    assert not first & set(warm._rows)  # old rows did go
    again = warm.geometry(pools[-2], smp)  # kept rows (not recomputed) give the same bits
    np.testing.assert_array_equal(again.frames, _ChainModel(library, chainer.params).geometry(pools[-2], smp).frames)


def test_flow_and_rotations_from_the_mirror_symmetry_equal_the_direct_terms(library):
    """With every candidate and its mirror in both pools, Q_flow is computed for the unmirrored
    previous candidates only and copied to the mirrored ones: the values of the direct eq 15."""
    from recogpose_core.chain import flow_match_cost
    from recogpose_plugins.chaining._momentum_viterbi import _ChainModel, _mirror_partners

    model = _ChainModel(library, MomentumViterbi().params)
    rng = np.random.default_rng(5)
    xs, ys = np.meshgrid(np.arange(70.0, 131.0, 4.0), np.arange(30.0, 181.0, 6.0))
    pts = np.c_[xs.ravel(), ys.ravel()]
    smp = FlowSamples(1, pts, rng.normal(0.0, 1.5, pts.shape), 140.0)

    def paired(index, entries, shift):
        e = np.repeat(np.asarray(entries, np.int64), 2)
        reg = np.repeat(np.c_[2.0 + 0.1 * np.arange(len(entries)), 100.0 + shift + np.arange(len(entries)),
                              100.0 + np.zeros(len(entries))], 2, axis=0)
        return CandidatePool(index=index, entries=e, mirrored=np.tile([False, True], len(entries)),
                             registration=reg, q_frame=np.ones(e.shape[0]), n_scored=e.shape[0])

    prev, cur = paired(0, [0, 5, 9], 0.0), paired(1, [1, 6, 9, 13], 1.0)
    # shuffled order: partners are found wherever they are
    perm = rng.permutation(len(cur))
    cur = dataclasses.replace(cur, entries=cur.entries[perm], mirrored=cur.mirrored[perm],
                              registration=cur.registration[perm], q_frame=cur.q_frame[perm])
    assert _mirror_partners(prev) is not None and _mirror_partners(cur) is not None
    g, gp = model.geometry(cur, smp), model.geometry(prev, smp)
    assert g.valid.any()
    want = flow_match_cost(pts, smp.flow, smp.height, local_cur=g.local, part_cur=g.part, valid_cur=g.valid,
                           frames_prev=gp.frames, reg_prev=prev.registration)
    np.testing.assert_array_equal(model.flow_cost(smp, g, gp, cur, prev), want)
    # the rotations of the mirrored pairs from the unmirrored ones: pair_velocities' values
    from recogpose_core.chain import pair_velocities

    assert model.mirror_signs is not None
    v, w = pair_velocities(gp.kin, g.kin)
    v2, w2 = model.pair_motion(gp, g, prev, cur)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(w2, w)
    assert np.abs(w).max() > 0.01
    # a pool without every mirror: the direct term
    lone = dataclasses.replace(prev, entries=prev.entries[:-1], mirrored=prev.mirrored[:-1],
                               registration=prev.registration[:-1], q_frame=prev.q_frame[:-1])
    assert _mirror_partners(lone) is None
    gl = model.geometry(lone, smp)
    np.testing.assert_array_equal(model.flow_cost(smp, g, gl, cur, lone), want[:-1])
