"""Depth-order side vote after the chain (not in the paper).

A walker seen in profile with the near leg forward and one with the far leg forward have the
same silhouette: the chain can follow the gait half a cycle off (legs and arms on the other
sides) over long runs, smoothly, so neither eq 14's momentum nor the leg-side repair
(``swap_repair``) sees it. The image does: where the two legs' bands overlap, the near leg
hides the far one, so the near leg's outline runs on through the overlap as an image edge and
the far leg's does not (:func:`edge_order_score`).

Per frame that verdict is weak (it agrees with the truth on about three rendered frames in
four), so it is never acted on alone. :func:`side_vote` sums it over runs of frames and
exchanges a run's sides only where the evidence against the track's naming exceeds
a threshold (``side_cue_threshold`` seconds of whole votes: successive frames see the same
overlap, so the evidence is counted per time), and only where at least ``side_cue_agreement``
of the votes' weight in the run is against (a confidence gate): a two-state exact programme over the gait half-cycles of each run of valid
frames (the state may change only where the legs cross in the image, where an exchange moves
no joint far), each half-cycle's cost the sum of its frames' votes, each change of state
half the threshold, the run's ends held at the track's own naming. So a run is exchanged when
the sum of its votes is below minus the threshold, and a chain the image does not contradict is
kept, whatever the view (front and back views show no overlap to judge).

The exchange (:func:`exchange_sides`) mirrors the legs (and with ``arms`` the arms, which
swing against the legs and so go wrong with them) through the body's sagittal plane, as the
leg-side repair's hypothesis does, and moves their 2D joints by the projected change.

The pipeline feeds :class:`SideVote` each person frame's image and mask (:meth:`SideVote.observe`:
the image gradients in the lower part of the silhouette's box, a few tens of KB) and calls
:meth:`SideVote.apply` on the track after the refiner, before the smoother.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from recogpose_core import HUMANEVA_JOINTS, StageParams

from ._swaps import exchange_limbs

__all__ = ["EdgeSample", "SideCueParams", "SideVote", "edge_order_score", "edge_sample", "exchange_sides",
           "polyline_nearest", "side_vote"]

_J = {n: i for i, n in enumerate(HUMANEVA_JOINTS)}
LEG = {s: tuple(_J[f"{s}_{j}"] for j in ("hip", "knee", "ankle")) for s in "lr"}
ARM = {s: tuple(_J[f"{s}_{j}"] for j in ("shoulder", "elbow", "wrist")) for s in "lr"}
CROP_TOP = 0.3  # the legs' part of the silhouette: below this fraction of its height


class SideCueParams(StageParams):
    """The side vote's params (the chainer's, ``[chainer]``)."""

    side_cue: bool = Field(
        False,
        description="not in the paper: after the chain (and refiner), exchange the sides of whole runs of frames "
        "where the image edges where the legs cross say the other leg is in front (plugins/chaining/_side_cue.py); "
        "false = the paper's chain",
    )
    side_cue_threshold: float = Field(
        0.35, ge=0, le=1e6,
        description="evidence a run needs to be exchanged, in seconds of whole votes: the sum over its frames of the "
        "per-frame votes (each in [-1, 1], the edge contrast over side_cue_saturation) over the frame rate (successive "
        "frames see the same overlap, so evidence is counted per time, not per frame)",
    )
    side_cue_saturation: float = Field(
        0.1, gt=0, le=1,
        description="relative edge contrast (near outline against far, over their sum) at which one frame's vote is "
        "whole",
    )
    side_cue_agreement: float = Field(
        0.8, ge=0, le=1,
        description="share of an exchanged run's vote weight that must be against the track's sides, or the run is "
        "kept (the confidence gate)",
    )
    side_cue_arms: bool = Field(
        True, description="exchange the arms with the legs (they swing against the legs, so they go wrong together)")
    side_cue_model: Literal["lines", "fitted", "orientation"] = Field(
        "lines",
        description="per-frame cue: 'lines' = the gradient across each leg's side lines inside the other's band "
        "(edge_order_score, half-width 0.035 body heights); 'fitted' = the same with the legs' half-width fitted to "
        "the silhouette per frame; 'orientation' = the gradient's orientation where the legs cross, across the near "
        "leg's axis or the far one's (plugins/chaining/_side_edges.py)",
    )


@dataclass(frozen=True)
class EdgeSample:
    """The image gradients over the legs' part of one frame's silhouette.

    Attributes
    ----------
    origin : (x0, y0)
        Pixel of the crop's top-left corner in the frame.
    grad : ndarray of shape (2, h, w), float32
        Sobel x and y gradients of the grey image in the crop.
    mask : ndarray of shape (h, w), bool
        The silhouette in the crop.
    height : float
        The whole silhouette's height, px.
    """

    origin: tuple[int, int]
    grad: np.ndarray
    mask: np.ndarray
    height: float


def edge_sample(image: np.ndarray, mask: np.ndarray, *, pad: int = 4, top: float = CROP_TOP) -> EdgeSample | None:
    """The :class:`EdgeSample` of one frame.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3) uint8 BGR, or (H, W) grey (any dtype)
    mask : ndarray of shape (H, W), bool
    pad : int
        Pixels kept around the silhouette's box (more than the score's ``tolerance_px`` + 1,
        so the gradients used are those of the whole frame).
    top : float
        The crop starts this fraction of the silhouette's height below its top.

    Returns
    -------
    EdgeSample or None
        None for an empty mask.
    """
    m = np.asarray(mask, bool)
    if image.shape[:2] != m.shape:
        raise ValueError(f"image {image.shape[:2]} and mask {m.shape} differ in size")
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    if len(rows) == 0:
        return None
    height = float(rows[-1] - rows[0] + 1)
    h, w = m.shape
    y0 = max(0, int(rows[0] + top * height) - pad)
    y1, x0, x1 = min(h, rows[-1] + 1 + pad), max(0, cols[0] - pad), min(w, cols[-1] + 1 + pad)
    # the gradients need one more pixel around the crop to be the whole frame's there
    gy0, gy1, gx0, gx1 = max(0, y0 - 1), min(h, y1 + 1), max(0, x0 - 1), min(w, x1 + 1)
    sub = image[gy0:gy1, gx0:gx1]
    grey = (cv2.cvtColor(np.ascontiguousarray(sub), cv2.COLOR_BGR2GRAY) if sub.ndim == 3 else sub).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    cut = (slice(y0 - gy0, y1 - gy0), slice(x0 - gx0, x1 - gx0))
    return EdgeSample((int(x0), int(y0)), np.stack([gx[cut], gy[cut]]), m[y0:y1, x0:x1].copy(), height)


def polyline_nearest(P: np.ndarray, pts: np.ndarray):
    """Distance (n,) of points (n, 2) to a polyline (m, 2), the nearest segment (n,) and its parameter (n,)."""
    best, seg, par = np.full(len(pts), np.inf), np.zeros(len(pts), np.int64), np.zeros(len(pts))
    for k in range(len(P) - 1):
        a, ab = P[k], P[k + 1] - P[k]
        t = np.clip(((pts - a) @ ab) / max(float(ab @ ab), 1e-9), 0.0, 1.0)
        d = np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)
        m = d < best
        best[m], seg[m], par[m] = d[m], k, t[m]
    return best, seg, par


def edge_order_score(sample: EdgeSample, legs: np.ndarray, *, half_width: float = 0.035,
                     tolerance_px: int = 2, min_samples: int = 10) -> tuple[float, float, int] | None:
    """Which of two legs is in front, from the image edges where they cross.

    The near leg hides the far one where their image bands overlap, so the near leg's outline
    (its two side lines, ``half_width`` body heights from its hip-knee-ankle line) runs on
    through the overlap as an image edge, and the far leg's does not. Along each leg's side
    lines inside the other leg's band (and the mask, away from the hips), the image gradient
    across the line (the largest within ``tolerance_px`` along the normal) is averaged.

    Parameters
    ----------
    sample : EdgeSample
    legs : ndarray of shape (2, 3, 2)
        The two legs' hip, knee and ankle, pixels of the frame.
    half_width : float
        A leg's half-width, fraction of the silhouette height.
    tolerance_px : int
    min_samples : int
        Points each outline needs inside the overlap.

    Returns
    -------
    (score, relative, samples) or None
        ``score`` the difference of the two outlines' mean gradients (> 0: leg 0 in front),
        ``relative`` that over their sum (in [-1, 1]), ``samples`` the smaller count; None
        where the legs' bands do not overlap enough.
    """
    legs = np.asarray(legs, np.float64)
    if legs.shape != (2, 3, 2):
        raise ValueError(f"legs must have shape (2, 3, 2), got {legs.shape}")
    if not np.isfinite(legs).all():
        return None
    gx, gy = sample.grad
    h, w = sample.mask.shape
    legs = legs - np.asarray(sample.origin, np.float64)
    hw = half_width * sample.height
    length = float(np.linalg.norm(legs[0, 1] - legs[0, 0]) + np.linalg.norm(legs[0, 2] - legs[0, 1]))
    means, counts = [], []
    for a in (0, 1):
        b = 1 - a
        vals = []
        for k in range(2):
            p, q = legs[a, k], legs[a, k + 1]
            d = q - p
            n_len = float(np.linalg.norm(d))
            if n_len < 2:
                continue
            t = np.linspace(0.0, 1.0, int(n_len) + 1)
            nrm = np.array([-d[1], d[0]]) / n_len
            for side in (-1.0, 1.0):
                pts = p[None] + t[:, None] * d[None] + side * hw * nrm[None]
                dist, _, _ = polyline_nearest(legs[b], pts)
                away = np.linalg.norm(pts - legs[a, 0], axis=1) > 0.25 * length
                xi, yi = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
                inside = (xi >= tolerance_px) & (xi < w - tolerance_px) & (yi >= tolerance_px) & (yi < h - tolerance_px)
                keep = (dist < hw) & away & inside
                keep[inside] &= sample.mask[yi[inside], xi[inside]]
                if not keep.any():
                    continue
                best = np.zeros(int(keep.sum()))
                for o in range(-tolerance_px, tolerance_px + 1):
                    x = np.clip(np.round(pts[keep, 0] + o * nrm[0]).astype(int), 0, w - 1)
                    y = np.clip(np.round(pts[keep, 1] + o * nrm[1]).astype(int), 0, h - 1)
                    best = np.maximum(best, np.abs(gx[y, x] * nrm[0] + gy[y, x] * nrm[1]))
                vals.append(best)
        v = np.concatenate(vals) if vals else np.zeros(0)
        means.append(float(v.mean()) if len(v) else 0.0)
        counts.append(len(v))
    if min(counts) < min_samples:
        return None
    diff = means[0] - means[1]
    total = means[0] + means[1]
    return diff, (diff / total if total > 0 else 0.0), min(counts)


def near_far(joints_3d: np.ndarray) -> np.ndarray:
    """Per frame, whether the left leg is the nearer one where the legs overlap, (F,) bool: its knee
    and ankle (the overlap's joints) nearer the camera on average (z toward the camera). In
    profile that is the leg on the nearer hip; seen from the front or back, the leg stepping
    toward the camera."""
    z = joints_3d[..., 2]
    return z[:, list(LEG["l"][1:])].mean(1) > z[:, list(LEG["r"][1:])].mean(1)


def exchange_sides(joints_3d: np.ndarray, joints_2d: np.ndarray, *, arms: bool = True,
                   legs: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Exchange the legs' (and arms') sides of poses.

    Each left limb takes the right one's configuration mirrored through the vertical plane
    through the middle of its two roots (hips, shoulders) perpendicular to the axis between
    them, and vice versa; the 2D joints move by the change projected with each frame's
    scale (fitted from the 3D and 2D joints: the track's registration is orthographic).

    Parameters
    ----------
    joints_3d : ndarray of shape (F, 15, 3)
        HumanEva joints, cm (y up).
    joints_2d : ndarray of shape (F, 15, 2)
        The same joints in pixels (y down).
    arms, legs : bool
        Exchange the arms, the legs.

    Returns
    -------
    (joints_3d, joints_2d)
        New arrays, the same shapes.
    """
    j3 = np.asarray(joints_3d, np.float64)
    j2 = np.asarray(joints_2d, np.float64)
    n = len(HUMANEVA_JOINTS)
    if j3.ndim != 3 or j3.shape[1:] != (n, 3) or j2.shape != j3.shape[:2] + (2,):
        raise ValueError(f"joints must have shapes (F, {n}, 3) and (F, {n}, 2), got {j3.shape} and {j2.shape}")
    out3 = exchange_limbs(j3, [(limb["l"], limb["r"]) for limb, on in ((LEG, legs), (ARM, arms)) if on])
    # orthographic: j2 = t + s (x, -y); s per frame by least squares over all joints
    q = np.stack([j3[..., 0], -j3[..., 1]], axis=-1)
    qc, pc = q - q.mean(1, keepdims=True), j2 - j2.mean(1, keepdims=True)
    s = np.einsum("fja,fja->f", qc, pc) / np.maximum(np.einsum("fja,fja->f", qc, qc), 1e-12)
    dq = np.stack([out3[..., 0] - j3[..., 0], -(out3[..., 1] - j3[..., 1])], axis=-1)
    return out3, j2 + s[:, None, None] * dq


def crossing_starts(joints_2d: np.ndarray, valid: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """Where the vote's units start, (F,) int: 2 where a run of valid frames starts (after an
    invalid frame or a gap in the frame numbers), 1 where the ankles cross in the image (the
    sign of their horizontal separation changes), else 0."""
    sep = np.sign(joints_2d[:, LEG["l"][2], 0] - joints_2d[:, LEG["r"][2], 0])
    start = np.zeros(len(valid), np.int64)
    for f in np.flatnonzero(valid):
        if f == 0 or not valid[f - 1] or frame_index[f] != frame_index[f - 1] + 1:
            start[f] = 2
        elif sep[f] != sep[f - 1] and sep[f] != 0:
            start[f] = 1
    return start


def side_vote(votes: np.ndarray, valid: np.ndarray, starts: np.ndarray, *, threshold: float,
              agreement: float = 0.0) -> np.ndarray:
    """Which frames to exchange (module docstring), (F,) bool.

    Parameters
    ----------
    votes : ndarray of shape (F,)
        Per frame, in [-1, 1]: > 0 the image agrees with the track's sides, < 0 it says the
        other leg is in front, 0 no verdict.
    valid : ndarray of shape (F,), bool
    starts : ndarray of shape (F,), int
        Where units start (:func:`crossing_starts`: 2 a run of valid frames, 1 a half-cycle);
        a valid frame after an invalid one always starts a run.
    threshold : float
        Evidence (sum of votes against) a run needs to be exchanged (>= 0).
    agreement : float
        Share of the votes' weight (``sum |v|``) that must be against in each exchanged stretch
        (consecutive exchanged frames), or it is kept; in [0, 1].
    """
    votes, valid, starts = np.asarray(votes, np.float64), np.asarray(valid, bool), np.asarray(starts, np.int64)
    if not (votes.shape == valid.shape == starts.shape and votes.ndim == 1):
        raise ValueError(f"votes, valid and starts must be (F,) alike, got {votes.shape}, {valid.shape}, {starts.shape}")
    if threshold < 0 or not 0 <= agreement <= 1:
        raise ValueError(f"threshold must be >= 0 and agreement in [0, 1], got {threshold}, {agreement}")
    out = np.zeros(len(votes), bool)
    first = np.flatnonzero(valid & ((starts == 2) | ~np.concatenate([[False], valid[:-1]])))
    for a in first:
        b = a + 1
        while b < len(votes) and valid[b] and starts[b] != 2:
            b += 1
        out[a:b] = _vote_run(votes[a:b], starts[a:b] > 0, 0.5 * threshold)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], out.astype(np.int8), [0]])))
    for a, b in zip(edges[0::2], edges[1::2]):  # each exchanged stretch: the confidence gate
        w = np.abs(votes[a:b]).sum()
        if w > 0 and -votes[a:b][votes[a:b] < 0].sum() < agreement * w:
            out[a:b] = False
    return out


def _vote_run(votes: np.ndarray, starts: np.ndarray, switch: float) -> np.ndarray:
    """The exact two-state programme over one run's units; both ends held at 'keep'."""
    bounds = np.flatnonzero(starts)
    if len(bounds) == 0 or bounds[0] != 0:
        bounds = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds[1:], [len(votes)]])
    e = np.array([votes[a:b].sum() for a, b in zip(bounds, ends)])
    cost = np.array([0.0, switch + e[0]])  # entering 'exchanged' from the held start
    back = []
    for u in range(1, len(e)):
        stay, move = cost, cost[::-1] + switch
        choose = move < stay
        back.append(choose)
        cost = np.where(choose, move, stay) + np.array([0.0, e[u]])
    state = int(cost[1] + switch < cost[0])  # leaving 'exchanged' to the held end
    states = [state]
    for choose in reversed(back):
        state = state ^ int(choose[state])
        states.append(state)
    states = np.array(states[::-1], bool)
    out = np.zeros(len(votes), bool)
    for s, a, b in zip(states, bounds, ends):
        out[a:b] = s
    return out


class SideVote:
    """The side vote of one tracking run: fed each person frame's edge sample, each decided row
    voted on as it comes (its sample then dropped, so memory stays flat in the video's length),
    applied to the whole track at the end.

    Parameters
    ----------
    params : SideCueParams
    """

    def __init__(self, params: SideCueParams):
        self.params = params
        self.samples: dict[int, EdgeSample] = {}   # frames not voted on yet
        self.voted: dict[int, float] = {}          # frames voted on (their samples dropped)

    @classmethod
    def of(cls, params) -> "SideVote | None":
        """A vote when ``params.side_cue`` is on, else None."""
        return cls(params) if getattr(params, "side_cue", False) else None

    @staticmethod
    def sample(image: np.ndarray, mask: np.ndarray) -> EdgeSample | None:
        """The frame's :class:`EdgeSample` (working pixels; :func:`edge_sample`), cut where the image is."""
        return edge_sample(image, mask)

    def add(self, index: int, sample: EdgeSample | None) -> None:
        """Keep frame ``index``'s sample until its row is voted on."""
        if sample is not None:
            self.samples[int(index)] = sample

    def observe(self, index: int, image: np.ndarray, mask: np.ndarray) -> None:
        """Keep the frame's :class:`EdgeSample` (working pixels)."""
        self.add(index, edge_sample(image, mask))

    def _vote(self, sample: EdgeSample, joints_3d: np.ndarray, joints_2d: np.ndarray) -> float:
        """One frame's vote in [-1, 1] (0: no verdict) from its (J, 3) and working-pixel (J, 2) joints."""
        left_near = near_far(joints_3d[None])[0]
        near, far = ("l", "r") if left_near else ("r", "l")
        legs = np.stack([joints_2d[list(LEG[near])], joints_2d[list(LEG[far])]])
        if getattr(self.params, "side_cue_model", "lines") == "lines":
            r = edge_order_score(sample, legs)
            rel = None if r is None else r[1]
        else:
            from ._side_edges import model_cue  # the other cue models (it imports this module)

            rel = model_cue(sample, legs, model=self.params.side_cue_model)
        return 0.0 if rel is None else float(np.clip(rel / self.params.side_cue_saturation, -1.0, 1.0))

    def vote_row(self, row, *, to_working=None) -> None:
        """Vote on a decided one-frame row now and drop its frame's sample (the same vote
        :meth:`votes` would give it at the end)."""
        index = int(row.frame_index[0])
        s = self.samples.pop(index, None)
        if s is None or not bool(row.valid[0]):
            return
        j2 = np.asarray(row.joints_2d, np.float64)
        if to_working is not None:
            j2 = to_working(j2)
        self.voted[index] = self._vote(s, np.asarray(row.joints_3d[0]), j2[0])

    def votes(self, track, *, to_working=None) -> np.ndarray:
        """Per frame the vote in [-1, 1] (0: no verdict), (F,): the rows voted on as they came,
        the others from their kept samples."""
        v = np.zeros(len(track.valid))
        j2 = np.asarray(track.joints_2d, np.float64)
        if to_working is not None:
            j2 = to_working(j2)
        for f in np.flatnonzero(track.valid):
            index = int(track.frame_index[f])
            if index in self.voted:
                v[f] = self.voted[index]
                continue
            s = self.samples.get(index)
            if s is not None:
                v[f] = self._vote(s, np.asarray(track.joints_3d[f]), j2[f])
        return v

    def apply(self, track, *, to_working=None):
        """The track with the runs the vote exchanges exchanged; diagnostics ``side_vote`` (the
        per-frame votes) and ``side_exchanged`` (1 on exchanged frames, NaN on invalid ones).

        ``to_working`` maps the track's pixels to the samples' (working) ones (None: the same)."""
        valid = np.asarray(track.valid, bool)
        votes = self.votes(track, to_working=to_working)
        starts = crossing_starts(np.asarray(track.joints_2d, np.float64), valid, np.asarray(track.frame_index))
        ex = side_vote(votes, valid, starts, threshold=self.params.side_cue_threshold * float(track.fps),
                       agreement=self.params.side_cue_agreement)
        j3, j2 = np.array(track.joints_3d, np.float64), np.array(track.joints_2d, np.float64)
        if ex.any():
            n3, n2 = exchange_sides(j3[ex], j2[ex], arms=self.params.side_cue_arms)
            j3[ex], j2[ex] = n3, n2
        diag = dict(track.diagnostics)
        diag["side_vote"] = np.where(valid, votes, np.nan)
        diag["side_exchanged"] = np.where(valid, ex.astype(np.float64), np.nan)
        self.samples.clear()
        self.voted.clear()
        return replace(track, joints_3d=j3, joints_2d=j2, diagnostics=diag)
