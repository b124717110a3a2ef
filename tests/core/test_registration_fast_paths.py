"""The chamfer registration on separate x and y planes gives the (K, n, 2) computation's
results bit for bit.

The references below are the plain forms (the layout the fast path replaced), run on tiny
synthetic inputs made here; the pools are compared bit for bit across code versions
(benchmarks/track_digest.py), so closeness is not enough.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recogpose_core import extract_boundary
from recogpose_core._registration import (
    BoundaryField,
    _as_image_model,
    _closest_on_polyline,
    _sum_points,
    boundary_field,
    register_chamfer,
    symmetric_chamfer,
)
from test_back_fast_paths import _closest_reference  # the closest-point search on (K, m, 2) gathers


def _nearest_reference(field: BoundaryField, xy):
    h, w = field.labels.shape
    c = np.rint(xy - field.origin)
    cx = np.clip(c[..., 0], 0, w - 1).astype(np.intp)
    cy = np.clip(c[..., 1], 0, h - 1).astype(np.intp)
    return field.label_xy[field.labels[cy, cx]]


def _register_reference(points_units, field: BoundaryField, iterations: int, fit_samples: int = 64):
    """The registration's fit written on (K, n, 2) arrays."""
    q = np.asarray(points_units, dtype=np.float64)
    k, n = q.shape[:2]
    a = _as_image_model(q)
    obs = field.points
    m = obs.shape[0]
    lib_h = np.maximum(a[..., 1].max(axis=1) - a[..., 1].min(axis=1), 1e-9)
    s = field.height / lib_h
    t = obs.mean(axis=0)[None, :] - s[:, None] * a.mean(axis=1)
    s_lo, s_hi = 0.5 * s, 2.0 * s
    obs_fit = obs[:: -(-m // fit_samples)]
    wf, wb = 0.5 / n, 0.5 / obs_fit.shape[0]
    for _ in range(iterations):
        p = t[:, None, :] + s[:, None, None] * a
        near = _nearest_reference(field, p)
        seg, tt, _ = _closest_reference(obs_fit, p)
        rows = np.arange(k)[:, None]
        a0 = a[rows, seg]
        ab = a0 + tt[..., None] * (a[rows, (seg + 1) % n] - a0)
        sm = wf * a.sum(axis=1) + wb * ab.sum(axis=1)
        dm = wf * near.sum(axis=1) + wb * obs_fit.sum(axis=0)[None, :]
        fa, ba = a - sm[:, None, :], ab - sm[:, None, :]
        num = wf * (fa * (near - dm[:, None, :])).sum(axis=(1, 2)) + wb * (ba * (obs_fit[None] - dm[:, None, :])).sum(axis=(1, 2))
        den = np.maximum(wf * (fa * fa).sum(axis=(1, 2)) + wb * (ba * ba).sum(axis=(1, 2)), 1e-12)
        s = np.clip(num / den, s_lo, s_hi)
        t = dm - s[:, None] * sm
    p = t[:, None, :] + s[:, None, None] * a
    fwd = np.linalg.norm(p - _nearest_reference(field, p), axis=-1).mean(axis=1)
    bwd = _closest_reference(obs, p)[2].mean(axis=1)
    return np.stack([s, t[:, 0], t[:, 1]], axis=-1), fwd, bwd


def _scene(seed: int, k: int):
    """An observed blob boundary and k library boundaries (units, y up) near its shape."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    radius = 60 + 25 * np.sin(3 * ang) + rng.normal(0, 3, ang.shape)
    poly = np.c_[radius * np.cos(ang), radius * np.sin(ang)]
    mask = np.zeros((240, 260), np.uint8)
    cv2.fillPoly(mask, [np.rint(poly * np.r_[1.0, 1.4] + [130, 120]).astype(np.int32)], 1)
    obs = extract_boundary(mask.astype(bool), n_points=100)
    n = 50
    base = np.stack([np.cos(np.linspace(0, 2 * np.pi, n, endpoint=False)),
                     np.sin(np.linspace(0, 2 * np.pi, n, endpoint=False))], -1)
    cands = base[None] * rng.uniform(20, 40, (k, 1, 2)) + rng.normal(0, 1.5, (k, n, 2))
    cands[0, 7] = cands[0, 6]  # a zero-length segment
    return cands, obs


@pytest.mark.parametrize("seed,k,iterations", [(0, 5, 3), (1, 1, 0), (2, 9, 5)])
def test_register_chamfer_equals_the_interleaved_reference(seed, k, iterations):
    cands, obs = _scene(seed, k)
    field = boundary_field(obs)
    got = register_chamfer(cands, field, iterations=iterations)
    reg, fwd, bwd = _register_reference(cands, field, iterations)
    np.testing.assert_array_equal(got.registration, reg)
    np.testing.assert_array_equal(got.forward, fwd)
    np.testing.assert_array_equal(got.backward, bwd)
    np.testing.assert_array_equal(got.q_frame, 0.5 * (fwd + bwd))
    assert k == 1 or np.ptp(got.registration[:, 0]) > 0  # the candidates were registered differently


@pytest.mark.parametrize("fit_samples", [32, 7, 100])
def test_register_chamfer_fit_samples_equals_the_reference(fit_samples):
    cands, obs = _scene(4, 6)
    field = boundary_field(obs)
    got = register_chamfer(cands, field, iterations=2, fit_samples=fit_samples)
    reg, fwd, bwd = _register_reference(cands, field, 2, fit_samples)
    np.testing.assert_array_equal(got.registration, reg)
    np.testing.assert_array_equal(got.q_frame, 0.5 * (fwd + bwd))
    if fit_samples == 100:  # every sample: not the default's every other one
        assert not np.array_equal(reg, register_chamfer(cands, field, iterations=2).registration)


def test_register_chamfer_refuses_too_few_fit_samples():
    cands, obs = _scene(5, 2)
    with pytest.raises(ValueError, match="fit_samples"):
        register_chamfer(cands, obs, fit_samples=2)


def test_symmetric_chamfer_and_nearest_equal_their_references():
    cands, obs = _scene(3, 4)
    field = boundary_field(obs)
    p = np.stack([130 + 3.0 * cands[..., 0], 120 - 3.0 * cands[..., 1]], -1)
    p[0, 0] = (-50.0, 900.0)  # outside the crop: clamped
    np.testing.assert_array_equal(field.nearest(p), _nearest_reference(field, p))
    fwd, bwd = symmetric_chamfer(p, field)
    np.testing.assert_array_equal(fwd, np.linalg.norm(p - _nearest_reference(field, p), axis=-1).mean(axis=1))
    np.testing.assert_array_equal(bwd, _closest_reference(field.points, p)[2].mean(axis=1))
    for a, b in zip(_closest_on_polyline(field.points, p), _closest_reference(field.points, p)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("shape", [(3, 7), (4, 100), (1, 1)])
def test_sum_points_is_the_sum_along_the_middle_axis(shape):
    rng = np.random.default_rng(sum(shape))
    xy = rng.normal(size=shape + (2,)) * 1e3
    np.testing.assert_array_equal(_sum_points(np.ascontiguousarray(xy[..., 0]), np.ascontiguousarray(xy[..., 1])),
                                  xy.sum(axis=1))
