"""Foot contact: when each foot is planted, and pinning planted feet with two-bone leg IK.

A foot is *planted* on a frame when its ankle is near the ground and nearly still in the world:

* height: the ankle is within ``height_tol`` leg lengths of the lower ankle of that frame (the
  lower foot carries the body; in flight both feet are off and the rule needs the speed too);
* speed: its horizontal world speed (a least-squares slope over ``+-speed_window_s``) is below
  ``speed_tol`` leg lengths per second.

Runs shorter than ``min_run_s`` are dropped and gaps shorter than ``min_run_s`` are filled.

Pinning: each planted run of a foot gets one world position (the median of its ankle over the
run, at the planted-ankle height); the ankle is moved there on the run's frames, with the
correction faded in and out over ``blend_s`` around it, and the knee follows by two-bone IK in
the leg's own bending plane (hip and bone lengths kept, so the pose changes only in the leg).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._bvh_export import fill_nearest
from ._skeleton import HUMANEVA_JOINTS
from ._travel import _window_slopes

__all__ = ["ContactParams", "LEGS", "detect_contacts", "contact_runs", "pin_feet", "two_bone_ik", "window_slope"]

LEGS: tuple[tuple[int, int, int], ...] = tuple(
    tuple(HUMANEVA_JOINTS.index(f"{s}_{j}") for j in ("hip", "knee", "ankle")) for s in ("l", "r")
)
"""(hip, knee, ankle) joint indices of the left and the right leg."""


@dataclass(frozen=True)
class ContactParams:
    """Thresholds of :func:`detect_contacts` (lengths in leg lengths, so any body size works).

    Attributes
    ----------
    height_tol : float
        Ankle height above the lower ankle of the frame, leg lengths (0.08: about 7 cm).
    speed_tol : float
        Horizontal ankle speed, leg lengths per second (0.8: about 65 cm/s; a planted ankle
        moves a little as the foot rolls from heel to toe, faster in a run; a swinging one
        moves at 2 to 7 leg lengths per second).
    speed_window_s : float
        Half window of the speed's least-squares slope, seconds.
    min_run_s : float
        Shortest planted run and shortest gap kept, seconds.
    blend_s : float
        Fade of the pinning correction before and after a planted run, seconds.
    body_speed_share : float
        With the pelvis path given, the speed limit is at least this share of the pelvis's
        speed (averaged over 0.5 s).
    """

    height_tol: float = 0.08
    speed_tol: float = 1.0
    speed_window_s: float = 0.04
    min_run_s: float = 0.05
    blend_s: float = 0.1
    body_speed_share: float = 0.7

    def __post_init__(self):
        for k in ("height_tol", "speed_tol", "speed_window_s", "min_run_s", "blend_s", "body_speed_share"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"ContactParams.{k} must be a finite number >= 0, got {v!r}")


def window_slope(y: np.ndarray, half: int) -> np.ndarray:
    """Least-squares slope per frame of every column of ``y`` over ``[i - half, i + half]``.

    y: (F, ...) -> (F, ...), units of ``y`` per frame (:func:`~recogpose_core._travel` windows).
    """
    y = np.asarray(y, np.float64)
    flat = y.reshape(y.shape[0], -1)
    out = np.stack([_window_slopes(flat[:, c], half) for c in range(flat.shape[1])], axis=1)
    return out.reshape(y.shape)


def _clean_runs(on: np.ndarray, min_len: int) -> np.ndarray:
    """Fill inner gaps shorter than ``min_len`` between runs, then drop runs shorter than ``min_len``."""
    on = np.array(on, bool)
    for a, b in contact_runs(~on):
        if a > 0 and b < on.size and b - a < min_len:
            on[a:b] = True
    for a, b in contact_runs(on):
        if b - a < min_len:
            on[a:b] = False
    return on


def contact_runs(on: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``(start, stop)`` runs of True in a boolean series (F,)."""
    d = np.diff(np.concatenate([[0], np.asarray(on, np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def detect_contacts(ankles_world: np.ndarray, *, fps: float, leg_cm: float, valid: np.ndarray | None = None,
                    root_world: np.ndarray | None = None, params: ContactParams = ContactParams()) -> np.ndarray:
    """Planted flags of the two feet.

    Parameters
    ----------
    ankles_world : ndarray (F, 2, 3)
        Left and right ankle, world cm (y up).
    fps : float, keyword-only
    leg_cm : float, keyword-only
        Leg length (hip-knee plus knee-ankle), cm.
    valid : ndarray (F,) bool, optional, keyword-only
        Frames with a pose; never planted otherwise.
    root_world : ndarray (F, 3), optional, keyword-only
        The pelvis path: the speed limit is then also at least ``body_speed_share`` of the
        pelvis's own speed (a tracked pose's planted foot slides at a share of the body's
        speed, a swinging foot moves at about twice it).
    params : ContactParams, keyword-only

    Returns
    -------
    ndarray (F, 2) bool
        ``[:, 0]`` left, ``[:, 1]`` right.
    """
    a = np.asarray(ankles_world, np.float64)
    if a.ndim != 3 or a.shape[1:] != (2, 3):
        raise ValueError(f"ankles_world must have shape (F, 2, 3), got {a.shape}")
    if not (fps > 0 and leg_cm > 0):
        raise ValueError(f"fps and leg_cm must be positive, got {fps!r}, {leg_cm!r}")
    f = a.shape[0]
    ok = np.ones(f, bool) if valid is None else np.asarray(valid, bool) & np.all(np.isfinite(a), axis=(1, 2))
    if not ok.any():
        return np.zeros((f, 2), bool)
    filled = fill_nearest(a, ok)
    half = max(1, int(round(params.speed_window_s * fps)))
    vel = window_slope(filled[:, :, [0, 2]], half) * fps
    speed = np.linalg.norm(vel, axis=-1)
    height = filled[:, :, 1] - filled[:, :, 1].min(axis=1, keepdims=True)
    limit = np.full(f, params.speed_tol * leg_cm)
    if root_world is not None:
        body = np.linalg.norm(window_slope(fill_nearest(np.asarray(root_world, np.float64), ok)[:, [0, 2]],
                                           max(1, int(round(0.25 * fps)))), axis=-1) * fps
        limit = np.maximum(limit, params.body_speed_share * body)
    on = (height < params.height_tol * leg_cm) & (speed < limit[:, None]) & ok[:, None]
    min_len = max(1, int(round(params.min_run_s * fps)))
    return np.stack([_clean_runs(on[:, k], min_len) & ok for k in range(2)], axis=1)


def two_bone_ik(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, target: np.ndarray, *,
                l1: float, l2: float) -> tuple[np.ndarray, np.ndarray]:
    """Knee and ankle that reach ``target`` from ``hip`` with bone lengths ``l1``, ``l2``.

    The knee stays in the plane of hip, target and the current knee (its bending direction is
    kept); a target out of reach is moved along the hip-target line to the reachable range.

    Parameters
    ----------
    hip, knee, ankle, target : ndarray (N, 3)
    l1, l2 : float, keyword-only
        Thigh and shank lengths.

    Returns
    -------
    knee, ankle : ndarray (N, 3)
    """
    d = target - hip
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    lo, hi = abs(l1 - l2) + 1e-3 * (l1 + l2), (l1 + l2) * (1 - 1e-4)
    reach = np.clip(dist, lo, hi)
    axis = d / np.maximum(dist, 1e-9)
    # bending direction: the current knee off the hip-ankle line (else off the hip-target line)
    bend = knee - hip
    bend = bend - np.sum(bend * axis, axis=-1, keepdims=True) * axis
    nb = np.linalg.norm(bend, axis=-1, keepdims=True)
    fallback = np.cross(axis, np.array([1.0, 0.0, 0.0]))
    bend = np.where(nb > 1e-6, bend / np.maximum(nb, 1e-12), fallback / np.maximum(np.linalg.norm(fallback, axis=-1, keepdims=True), 1e-12))
    cos_a = np.clip((l1 * l1 + reach * reach - l2 * l2) / (2 * l1 * reach), -1.0, 1.0)
    new_knee = hip + axis * (l1 * cos_a) + bend * (l1 * np.sqrt(1 - cos_a * cos_a))
    return new_knee, hip + axis * reach


def _pin_targets(j: np.ndarray, on: np.ndarray, ankle: int, *, ramp: int, ankle_height_cm: float):
    """Ankle targets of one leg: each planted run at one ground position, faded in and out over ``ramp`` frames.

    j: (F, 15, 3); on: (F,) bool -> (target (F, 3), weight (F,)); weight 0 where the ankle is left alone.
    """
    f = j.shape[0]
    corr = np.zeros((f, 3))
    weight = np.zeros(f)
    for a, b in contact_runs(on):
        pin = np.median(j[a:b, ankle], axis=0)
        pin[1] = ankle_height_cm
        corr[a:b] = pin - j[a:b, ankle]
        weight[a:b] = 1.0
        for edge, frames in ((a, range(max(0, a - ramp), a)), (b - 1, range(b, min(f, b + ramp)))):
            for t in frames:
                w = 1.0 - abs(t - edge) / (ramp + 1)
                if w > weight[t]:  # the nearer run wins where two fades meet
                    weight[t] = w
                    corr[t] = w * (pin - j[edge, ankle])
    return j[:, ankle] + corr, weight


def pin_feet(joints_world: np.ndarray, contacts: np.ndarray, *, fps: float, ankle_height_cm: float,
             lengths: tuple[tuple[float, float], tuple[float, float]], blend_s: float = 0.1) -> np.ndarray:
    """Pin each planted run of each foot to one ground position with two-bone IK on the leg.

    Where a straight leg cannot reach its pinned foot (at push-off), the ankle rises above
    the pin as a heel does, without sliding; only the knees and ankles move.

    Parameters
    ----------
    joints_world : ndarray (F, 15, 3)
        World joints, cm (y up, ground at y = 0).
    contacts : ndarray (F, 2) bool
        :func:`detect_contacts`.
    fps : float, keyword-only
    ankle_height_cm : float, keyword-only
        Height of a planted ankle above the ground.
    lengths : ((l1, l2), (l1, l2)), keyword-only
        Thigh and shank length of the left and the right leg, cm.
    blend_s : float, keyword-only
        Fade of the correction outside a run.

    Returns
    -------
    ndarray (F, 15, 3)
    """
    j = np.array(joints_world, np.float64)
    c = np.asarray(contacts, bool)
    if j.ndim != 3 or j.shape[1:] != (len(HUMANEVA_JOINTS), 3) or c.shape != (j.shape[0], 2):
        raise ValueError(f"pin_feet needs joints (F, 15, 3) and contacts (F, 2), got {j.shape} and {c.shape}")
    ramp = max(1, int(round(blend_s * fps)))
    for k, (hi, ki, ai) in enumerate(LEGS):
        target, weight = _pin_targets(j, c[:, k], ai, ramp=ramp, ankle_height_cm=ankle_height_cm)
        # a foot the straight leg cannot reach lifts its heel: the target rises, it does not slide
        reach = 0.995 * (lengths[k][0] + lengths[k][1])
        d = j[:, hi] - target
        flat2 = d[:, 0] ** 2 + d[:, 2] ** 2
        lift = np.where(flat2 < reach * reach, j[:, hi, 1] - np.sqrt(np.maximum(reach * reach - flat2, 0)), target[:, 1])
        target[:, 1] = np.maximum(target[:, 1], lift)
        touched = weight > 0
        if not touched.any():
            continue
        knee, ankle = two_bone_ik(j[touched, hi], j[touched, ki], j[touched, ai], target[touched],
                                  l1=lengths[k][0], l2=lengths[k][1])
        j[touched, ki], j[touched, ai] = knee, ankle
    return j
