"""The chain's library-velocity term (plugins/chaining/_library_velocity.py)."""

from types import SimpleNamespace

import numpy as np
import pytest

from recogpose_core import CandidatePool, rotation_y
from recogpose_core import mirror_los
from recogpose_plugins.chaining import MomentumViterbi
from recogpose_plugins.chaining._library_velocity import library_velocities, velocity_match_cost
from test_chaining import library  # noqa: F401 (the tiny library fixture)


def _direct(a, b, u, rate):
    out = np.empty((len(a), len(b)))
    for j in range(len(a)):
        for k in range(len(b)):
            out[j, k] = np.mean(np.sum((rate * (b[k] - a[j]) - u[k]) ** 2, axis=-1))
    return out


def test_velocity_match_cost_is_the_mean_squared_mismatch_per_library_frame():
    rng = np.random.default_rng(2)
    a, b, u = rng.normal(0, 5, (4, 20, 3)), rng.normal(0, 5, (3, 20, 3)), rng.normal(0, 2, (3, 20, 3))
    for rate in (1.0, 0.5, 25 / 60):
        np.testing.assert_allclose(velocity_match_cost(a, b, u, rate=rate), _direct(a, b, u, rate), rtol=1e-9, atol=1e-9)
    # a chain that moves as the library moved pays nothing, at any frame rate; a frozen one pays the speed
    for rate in (1.0, 0.5, 25 / 60):
        moved = b[:1] - u[:1] / rate
        assert velocity_match_cost(moved, b[:1], u[:1], rate=rate)[0, 0] == pytest.approx(0.0, abs=1e-9)
        frozen = velocity_match_cost(b[:1], b[:1], u[:1], rate=rate)[0, 0]
        assert frozen == pytest.approx(np.mean(np.sum(u[0] ** 2, axis=-1)))
    with pytest.raises(ValueError, match="rate"):
        velocity_match_cost(a, b, u, rate=0.0)
    with pytest.raises(ValueError, match="expected"):
        velocity_match_cost(a, b, u[:2], rate=1.0)


def _fake_library(n_poses=3, n_views=4, seed=0):
    rng = np.random.default_rng(seed)
    poses = rng.normal(0, 10, (n_poses, 20, 3))
    poses -= poses[:, :1]
    prev = poses + rng.normal(0, 1, poses.shape)
    az = np.arange(n_views) * 360.0 / n_views
    rot = rotation_y(az).reshape(-1, 3, 3)

    def joints_camera(entries, mirrored=None, *, previous=False):
        e = np.asarray(entries)
        out = np.einsum("kab,kjb->kja", rot[e % n_views], (prev if previous else poses)[e // n_views])
        if mirrored is not None and np.any(mirrored):
            out[np.asarray(mirrored, bool)] = mirror_los(out[np.asarray(mirrored, bool)])
        return out

    return SimpleNamespace(n_views=n_views, prev_poses=prev, azimuths_deg=az.astype(np.float32), joints_camera=joints_camera,
                           poses=poses, az=az)


def test_library_velocities_follow_the_view_and_the_mirror():
    lib = _fake_library()
    entries = np.array([0, 5, 11, 5])
    mirrored = np.array([False, False, False, True])
    joints, vel = library_velocities(lib, entries, mirrored)
    np.testing.assert_allclose(joints[:, 0], 0.0, atol=1e-12)
    for i, (e, m) in enumerate(zip(entries, mirrored)):
        r = rotation_y(lib.az[e % lib.n_views])
        p, q = lib.poses[e // lib.n_views] @ r.T, lib.prev_poses[e // lib.n_views] @ r.T
        want = (p - p[0]) - (q - q[0])
        if m:
            want = mirror_los(p - p[0]) - mirror_los(q - q[0])
        np.testing.assert_allclose(vel[i], want, atol=1e-9)
    # the mirror LOS-inverse of the same entry moves as the mirror of its motion
    np.testing.assert_allclose(vel[3], mirror_los(vel[1]), atol=1e-9)
    with pytest.raises(ValueError, match="mirrored"):
        library_velocities(lib, entries, mirrored[:2])


def test_the_chainer_param_is_off_by_default():
    assert MomentumViterbi().params.velocity_weight == 0.0
    with pytest.raises(ValueError):
        MomentumViterbi(velocity_weight=-1.0)


def test_chain_with_the_term_streams_as_it_chains_offline_and_moves_off_a_frozen_entry(library):
    """On the tiny library: the streamed chain equals the offline one with the term on; on pools
    where one entry is offered at every frame beside the true sequence, the term moves the chain
    off the repeated entry."""
    from test_chaining import _clip, _same, _samples, _stream

    chainer = MomentumViterbi(velocity_weight=0.1, rate_normalize=True, travel_weight=30.0, travel_window_s=0.2)
    pools, samples = _clip(library, 30, k=6, seed=4)
    offline = chainer.chain(pools, samples, library, fps=30.0)
    rows, _, _ = _stream(chainer, library, pools, samples, lag=None)
    _same(rows, offline)
    # entries of view 0 in library order (the clip's frames) against one repeated entry
    n = library.n_entries // library.n_views  # every pose of the tiny library, in clip order
    seq = np.arange(n) * library.n_views
    still = np.full(n, seq[n // 2])
    pools = [CandidatePool(index=i, entries=np.array([seq[i], still[i]], np.int64), mirrored=np.zeros(2, bool),
                           registration=np.tile((2.0, 100.0, 100.0), (2, 1)), q_frame=np.array([0.05, 0.0]), n_scored=2)
             for i in range(n)]
    smp = _samples(n)
    # video at the rate of the library's pose spacing: the sequence moves as its entries' own velocities say
    fps = float(library.fps) / float(np.median(np.diff(np.asarray(library.frame_index[:n]))))
    plain = MomentumViterbi(lambda_1=0.0).chain(pools, smp, library, fps=fps)  # the repeated entry fits a little better
    moving = MomentumViterbi(lambda_1=0.0, velocity_weight=1.0).chain(pools, smp, library, fps=fps)
    np.testing.assert_array_equal(plain.diagnostics["entry"], still)
    assert np.mean(moving.diagnostics["entry"] == seq) > 0.8


def test_rate_gate_is_off_at_the_library_rate_and_whole_at_half_of_it(library):
    """``velocity_rate_gate``: at the library's frame rate the chain is the one without the term; at
    half of it and below, the one with the whole weight."""
    from test_chaining import _clip

    pools, samples = _clip(library, 24, k=6, seed=5)
    base = dict(rate_normalize=True, travel_weight=30.0, travel_window_s=0.2)

    def run(fps, **kw):
        return MomentumViterbi(**base, **kw).chain(pools, samples, library, fps=fps)

    at_rate = float(library.fps)
    gated = run(at_rate, velocity_weight=0.5, velocity_rate_gate=True)
    plain = run(at_rate, velocity_weight=0.0)
    np.testing.assert_array_equal(gated.diagnostics["entry"], plain.diagnostics["entry"])
    np.testing.assert_array_equal(gated.joints_3d, plain.joints_3d)
    # (the term does change this chain when it is not gated)
    assert not np.array_equal(run(at_rate, velocity_weight=0.5).joints_3d, plain.joints_3d)
    slow = at_rate / 2.5
    gated = run(slow, velocity_weight=0.5, velocity_rate_gate=True)
    whole = run(slow, velocity_weight=0.5)
    np.testing.assert_array_equal(gated.diagnostics["entry"], whole.diagnostics["entry"])
    np.testing.assert_array_equal(gated.joints_3d, whole.joints_3d)
