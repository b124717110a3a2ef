"""Leg-side repair after the chain (not in the paper).

Seen from the side, a walker with the left leg forward and one with the right leg forward
have the same silhouette and nearly the same flow: the legs only exchange depth order.
Seen from the front or back the same holds for which leg is nearer the camera. So the chain
sometimes follows the legs with their sides (their phase in the gait cycle) exchanged over a
run of frames, and pays for it only where it enters and leaves that run: the legs' velocity
reverses there, which eq 14's momentum term sees as a large change of momentum.

:func:`leg_swap` builds the exchanged hypothesis of a pose: each leg takes the other leg's
configuration, mirrored through the body's sagittal plane (the vertical plane through the
pelvis perpendicular to the hip axis), so the left leg stays on the left hip. Its image is
the original's with the two legs' outlines exchanged: the same silhouette in side views.

:func:`repair_leg_swaps` then chooses, frame by frame, the chained pose or its exchanged
hypothesis by a second exact Viterbi over these two states (:func:`~recogpose_core._viterbi.viterbi2`),
minimizing

    sum_f U_f(s_f) + lambda_1 * sum_f Q_mom(s_{f-2}, s_{f-1}, s_f)

where ``U_f(keep) = 0``, ``U_f(swap) = penalty`` (in Q_frame units) and Q_mom is eq 14 on the
two hypotheses' part kinematics. A run of frames is exchanged only where that removes more
momentum change (the reversal at its ends) than it costs; a chain that follows the legs
consistently is kept, whatever the view. The exchange's change of the silhouette is not
scored: it is nil in side views and small in front and back views, where the swaps happen;
charging the image displacement of the leg joints instead (tried) kept real swaps on oblique
views unrepaired.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recogpose_core import CANONICAL_JOINTS
from recogpose_core._motion_terms import (
    PartKinematics, momentum_cost, momentum_features, pair_velocities, part_kinematics,
)
from recogpose_core._viterbi import viterbi2

__all__ = ["LEFT_LEG", "RIGHT_LEG", "leg_swap", "repair_leg_swaps", "SwapRepair"]

LEFT_LEG = tuple(CANONICAL_JOINTS.index(j) for j in ("l_hip", "l_knee", "l_ankle", "l_toe"))
RIGHT_LEG = tuple(CANONICAL_JOINTS.index(j) for j in ("r_hip", "r_knee", "r_ankle", "r_toe"))


@dataclass(frozen=True)
class SwapRepair:
    """Result of :func:`repair_leg_swaps`.

    Attributes
    ----------
    joints : ndarray of shape (F, J, 3), float64
        The poses with the chosen hypothesis per frame.
    swapped : ndarray of shape (F,), bool
        Frames whose legs were exchanged.
    """

    joints: np.ndarray
    swapped: np.ndarray


def leg_swap(joints: np.ndarray) -> np.ndarray:
    """The legs-exchanged hypothesis of poses (module docstring).

    Parameters
    ----------
    joints : ndarray of shape (..., 20, 3)
        Canonical joints, camera frame (y up), pelvis-relative or not.

    Returns
    -------
    ndarray of shape (..., 20, 3)
        Left leg joints = the right leg's mirrored through the sagittal plane, and vice versa;
        every other joint unchanged.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim < 2 or j.shape[-2:] != (len(CANONICAL_JOINTS), 3):
        raise ValueError(f"joints must have shape (..., {len(CANONICAL_JOINTS)}, 3), got {j.shape}")
    lh, rh = j[..., LEFT_LEG[0], :], j[..., RIGHT_LEG[0], :]
    u = lh - rh
    u[..., 1] = 0.0  # the sagittal plane is vertical
    norm = np.linalg.norm(u, axis=-1, keepdims=True)
    u = np.divide(u, norm, out=np.zeros_like(u), where=norm > 1e-9)
    centre = 0.5 * (lh + rh)

    def mirror(x):  # x: (..., L, 3)
        d = np.einsum("...la,...a->...l", x - centre[..., None, :], u)
        return x - 2.0 * d[..., None] * u[..., None, :]

    out = j.copy()
    out[..., list(LEFT_LEG), :] = mirror(j[..., list(RIGHT_LEG), :])
    out[..., list(RIGHT_LEG), :] = mirror(j[..., list(LEFT_LEG), :])
    return out


def repair_leg_swaps(
    joints: np.ndarray,
    *,
    part_frames,
    com_local: np.ndarray,
    masses: np.ndarray,
    inertia_sqrt: np.ndarray,
    lambda_1: float,
    mom_scale: float = 1.0,
    penalty: float = 1.0,
) -> SwapRepair:
    """Choose per frame the chained pose or its legs-exchanged hypothesis (module docstring).

    Parameters
    ----------
    joints : ndarray of shape (F, 20, 3)
        Chained poses of one run of consecutive frames, camera frame, library units.
    part_frames : callable
        ``BodyModel.part_frames``: (K, 20, 3) joints -> (K, P, 4, 4) part frames.
    com_local, masses, inertia_sqrt : ndarray
        The chainer's mass properties (shapes (P, 3), (P,), (P, 3, 3)), as for eq 14.
    lambda_1 : float
        Weight of Q_mom (the chainer's).
    mom_scale : float
        Factor of Q_mom for the video's frame rate (``motion_rate_scales``).
    penalty : float
        Cost of exchanging one frame's legs, in Q_frame units (>= 0).

    Returns
    -------
    SwapRepair
    """
    j = np.asarray(joints, dtype=np.float64)
    n = j.shape[0]
    if j.ndim != 3 or n == 0:
        raise ValueError(f"joints must have shape (F, 20, 3) with F >= 1, got {j.shape}")
    if not (penalty >= 0 and lambda_1 >= 0 and mom_scale > 0):
        raise ValueError(f"penalty, lambda_1 must be >= 0 and mom_scale > 0, got {penalty}, {lambda_1}, {mom_scale}")
    swap = leg_swap(j)
    if n < 3 or lambda_1 == 0:
        return SwapRepair(j.copy(), np.zeros(n, bool))
    hyp = np.stack([j, swap], axis=1)  # (F, 2, 20, 3)
    unary = [np.array([0.0, penalty])] * n
    kin = part_kinematics(part_frames(hyp.reshape(n * 2, *j.shape[1:])), com_local)
    com = kin.com.reshape(n, 2, *kin.com.shape[1:])
    rot = kin.rot.reshape(n, 2, *kin.rot.shape[1:])
    def kin_at(f):
        return PartKinematics(com=com[f], rot=rot[f], frames=None)

    feats = [None] + [momentum_features(*pair_velocities(kin_at(f - 1), kin_at(f)), masses=masses,
                                        inertia_sqrt=inertia_sqrt) for f in range(1, n)]

    def triple(f):
        return (lambda_1 * mom_scale) * momentum_cost(feats[f - 1], feats[f])

    path = viterbi2(unary, lambda f: None, triple).path.astype(bool)
    return SwapRepair(np.where(path[:, None, None], swap, j), path)
