"""Which leg is in front where the legs overlap: a flow cue for the leg-side repair (not in the paper).

Seen from the side, the chained pose and its legs-exchanged hypothesis
(:func:`~recogpose_plugins.chaining._swaps.leg_swap`) have the same silhouette and, outside
the place where the two legs cross in the image, the same rendered flow: each leg outline moves
as one of the two legs does. They differ where the legs overlap. There the near leg hides the
far one, and the near leg is the same side in both hypotheses (the exchange keeps each leg on
its hip) but has the other leg's configuration: in one hypothesis the near leg is the swinging
one, in the other the standing one. The observed flow in the overlap is the near leg's motion,
so it tells the two apart. The chain's Q_flow (eq 15) cannot: it renders a mirror LOS-inverse
candidate with the stored front surface's visibility, and the library poses only come with
their own depth order.

:func:`leg_order_cost` renders that overlap from the hypotheses' joints alone: each leg is three
bones (hip-knee, knee-ankle, ankle-toe) drawn as segments of half-width ``radius`` (a fraction
of the silhouette height) through the registered 2D joints. At a grid point of P* that both
legs cover, the visible leg is the one whose nearest bone point is nearer the camera (larger
camera z), and its predicted flow is that bone point's image displacement from the previous
frame's hypothesis (the bone's end displacements, interpolated). The cost of a pair of
hypotheses (previous frame, this frame) is

    Q_order = sum over overlap points p of |F_obs(p) - F_pred(p)| / (h |P*|)

in body heights per frame: eq 15's mean flow mismatch, counted on the overlap only, with the
hypothesis's own depth order.
"""

from __future__ import annotations

import numpy as np

from recogpose_core import CANONICAL_JOINTS
from recogpose_core.silhouette import registered_image

__all__ = ["LEG_BONES", "leg_order_cost"]

#: the bones of each leg, (side, bone, end) joint indices: hip-knee, knee-ankle, ankle-toe
LEG_BONES = np.array([[[CANONICAL_JOINTS.index(f"{s}_{a}"), CANONICAL_JOINTS.index(f"{s}_{b}")]
                       for a, b in (("hip", "knee"), ("knee", "ankle"), ("ankle", "toe"))] for s in "lr"], np.int64)


def leg_order_cost(
    points: np.ndarray,
    flow: np.ndarray | None,
    height: float,
    *,
    joints_prev: np.ndarray,
    reg_prev: np.ndarray,
    joints_cur: np.ndarray,
    reg_cur: np.ndarray,
    radius: float,
    min_contrast: float = 0.0,
) -> np.ndarray:
    """Q_order (module docstring) of every pair of hypotheses (previous frame, this frame).

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        P*: grid points ``(x, y)`` of this frame (pixels).
    flow : ndarray of shape (N, 2) or None
        Observed flow there (displacement since the previous frame); None: no cost.
    height : float
        Silhouette height (pixels).
    joints_prev, joints_cur : ndarray of shape (H_p, 20, 3), (H_c, 20, 3)
        The hypotheses' canonical joints, camera frame (z toward the camera), library units.
    reg_prev, reg_cur : ndarray of shape (3,)
        The frames' registrations ``(scale, tx, ty)``.
    radius : float
        Half-width of a leg bone, fraction of ``height`` (> 0).
    min_contrast : float
        Count only the overlap points where the visible and the hidden leg's predicted flows differ
        by more than this, fraction of ``height`` per frame (>= 0): where they agree the point
        cannot tell the depth order and only adds flow noise.

    Returns
    -------
    ndarray of shape (H_p, H_c), float64
        Summed flow mismatch on the overlap over ``height * N`` (0 where no point is covered by
        both legs, or without flow).
    """
    jp, jc = np.asarray(joints_prev, np.float64), np.asarray(joints_cur, np.float64)
    if jp.ndim != 3 or jc.ndim != 3 or jp.shape[1:] != (len(CANONICAL_JOINTS), 3) or jc.shape[1:] != jp.shape[1:]:
        raise ValueError(f"joints_prev and joints_cur must have shape (H, {len(CANONICAL_JOINTS)}, 3), "
                         f"got {jp.shape} and {jc.shape}")
    if not (radius > 0 and min_contrast >= 0):
        raise ValueError(f"radius must be > 0 and min_contrast >= 0, got {radius}, {min_contrast}")
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    out = np.zeros((jp.shape[0], jc.shape[0]))
    if flow is None or pts.shape[0] == 0 or not height > 0:
        return out
    obs = np.asarray(flow, np.float64).reshape(-1, 2)
    cur2, prev2 = (registered_image(jc, np.asarray(reg_cur, np.float64)),
                   registered_image(jp, np.asarray(reg_prev, np.float64)))
    a, b = cur2[:, LEG_BONES[..., 0]], cur2[:, LEG_BONES[..., 1]]  # (H_c, 2 legs, 3 bones, 2)
    ab = b - a
    rel = pts[None, None, None] - a[:, :, :, None]  # (H_c, 2, 3, N, 2)
    t = np.einsum("hlbnk,hlbk->hlbn", rel, ab) / np.maximum(np.einsum("hlbk,hlbk->hlb", ab, ab), 1e-12)[..., None]
    t = np.clip(t, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * ab[:, :, :, None], axis=-1)  # (H_c, 2, 3, N)
    bone = np.argmin(dist, axis=2)  # nearest bone of each leg, (H_c, 2, N)
    near = np.take_along_axis(dist, bone[:, :, None], axis=2)[:, :, 0]  # (H_c, 2, N)
    overlap = (near < radius * height).all(axis=1)  # (H_c, N)
    if not overlap.any():
        return out
    tb = np.take_along_axis(t, bone[:, :, None], axis=2)[:, :, 0]  # (H_c, 2, N)
    za, zb = jc[:, LEG_BONES[..., 0], 2], jc[:, LEG_BONES[..., 1], 2]  # (H_c, 2, 3)
    z = np.take_along_axis(za, bone, axis=2) * (1 - tb) + np.take_along_axis(zb, bone, axis=2) * tb
    leg = np.argmax(z, axis=1)  # the visible leg at each point, (H_c, N)
    hc = np.arange(jc.shape[0])[:, None]

    def predicted(which):  # image displacement of leg ``which``'s nearest bone point, (H_p, H_c, N, 2)
        bv = np.take_along_axis(bone, which[:, None], axis=1)[:, 0]
        tv = np.take_along_axis(tb, which[:, None], axis=1)[:, 0]
        ends = LEG_BONES[which, bv]  # (H_c, N, 2) joint indices of the bone
        d0 = cur2[hc, ends[..., 0]][None] - prev2[:, ends[..., 0]]
        d1 = cur2[hc, ends[..., 1]][None] - prev2[:, ends[..., 1]]
        return d0 * (1 - tv)[None, :, :, None] + d1 * tv[None, :, :, None]

    pred = predicted(leg)
    use = overlap[None]
    if min_contrast > 0:
        use = use & (np.linalg.norm(pred - predicted(1 - leg), axis=-1) > min_contrast * height)
    err = np.linalg.norm(obs[None, None] - pred, axis=-1)  # (H_p, H_c, N)
    return np.where(use, err, 0.0).sum(axis=-1) / (height * pts.shape[0])
