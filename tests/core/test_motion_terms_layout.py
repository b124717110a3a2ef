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
