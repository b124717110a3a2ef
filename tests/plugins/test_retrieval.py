"""Retrievers rank_fusion / local / global on a small library in the real on-disk format.

Library: P poses on a line in pose space (D_psi(p, q) = 2 |p - q| units), A views. Entry
(p, v) is a stick figure whose arms are raised with p and whose legs spread with v, with a
synthetic flow field that also depends on (p, v). Descriptors are computed by the real
feature plugins from rasterized masks, as the library builder does.
"""

import cv2
import numpy as np
import pytest

from recogpose_core import (
    CandidatePool,
    ConfigError,
    Flow,
    LibraryError,
    Mask,
    Observation,
    extract_boundary,
)
from recogpose_core._library import PoseLibrary, write_library
from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle
from recogpose_plugins.retrieval import GlobalRetriever, LocalRetriever, RankFusion, prune

P, A, N_PTS = 24, 6, 100
STEP = 2.0  # D_psi between consecutive poses (units)
VIEW_SCALE = 1.2


def figure(p, v):
    """Outline (units, y up) of pose p seen from view v."""
    arm = 4.0 * p - 30.0  # hand height offset
    leg = 6.0 + 4.0 * v  # half spread of the feet
    return np.array(
        [[0, 90], [10, 80], [8, 60], [30, 40 + arm], [28, 34 + arm], [8, 50], [10, 0], [leg + 8, -80],
         [leg, -80], [0, -10], [-leg, -80], [-leg - 8, -80], [-10, 0], [-8, 50], [-28, 34 + 0.5 * arm],
         [-30, 40 + 0.5 * arm], [-8, 60], [-10, 80]],
        float,
    )


def observation(p, v, *, scale, tx, ty, shape, index=0, flow=True):
    poly = figure(p, v)
    px = np.stack([tx + scale * poly[:, 0], ty - scale * poly[:, 1]], -1)
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.rint(px).astype(np.int32)], 1)
    mask = m.astype(bool)
    fl = None
    if flow:
        yy, xx = np.mgrid[: shape[0], : shape[1]].astype(np.float32)
        f = np.stack([(0.02 * p) * (yy - ty), (0.02 * v - 0.05) * (xx - tx)], -1).astype(np.float32) * scale
        fl = Flow(index, f)
    return Observation(index=index, mask=Mask(index, mask), boundary=extract_boundary(mask, n_points=N_PTS), flow=fl)


FEATURES = {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer(), "flow_moments": FlowMoments()}


def build(tmp_path, features=FEATURES, name="lib"):
    E = P * A
    desc = {k: [] for k in features}
    bpts, chains, starts = [], [], []
    c = 120.0
    for p in range(P):
        for v in range(A):
            ob = observation(p, v, scale=VIEW_SCALE, tx=c, ty=c, shape=(240, 240))
            for k, f in features.items():
                desc[k].append(f.describe(ob))
            b = ob.boundary
            bpts.append(np.stack([(b.points[:, 0] - c) / VIEW_SCALE, (c - b.points[:, 1]) / VIEW_SCALE], -1))
            chains.append(b.chain)
            starts.append(b.contour[0])
    poses = np.zeros((P, 20, 3), np.float32)
    poses[:, :, 0] = (STEP * np.arange(P))[:, None]
    d = np.abs(np.arange(P)[:, None] - np.arange(P)[None]) * STEP
    indptr, idx, dist = [0], [], []
    for p in range(P):
        q = np.flatnonzero((d[p] < 12.0) & (np.arange(P) != p))
        idx.extend(q)
        dist.extend(d[p, q])
        indptr.append(len(idx))
    lens = [len(ch) for ch in chains]
    arrays = {
        "poses": poses, "prev_poses": poses, "facing_deg": np.zeros(P), "clip_index": np.zeros(P, np.int16),
        "frame_index": np.arange(P, dtype=np.int32), "azimuths_deg": np.arange(A) * (360.0 / A),
        "boundary_points": np.stack(bpts), "chain_codes": np.concatenate(chains),
        "chain_offsets": np.concatenate([[0], np.cumsum(lens)]), "chain_start": np.stack(starts),
        "view_scale": np.full(E, VIEW_SCALE), "view_center": np.full((E, 2), c),
        "nbr_indptr": np.array(indptr), "nbr_indices": np.array(idx), "nbr_dist": np.array(dist),
        "part_lowres": np.zeros((E, 4, 4), np.int8), "depth_lowres": np.zeros((E, 4, 4), np.float16),
    }
    for k in features:
        arrays[f"desc_{k}"] = np.stack(desc[k])
    manifest = {
        "features": {k: {"plugin": f.name, "params": f.params.model_dump(mode="json"), "shape": list(np.shape(desc[k][0]))}
                     for k, f in features.items()},
        "params": {"d_l": 2.0, "d_n": 12.0, "n_views": A, "fps": 60.0, "n_points": N_PTS},
        "clips": [{"name": "synthetic", "sha256": "0" * 64}],
        "cm_per_unit": 1.4,
        "lowres": {"size": 4, "scale": 0.1, "center": [1.5, 1.5]},
    }
    return PoseLibrary.open(write_library(tmp_path / name, arrays=arrays, manifest=manifest))


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return build(tmp_path_factory.mktemp("retrieval"))


def obs_frame(p, v, index=0, flow=True):
    return observation(p, v, scale=2.2, tx=330.0, ty=250.0, shape=(490, 656), index=index, flow=flow)


def entry(p, v):
    return p * A + v


def test_global_first_frame_finds_the_entry_registers_and_mirrors(library):
    r = RankFusion()
    pool = r.retrieve(obs_frame(9, 2), library, features=FEATURES)
    assert isinstance(pool, CandidatePool)
    assert pool.n_scored == P * A
    assert pool.entries[0] == entry(9, 2)
    assert pool.registration[0, 0] == pytest.approx(2.2, abs=0.05)
    np.testing.assert_allclose(pool.registration[0, 1:], [330.0, 250.0], atol=1.5)
    assert pool.q_frame[0] < 1.0
    assert np.all(np.diff(pool.q_frame) >= 0)
    # every candidate comes with its mirror LOS-inverse, same registration and score
    for e in np.unique(pool.entries):
        sel = pool.entries == e
        if sel.sum() == 2:
            assert set(pool.mirrored[sel]) == {False, True}
            np.testing.assert_array_equal(pool.registration[sel][0], pool.registration[sel][1])
    assert pool.mirrored[pool.entries == entry(9, 2)].tolist() in ([False, True], [True, False])
    assert set(r.last_timings) >= {"score", "rank", "register", "total"}


def test_pool_obeys_pruning_rule(library):
    pool = RankFusion(prune_ratio=0.5, min_pool=10).retrieve(obs_frame(9, 2), library, features=FEATURES)
    q = pool.q_frame
    assert len(pool) == 10 or q.max() <= 1.5 * q.min() + 1e-9
    unpruned = RankFusion(prune_ratio=None).retrieve(obs_frame(9, 2), library, features=FEATURES)
    assert len(unpruned) >= len(pool)
    assert not RankFusion(mirror=False).retrieve(obs_frame(9, 2), library, features=FEATURES).mirrored.any()


def test_prune_rule_directly():
    q = np.array([2.0, 1.0, 1.4, 1.6, 1.5, 5.0])
    np.testing.assert_array_equal(prune(q, prune_ratio=0.5, min_pool=2), [1, 2, 4])  # q <= 1.5
    np.testing.assert_array_equal(prune(q, prune_ratio=0.5, min_pool=5), [1, 2, 4, 3, 0])
    np.testing.assert_array_equal(prune(q, prune_ratio=0.5, min_pool=10), [1, 2, 4, 3, 0, 5])
    np.testing.assert_array_equal(prune(q, prune_ratio=None, min_pool=1), [1, 2, 4, 3, 0, 5])


def _poses_within(pool_entries, radius):
    prev = np.unique(np.asarray(pool_entries) // A)
    return {p for p in range(P) if np.min(np.abs(p - prev)) * STEP < radius}


def test_local_search_never_leaves_the_neighbourhood(library):
    first = RankFusion().retrieve(obs_frame(3, 1), library, features=FEATURES)
    # the subject then moves to a far pose: local search must stay near the last pool
    loc = LocalRetriever()
    pool = loc.retrieve(obs_frame(20, 1, index=1), library, features=FEATURES, previous=first)
    allowed = _poses_within(first.entries, 12.0)
    assert set((pool.entries // A).tolist()) <= allowed
    assert pool.n_scored == len(allowed) * A < P * A
    # rank_fusion with no global part keeps to the local radius
    rf = RankFusion(n_global=(0, 0, 0))
    pool2 = rf.retrieve(obs_frame(20, 1, index=1), library, features=FEATURES, previous=first)
    assert set((pool2.entries // A).tolist()) <= _poses_within(first.entries, 6.0)
    assert pool2.n_scored == len(_poses_within(first.entries, 6.0)) * A
    # with the default global part the far pose is found again
    pool3 = RankFusion().retrieve(obs_frame(20, 1, index=1), library, features=FEATURES, previous=first)
    assert pool3.entries[0] == entry(20, 1) and pool3.n_scored == P * A


def test_local_first_frame_is_global_and_tracks(library):
    loc = LocalRetriever()
    pool = loc.retrieve(obs_frame(10, 3), library, features=FEATURES)
    assert pool.n_scored == P * A and pool.entries[0] == entry(10, 3)
    for i, p in enumerate((11, 12, 13), start=1):
        pool = loc.retrieve(obs_frame(p, 3, index=i), library, features=FEATURES, previous=pool)
        assert pool.entries[0] == entry(p, 3)
        assert pool.n_scored < P * A


def test_local_recovery_falls_back_to_global(library):
    first = RankFusion().retrieve(obs_frame(2, 0), library, features=FEATURES)
    loc = LocalRetriever(recover_ratio=1.5, d_n=6.0)
    pool = loc.retrieve(obs_frame(22, 5, index=1), library, features=FEATURES, previous=first)
    assert pool.entries[0] == entry(22, 5)
    assert pool.n_scored > P * A  # the local try plus the full search


def test_global_retriever_scores_everything(library):
    g = GlobalRetriever()
    first = RankFusion().retrieve(obs_frame(3, 1), library, features=FEATURES)
    pool = g.retrieve(obs_frame(20, 4, index=1), library, features=FEATURES, previous=first)
    assert pool.n_scored == P * A and pool.entries[0] == entry(20, 4)


@pytest.mark.parametrize(
    "params",
    [
        dict(n_local=(15, 6, 6), n_global=(6, 3, 3)),  # E smaller pool
        dict(n_local=(32, 16, 16), n_global=(16, 8, 8)),  # F larger pool
        dict(n_local=(0, 0, 0), n_global=(35, 15, 15)),  # G all global
        dict(n_local=(45, 0, 0), n_global=(20, 0, 0)),  # H composite only
        dict(weights={"flow_moments": 0.0, "half_chamfer": 2.0}),
    ],
)
def test_table2_variants_are_params_only(library, params):
    r = RankFusion(**params)
    first = r.retrieve(obs_frame(8, 2), library, features=FEATURES)
    pool = r.retrieve(obs_frame(9, 2, index=1), library, features=FEATURES, previous=first)
    assert pool.entries[0] == entry(9, 2)
    n_unique = len(np.unique(pool.entries))
    assert n_unique <= sum(params.get("n_local", (20, 10, 10))) + sum(params.get("n_global", (10, 5, 5)))


def test_no_flow_frame_leaves_flow_out(library):
    pool = RankFusion().retrieve(obs_frame(9, 2, flow=False), library, features=FEATURES)
    assert pool.entries[0] == entry(9, 2)


def test_missing_feature_and_mismatched_params_are_clear_errors(library, tmp_path):
    sil_only = build(tmp_path, {"turning_angle": TurningAngle(), "half_chamfer": HalfChamfer()}, name="sil")
    with pytest.raises(LibraryError, match=r"no descriptors for feature 'flow_moments'.*rebuild the library"):
        RankFusion().retrieve(obs_frame(9, 2), sil_only, features=FEATURES)
    # leaving the feature out works
    pool = RankFusion(flow_moments=None).retrieve(obs_frame(9, 2), sil_only, features=FEATURES)
    assert pool.entries[0] == entry(9, 2)
    with pytest.raises(ConfigError, match=r"no \[features.half_chamfer\]"):
        RankFusion().retrieve(obs_frame(9, 2), library, features={"turning_angle": TurningAngle(), "flow_moments": FlowMoments()})
    other = dict(FEATURES, turning_angle=TurningAngle(n_points=32))
    with pytest.raises(LibraryError, match="the library was built with turning_angle"):
        RankFusion().retrieve(obs_frame(9, 2), library, features=other)
    with pytest.raises(ConfigError, match="local_radius"):
        LocalRetriever(local_radius=13.0)
    with pytest.raises(ConfigError, match=r"n_local\[1\]: Input should be greater than or equal to 0"):
        RankFusion(n_local=(1, -1, 0))
    with pytest.raises(ConfigError, match="every pool size is 0"):
        RankFusion(n_local=(0, 0, 0), n_global=(0, 0, 0))


def test_hook_registers_retrievers():
    from recogpose_plugins import retrieval

    assert {c.name for c in retrieval.register_stage_classes()} == {"rank_fusion", "local", "global", "ann"}


def test_global_stride_searches_a_different_part_of_the_poses_each_frame(library):
    first = RankFusion().retrieve(obs_frame(3, 1), library, features=FEATURES)
    near = _poses_within(first.entries, 6.0)
    r = RankFusion(global_stride=2)
    assert r.retrieve(obs_frame(3, 1, index=7), library, features=FEATURES).n_scored == P * A  # first frame: all
    for index, far, other in ((4, 20, 21), (5, 21, 20)):  # even frames: even poses, odd frames: odd poses
        part = set(range(index % 2, P, 2))
        pool = r.retrieve(obs_frame(far, 1, index=index), library, features=FEATURES, previous=first)
        assert set((pool.entries // A).tolist()) <= near | part
        assert pool.entries[0] == entry(far, 1)
        assert pool.n_scored == len(near) * A + len(part) * A < P * A + len(near) * A
        missed = r.retrieve(obs_frame(other, 1, index=index), library, features=FEATURES, previous=first)
        assert other not in set((missed.entries // A).tolist())  # outside this frame's part and the local set
    # the local picks are those of the whole-library search; stride 1 is the paper's retrieval
    full = RankFusion(n_global=(0, 0, 0), prune_ratio=None).retrieve(obs_frame(20, 1, index=4), library,
                                                                     features=FEATURES, previous=first)
    strided = RankFusion(global_stride=3, prune_ratio=None).retrieve(obs_frame(20, 1, index=4), library,
                                                                     features=FEATURES, previous=first)
    assert set(full.entries.tolist()) <= set(strided.entries.tolist())
    one = RankFusion(global_stride=1).retrieve(obs_frame(9, 2, index=1), library, features=FEATURES, previous=first)
    ref = RankFusion().retrieve(obs_frame(9, 2, index=1), library, features=FEATURES, previous=first)
    np.testing.assert_array_equal(one.entries, ref.entries)
    np.testing.assert_array_equal(one.q_frame, ref.q_frame)
    # a stride past the library's poses: some frames' parts are empty, others hold one pose
    wide = RankFusion(global_stride=30)
    assert wide.retrieve(obs_frame(4, 1, index=25), library, features=FEATURES, previous=first).n_scored == len(near) * A
    assert wide.retrieve(obs_frame(4, 1, index=3), library, features=FEATURES, previous=first).n_scored == len(near) * A + A
    with pytest.raises(ConfigError, match="global_stride is a rank_fusion param"):
        LocalRetriever(global_stride=2)
