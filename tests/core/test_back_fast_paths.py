"""The back half's fast paths give the reference computations' results bit for bit.

Each reference below is the plain form of the computation (the layout the fast path replaced),
run on tiny synthetic inputs made here; the fast path must match it exactly, not just closely,
because the chain's choices and the pools are compared bit for bit (benchmarks/profile_back.py).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recogpose_core._motion_terms import flow_match_cost, momentum_cost
from recogpose_core._registration import _closest_on_polyline
from recogpose_plugins.features import FlowMoments, HalfChamfer, TurningAngle
from recogpose_plugins.features._chamfer import _lookup_sums


def _flow_reference(points, observed, height, *, local_cur, part_cur, valid_cur, frames_prev, reg_prev):
    """Q_flow by one BLAS product and one run sum per part, added into (j, k) part by part."""
    kk, n = part_cur.shape
    kj = frames_prev.shape[0]
    f32 = np.float32
    s = reg_prev[:, 0][:, None, None]
    proj = np.empty((kj, frames_prev.shape[1], 2, 4), f32)
    proj[:, :, 0, :] = s * frames_prev[:, :, 0, :]
    proj[:, :, 1, :] = -s * frames_prev[:, :, 1, :]
    proj[:, :, 0, 3] += reg_prev[:, 1][:, None]
    proj[:, :, 1, 3] += reg_prev[:, 2][:, None]
    target = (points - observed).astype(f32)
    num = np.zeros((kj, kk))
    den = valid_cur.sum(axis=1).astype(np.float64)
    ks_all, ns_all = np.nonzero(valid_cur)
    parts = part_cur[ks_all, ns_all]
    order = np.argsort(parts, kind="stable")
    ks_all, ns_all, parts = ks_all[order], ns_all[order], parts[order]
    lh = np.empty((4, ks_all.size), f32)
    lh[:3] = local_cur[ks_all, ns_all].T
    lh[3] = 1.0
    tx, ty = target[ns_all, 0], target[ns_all, 1]
    bounds = np.flatnonzero(np.r_[True, parts[1:] != parts[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        pix = (proj[:, parts[a]].reshape(kj * 2, 4) @ lh[:, a:b]).reshape(kj, 2, b - a)
        err = pix[:, 0]
        err -= tx[a:b]
        err *= err
        dy = pix[:, 1]
        dy -= ty[a:b]
        dy *= dy
        err += dy
        np.sqrt(err, out=err)
        ks = ks_all[a:b]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        num[:, ks[starts]] += np.add.reduceat(err, starts, axis=1)
    return num / np.maximum(den, 1.0)[None, :] / max(float(height), 1.0)


def _flow_inputs(rng, kj=5, kk=7, n=23, p=6):
    pts = rng.uniform(50, 150, (n, 2))
    obs = rng.normal(0, 2, (n, 2))
    local = rng.normal(0, 10, (kk, n, 3))
    part = rng.integers(0, p, (kk, n))
    valid = rng.random((kk, n)) < 0.7
    valid[0] = False  # a candidate that shows no body at any grid point
    frames = np.tile(np.eye(4), (kj, p, 1, 1))
    frames[:, :, :3, :3] += rng.normal(0, 0.3, (kj, p, 3, 3))
    frames[:, :, :3, 3] = rng.normal(0, 20, (kj, p, 3))
    reg = np.c_[rng.uniform(1.0, 3.0, kj), rng.uniform(80, 120, kj), rng.uniform(80, 120, kj)]
    return pts, obs, dict(local_cur=local, part_cur=part, valid_cur=valid, frames_prev=frames, reg_prev=reg)


@pytest.mark.parametrize("seed", range(4))
def test_flow_match_cost_equals_the_part_by_part_reference(seed):
    rng = np.random.default_rng(seed)
    pts, obs, kw = _flow_inputs(rng)
    fast = flow_match_cost(pts, obs, 120.0, **kw)
    ref = _flow_reference(pts, obs, 120.0, **kw)
    assert fast.shape == ref.shape == (5, 7) and fast.flags.c_contiguous
    np.testing.assert_array_equal(fast, ref)
    assert (fast[:, 0] == 0).all() and (fast[:, 1:] > 0).all()


def test_flow_match_cost_is_the_mean_rendered_flow_error():
    """Against the plain per-pair formula (float64): the mean of |p - project_j(k's body point) - flow|."""
    rng = np.random.default_rng(7)
    pts, obs, kw = _flow_inputs(rng, kj=3, kk=4, n=11, p=3)
    fast = flow_match_cost(pts, obs, 90.0, **kw)
    for j in range(3):
        s, tx, ty = kw["reg_prev"][j]
        for k in range(4):
            errs = []
            for i in np.flatnonzero(kw["valid_cur"][k]):
                x = kw["frames_prev"][j, kw["part_cur"][k, i]] @ np.r_[kw["local_cur"][k, i], 1.0]
                prev = np.array([tx + s * x[0], ty - s * x[1]])
                errs.append(np.linalg.norm(pts[i] - prev - obs[i]))
            want = np.mean(errs) / 90.0 if errs else 0.0
            assert fast[j, k] == pytest.approx(want, rel=1e-4, abs=1e-9)


def _closest_reference(points, poly):
    """The closest point search on (K, m, 2) gathers of 2-vectors."""
    k, n = poly.shape[:2]
    p = poly.astype(np.float32)
    o = points.astype(np.float32)
    flat = p.reshape(k * n, 2)
    oc = o[:, 0] + np.complex64(1j) * o[:, 1]
    pc = flat[:, 0] + np.complex64(1j) * flat[:, 1]
    nearest = np.argmin(np.abs(np.subtract.outer(oc, pc)).reshape(o.shape[0], k, n), axis=2).T
    rows = np.arange(k)[:, None]
    best = None
    for start in ((nearest - 1) % n, nearest):
        p0 = poly[rows, start]
        d = poly[rows, (start + 1) % n] - p0
        w = points[None] - p0
        t = np.clip((w * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(w - t[..., None] * d, axis=-1)
        if best is None:
            best = (start, t, dist)
        else:
            better = dist < best[2]
            best = tuple(np.where(better, new, old) for new, old in zip((start, t, dist), best))
    return best


@pytest.mark.parametrize("seed", range(3))
def test_closest_on_polyline_equals_the_gathered_reference(seed):
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    poly = np.stack([np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(20, 40) + rng.normal(0, 2, (16, 2)) + 100
                     for _ in range(4)])
    poly[1, 5] = poly[1, 4]  # a zero-length segment
    pts = rng.uniform(60, 140, (9, 2))
    pts[0] = poly[2, 3]  # on a vertex
    fast, ref = _closest_on_polyline(pts, poly), _closest_reference(pts, poly)
    for a, b in zip(fast, ref):
        np.testing.assert_array_equal(a, b)
    assert fast[2][2, 0] == 0.0


def test_momentum_cost_factors_equal_scaling_the_result():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(4, 5, 12)).astype(np.float32)
    b = rng.normal(size=(5, 3, 12)).astype(np.float32)
    q = momentum_cost(a, b)
    want = q.copy()
    want *= 0.0625
    want = 0.01 * want
    got = momentum_cost(a, b, factors=(0.0625, 0.01))
    np.testing.assert_array_equal(got, want)
    assert got.flags.c_contiguous and got.dtype == np.float64
    np.testing.assert_array_equal(momentum_cost(a, b, factors=(1.0, 0.01)), 0.01 * q)
    np.testing.assert_array_equal(momentum_cost(a, b, factors=(1.0,)), q)
    brute = ((a[:, :, None, :].astype(np.float64) - b[None].astype(np.float64)) ** 2).sum(-1)
    np.testing.assert_allclose(q, brute, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("rows", [1, 31, 32, 33, 97, 128])
def test_half_chamfer_lookup_sums_equal_the_padded_lookup(rows):
    """Row sums without copying the maps = one remap of the whole padded maps, for any row count."""
    rng = np.random.default_rng(rows)
    dt = rng.random((50, 50)).astype(np.float32)
    n = 1000  # 32 rows per remap row
    mx = rng.integers(0, 50, (rows, n)).astype(np.float32)
    my = rng.integers(0, 50, (rows, n)).astype(np.float32)
    g, pad = 32, (-rows) % 32
    px, py = np.concatenate([mx, np.zeros((pad, n), np.float32)]), np.concatenate([my, np.zeros((pad, n), np.float32)])
    looked = cv2.remap(dt, px.reshape(-1, g * n), py.reshape(-1, g * n), cv2.INTER_NEAREST).reshape(-1, n)[:rows]
    want = cv2.reduce(looked, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
    got = _lookup_sums(dt, mx, my)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(got, dt[my.astype(int), mx.astype(int)].sum(1), rtol=1e-5)


def test_half_chamfer_and_turning_scores_equal_their_references():
    rng = np.random.default_rng(5)
    hc = HalfChamfer(n_points=8)
    lib = rng.uniform(-0.5, 0.5, (45, 8, 2)).astype(np.float32)
    d = hc.score(lib[3], hc.prepare(lib))
    assert d[3] == 0.0
    brute = np.linalg.norm(lib[:, :, None] - lib[3][None, None], axis=-1).min(2).mean(1)
    np.testing.assert_allclose(d, brute, atol=1.5 / hc.params.grid_resolution)
    ta = TurningAngle(n_points=16)
    tl = rng.normal(size=(45, 16)).astype(np.float32)
    q = tl[7] + np.float32(0.25)
    want = cv2.reduce(cv2.absdiff(tl, np.broadcast_to(q, tl.shape).copy()), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32F).ravel()
    want *= np.float32(1.0 / 16)
    np.testing.assert_array_equal(ta.score(q, ta.prepare(tl)), want)
    np.testing.assert_array_equal(ta.score(q, ta.prepare(tl), np.array([7, 0, 44])), want[[7, 0, 44]])


def test_flow_moments_prepared_scores_equal_the_default_preparation():
    """The float64 preparation gives the distances of the default (float32) one, bit for bit."""
    rng = np.random.default_rng(9)
    f = FlowMoments()
    lib = rng.normal(size=(30, f.size))  # float64 input: both preparations round it to float32 first
    q = rng.normal(size=f.size).astype(np.float32)
    want = f.distances(q, np.ascontiguousarray(lib, dtype=np.float32))
    prepared = f.prepare(lib)
    assert prepared.dtype == np.float64
    np.testing.assert_array_equal(f.score(q, prepared), want)
    np.testing.assert_array_equal(f.score(q, prepared, np.array([4, 29, 0])), want[[4, 29, 0]])


def test_viterbi_step_values_are_the_values_at_the_chosen_predecessors():
    """The step's new values (a minimum over i) are bit for bit c[argmin, j, k], ties and NaN-free."""
    from recogpose_core._viterbi import OnlineViterbi2

    rng = np.random.default_rng(11)
    v0 = np.round(rng.random((6, 5)) * 4) / 4  # many ties
    u = rng.random(4)
    pair = np.round(rng.random((5, 4)) * 4) / 4
    tri = np.round(rng.random((6, 5, 4)) * 4) / 4
    s = OnlineViterbi2(check_every=0)
    s.push(np.zeros(6))
    s.push(np.zeros(5))
    s._v = v0.copy()
    s.push(u, pair, tri)
    c = v0[:, :, None] + u[None, None, :]
    c += tri
    c += pair[None]
    idx = np.argmin(c, axis=0)
    np.testing.assert_array_equal(s._back[-1], idx)
    assert s._v.tobytes() == np.take_along_axis(c, idx[None], axis=0)[0].tobytes()
