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
two hypotheses' part kinematics. With ``order_weight > 0`` each pair of successive frames also
pays ``order_weight * Q_order(s_{f-1}, s_f)``, the observed flow where the legs overlap against
each hypothesis's depth order (:func:`~recogpose_plugins.chaining._leg_order.leg_order_cost`):
the one cue that tells the two hypotheses apart inside a run, not only at its ends. A run of frames is exchanged only where that removes more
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
from recogpose_core.chain import PartKinematics, momentum_cost, momentum_features, pair_velocities, part_kinematics
from recogpose_core.chain import OnlineViterbi2, viterbi2

from ._leg_order import leg_order_cost

__all__ = ["LEFT_LEG", "RIGHT_LEG", "leg_swap", "exchange_limbs", "repair_leg_swaps", "SwapRepair", "SwapStream"]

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
    return exchange_limbs(j, [(LEFT_LEG, RIGHT_LEG)])


def exchange_limbs(joints: np.ndarray, limbs) -> np.ndarray:
    """Each left limb given the right one's configuration mirrored through the sagittal plane of
    its roots, and vice versa: the vertical plane through the middle of the two roots,
    perpendicular to the horizontal axis between them.

    Parameters
    ----------
    joints : ndarray of shape (..., J, 3), float64
        Joints, y up.
    limbs : sequence of (left, right)
        Joint indices of each limb pair, the root first (hip, shoulder); each pair mirrored in
        its own roots' plane, all from ``joints`` as given.

    Returns
    -------
    ndarray of shape (..., J, 3)
        A new array; the joints of no limb unchanged.
    """
    j = joints
    out = j.copy()
    for left, right in limbs:
        left, right = list(left), list(right)
        lr, rr = j[..., left[0], :], j[..., right[0], :]
        u = lr - rr
        u[..., 1] = 0.0  # the sagittal plane is vertical
        norm = np.linalg.norm(u, axis=-1, keepdims=True)
        u = np.divide(u, norm, out=np.zeros_like(u), where=norm > 1e-9)
        centre = 0.5 * (lr + rr)

        def mirror(x):  # x: (..., L, 3)
            d = np.einsum("...la,...a->...l", x - centre[..., None, :], u)
            return x - 2.0 * d[..., None] * u[..., None, :]

        out[..., left, :] = mirror(j[..., right, :])
        out[..., right, :] = mirror(j[..., left, :])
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
    order=None,
    order_weight: float = 0.0,
    order_radius: float = 0.03,
    order_contrast: float = 0.0,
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
    order : sequence of (FlowSamples, ndarray of shape (3,)) or None
        Per frame, the chainer's kept samples (P*, observed flow, silhouette height) and the
        chosen registration ``(scale, tx, ty)``; needed when ``order_weight > 0``.
    order_weight : float
        Weight of the leg-order flow cue Q_order (>= 0; 0 = momentum only).
    order_radius : float
        Half-width of a leg bone in the cue, fraction of the silhouette height.
    order_contrast : float
        The cue's ``min_contrast`` (:func:`~recogpose_plugins.chaining._leg_order.leg_order_cost`).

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
    if order_weight < 0 or (order_weight > 0 and (order is None or len(order) != n)):
        raise ValueError(f"order_weight must be >= 0 and order needs one (samples, registration) per frame, "
                         f"got {order_weight} and {None if order is None else len(order)} for {n} frames")
    swap = leg_swap(j)
    if n < 3 or lambda_1 == 0:
        return SwapRepair(j.copy(), np.zeros(n, bool))
    unary = [np.array([0.0, penalty])] * n
    com, rot = _hypothesis_kinematics(j, swap, part_frames=part_frames, com_local=com_local)

    def kin_at(f):
        return PartKinematics(com=com[f], rot=rot[f], frames=None)

    feats = [None] + [momentum_features(*pair_velocities(kin_at(f - 1), kin_at(f)), masses=masses,
                                        inertia_sqrt=inertia_sqrt) for f in range(1, n)]

    def triple(f):
        return (lambda_1 * mom_scale) * momentum_cost(feats[f - 1], feats[f])

    hyp = np.stack([j, swap], axis=1)  # (F, 2, 20, 3)

    def pair(f):
        if order_weight == 0:
            return None
        return order_weight * _order_cost(order[f - 1][1], order[f], hyp[f - 1], hyp[f], order_radius, order_contrast)

    path = viterbi2(unary, pair, triple).path.astype(bool)
    return SwapRepair(np.where(path[:, None, None], swap, j), path)


def _hypothesis_kinematics(joints, swap, *, part_frames, com_local):
    """Part centres and rotations of the kept and the exchanged hypotheses, (F, 2, ...) each."""
    n = joints.shape[0]
    hyp = np.stack([joints, swap], axis=1)  # (F, 2, 20, 3)
    kin = part_kinematics(part_frames(hyp.reshape(n * 2, *joints.shape[1:])), com_local)
    return kin.com.reshape(n, 2, *kin.com.shape[1:]), kin.rot.reshape(n, 2, *kin.rot.shape[1:])


def _order_cost(reg_prev, cur, hyp_prev, hyp_cur, radius, contrast) -> np.ndarray:
    """Q_order (2, 2) of the hypotheses (kept, exchanged) of two successive frames."""
    sample, reg = cur
    return leg_order_cost(sample.points, sample.flow, sample.height, joints_prev=hyp_prev, reg_prev=reg_prev,
                          joints_cur=hyp_cur, reg_cur=reg, radius=radius, min_contrast=contrast)


class SwapStream:
    """:func:`repair_leg_swaps` of one run of frames, fed frame by frame.

    Each chained pose goes in with :meth:`push`; the frames decided come out, in order, as
    ``(frame, joints, swapped, exact)``: the pose to write, whether its legs were exchanged, and
    whether the decision is exact (every surviving path of the two-state programme agrees on
    it, or the run ended: then it is :func:`repair_leg_swaps`'s choice, bit for bit) or was
    forced by ``lag_frames`` newer frames (its state on the best path to the newest frame).
    :meth:`finish` ends the run. Memory: the undecided frames' poses and the programme's tail.

    Parameters are those of :func:`repair_leg_swaps`, keyword-only; ``lag_frames`` (None:
    exact decisions only). With ``order_weight > 0`` each :meth:`push` also takes the frame's
    ``(samples, registration)`` (the ``order`` item of :func:`repair_leg_swaps`).
    """

    def __init__(self, *, part_frames, com_local, masses, inertia_sqrt, lambda_1: float, mom_scale: float = 1.0,
                 penalty: float = 1.0, lag_frames: int | None = None, order_weight: float = 0.0,
                 order_radius: float = 0.03, order_contrast: float = 0.0):
        if not (penalty >= 0 and lambda_1 >= 0 and mom_scale > 0 and order_weight >= 0 and order_radius > 0
                and order_contrast >= 0):
            raise ValueError(f"penalty, lambda_1, order_weight must be >= 0 and mom_scale, order_radius > 0, got "
                             f"{penalty}, {lambda_1}, {order_weight}, {mom_scale}, {order_radius}")
        if lag_frames is not None and lag_frames < 0:
            raise ValueError(f"lag_frames must be >= 0 or None, got {lag_frames}")
        self.weight, self.penalty, self.lag = lambda_1 * mom_scale, float(penalty), lag_frames
        self.order_weight, self.order_radius = float(order_weight), float(order_radius)
        self.order_contrast = float(order_contrast)
        self.last_order = self.last_hyp = None  # the previous frame's (samples, registration), hypotheses
        self.off = lambda_1 == 0
        self.solver = OnlineViterbi2(check_every=1)
        self.poses: dict[int, np.ndarray] = {}   # frame -> (2, 20, 3): kept, exchanged
        self.feats: dict[int, object] = {}
        self.kin: dict[int, PartKinematics] = {}
        self.final: dict[int, int] = {}
        self.n = self.n_final = self.n_out = 0
        self.attach(part_frames=part_frames, com_local=com_local, masses=masses, inertia_sqrt=inertia_sqrt)

    def attach(self, *, part_frames, com_local, masses, inertia_sqrt) -> None:
        """The body model's functions and mass properties (again after unpickling)."""
        self._part_frames, self._com_local = part_frames, com_local
        self._masses, self._inertia_sqrt = masses, inertia_sqrt

    def __getstate__(self):
        state = dict(self.__dict__)
        for k in ("_part_frames", "_com_local", "_masses", "_inertia_sqrt"):
            state[k] = None
        return state

    @property
    def horizon(self) -> int:
        return self.solver.horizon

    def push(self, joints: np.ndarray, order=None) -> list[tuple[int, np.ndarray, bool, bool]]:
        """Add the next frame's chained pose, (20, 3) camera frame, units (and with the cue its
        ``(samples, registration)``); the frames decided now."""
        j = np.asarray(joints, dtype=np.float64)
        if self.order_weight > 0 and order is None:
            raise ValueError("SwapStream.push needs the frame's (samples, registration) when order_weight > 0")
        f = self.n
        self.poses[f] = np.stack([j, leg_swap(j)])
        self.n += 1
        if self.off:
            return self._emit(keep_rest=True)
        pair = None
        if self.order_weight > 0:
            if f >= 1:
                pair = self.order_weight * _order_cost(self.last_order[1], order, self.last_hyp, self.poses[f],
                                                       self.order_radius, self.order_contrast)
            self.last_order, self.last_hyp = order, self.poses[f]
        com, rot = _hypothesis_kinematics(j[None], self.poses[f][1][None], part_frames=self._part_frames,
                                          com_local=self._com_local)
        self.kin[f] = PartKinematics(com=com[0], rot=rot[0], frames=None)
        triple = None
        if f >= 1:
            self.feats[f] = momentum_features(*pair_velocities(self.kin[f - 1], self.kin[f]), masses=self._masses,
                                              inertia_sqrt=self._inertia_sqrt)
        if f >= 2:
            triple = self.weight * momentum_cost(self.feats[f - 1], self.feats[f])
        self.solver.push(np.array([0.0, self.penalty]), pair, triple)
        for old in [k for k in self.kin if k < f - 1]:
            del self.kin[old]
        for old in [k for k in self.feats if k < f - 1]:
            del self.feats[old]
        return self._emit()

    def finish(self) -> list[tuple[int, np.ndarray, bool, bool]]:
        """The run ended: every remaining frame, decided exactly."""
        if self.off or self.n < 3:  # repair_leg_swaps keeps such runs as they are
            return self._emit(keep_rest=True)
        self.solver.finish()
        return self._emit()

    def _emit(self, *, keep_rest: bool = False):
        """The frames decided now, in order; ``keep_rest``: every frame not yet out keeps its pose."""
        if keep_rest:
            self.final.update({f: 0 for f in range(self.n_out, self.n)})
        else:
            for c in self.solver.pop_final():
                if self.n_final >= self.n_out:  # (released frames were handed out by the lag)
                    self.final[self.n_final] = int(c)
                self.n_final += 1
        out = []
        while self.n_out < self.n:
            g = self.n_out
            if g in self.final:
                c, exact = self.final.pop(g), True
            elif self.lag is not None and self.n - 1 - g >= self.lag:
                c, exact = int(self.solver.best(g)), False
            else:
                break
            out.append((g, self.poses.pop(g)[c], bool(c), exact))
            self.n_out += 1
        if self.lag is not None and not self.off:
            self.solver.release(self.n_out)
        return out
