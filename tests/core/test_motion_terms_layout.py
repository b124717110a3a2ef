"""The pair terms computed in the layouts that make them fast give the plain formulas' values
bit for bit (the chain's tracks must not change with the speed work)."""

import numpy as np
from scipy.spatial.transform import Rotation

from recogpose_core._motion_terms import (
    PartKinematics,
    momentum_cost,
    momentum_features,
    pair_velocities,
    relative_rotations,
    rotation_log,
)


def _kin(rot, seed):
    com = np.random.default_rng(seed).normal(size=rot.shape[:2] + (3,))
    frames = np.zeros(rot.shape[:2] + (4, 4))
    frames[..., :3, :3], frames[..., :3, 3], frames[..., 3, 3] = rot, com, 1.0
    return PartKinematics(com=com, rot=rot, frames=frames)


def test_rotation_log_near_pi_and_identity():
    axes = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]) / np.array([[1], [1], [1], [np.sqrt(2)]])
    r = Rotation.from_rotvec(np.r_[axes * np.pi, np.zeros((1, 3))]).as_matrix()
    got = rotation_log(r)
    # a half turn is the same rotation with either sign of the axis
    np.testing.assert_allclose(np.abs(got[:4]), np.abs(axes * np.pi), atol=1e-6)
    np.testing.assert_array_equal(got[4], np.zeros(3))


def test_pair_velocities_equal_rotation_log_of_relative_rotations_bit_for_bit():
    ka, kb, p = 7, 5, 4
    a = Rotation.random(ka * p, random_state=0).as_matrix().reshape(ka, p, 3, 3)
    b = Rotation.random(kb * p, random_state=1).as_matrix().reshape(kb, p, 3, 3)
    b[0] = a[0]  # identity relative rotations (the small-angle branch)
    b[1, 0] = a[2, 0] @ Rotation.from_rotvec([0, np.pi, 0]).as_matrix()  # a half turn
    prev, cur = _kin(a, 2), _kin(b, 3)
    v, w = pair_velocities(prev, cur)
    assert w.shape == (ka, kb, p, 3)
    np.testing.assert_array_equal(w, rotation_log(relative_rotations(a, b)))
    np.testing.assert_array_equal(v, cur.com[None] - prev.com[:, None])
    assert abs(np.linalg.norm(w[2, 1, 0]) - np.pi) < 1e-6


def _features_plain(v, w, masses, inertia_sqrt):
    ka, kb, p = w.shape[:3]
    ww = np.matmul(np.ascontiguousarray(w.transpose(2, 0, 1, 3)).reshape(p, ka * kb, 3), inertia_sqrt)
    ww = ww.reshape(p, ka, kb, 3).transpose(1, 2, 0, 3)
    wv = np.sqrt(masses)[None, None, :, None] * v
    return np.concatenate([wv, ww], axis=-1).reshape(ka, kb, -1).astype(np.float32)


def _cost_plain(a, b):
    aa = np.einsum("ijd,ijd->ij", a, a)
    bb = np.einsum("jkd,jkd->jk", b, b)
    ab = np.matmul(np.ascontiguousarray(a.transpose(1, 0, 2)), np.ascontiguousarray(b.transpose(0, 2, 1)))
    return np.maximum(aa[:, :, None] + bb[None] - 2.0 * ab.transpose(1, 0, 2), 0.0).astype(np.float64)


def test_momentum_features_and_cost_equal_the_plain_formulas_bit_for_bit():
    rng = np.random.default_rng(4)
    p = 5
    masses = rng.uniform(0.5, 10.0, p)
    c = np.linalg.cholesky(np.stack([np.diag(rng.uniform(0.1, 2.0, 3)) for _ in range(p)]))
    kins = [_kin(Rotation.random(k * p, random_state=10 + k).as_matrix().reshape(k, p, 3, 3), k) for k in (6, 4, 3)]
    f1 = momentum_features(*pair_velocities(kins[0], kins[1]), masses=masses, inertia_sqrt=c)
    f2 = momentum_features(*pair_velocities(kins[1], kins[2]), masses=masses, inertia_sqrt=c)
    v, w = pair_velocities(kins[1], kins[2])
    np.testing.assert_array_equal(f2, _features_plain(v, w, masses, c))
    assert f2.dtype == np.float32 and f2.shape == (4, 3, 6 * p)
    q = momentum_cost(f1, f2)
    assert q.dtype == np.float64 and q.shape == (6, 4, 3) and q.flags.c_contiguous
    np.testing.assert_array_equal(q, _cost_plain(f1, f2))
    assert (q >= 0).all()


def _interleaved_planes(a, b):
    """The entries of ``R_a^T R_b`` from one general product of the interleaved (P, K_a * 3, K_b * 3)
    layout, as planes (3, 3, P, K_a, K_b): the reference of ``relative_planes``."""
    ka, p = a.shape[:2]
    kb = b.shape[0]
    prod = np.matmul(np.ascontiguousarray(a.transpose(1, 0, 3, 2)).reshape(p, ka * 3, 3),
                     np.ascontiguousarray(b.transpose(1, 2, 0, 3)).reshape(p, 3, kb * 3))
    return prod.reshape(p, ka, 3, kb, 3).transpose(2, 4, 0, 1, 3)


def test_relative_planes_equal_the_interleaved_product_bit_for_bit():
    from recogpose_core._motion_terms import relative_planes

    p = 3
    for seed, (ka, kb) in enumerate([(1, 1), (1, 6), (6, 1), (5, 7), (2, 2)]):
        a = Rotation.random(ka * p, random_state=seed).as_matrix().reshape(ka, p, 3, 3)
        b = Rotation.random(kb * p, random_state=seed + 10).as_matrix().reshape(kb, p, 3, 3)
        got = relative_planes(a, b)
        assert got.shape == (3, 3, p, ka, kb)
        np.testing.assert_array_equal(got, _interleaved_planes(a, b))


def _rotation_log_reference(r):
    """Rotation vectors away from a half turn, the factor ``theta / (2 sin theta)`` taken with ``np.where``
    (1/2 at small angles)."""
    c = np.clip((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    skew = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    s = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    small = s < 1e-6
    factor = np.where(small, 0.5, np.arccos(c) / (2.0 * np.where(small, 1.0, s)))
    return skew * factor[..., None]


def test_rotation_log_equals_the_plain_formula_bit_for_bit():
    r = Rotation.random(40, random_state=4).as_matrix().reshape(5, 8, 3, 3)
    r[0, :3] = np.eye(3)  # the small-angle branch
    r[1, 0] = Rotation.from_rotvec([1e-9, 0.0, 0.0]).as_matrix()
    np.testing.assert_array_equal(rotation_log(r), _rotation_log_reference(r))
    np.testing.assert_array_equal(rotation_log(r[2:]), _rotation_log_reference(r[2:]))  # no small angle at all


def _triple_reference(a, out):
    """``|a|^2 + |b|^2 - 2 a.b`` of the middle-candidate products with both operands copied contiguous
    first; ``a`` (j, m, D), ``out`` (j, k, D) -> (m, j, k) float64."""
    ab = np.matmul(np.ascontiguousarray(a), np.ascontiguousarray(out.transpose(0, 2, 1)))
    q = np.einsum("jmd,jmd->jm", a, a)[:, :, None] + np.einsum("jkd,jkd->jk", out, out)[:, None, :]
    q -= 2.0 * ab
    return np.maximum(q, 0.0).transpose(1, 0, 2).astype(np.float64)


def test_triple_products_on_strided_features_equal_the_contiguous_products_bit_for_bit():
    from recogpose_core._motion_terms import momentum_cost_rows

    rng = np.random.default_rng(5)
    for ki, kj, kk in [(1, 1, 1), (1, 4, 6), (6, 4, 1), (5, 4, 6), (1, 1, 5)]:
        into = rng.normal(size=(ki, kj, 12)).astype(np.float32)
        out = rng.normal(size=(kj, kk, 12)).astype(np.float32)
        np.testing.assert_array_equal(momentum_cost(into, out), _triple_reference(into.transpose(1, 0, 2), out))
        for m in (ki, 1):  # every first candidate, and one (a matrix-vector product)
            rows = np.tile(np.arange(m)[:, None], (1, kj))
            want = _triple_reference(into[rows.T, np.arange(kj)[:, None]], out)
            np.testing.assert_array_equal(momentum_cost_rows(into, out, rows), want)


def _near_pi_axes_reference(r, c, small):
    """The half-turn branch with the boolean mask of the small sines that are half turns (before they
    were found by their flat indices): the rows ``out[near_pi]`` it writes."""
    near_pi = small & (c < 0)
    rp = np.stack([np.stack([r[..., i, j][near_pi] for j in range(3)], -1) for i in range(3)], -2)
    axis = np.sqrt(np.clip((np.diagonal(rp, axis1=-2, axis2=-1) + 1.0) * 0.5, 0.0, None))
    i = np.argmax(axis, axis=-1)
    axis = axis * np.sign(rp[np.arange(rp.shape[0]), i] + 1e-12)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return near_pi, axis * np.pi


def test_rotation_log_half_turns_found_by_flat_index_equal_the_masked_reference_bit_for_bit():
    """Half turns and small angles mixed into a 2-D batch: the half-turn rows (found among the small sines
    by flat index) are those of the boolean mask, in place; the other rows are the plain formula's."""
    r = Rotation.random(24, random_state=6).as_matrix().reshape(4, 6, 3, 3)
    r[0, 1] = Rotation.from_rotvec(np.array([1.0, 2.0, -0.5]) / np.sqrt(5.25) * np.pi).as_matrix()  # a half turn
    r[2, 5] = Rotation.from_rotvec([0.0, np.pi - 1e-9, 0.0]).as_matrix()  # just short of one
    r[3, 0] = Rotation.from_rotvec([0.0, 0.0, -np.pi]).as_matrix()
    r[1, 3] = np.eye(3)  # a small angle that is no half turn
    c = np.clip((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    small = np.sqrt(np.maximum(1.0 - c * c, 0.0)) < 1e-6
    near_pi, axes = _near_pi_axes_reference(r, c, small)
    assert near_pi.sum() == 3 and (small & ~near_pi).sum() == 1
    got = rotation_log(r)
    np.testing.assert_array_equal(got[near_pi], axes)
    np.testing.assert_array_equal(got[~near_pi], _rotation_log_reference(r)[~near_pi])
