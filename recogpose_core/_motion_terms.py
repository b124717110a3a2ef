"""The motion terms of the chain objective: Q_mom (eq 14) and Q_flow (eq 15).

Both are computed for *all* candidate pairs/triples of successive frames at once.

Units (the paper does not state them; these make the paper's lambda_1 = 0.01 and
lambda_2 = 100 balanced, see docs/chaining.md):

* Q_mom: part masses in kilograms (uniform density scaled so the whole body weighs
  :data:`BODY_MASS_KG`), lengths in body units (torso = 40), time in video frames;
  rotational terms use the part's inertia tensor, ``dw^T I dw``.
* Q_flow: the mean over P* of the flow mismatch, in silhouette heights per frame (the
  text says "mean error"; eq 15 writes a sum - the mean keeps lambda_2 independent of the
  grid density).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._partflow import group_order

__all__ = [
    "BODY_MASS_KG",
    "PartKinematics",
    "part_kinematics",
    "rotation_log",
    "pair_velocities",
    "relative_rotations",
    "relative_planes",
    "momentum_features",
    "momentum_cost",
    "momentum_cost_rows",
    "facing_from_joints",
    "flow_match_cost",
    "motion_rate_scales",
]

BODY_MASS_KG = 70.0


@dataclass(frozen=True)
class PartKinematics:
    """Rigid state of every body part of K candidate poses.

    Attributes
    ----------
    com : ndarray of shape (K, P, 3), float64
        Centre of mass of each part (camera frame, units).
    rot : ndarray of shape (K, P, 3, 3), float64
        Orientation of each part (part frame -> camera frame).
    frames : ndarray of shape (K, P, 4, 4), float64
        Rigid transform part -> camera.
    """

    com: np.ndarray
    rot: np.ndarray
    frames: np.ndarray


def part_kinematics(frames: np.ndarray, com_local: np.ndarray) -> PartKinematics:
    """Part centres of mass and orientations from part frames.

    Parameters
    ----------
    frames : ndarray of shape (K, P, 4, 4)
        ``BodyModel.part_frames`` of K poses.
    com_local : ndarray of shape (P, 3)
        Centre of mass of each part in its own frame.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 4 or frames.shape[-2:] != (4, 4):
        raise ValueError(f"frames must have shape (K, P, 4, 4), got {frames.shape}")
    rot = frames[..., :3, :3]
    com = np.einsum("kpab,pb->kpa", rot, np.asarray(com_local, np.float64)) + frames[..., :3, 3]
    return PartKinematics(com=com, rot=rot, frames=frames)


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis * angle, radians) of rotation matrices, vectorized.

    Parameters
    ----------
    r : ndarray of shape (..., 3, 3)

    Returns
    -------
    ndarray of shape (..., 3)
    """
    r = np.asarray(r, dtype=np.float64)
    return _rotation_log_of(lambda i, j: r[..., i, j])


def _rotation_log_of(entry) -> np.ndarray:
    """:func:`rotation_log` of the matrices whose entry ``(i, j)`` is the array ``entry(i, j)``
    (all of one shape ``S``), as an (S..., 3) C-contiguous array.

    The entries may come from any memory layout (a plane per entry is the fastest); the
    arithmetic is the same, element by element, whatever the layout.
    """
    c = entry(0, 0) + entry(1, 1)
    c += entry(2, 2)
    c -= 1.0
    c *= 0.5
    np.clip(c, -1.0, 1.0, out=c)
    skew = np.empty((3,) + c.shape)  # the skew part, one contiguous plane per component
    np.subtract(entry(2, 1), entry(1, 2), out=skew[0])
    np.subtract(entry(0, 2), entry(2, 0), out=skew[1])
    np.subtract(entry(1, 0), entry(0, 1), out=skew[2])
    s = c * c
    np.subtract(1.0, s, out=s)
    np.maximum(s, 0.0, out=s)
    np.sqrt(s, out=s)  # sin(theta), theta in [0, pi]
    small = s < 1e-6
    theta = np.arccos(c)
    # theta / (2 sin theta), 1/2 where sin theta is small (the same quotients, in place)
    s *= 2.0
    any_small = bool(small.any())
    if any_small:
        s[small] = 2.0
    factor = np.divide(theta, s, out=theta)
    if any_small:
        factor[small] = 0.5
    skew *= factor
    out = np.empty(c.shape + (3,))
    for i in range(3):  # into the (S..., 3) layout, component by component
        out[..., i] = skew[i]
    # near pi the skew part vanishes: take the axis from the symmetric part (the few small
    # sines are found once; their flat C-order indices pick what a boolean mask would)
    at = np.flatnonzero(small) if any_small else np.empty(0, np.int64)
    at = at[c.reshape(-1)[at] < 0]
    if at.size:
        near_pi = np.unravel_index(at, c.shape)
        rp = np.stack([np.stack([entry(i, j)[near_pi] for j in range(3)], -1) for i in range(3)], -2)
        d = np.clip((np.diagonal(rp, axis1=-2, axis2=-1) + 1.0) * 0.5, 0.0, None)
        axis = np.sqrt(d)
        # fix signs relative to the largest component
        i = np.argmax(axis, axis=-1)
        rows = rp[np.arange(rp.shape[0]), i]  # row i of R + R^T / 2 gives signs
        sign = np.sign(rows + 1e-12)
        axis = axis * sign
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        out[near_pi] = axis * np.pi
    return out


def pair_velocities(prev: PartKinematics, cur: PartKinematics, *, prev_rows: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Translational and rotational velocity of every part for every (prev, cur) pair.

    Parameters
    ----------
    prev, cur : PartKinematics
        Of K_prev and K_cur candidates.
    prev_rows : ndarray of int, optional, keyword-only
        Rotations only for these previous candidates: ``w`` then has ``len(prev_rows)`` rows
        (their values are those of the full call).

    Returns
    -------
    v : ndarray of shape (K_prev, K_cur, P, 3)
        Centre-of-mass displacement per frame (units/frame, camera frame).
    w : ndarray of shape (K_prev, K_cur, P, 3)
        Rotation vector of ``R_prev^T R_cur`` (radians/frame): the part's rotation over the
        frame in its own (body-fixed) axes. This equals the world rotation vector of
        ``R_cur R_prev^T`` expressed in the part frame of *either* pose, so the rotations of
        the pairs (f-2, f-1) and (f-1, f) are both expressed in the middle pose's part
        frames, where eq 14's inertia tensor applies. A view of a (P, K_prev, K_cur, 3)
        C-contiguous array (the layout :func:`momentum_features` reads).
    """
    v = cur.com[None, :, :, :] - prev.com[:, None, :, :]
    rot_a = prev.rot if prev_rows is None else prev.rot[prev_rows]
    m = relative_planes(rot_a, cur.rot)  # R_a^T R_b, its entries as planes (i, j, p, a, b)
    return v, _rotation_log_of(lambda i, j: m[i, j]).transpose(1, 2, 0, 3)


def relative_planes(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """``R_a^T R_b`` of every pair, part by part, laid out as one plane per matrix entry.

    Entry ``(i, j)`` of every pair is one batched BLAS product over the parts,
    ``(P, K_a, 3) @ (P, 3, K_b)`` of column ``i`` of the ``R_a`` and column ``j`` of the ``R_b``:
    each value is the same three-term dot product of a general matrix product (``gemm``)
    whatever the batch, so the planes come out directly instead of through a copy of the
    interleaved product. A side of one candidate is padded to two (numpy would call a
    matrix-vector kernel there, whose sums may round differently) and cut off again.

    Parameters
    ----------
    rot_a : ndarray of shape (K_a, P, 3, 3)
    rot_b : ndarray of shape (K_b, P, 3, 3)

    Returns
    -------
    ndarray of shape (3, 3, P, K_a, K_b), float64
        ``out[i, j, p, a, b] = (R_a[p]^T R_b[p])[i, j]``; C-contiguous unless a side was padded.
    """
    ka, kb = rot_a.shape[0], rot_b.shape[0]
    if ka == 1 or kb == 1:
        return relative_planes(np.concatenate([rot_a, rot_a[:1]]) if ka == 1 else rot_a,
                               np.concatenate([rot_b, rot_b[:1]]) if kb == 1 else rot_b)[:, :, :, :ka, :kb]
    a = np.ascontiguousarray(np.asarray(rot_a, np.float64).transpose(1, 3, 0, 2))  # (p, i, a, m)
    b = np.ascontiguousarray(np.asarray(rot_b, np.float64).transpose(1, 2, 3, 0))  # (p, m, j, b)
    out = np.empty((3, 3, a.shape[0], ka, kb))
    for i in range(3):
        for j in range(3):
            np.matmul(a[:, i], b[:, :, j], out=out[i, j])
    return out


def relative_rotations(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
    """``R_a^T R_b`` for every pair of candidates, part by part (the planes of :func:`relative_planes`).

    Parameters
    ----------
    rot_a : ndarray of shape (K_a, P, 3, 3)
    rot_b : ndarray of shape (K_b, P, 3, 3)

    Returns
    -------
    ndarray of shape (K_a, K_b, P, 3, 3)
    """
    return relative_planes(rot_a, rot_b).transpose(3, 4, 2, 0, 1)


def momentum_features(v, w, *, masses, inertia_sqrt) -> np.ndarray:
    """Weight pair velocities so squared feature distances are the terms of eq 14.

    For part j with mass M_j and inertia I_j = C_j C_j^T (part frame, about the centre of
    mass), the feature stacks ``sqrt(M_j) xdot_j`` and ``C_j^T phidot_j`` (phidot in part
    axes), so that for two successive pairs ``|a - b|^2 = sum_j M_j |dxdot_j|^2 +
    dphidot_j^T I_j dphidot_j`` - the bracketed terms of eq 14.

    Parameters
    ----------
    v, w : ndarray of shape (K_a, K_b, P, 3)
        From :func:`pair_velocities`.
    masses : ndarray of shape (P,)
    inertia_sqrt : ndarray of shape (P, 3, 3)
        ``C`` with ``I = C C^T``.

    Returns
    -------
    ndarray of shape (K_a, K_b, P * 6), float32
        (float32 halves the cost of :func:`momentum_cost`; relative precision 1e-7)
    """
    ka, kb, p = w.shape[:3]
    n = ka * kb
    # C^T w per part, as one batched BLAS call over parts (no copy when w is pair_velocities')
    ww = np.matmul(w.transpose(2, 0, 1, 3).reshape(p, n, 3), np.asarray(inertia_sqrt, np.float64))
    out = np.empty((ka, kb, p, 6), np.float32)
    # sqrt(M) v, multiplied in float64 and rounded once, over rows of P * 3 (one factor per element)
    sv = np.empty((n, p * 3), np.float32)
    np.multiply(np.repeat(np.sqrt(np.asarray(masses, np.float64)), 3)[None, :],
                np.asarray(v, np.float64).reshape(n, p * 3), out=sv, casting="same_kind")
    sv = sv.reshape(ka, kb, p, 3)
    wt = ww.reshape(p, ka, kb, 3).transpose(1, 2, 0, 3)
    for c in range(3):  # component by component: long strided runs instead of runs of three
        out[..., c] = sv[..., c]
        out[..., 3 + c] = wt[..., c]
    return out.reshape(ka, kb, p * 6)


def momentum_cost(into_mid: np.ndarray, out_of_mid: np.ndarray, *, factors: tuple[float, ...] = ()) -> np.ndarray:
    """Q_mom (eq 14) for all triples (i at f-2, j at f-1, k at f).

    Parameters
    ----------
    into_mid : ndarray of shape (K_i, K_j, D)
        :func:`momentum_features` of the pairs (f-2, f-1).
    out_of_mid : ndarray of shape (K_j, K_k, D)
        :func:`momentum_features` of the pairs (f-1, f).
    factors : tuple of float, keyword-only
        Multiplied in one after the other in float64 (factors equal to 1 are skipped), as
        ``lambda_1 * (Q_mom * rate scale)`` would be: the first is applied while the float32
        values are widened, which saves the chain a pass over the K^3 triples. The result is
        the same, bit for bit, as multiplying the unscaled result.

    Returns
    -------
    ndarray of shape (K_i, K_j, K_k), float64
        ``sum_j M_j |dx_j|^2 + I_j |dphi_j|^2`` (kg units^2 / frame^2), times the factors.
    """
    aa = np.einsum("ijd,ijd->ij", into_mid, into_mid)
    bb = np.einsum("jkd,jkd->jk", out_of_mid, out_of_mid)
    # batched BLAS over the middle candidate j: (j, i, D) @ (j, D, k) -> (j, i, k)
    ab = _mid_products(into_mid.transpose(1, 0, 2), out_of_mid)
    return _widened_cost(aa.T, bb, ab, factors)


def momentum_cost_rows(into_mid: np.ndarray, out_of_mid: np.ndarray, rows: np.ndarray, *,
                       factors: tuple[float, ...] = ()) -> np.ndarray:
    """:func:`momentum_cost` of the triples whose first candidate is one of ``rows`` for its middle one.

    Parameters
    ----------
    into_mid, out_of_mid, factors
        As :func:`momentum_cost`.
    rows : ndarray of int, shape (M, K_j)
        ``rows[m, j]``: the m-th first candidate i kept for the middle candidate j.

    Returns
    -------
    ndarray of shape (M, K_j, K_k), float64
        ``momentum_cost(into_mid, out_of_mid, factors=factors)[rows[m, j], j, k]`` at ``[m, j, k]``
        (the same arithmetic per triple; the products' bits as far as BLAS keeps them when rows are
        left out).
    """
    rows = np.asarray(rows, np.int64)
    kj = into_mid.shape[1]
    if rows.ndim != 2 or rows.shape[1] != kj:
        raise ValueError(f"rows must have shape (M, {kj}), got {rows.shape}")
    # (j, m, D): row rows[m, j] * K_j + j of the (K_i * K_j, D) features, copied by one take
    a = np.take(into_mid.reshape(-1, into_mid.shape[-1]), rows.T * kj + np.arange(kj)[:, None], axis=0)
    aa = np.einsum("jmd,jmd->jm", a, a)
    bb = np.einsum("jkd,jkd->jk", out_of_mid, out_of_mid)
    ab = _mid_products(a, out_of_mid)  # (j, m, k)
    return _widened_cost(aa, bb, ab, factors)


def _mid_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b^T`` per middle candidate: ``a`` (j, m, D) and ``b`` (j, k, D) float32 -> (j, m, k), one
    batched BLAS call on the operands as they lie in memory (strided views are passed to BLAS
    with their leading dimension or transposed, not copied; the general product sums each dot
    product in the same order either way). With one row (``m = 1``) numpy calls a matrix-vector
    kernel, whose sums depend on the layout: ``b^T`` is then made contiguous, as it always was."""
    bt = b.transpose(0, 2, 1)
    return np.matmul(a, bt if a.shape[1] > 1 else np.ascontiguousarray(bt))


def _widened_cost(aa_t: np.ndarray, bb: np.ndarray, ab: np.ndarray, factors) -> np.ndarray:
    """``aa + bb - 2 ab`` clipped at 0 and widened to float64 with the factors (:func:`momentum_cost`),
    from ``aa_t`` (j, i), ``bb`` (j, k) and ``ab`` (j, i, k, overwritten); returns (i, j, k)."""
    # aa + bb - 2 ab, in place in the (j, i, k) layout of ab
    q = aa_t[:, :, None] + bb[:, None, :]
    ab *= 2.0
    q -= ab
    np.maximum(q, 0.0, out=q)
    q = q.transpose(1, 0, 2)  # (i, j, k), read in this order by the widening copy
    fs = [float(f) for f in factors if float(f) != 1.0]
    out = np.empty(q.shape)  # C order (i, j, k)
    if not fs:
        out[...] = q
        return out
    np.multiply(q, fs[0], out=out, dtype=np.float64)  # widened, then multiplied: as out *= fs[0]
    for f in fs[1:]:
        out *= f
    return out



def facing_from_joints(joints_cam: np.ndarray, *, l_hip: int, r_hip: int) -> np.ndarray:
    """Pelvis facing in degrees (0 = toward the camera, 90 = image right) from joints.

    The facing direction is horizontal and perpendicular to the hip axis: with +x the
    subject's left and y up, forward = left x up.

    Parameters
    ----------
    joints_cam : ndarray of shape (..., J, 3)
    """
    j = np.asarray(joints_cam, dtype=np.float64)
    left = j[..., l_hip, :] - j[..., r_hip, :]
    fwd_x = -left[..., 2]  # (lx, ly, lz) x (0, 1, 0) = (-lz, 0, lx)
    fwd_z = left[..., 0]
    return np.degrees(np.arctan2(fwd_x, fwd_z))


def flow_match_cost(
    points: np.ndarray,
    observed: np.ndarray,
    height: float,
    *,
    local_cur: np.ndarray,
    part_cur: np.ndarray,
    valid_cur: np.ndarray,
    frames_prev: np.ndarray,
    reg_prev: np.ndarray,
) -> np.ndarray:
    """Q_flow (eq 15) for all candidate pairs (j at f-1, k at f).

    The rendered flow at an observed grid point p is ``p - p_prev``: the body point that
    candidate k shows at p (its part and part-local position, from the stored low-res part
    and depth maps) is placed with candidate j's part frames and projected with j's
    registration.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        P*: grid points ``(x, y)`` in the frame f image (pixels).
    observed : ndarray of shape (N, 2)
        Observed flow at P* (Flow convention: displacement since frame f-1).
    height : float
        Observed silhouette height (pixels) for the normalization.
    local_cur : ndarray of shape (K_k, N, 3)
        Part-local coordinates of the point each candidate k shows at each p.
    part_cur : ndarray of shape (K_k, N), int
        Its part index.
    valid_cur : ndarray of shape (K_k, N), bool
        False where candidate k shows no body at p.
    frames_prev : ndarray of shape (K_j, P, 4, 4)
        Part frames of the candidates of frame f-1.
    reg_prev : ndarray of shape (K_j, 3)
        Their registrations ``(scale, tx, ty)``.

    Returns
    -------
    ndarray of shape (K_j, K_k), float64
        Mean flow mismatch in silhouette heights per frame.
    """
    kk, n = part_cur.shape
    kj = frames_prev.shape[0]
    if n == 0 or kj == 0 or not valid_cur.any():  # no grid point, or no candidate shows body at one
        return np.zeros((kj, kk))
    f32 = np.float32  # pixel arithmetic in float32 (relative error ~1e-5), sums in float64
    # registration-projected part transforms of the previous candidates: pixel = P @ [L; 1]
    s = reg_prev[:, 0][:, None, None]
    proj = np.empty((kj, frames_prev.shape[1], 2, 4), f32)
    proj[:, :, 0, :] = s * frames_prev[:, :, 0, :]
    proj[:, :, 1, :] = -s * frames_prev[:, :, 1, :]
    proj[:, :, 0, 3] += reg_prev[:, 1][:, None]
    proj[:, :, 1, 3] += reg_prev[:, 2][:, None]
    # target: where the point must have been for the rendered flow to equal the observed one
    target = (np.asarray(points, np.float64) - np.asarray(observed, np.float64)).astype(f32)  # (N, 2)
    den = valid_cur.sum(axis=1).astype(np.float64)
    # every shown point once, grouped by part (stable: ordered by k within a part)
    ks_all, ns_all = np.nonzero(valid_cur)
    parts = part_cur[ks_all, ns_all]
    order = group_order(parts, int(parts.max()) + 1) if parts.min() >= 0 else np.argsort(parts, kind="stable")
    ks_all, ns_all, parts = ks_all[order], ns_all[order], parts[order]
    lh = np.empty((4, ks_all.size), f32)
    lh[:3] = np.take(local_cur.reshape(kk * n, 3), ks_all * n + ns_all, axis=0).T
    lh[3] = 1.0
    # runs of one (part, k): each part's points are projected by one BLAS product, then the
    # distances of all points are taken at once and summed per run
    change = np.empty(ks_all.size, bool)
    change[0] = True
    np.not_equal(parts[1:], parts[:-1], out=change[1:])
    bounds = np.r_[np.flatnonzero(change), ks_all.size]
    change[1:] |= ks_all[1:] != ks_all[:-1]
    starts = np.flatnonzero(change)
    pix = np.empty((kj, 2, ks_all.size), f32)
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        pix[:, :, a:b] = (proj[:, parts[a]].reshape(kj * 2, 4) @ lh[:, a:b]).reshape(kj, 2, b - a)  # BLAS
    err = pix[:, 0]
    err -= target[ns_all, 0]
    err *= err
    dy = pix[:, 1]
    dy -= target[ns_all, 1]
    dy *= dy
    err += dy
    np.sqrt(err, out=err)  # (j, M) distances
    run_sum = np.add.reduceat(err, starts, axis=1).T.copy()  # (runs, j), float32
    # into num in part order for every k (as a loop over parts would add them): the r-th run
    # of each k is added in round r, where no k appears twice
    run_k = ks_all[starts]
    by_k = np.argsort(run_k, kind="stable")
    first = np.searchsorted(run_k[by_k], run_k[by_k], side="left")
    level = np.empty(by_k.size, np.int64)
    level[by_k] = np.arange(by_k.size) - first
    by_level = np.argsort(level, kind="stable")
    cuts = np.cumsum(np.bincount(level)).tolist()
    num_t = np.zeros((kk, kj))  # (k, j): rows of num^T are added at once
    for a, b in zip([0] + cuts[:-1], cuts):
        sel = by_level[a:b]
        num_t[run_k[sel]] += run_sum[sel]
    return np.ascontiguousarray((num_t / np.maximum(den, 1.0)[:, None] / max(float(height), 1.0)).T)


def motion_rate_scales(fps: float, library_fps: float, *, momentum_power: float = 4.0) -> tuple[float, float]:
    """Factors that put Q_mom (eq 14) and Q_flow (eq 15) of video at ``fps`` at the scale they
    have at the library's frame rate.

    With ``r = fps / library_fps`` (0.5 for 30 fps video against a 60 Hz library), a smooth
    motion's change of velocity between successive frames grows as ``1 / r^2`` (acceleration
    times the squared frame interval), so its Q_mom grows as ``1 / r^4``; its image flow grows
    as ``1 / r``, and so does the flow mismatch of a candidate that is off by a constant
    velocity. Scaling Q_mom by ``r^4`` and Q_flow by ``r`` keeps each term's value for the same
    motion what it is at the library's rate, where ``lambda_1`` and ``lambda_2`` are balanced
    against Q_frame (which does not depend on the frame rate).

    With ``momentum_power = 3`` Q_mom is instead weighed as the negative log-likelihood of a
    random-acceleration motion (velocity a Wiener process): the change of velocity over a frame
    interval ``dt`` then has a variance proportional to ``dt``, so its squared displacement
    form (Q_mom) has one proportional to ``dt^3`` and the factor is ``r^3``. A candidate's pose
    error (which does not shrink with the frame spacing) then keeps more of its Q_mom cost at
    low frame rates than with ``r^4``.

    Parameters
    ----------
    fps, library_fps : float
        Frame rates of the video and of the library (> 0).
    momentum_power : float, keyword-only
        Exponent of Q_mom's factor (default 4: a smooth motion's Q_mom unchanged).

    Returns
    -------
    (mom_scale, flow_scale) : tuple of float
    """
    if not (fps > 0 and library_fps > 0):
        raise ValueError(f"frame rates must be positive, got fps={fps} and library_fps={library_fps}")
    r = float(fps) / float(library_fps)
    return r ** momentum_power, r
