"""Which person a track follows: foreground blobs linked into person tracklets, one chosen.

The segmenter labels everything that is not background: on real footage that is every
person in view (and what the background model could not explain). This module turns the
mask into people and picks the one a track follows, frame by frame.

Blobs
    The mask's 8-connected components, grouped when they lie within ``link_radius`` pixels
    of each other (a limb cut off by a thin gap stays with its body). Groups shorter than
    ``min_height_px`` or smaller than ``min_area_px`` are not people.
Tracklets (:class:`PersonLinker`, online, no look-ahead)
    Each frame's blobs are matched to the live tracklets by a minimum-cost assignment
    (``scipy.optimize.linear_sum_assignment``) over gated costs: the distance of the blob's
    centre from the tracklet's constant-velocity prediction, in tracklet heights, plus the
    log height ratio, plus the Bhattacharyya distance of grey-level histograms (no hue:
    greyscale video works the same). A tracklet whose predicted box lies mostly inside a blob
    matched to another one has *merged* with it (two people crossing, one occluding the
    other): both coast on their predictions and neither takes the shared blob's position, so
    they come apart again by motion and appearance. A blob lying mostly inside a matched
    tracklet's box joins it (a body split by the segmentation). A tracklet unseen for
    ``max_gap_s`` ends; one back after frames with no blob must look like it
    (``max_appearance``). Velocity comes from whichever box edge (or the centre) kept to the
    prediction, so a part splitting off does not throw it.
The target (:class:`TargetSelector`)
    Default rule (``choice`` without a point or box): the person *present longest and
    largest*: each tracklet scores the sum over its frames of its squared height as a
    fraction of the image height (about its image area, over time), tracklets present for
    less than ``min_presence_s`` never count, and the best one is the target. The decision
    for a frame is taken ``lookahead_s`` after it (frames wait in a queue), and it is final
    once a frame has been emitted on the target: from then on the track keeps to that person,
    whoever else enters, crosses or stays longer. ``--target X,Y[@F]`` / ``--target-box
    X,Y,W,H[@F]``: the person under the point (or overlapping the box most) in frame F
    (default: the first frame); frames wait until F has been seen.
Losing and re-acquiring the target (:meth:`TargetSelector._follow`)
    Tracklets born inside the target's box while it is on a blob are its parts (never another
    person to it). When its tracklet has no blob of its own, a new tracklet consistent with
    the target's model (a least-squares constant-velocity fit of its last ``ok`` frames, its
    height and grey-level histogram; gates in its heights and in seconds) takes over, for up
    to ``reacquire_s``; meanwhile the frames are ``hidden``. Causal: the same streamed and
    offline, at any working size and frame rate.

Per frame the target is ``ok`` (its blob alone, clear of the border) or the frame is invalid
with a status and a reason: ``absent`` (not in view: before it enters, after it leaves),
``hidden`` (its tracklet coasts with no blob), ``occluded`` (merged with another person) or
``partial`` (cut by the image border, split into parts by something in front of it, or
suddenly shorter from below). A split whose parts a vertical closing of ``max_split_gap`` of the
blob's height joins, within the target's extrapolated box, is a thin band lost from the mask, not
an occluder: the frame is ``ok`` with the band filled (:func:`_bridged`). An invalid frame carries
no mask, so it never carries someone else's pose.

:func:`link_people` links a whole video and returns every person (``--all-people``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Literal

import cv2
import numpy as np
from pydantic import Field

from ._errors import InputError
from ._stages import StageParams
from ._types import Frame, Mask

__all__ = [
    "TargetParams",
    "TargetChoice",
    "Blob",
    "TargetFrame",
    "PersonLinker",
    "TargetSelector",
    "People",
    "find_blobs",
    "link_people",
    "parse_target_point",
    "parse_target_box",
    "RecordedTarget",
]

_N_BINS = 16
_WHOLE = 0.8
"""A joined blob whose largest part holds less than this share of its area is split (partial);
above it the rest are detached hands or feet."""


class TargetParams(StageParams):
    """How blobs become people and which person a track follows (``[segmenter.target]``)."""

    min_height_px: float = Field(30.0, ge=2.0, le=10000.0, description="Blobs shorter than this (pixels of the video; at a working size, scaled with it, at least 2) are not people (people from about 60 px tall are tracked).")
    min_area_px: int = Field(150, ge=1, le=10_000_000, description="Blobs with fewer foreground pixels (pixels of the video; at a working size, scaled with its area) are not people.")
    min_height_fraction: float = Field(0.85, ge=0.0, le=1.0, description="The followed person's blob suddenly shorter from below than this fraction of their height extrapolated from their last ok frames (about 0.5 s; a steady trend, as walking away, is followed), its top where theirs is, has lost the legs or feet from the mask (against a background of their colour): status partial; 0: off.")
    shrink_s: float = Field(1.0, ge=0.0, le=60.0, description="A followed person shorter (min_height_fraction) for longer than this (seconds) has really changed height (sat down, crouched): their new height is taken.")
    link_radius: float = Field(0.006, ge=0.0, le=0.1, description="Components closer than this fraction of the image height (at least 2 px) are one blob.")
    border_margin_px: int = Field(2, ge=0, le=100, description="A person whose blob comes this close to the image border is cut by it (status partial).")
    max_gap_s: float = Field(1.0, ge=0.0, le=60.0, description="A tracklet unseen this long (seconds) ends.")
    min_presence_s: float = Field(0.2, ge=0.0, le=60.0, description="Tracklets present less long (seconds) are never the target nor a person of --all-people.")
    lookahead_s: float = Field(3.0, ge=0.0, le=600.0, description="Default rule: the target is chosen this long (seconds) after each frame; frames are held meanwhile (memory: this many frames).")
    max_distance: float = Field(0.75, gt=0.0, le=10.0, description="Linking gate: largest distance of a blob's centre from a tracklet's prediction, in tracklet heights (grows by gate_growth per second unseen).")
    gate_growth: float = Field(1.0, ge=0.0, le=10.0, description="The linking gate max_distance grows by this many tracklet heights per second a tracklet (or a lost target) is unseen (its prediction's uncertainty; per second, so the same at any frame rate).")
    max_height_ratio: float = Field(1.6, gt=1.0, le=10.0, description="Linking gate: largest ratio of a blob's height to a tracklet's (either way).")
    appearance_weight: float = Field(0.5, ge=0.0, le=10.0, description="Weight of the grey-level histogram distance in the linking cost.")
    # the target lost and found again (TargetSelector)
    reacquire_s: float = Field(2.0, ge=0.0, le=60.0, description="A target lost (no blob of its own: a flash, an occlusion, a segmentation drop-out) is taken back on a new tracklet consistent with it for this long (seconds) after its last ok frame; 0: never (the target stays lost).")
    max_appearance: float = Field(0.35, ge=0.0, le=1.0, description="Appearance gate of a tracklet unseen for a frame or more (linking) and of a lost target (re-acquisition): largest Bhattacharyya distance of the blob's grey-level histogram from theirs (someone else stepping in where they were lost is not them).")
    # --all-people (link_people): which tracklets are people, and which are one person
    min_seen_fraction: float = Field(0.5, ge=0.0, le=1.0, description="--all-people: a tracklet with a blob in fewer of the frames from its first to its last sighting comes and goes (a flicker, a flare, a swaying branch): not a person.")
    min_aspect: float = Field(0.5, ge=0.0, le=10.0, description="--all-people: a tracklet whose median blob height / width is below this is not person-shaped (a flare streak, a strip of grass).")
    fragment_height_ratio: float = Field(0.6, gt=0.0, le=1.0, description="--all-people: a tracklet at most this fraction of another's height that stays near it (fragment_distance) is a part or the shadow of that person.")
    fragment_distance: float = Field(1.5, ge=0.0, le=10.0, description="--all-people: 'near' for fragments: centres within this many of the larger person's heights.")
    fragment_fraction: float = Field(0.8, gt=0.0, le=1.0, description="--all-people: a tracklet near (or sharing the blob of) a larger person in at least this fraction of its sightings is a fragment of that person.")
    stitch_distance: float = Field(2.0, ge=0.0, le=20.0, description="--all-people: a tracklet starting within max_gap_s after another ended, within this many of its heights of its last centre (height within stitch_height_ratio), continues it.")
    stitch_height_ratio: float = Field(2.0, gt=1.0, le=10.0, description="--all-people: largest height ratio (either way) of two tracklets stitched into one person (a body seen cut at the waist, then whole).")
    max_split_gap: float = Field(0.0, ge=0.0, le=0.5, description="A target blob split into parts (partial) whose parts a vertical closing of this fraction of its height joins into one (a thin horizontal gap in the mask, as a band of clothing the colour of the background; not an occluder in front, which cuts the body side by side or hides more), and which lies within the target's box extrapolated from its last ok frames, is ok, the gap bridged in its mask; 0: every split is partial.")
    min_whole_s: float = Field(0.5, ge=0.0, le=60.0, description="--all-people: a person whole in view (status ok) less long than this (seconds) is left out: its track would have next to no valid frame.")


@dataclass(frozen=True)
class TargetChoice:
    """Which person to follow: the default rule, or the person at a point or box in a frame.

    Attributes
    ----------
    point : (x, y) or None
        Image coordinates (pixels) of a point on the person.
    box : (x, y, w, h) or None
        A box around the person (pixels).
    frame : int or None
        Frame index of the point or box (default: the first frame).
    """

    point: tuple[float, float] | None = None
    box: tuple[float, float, float, float] | None = None
    frame: int | None = None

    def __post_init__(self):
        if self.point is not None and self.box is not None:
            raise ValueError("give a target point or a target box, not both")
        if self.box is not None and (self.box[2] <= 0 or self.box[3] <= 0):
            raise ValueError(f"target box width and height must be positive, got {self.box}")
        if self.frame is not None and self.frame < 0:
            raise ValueError(f"target frame must be >= 0, got {self.frame}")

    @property
    def auto(self) -> bool:
        """True for the default rule."""
        return self.point is None and self.box is None

    def describe(self) -> str:
        at = "" if self.frame is None else f"@{self.frame}"
        if self.point is not None:
            return f"--target {self.point[0]:g},{self.point[1]:g}{at}"
        if self.box is not None:
            return "--target-box " + ",".join(f"{v:g}" for v in self.box) + at
        return "the default rule"


def _parse_numbers(text: str, n: int, what: str) -> tuple[tuple[float, ...], int | None]:
    body, _, at = str(text).partition("@")
    parts = body.split(",")
    try:
        values = tuple(float(p) for p in parts)
        frame = None if not at else int(at)
    except ValueError:
        values, frame = (), None
    if len(values) != n or not all(math.isfinite(v) for v in values) or (frame is not None and frame < 0):
        form = {2: "X,Y", 4: "X,Y,W,H"}[n]
        raise ValueError(f"{what} must be {form} or {form}@FRAME (pixels, frame index >= 0), got {text!r}")
    return values, frame


def parse_target_point(text: str) -> TargetChoice:
    """``"X,Y"`` or ``"X,Y@FRAME"`` -> :class:`TargetChoice` (ValueError on anything else)."""
    (x, y), frame = _parse_numbers(text, 2, "--target")
    return TargetChoice(point=(x, y), frame=frame)


def parse_target_box(text: str) -> TargetChoice:
    """``"X,Y,W,H"`` or ``"X,Y,W,H@FRAME"`` -> :class:`TargetChoice` (ValueError on anything else)."""
    box, frame = _parse_numbers(text, 4, "--target-box")
    if box[2] <= 0 or box[3] <= 0:
        raise ValueError(f"--target-box width and height must be positive, got {text!r}")
    return TargetChoice(box=box, frame=frame)


@dataclass(frozen=True)
class Blob:
    """One person candidate in one frame.

    Attributes
    ----------
    bbox : (x0, y0, x1, y1)
        Half-open bounding box of its foreground pixels.
    crop : ndarray of shape (y1 - y0, x1 - x0), bool
        Its foreground pixels inside ``bbox``.
    area : int
    hist : ndarray of shape (16,), float32
        Grey-level histogram of the frame under ``crop``, summing to 1.
    border : str
        The image borders it touches (``"left"``, ``"right"``, ``"top"``, ``"bottom"``,
        comma-separated), ``""`` when clear of them.
    parts : int
        Blobs joined into this one by the linker (1: found whole; more: split by an occluder
        in front of the person or by a wide gap in the mask).
    main_fraction : float
        Share of ``area`` in the largest of those parts (1 when found whole).
    bridged : bool
        Split, and joined again by closing a thin horizontal gap (``max_split_gap``): ``crop``
        holds the bridged pixels, ``main_fraction`` stays the split's.
    """

    bbox: tuple[int, int, int, int]
    crop: np.ndarray
    area: int
    hist: np.ndarray
    border: str
    parts: int = 1
    main_fraction: float = 1.0
    bridged: bool = False

    @property
    def height(self) -> int:
        return self.bbox[3] - self.bbox[1]

    @property
    def centre(self) -> np.ndarray:
        x0, y0, x1, y1 = self.bbox
        return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])

    def paste(self, shape: tuple[int, int], into: np.ndarray | None = None) -> np.ndarray:
        """The blob as a full-frame (H, W) bool mask (or OR-ed into ``into``)."""
        out = np.zeros(shape, bool) if into is None else into
        x0, y0, x1, y1 = self.bbox
        out[y0:y1, x0:x1] |= self.crop
        return out

    def contains(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.bbox
        return x0 <= x < x1 and y0 <= y < y1


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def find_blobs(mask: np.ndarray, image: np.ndarray | None = None, *, params: TargetParams | None = None) -> list[Blob]:
    """The person candidates of one mask (module docstring: Blobs).

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool
    image : ndarray of shape (H, W, 3) or (H, W), uint8, optional
        The frame (BGR or grey) for the blobs' grey-level histograms (uniform without it).
    params : TargetParams, optional, keyword-only

    Returns
    -------
    list of Blob
        Largest first.
    """
    p = params or TargetParams()
    mask = np.asarray(mask, bool)
    if mask.ndim != 2:
        raise ValueError(f"find_blobs needs an (H, W) mask, got {mask.shape}")
    h, w = mask.shape
    if not mask.any():
        return []
    m8 = mask.view(np.uint8)
    r = max(2, int(round(p.link_radius * h))) if p.link_radius > 0 else 0
    grouped = cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)) if r else m8
    n, labels, stats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
    grey = None if image is None else _grey(image)
    blobs = []
    margin = p.border_margin_px
    for g in range(1, n):
        gx, gy, gw, gh, _ = stats[g]
        if gh - 2 * r < p.min_height_px:
            continue
        crop = (labels[gy:gy + gh, gx:gx + gw] == g) & mask[gy:gy + gh, gx:gx + gw]
        rows, cols = np.flatnonzero(crop.any(axis=1)), np.flatnonzero(crop.any(axis=0))
        y0, y1, x0, x1 = gy + rows[0], gy + rows[-1] + 1, gx + cols[0], gx + cols[-1] + 1
        crop = crop[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        area = int(crop.sum())
        if y1 - y0 < p.min_height_px or area < p.min_area_px:
            continue
        if grey is None:
            hist = np.full(_N_BINS, 1.0 / _N_BINS, np.float32)
        else:
            vals = grey[y0:y1, x0:x1][crop]
            hist = np.bincount(vals >> 4, minlength=_N_BINS).astype(np.float32) / np.float32(area)
        sides = [name for name, near in (("left", x0 <= margin), ("right", x1 >= w - margin),
                                         ("top", y0 <= margin), ("bottom", y1 >= h - margin)) if near]
        blobs.append(Blob(bbox=(int(x0), int(y0), int(x1), int(y1)), crop=crop, area=area, hist=hist,
                          border=",".join(sides)))
    blobs.sort(key=lambda b: -b.area)
    return blobs


@dataclass
class _Tracklet:
    id: int
    centre: np.ndarray
    velocity: np.ndarray
    height: float
    width: float
    hist: np.ndarray
    first: int
    last_seen: int
    n_seen: int = 0
    score: float = 0.0
    ended: bool = False
    border: str = ""
    last_blob: int = -1  # the last frame it was on a blob (its own or a shared one)

    def predicted(self, index: int) -> np.ndarray:
        return self.centre + self.velocity * (index - self.last_seen)

    def predicted_box(self, index: int) -> tuple[float, float, float, float]:
        cx, cy = self.predicted(index)
        return cx - self.width / 2, cy - self.height / 2, cx + self.width / 2, cy + self.height / 2


def _appearance(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya distance ``sqrt(1 - sum(sqrt(a * b)))`` of two (16,) grey-level
    histograms summing to 1: 0 for the same, 1 for disjoint."""
    return math.sqrt(max(0.0, 1.0 - float(np.sum(np.sqrt(a * b)))))


def _inside_fraction(box, bbox) -> float:
    """Fraction of ``box``'s area inside ``bbox`` (both (x0, y0, x1, y1))."""
    ix = max(0.0, min(box[2], bbox[2]) - max(box[0], bbox[0]))
    iy = max(0.0, min(box[3], bbox[3]) - max(box[1], bbox[1]))
    a = max(1e-9, (box[2] - box[0]) * (box[3] - box[1]))
    return ix * iy / a


@dataclass(frozen=True)
class FrameLinks:
    """The linking of one frame.

    Attributes
    ----------
    index : int
    blobs : list of Blob
    owner : dict of int to int
        Tracklet id -> index into ``blobs`` of the blob it is on (shared blobs included).
    state : dict of int to str
        Tracklet id -> ``"seen"`` (its own blob), ``"merged"`` (a blob shared with another
        tracklet), ``"coasting"`` (no blob) or ``"left"`` (no blob, last seen at the image
        border), for every live tracklet.
    shape : (H, W)
    """

    index: int
    blobs: list
    owner: dict
    state: dict
    shape: tuple


class PersonLinker:
    """Links each frame's blobs to person tracklets (online; module docstring: Tracklets).

    Parameters
    ----------
    params : TargetParams
    fps : float
    """

    def __init__(self, params: TargetParams, *, fps: float):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.params = params
        self.fps = float(fps)
        self.max_gap = max(1, int(round(params.max_gap_s * fps)))
        self.tracklets: dict[int, _Tracklet] = {}
        self._next = 1

    def _cost(self, t: _Tracklet, b: Blob, index: int) -> float:
        p = self.params
        gap = index - t.last_seen
        d = float(np.linalg.norm(b.centre - t.predicted(index))) / max(t.height, 1.0)
        ratio = abs(math.log(max(b.height, 1) / max(t.height, 1.0)))
        if d > p.max_distance + p.gate_growth * (gap - 1) / self.fps or ratio > math.log(p.max_height_ratio):
            return math.inf
        app = _appearance(t.hist, b.hist)
        if index - max(t.last_blob, t.last_seen) > 1 and app > p.max_appearance:
            return math.inf  # back after frames with no blob at all, but not looking like them
        return d + ratio + p.appearance_weight * app

    def update(self, index: int, mask: np.ndarray, image: np.ndarray | None = None) -> FrameLinks:
        """Link one frame (frames in increasing index order).

        Parameters
        ----------
        index : int
        mask : ndarray of shape (H, W), bool
        image : ndarray (H, W, 3) or (H, W), uint8, optional

        Returns
        -------
        FrameLinks
        """
        from scipy.optimize import linear_sum_assignment

        h_img = mask.shape[0]
        blobs = find_blobs(mask, image, params=self.params)
        live = [t for t in self.tracklets.values() if not t.ended]
        owner: dict[int, int] = {}
        if live and blobs:
            cost = np.array([[self._cost(t, b, index) for b in blobs] for t in live])
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
            for r, c in zip(rows, cols):
                if np.isfinite(cost[r, c]):
                    owner[live[r].id] = int(c)
        claimed = set(owner.values())
        assigned = set(owner)  # matched by the gated assignment (of about the blob's size)
        # a tracklet whose predicted box lies mostly inside a claimed blob has merged with it
        for t in live:
            if t.id in owner:
                continue
            box = t.predicted_box(index)
            best, frac = None, 0.5
            for j in claimed:
                f = _inside_fraction(box, blobs[j].bbox)
                if f > frac:
                    best, frac = j, f
            if best is not None:
                owner[t.id] = best
        by_blob: dict[int, list[int]] = {}
        for tid, j in owner.items():
            by_blob.setdefault(j, []).append(tid)
        # several tracklets on one blob: a fragment (a part of a person seen apart for a while:
        # inside the main tracklet's box, and much shorter or too young to count) is absorbed
        # and ends; two real people share the blob (occlusion) and coast until they come apart
        young = self.params.min_presence_s * self.fps
        for j, ids in list(by_blob.items()):
            if len(ids) < 2:
                continue
            main = max(ids, key=lambda i: (self.tracklets[i].height * (1.0 if self.tracklets[i].n_seen >= young else 0.5),
                                           self.tracklets[i].n_seen))
            tm = self.tracklets[main]
            # the main tracklet matched the blob itself: the blob is where it is now (its own
            # prediction is stale after frames with a broken blob); else its predicted box
            around = blobs[j].bbox if main in assigned else tm.predicted_box(index)
            keep = [main]
            for i in ids:
                if i == main:
                    continue
                t = self.tracklets[i]
                if (t.height < 0.6 * tm.height or t.n_seen < young) and _inside_fraction(t.predicted_box(index), around) >= 0.8:
                    t.ended = True
                    del owner[i]
                else:
                    keep.append(i)
            by_blob[j] = keep
        shared = {tid for ids in by_blob.values() if len(ids) > 1 for tid in ids}
        # an unclaimed blob beside or inside an owned one joins it (a body split by an occluder or a gap)
        parts: dict[int, list[int]] = {}
        for j, b in enumerate(blobs):
            if j in by_blob:
                continue
            for tid, jo in owner.items():
                if tid not in shared and _joins(b, blobs[jo], self.tracklets[tid].height):
                    parts.setdefault(jo, []).append(j)
                    break
        if parts:
            blobs, owner = _join_parts(blobs, owner, parts, mask.shape)
        state: dict[int, str] = {}
        for t in live:
            if t.ended:  # absorbed as a fragment this frame
                continue
            if t.id not in owner:
                state[t.id] = "left" if t.border else "coasting"
                if index - t.last_seen > self.max_gap:
                    t.ended = True
                continue
            b = blobs[owner[t.id]]
            t.last_blob = index
            if t.id in shared:
                state[t.id] = "merged"
                if index - t.last_seen > self.max_gap:
                    t.ended = True  # merged too long: no longer followed apart
                t.n_seen += 1
                t.score += (t.height / h_img) ** 2
                continue  # coasts on its prediction: the shared blob's centre is no one's
            state[t.id] = "seen"
            gap = index - t.last_seen
            t.velocity = 0.5 * t.velocity + 0.5 * _displacement(t, b, gap) / max(gap, 1)
            t.centre = b.centre
            t.height, t.width = float(b.height), float(b.bbox[2] - b.bbox[0])
            t.hist = 0.8 * t.hist + 0.2 * b.hist
            t.last_seen = index
            t.border = b.border
            t.n_seen += 1
            t.score += (b.height / h_img) ** 2
        owned = set(owner.values())
        for j, b in enumerate(blobs):
            if j in owned:
                continue
            t = _Tracklet(id=self._next, centre=b.centre, velocity=np.zeros(2), height=float(b.height),
                          width=float(b.bbox[2] - b.bbox[0]), hist=b.hist.copy(), first=index, last_seen=index,
                          n_seen=1, score=(b.height / h_img) ** 2, border=b.border)
            self.tracklets[t.id] = t
            self._next += 1
            owner[t.id] = j
            state[t.id] = "seen"
        return FrameLinks(index=index, blobs=blobs, owner=owner, state=state, shape=mask.shape)

    def presence_frames(self, tid: int) -> int:
        return self.tracklets[tid].n_seen

    def eligible(self, tid: int) -> bool:
        """Present at least ``min_presence_s``."""
        return self.tracklets[tid].n_seen >= self.params.min_presence_s * self.fps

    def best(self) -> int | None:
        """The default rule's person so far: the eligible tracklet of the largest score."""
        cands = [t for t in self.tracklets.values() if self.eligible(t.id)]
        if not cands:
            return None
        return max(cands, key=lambda t: (t.score, t.n_seen, -t.id)).id


def _displacement(t: _Tracklet, b: Blob, gap: int) -> np.ndarray:
    """How far tracklet ``t`` moved to blob ``b``: per axis, of the displacements of the box's
    two edges and of its centre, the one nearest the constant-velocity prediction.

    A blob whose shape changes (a foot split off, an arm raised, a shadow joining) moves one
    edge and not the other; the box centre then jumps by half the change while the person does
    not. The edge that kept to the prediction follows the body; for a rigid shift all three agree.

    Returns
    -------
    ndarray of shape (2,)
        ``(dx, dy)`` in pixels over the ``gap`` frames since ``t.last_seen``.
    """
    x0, y0, x1, y1 = b.bbox
    old = t.centre - np.array([t.width, t.height]) / 2.0, t.centre + np.array([t.width, t.height]) / 2.0
    lo = np.array([x0, y0], np.float64) - old[0]
    hi = np.array([x1, y1], np.float64) - old[1]
    cand = np.stack([lo, hi, (lo + hi) / 2.0])          # (3, 2): edge, edge, centre
    want = t.velocity * max(gap, 1)
    return cand[np.argmin(np.abs(cand - want), axis=0), [0, 1]]


def _joins(part: Blob, body: Blob, height: float) -> bool:
    """Whether ``part`` belongs to the person whose blob is ``body`` (``height``: theirs, px).

    It must lie in the same rows (vertical overlap >= 60 % of its height) or under the body's
    columns, within a third of a body height horizontally, and the two together no wider than
    a body height (a post or a trunk in front of a person; two people side by side each keep
    their own blob, as each is claimed by its own tracklet first).
    """
    px0, py0, px1, py1 = part.bbox
    bx0, by0, bx1, by1 = body.bbox
    rows = max(0, min(py1, by1) - max(py0, by0)) >= 0.6 * (py1 - py0)
    cols = max(0, min(px1, bx1) - max(px0, bx0)) >= 0.6 * (px1 - px0)
    gap = max(0, max(px0, bx0) - min(px1, bx1))
    wide = max(px1, bx1) - min(px0, bx0)
    tall = max(py1, by1) - min(py0, by0)
    return (rows or cols) and gap <= height / 3.0 and wide <= height and tall <= 1.25 * height


def _join_parts(blobs, owner, parts, shape):
    """Blobs ``parts[j]`` merged into blob ``j``; indices renumbered."""
    new: list[Blob] = []
    remap: dict[int, int] = {}
    absorbed = {k for ks in parts.values() for k in ks}
    h, w = shape
    for j, b in enumerate(blobs):
        if j in absorbed:
            continue
        if j in parts:
            members = [b] + [blobs[k] for k in parts[j]]
            x0 = min(m.bbox[0] for m in members)
            y0 = min(m.bbox[1] for m in members)
            x1 = max(m.bbox[2] for m in members)
            y1 = max(m.bbox[3] for m in members)
            crop = np.zeros((y1 - y0, x1 - x0), bool)
            for m in members:
                crop[m.bbox[1] - y0:m.bbox[3] - y0, m.bbox[0] - x0:m.bbox[2] - x0] |= m.crop
            area = int(sum(m.area for m in members))
            hist = sum(m.hist * m.area for m in members) / np.float32(area)
            sides = sorted({s for m in members for s in m.border.split(",") if s})
            b = Blob(bbox=(x0, y0, x1, y1), crop=crop, area=area, hist=hist.astype(np.float32), border=",".join(sides),
                     parts=sum(m.parts for m in members),
                     main_fraction=max(m.area * m.main_fraction for m in members) / max(area, 1))
        remap[j] = len(new)
        new.append(b)
    return new, {tid: remap[j] for tid, j in owner.items()}


@dataclass(frozen=True)
class TargetFrame:
    """The target in one frame.

    Attributes
    ----------
    index : int
    blob : Blob or None
        The target's blob when ``status == "ok"``; None otherwise.
    shape : (H, W)
        The frame's size.
    status : str
        ``"ok"``, ``"absent"``, ``"hidden"``, ``"occluded"`` or ``"partial"``.
    reason : str
        What the status means for this frame (empty for ``ok``).
    person : int or None
        The tracklet id of the target (None before one is chosen).
    """

    index: int
    blob: Blob | None
    shape: tuple
    status: str
    reason: str = ""
    person: int | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def mask(self) -> np.ndarray:
        """The target's pixels, (H, W) bool (all False when the frame is invalid)."""
        return np.zeros(self.shape, bool) if self.blob is None else self.blob.paste(self.shape)


def target_frame(links: FrameLinks, tid: int | None, *, ignore: frozenset = frozenset(),
                 thin_gap: float = 0.0) -> TargetFrame:
    """The status and mask of tracklet ``tid`` in one linked frame.

    ``ignore``: tracklets that do not count as other people where they share ``tid``'s blob
    (:func:`link_people`: fragments, junk, and the person's own earlier tracklets).
    ``thin_gap``: ``max_split_gap`` (:func:`_bridged`; 0: a split blob is partial).
    """
    if tid is None:
        return TargetFrame(links.index, None, links.shape, "absent", "no person chosen yet (no one in view long enough)")
    st = links.state.get(tid)
    if st is None:
        return TargetFrame(links.index, None, links.shape, "absent", "the target is not in view", tid)
    if st == "left":
        return TargetFrame(links.index, None, links.shape, "absent", "the target has left the view", tid)
    if st == "coasting":
        return TargetFrame(links.index, None, links.shape, "hidden", "the target has no foreground blob (hidden or lost)", tid)
    b = links.blobs[links.owner[tid]]
    others = sorted(o for o, j in links.owner.items() if j == links.owner[tid] and o != tid and o not in ignore)
    if st == "merged" and others:
        return TargetFrame(links.index, None, links.shape, "occluded",
                           "the target overlaps person " + ",".join(map(str, others)), tid)
    if b.border:
        return TargetFrame(links.index, None, links.shape, "partial", f"the target is cut by the {b.border} image border", tid)
    if b.main_fraction < _WHOLE:
        whole = _bridged(b, thin_gap)
        if whole is None:
            return _split(links.index, links.shape, b, tid)
        b = whole
    return TargetFrame(links.index, b, links.shape, "ok", "", tid)


def _split(index: int, shape: tuple, b: Blob, tid: int | None) -> TargetFrame:
    return TargetFrame(index, None, shape, "partial",
                       f"the target is split into {b.parts} parts (an occluder in front, or a gap in the mask)", tid)


def _bridged(b: Blob, gap: float) -> Blob | None:
    """Blob ``b`` (split into parts) with its thin horizontal gaps closed, or None.

    A vertical closing (a line of ``gap`` times the blob's height, rounded down, plus one pixel) fills
    the rows missing between a part and the part above or below it in the same columns: a band of the
    mask lost across the body (clothing of the background's colour). The blob is whole again
    when the closed mask's largest 8-connected component holds at least ``_WHOLE`` of its
    pixels (as a blob found whole); an occluder in front (a post, a passer-by) cuts the body
    side by side, or hides more than the gap, and leaves it split.

    Parameters
    ----------
    b : Blob
    gap : float
        Largest gap, fraction of the blob's height (0: None).

    Returns
    -------
    Blob or None
        ``crop`` of shape ``b.crop.shape`` with the gaps filled, ``bridged`` True.
    """
    k = int(math.floor(gap * b.height))  # the closing fills runs of up to k missing rows
    if k < 1:
        return None
    line = np.ones((k + 1, 1), np.uint8)
    grown = cv2.dilate(np.pad(b.crop.view(np.uint8), ((k, k), (0, 0))), line, anchor=(0, 0))
    closed = cv2.erode(grown, line, anchor=(0, k))[k:-k]  # the reflected line: a closing, unshifted
    _, _, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if not len(areas) or areas.max() < _WHOLE * areas.sum():
        return None
    crop = closed.astype(bool)
    return Blob(bbox=b.bbox, crop=crop, area=int(crop.sum()), hist=b.hist, border=b.border, parts=b.parts,
                main_fraction=b.main_fraction, bridged=True)


class _TargetModel:
    """The followed person from their last ``ok`` frames (about 0.5 s of them): a least-squares
    constant-velocity fit of the box centre, the median height and width, and a running
    grey-level histogram. Everything is in the target's own heights and in seconds, so it
    holds at any frame size and rate."""

    def __init__(self, *, fps: float, window_s: float = 0.5):
        n = max(3, int(round(window_s * fps)))
        self.index: deque = deque(maxlen=n)
        self.centre: deque = deque(maxlen=n)
        self.height: deque = deque(maxlen=n)
        self.width: deque = deque(maxlen=n)
        self.top: deque = deque(maxlen=n)
        self.hist: np.ndarray | None = None
        self.last_ok = -1

    def add(self, tf: TargetFrame) -> None:
        b = tf.blob
        self.index.append(tf.index)
        self.centre.append(b.centre)
        self.height.append(float(b.height))
        self.width.append(float(b.bbox[2] - b.bbox[0]))
        self.top.append(float(b.bbox[1]))
        self.hist = b.hist.copy() if self.hist is None else 0.8 * self.hist + 0.2 * b.hist
        self.last_ok = tf.index

    def predict(self, index: int) -> tuple[np.ndarray, float, float]:
        """Centre (2,), height and width of the target extrapolated to frame ``index``."""
        t = np.asarray(self.index, np.float64)
        c = np.asarray(self.centre, np.float64)
        if len(t) >= 2 and t[-1] > t[0]:
            tm = t.mean()
            v = ((t - tm)[:, None] * (c - c.mean(axis=0))).sum(axis=0) / float(((t - tm) ** 2).sum())
            at = c.mean(axis=0) + v * (index - tm)
        else:
            at = c[-1]
        return at, float(np.median(self.height)), float(np.median(self.width))

    def height_at(self, index: int) -> tuple[float, float]:
        """The target's height and box top extrapolated to frame ``index``: least-squares lines
        through the logarithms of its last heights and through its last tops (a person walking
        toward or away from the camera changes both steadily), the medians where they span a
        single frame."""
        return (float(np.exp(_line_at(self.index, np.log(np.maximum(np.asarray(self.height, np.float64), 1.0)), index))),
                _line_at(self.index, np.asarray(self.top, np.float64), index))


def _within(m: _TargetModel, tf: TargetFrame) -> bool:
    """Whether ``tf``'s blob lies within the target's box extrapolated from its last ok frames
    (:meth:`_TargetModel.predict`; grown by a quarter of its height on every side, as for its
    parts), at least 90 % of the blob's box."""
    c, h, w = m.predict(tf.index)
    g = 0.25 * h
    box = (c[0] - w / 2 - g, c[1] - h / 2 - g, c[0] + w / 2 + g, c[1] + h / 2 + g)
    return _inside_fraction(tf.blob.bbox, box) >= 0.9


def _line_at(frames, values: np.ndarray, index: int) -> float:
    """A least-squares line through ``values`` at the last ``len(values)`` of ``frames``, at ``index``."""
    t = np.asarray(frames, np.float64)[-len(values):]
    if len(t) < 2 or t[-1] <= t[0]:
        return float(np.median(values))
    tm = t.mean()
    slope = ((t - tm) * (values - values.mean())).sum() / float(((t - tm) ** 2).sum())
    return float(values.mean() + slope * (index - tm))


def _shrunk(m: _TargetModel, tf: TargetFrame, p: TargetParams, fps: float) -> TargetFrame | None:
    """A ``partial`` frame when the target's ok blob ``tf`` is suddenly much shorter than the
    target (``min_height_fraction`` of its height extrapolated from its last ok frames in ``m``,
    :meth:`_TargetModel.height_at`) from below: its top where the target's is (within half the
    shortfall), its bottom risen. The legs or feet are missing from the mask, and a pose
    fitted to the rest would be wrong. After ``shrink_s`` seconds of it the new height is the
    target's (the model's heights restart). None: the frame stays ok."""
    if p.min_height_fraction <= 0 or len(m.height) < min(3, m.height.maxlen):
        return None
    h, top = m.height_at(tf.index)
    slack = (1.0 - p.min_height_fraction) * h
    # shorter from below: the top kept to its place (a jump lifts it, arms coming down lower it)
    if tf.blob.height >= p.min_height_fraction * h or abs(tf.blob.bbox[1] - top) > 0.5 * slack:
        return None
    if (tf.index - m.last_ok) / fps > p.shrink_s:
        m.height.clear()
        m.top.clear()
        return None
    return TargetFrame(tf.index, None, tf.shape, "partial",
                       f"the target is {tf.blob.height} px tall against {h:.0f} px from its last ok frames "
                       "(parts of it missing from the mask)", tf.person)


def _mark_shrunk(frames: list, p: TargetParams, fps: float) -> list:
    """One person's frames (in order) with :func:`_shrunk` (and a bridged blob's :func:`_within`)
    applied, as :class:`TargetSelector` does."""
    m, out = _TargetModel(fps=fps), []
    for tf in frames:
        if tf.ok:
            if tf.blob.bridged and len(m.index) and not _within(m, tf):
                out.append(_split(tf.index, tf.shape, tf.blob, tf.person))
                continue
            short = _shrunk(m, tf, p, fps)
            if short is not None:
                out.append(short)
                continue
            m.add(tf)
        out.append(tf)
    return out


class TargetSelector:
    """Online target selection: (frame, mask) in, (frame, target) out, in order.

    Parameters
    ----------
    params : TargetParams
    fps : float
    choice : TargetChoice, optional
        Default: the default rule.

    Notes
    -----
    :meth:`select` holds frames until the target of the oldest is decided: ``lookahead_s``
    for the default rule, until the choice's frame for a point or box.
    """

    def __init__(self, params: TargetParams | None = None, *, fps: float, choice: TargetChoice | None = None):
        self.params = params or TargetParams()
        self.user_choice = choice or TargetChoice()  # in the video's pixels
        self.choice = self.user_choice               # in the pixels of the masks (:meth:`use_scale`)
        self._scale = None
        self.linker = PersonLinker(self.params, fps=fps)
        self.lookahead = int(round(self.params.lookahead_s * fps))
        self.target: int | None = None
        self._chosen = False  # a point or box choice resolved
        self._model: _TargetModel | None = None  # the target from its ok frames (re-acquisition)
        self._own: set[int] = set()   # tracklets that are the target's: its parts and its earlier tracklets
        self._chain: list[int] = []   # the target's tracklets, in turn
        self._fps = float(fps)

    def use_scale(self, scale) -> None:
        """Masks come at a working size (:class:`~recogpose_core._video.WorkingScale`): the
        user's point or box, given in the video's pixels, is mapped to it."""
        self._scale = scale
        if not scale.identity:
            # pixel sizes count the video's pixels: the same person is a person at any working size
            k = scale.working[0] / scale.original[0]
            self.linker.params = self.linker.params.model_copy(update={
                "min_height_px": max(2.0, self.params.min_height_px * k),
                "min_area_px": max(1, int(round(self.params.min_area_px * k * k)))})
        c = self.user_choice
        if scale.identity or c.auto:
            self.choice = c
        elif c.point is not None:
            x, y = scale.to_working(np.array(c.point, np.float64))
            self.choice = TargetChoice(point=(float(x), float(y)), frame=c.frame)
        else:
            x, y, w, h = c.box
            (x0, y0), (x1, y1) = scale.to_working(np.array([[x - 0.5, y - 0.5], [x + w - 0.5, y + h - 0.5]], np.float64))
            self.choice = TargetChoice(box=(float(x0 + 0.5), float(y0 + 0.5), float(x1 - x0), float(y1 - y0)), frame=c.frame)

    def _video_box(self, bbox) -> str:
        """A blob's ``(x0, y0, x1, y1)`` in working pixels as ``X,Y,W,H`` in the video's pixels."""
        x0, y0, x1, y1 = bbox
        if self._scale is not None and not self._scale.identity:
            (x0, y0), (x1, y1) = self._scale.points(np.array([[x0 - 0.5, y0 - 0.5], [x1 - 0.5, y1 - 0.5]], np.float64)) + 0.5
        return f"{x0:.0f},{y0:.0f},{x1 - x0:.0f},{y1 - y0:.0f}"

    def describe(self) -> str:
        """``"person N (how chosen)"``, or a note that no one was chosen (N: the target's first tracklet)."""
        how = self.user_choice.describe()
        if self.target is None:
            return f"no person ({how})"
        again = len(self._chain) - 1
        return f"person {self._chain[0] if self._chain else self.target} ({how}" + \
            (f"; lost and re-acquired {again} time{'s' if again > 1 else ''})" if again > 0 else ")")

    def _resolve_choice(self, links: FrameLinks) -> None:
        found = _person_at(links, self.choice)
        if found is None:
            c = self.user_choice
            where = f"point {c.point[0]:g},{c.point[1]:g}" if c.point is not None else "box " + ",".join(f"{v:g}" for v in c.box)
            people = "; ".join(self._video_box(b.bbox) for b in links.blobs) or "none"
            raise InputError(f"{c.describe()}: no person at the {where} in frame {links.index} (people there, "
                             f"as X,Y,W,H: {people})")
        self.target = found
        self._chosen = True

    def _ready(self, oldest: int, newest: int) -> bool:
        if self.choice.auto:
            return self.target is not None or newest - oldest >= self.lookahead
        return self._chosen

    def _decide(self, links: FrameLinks) -> TargetFrame:
        if self.choice.auto and self.target is None:
            best = self.linker.best()
            tf = target_frame(links, best, thin_gap=self.params.max_split_gap)
            if tf.ok:
                self.target = best  # committed: the first frame emitted on it
                self._chain = [best]
                self._model = _TargetModel(fps=self._fps)
                self._model.add(tf)
            return tf
        if self.target is None:
            return target_frame(links, None)
        if not self._chain:
            self._chain = [self.target]
        return self._follow(links)

    def _follow(self, links: FrameLinks) -> TargetFrame:
        """The committed target in one frame: its parts are no other person, and when its
        tracklet has no blob it is re-acquired on a consistent new one (module docstring)."""
        p, m = self.params, self._model
        self._own_parts(links)
        ignore = frozenset(self._own)
        tf = target_frame(links, self.target, ignore=ignore, thin_gap=p.max_split_gap)
        if tf.ok:
            if m is None:
                self._model = m = _TargetModel(fps=self._fps)
            elif tf.blob.bridged and not _within(m, tf):
                return _split(tf.index, tf.shape, tf.blob, self.target)
            elif (short := _shrunk(m, tf, p, self._fps)) is not None:
                return short
            m.add(tf)
            return tf
        if m is None or links.state.get(self.target) in ("seen", "merged"):
            return tf  # occluded or partial, or never ok yet: nothing to re-acquire
        lost_s = (links.index - m.last_ok) / self._fps
        if lost_s > p.reacquire_s:
            return TargetFrame(links.index, None, links.shape, "absent",
                               f"the target was lost after frame {m.last_ok} and not found again within "
                               f"{p.reacquire_s:g} s", self.target)
        found = self._reacquire(links, lost_s)
        if found is not None:
            self._own.add(self.target)
            self.target = found
            self._chain.append(found)
            return self._follow(links)
        if tf.status == "absent" and links.state.get(self.target) is None:
            return TargetFrame(links.index, None, links.shape, "hidden",
                               f"the target is lost (last ok frame {m.last_ok}): no blob consistent with it", self.target)
        return tf

    def _own_parts(self, links: FrameLinks) -> None:
        """Tracklets born this frame inside the target's box (grown by a quarter of its height)
        while the target is on a blob: parts of it split off by the segmentation (a foot, the
        legs, an arm), or its body found whole again beside a broken tracklet. One seen on a
        blob of its own more than a body height from the target is a person after all (someone
        who stepped out from behind the target) and is no part any more."""
        m = self._model
        if m is None or links.state.get(self.target) not in ("seen", "merged"):
            return
        c, h, w = m.predict(links.index)
        g = 0.25 * h
        box = (c[0] - w / 2 - g, c[1] - h / 2 - g, c[0] + w / 2 + g, c[1] + h / 2 + g)
        mine = links.owner.get(self.target)
        for tid, j in links.owner.items():
            t = self.linker.tracklets.get(tid)
            if t is not None and t.first == links.index and tid != self.target:
                if _inside_fraction(links.blobs[j].bbox, box) >= 0.5:
                    self._own.add(tid)
            elif tid in self._own and j != mine and links.state.get(tid) == "seen" and \
                    float(np.linalg.norm(links.blobs[j].centre - c)) > h:
                self._own.discard(tid)  # seen on its own a body height away: a person, not a part

    def _reacquire(self, links: FrameLinks, lost_s: float) -> int | None:
        """The tracklet that continues the lost target in this frame, or None.

        Candidates are on a blob of their own (or shared only with the target's parts), born
        after the target's last ok frame or one of its parts, and match the target's model:
        centre within ``max_distance + gate_growth * lost_s`` target heights of its
        least-squares constant-velocity prediction, height within ``max_height_ratio``,
        grey-level histogram within ``max_appearance`` (Bhattacharyya distance). The
        cheapest (the linker's cost) wins. A person seen apart from the target while it was
        still ok is never a candidate, so the track is not handed to them.
        """
        p, m = self.params, self._model
        c, h, _ = m.predict(links.index)
        gate = p.max_distance + p.gate_growth * lost_s
        best, best_cost = None, math.inf
        for tid, j in links.owner.items():
            t = self.linker.tracklets.get(tid)
            if t is None or tid == self.target or not (tid in self._own or t.first > m.last_ok):
                continue
            st = links.state.get(tid)
            sharing = {o for o, k in links.owner.items() if k == j and o != tid}
            if st not in ("seen", "merged") or (sharing - self._own):
                continue
            b = links.blobs[j]
            d = float(np.linalg.norm(b.centre - c)) / max(h, 1.0)
            ratio = abs(math.log(max(b.height, 1) / max(h, 1.0)))
            app = _appearance(m.hist, b.hist)
            if d > gate or ratio > math.log(p.max_height_ratio) or app > p.max_appearance:
                continue
            cost = d + ratio + p.appearance_weight * app
            if cost < best_cost:
                best, best_cost = tid, cost
        return best

    def select(self, pairs: Iterable[tuple[Frame, Mask]]) -> Iterator[tuple[Frame, Mask, TargetFrame]]:
        """The target of every frame, in order.

        Parameters
        ----------
        pairs : iterable of (Frame, Mask)
            Each frame with its segmenter mask.

        Yields
        ------
        (Frame, Mask, TargetFrame)
            The frame, its mask restricted to the target (empty when the frame is invalid)
            and the target's status.

        Raises
        ------
        InputError
            The choice's point or box holds no person in its frame, or the video ends first.
        """
        queue: deque = deque()
        for frame, mask in pairs:
            links = self.linker.update(mask.index, mask.mask, frame.image)
            queue.append((frame, mask, links))
            if not self.choice.auto and not self._chosen and mask.index >= (self.choice.frame or 0):
                self._resolve_choice(links)
            while queue and self._ready(queue[0][2].index, mask.index):
                yield self._emit(*queue.popleft())
        if queue and not self.choice.auto and not self._chosen:
            raise InputError(f"{self.user_choice.describe()}: the video ends before frame {self.choice.frame}")
        while queue:
            yield self._emit(*queue.popleft())

    def _emit(self, frame: Frame, mask: Mask, links: FrameLinks):
        tf = self._decide(links)
        out = Mask(index=mask.index, mask=tf.mask)
        return frame, out, tf


def _person_at(links: FrameLinks, choice: TargetChoice) -> int | None:
    """Tracklet id of the person under the choice's point (or overlapping its box most)."""
    best, best_key = None, None
    for tid, j in links.owner.items():
        b = links.blobs[j]
        if choice.point is not None:
            x, y = choice.point
            if not b.contains(x, y):
                continue
            xi, yi = int(x) - b.bbox[0], int(y) - b.bbox[1]
            key = (bool(b.crop[yi, xi]), -b.area)  # on its pixels first, then the smaller blob
        else:
            x, y, w, h = choice.box
            box = (x, y, x + w, y + h)
            ix = max(0.0, min(box[2], b.bbox[2]) - max(box[0], b.bbox[0]))
            iy = max(0.0, min(box[3], b.bbox[3]) - max(box[1], b.bbox[1]))
            inter = ix * iy
            union = w * h + (b.bbox[2] - b.bbox[0]) * (b.bbox[3] - b.bbox[1]) - inter
            iou = inter / max(union, 1e-9)
            if iou < 0.1:
                continue
            key = (True, iou)
        if best_key is None or key > best_key:
            best, best_key = tid, key
    return best


@dataclass(frozen=True)
class People:
    """Every person of a whole video (:func:`link_people`).

    Attributes
    ----------
    persons : list of int
        Tracklet ids of the people, by first appearance.
    frames : dict of int to list of TargetFrame
        Per person, one TargetFrame per video frame (in order).
    scores : dict of int to float
        The default rule's score of each person.
    rejected : dict of int to str
        Tracklets that are not a person of their own, with the rule that left each out
        (``"short-lived"``, ``"comes and goes"``, ``"not person-shaped"``, ``"fragment of N"``,
        ``"stitched into N"``, ``"never whole"``).
    """

    persons: list
    frames: dict
    scores: dict = field(default_factory=dict)
    rejected: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _Sightings:
    """One tracklet's frames with a blob (its own or a shared one), as arrays of shape (n,)."""

    frames: np.ndarray   # int, increasing
    centre: np.ndarray   # (n, 2)
    height: np.ndarray
    width: np.ndarray
    merged: np.ndarray   # bool: the blob is shared with another tracklet
    ok: np.ndarray       # bool: status ok (whole, alone, clear of the border)
    others: tuple        # per sighting, the tracklets sharing the blob (frozenset)

    def held(self, frames: np.ndarray, until: int):
        """Centre (k, 2), height and width (k,) at ``frames``, held at the last sighting while
        the tracklet coasts (up to frame ``until``); ``inside`` (k,) bool: within that span."""
        pos = np.clip(np.searchsorted(self.frames, frames, side="right") - 1, 0, len(self.frames) - 1)
        inside = (frames >= self.frames[0]) & (frames <= until)
        return self.centre[pos], self.height[pos], self.width[pos], inside


def _sightings(all_links: list) -> dict[int, _Sightings]:
    rows: dict[int, list] = {}
    for lk in all_links:
        shared: dict[int, list[int]] = {}
        for tid, j in lk.owner.items():
            shared.setdefault(j, []).append(tid)
        for tid, j in lk.owner.items():
            st = lk.state.get(tid)
            if st not in ("seen", "merged"):
                continue
            b = lk.blobs[j]
            ok = st == "seen" and not b.border and b.main_fraction >= _WHOLE
            rows.setdefault(tid, []).append((lk.index, *b.centre, b.height, b.bbox[2] - b.bbox[0], st == "merged", ok,
                                             frozenset(shared[j]) - {tid}))
    out = {}
    for tid, r in rows.items():
        a = np.array([x[:7] for x in r], np.float64)
        out[tid] = _Sightings(frames=a[:, 0].astype(np.int64), centre=a[:, 1:3], height=a[:, 3], width=a[:, 4],
                              merged=a[:, 5] > 0, ok=a[:, 6] > 0, others=tuple(x[7] for x in r))
    return out


def link_people(pairs: Iterable[tuple[Frame, Mask]], *, fps: float, params: TargetParams | None = None) -> People:
    """Link a whole video and return every person in it, one entry per real person.

    The whole video is known here, so the tracklets of :class:`PersonLinker` are judged over
    their whole life, in this order (each rule a param of :class:`TargetParams`; the rule that
    left a tracklet out is in ``People.rejected``). A *sighting* is a frame where the tracklet
    has a blob, its own or one shared with another person (``"seen"`` or ``"merged"``).

    1. *short-lived*: fewer than ``min_presence_s`` seconds of sightings;
    2. *comes and goes*: sightings in less than ``min_seen_fraction`` of the frames from its
       first to its last one (a flicker, a sun flare, a swaying branch, noise: a person's
       blob is there in every frame unless they are hidden);
    3. *not person-shaped*: the median height / width of its own blobs below ``min_aspect``;
    4. *fragment*: in at least ``fragment_fraction`` of its sightings it shares the blob of
       a larger remaining tracklet (taller in median, else seen longer, else older; not
       necessarily the same one all along, as a person may be seen as several tracklets in
       turn; it is named a fragment of the one it is near most often), or lies within ``fragment_distance`` of that
       one's heights while being at most ``fragment_height_ratio`` of its height (the larger
       one held at its last sighting while it coasts, up to ``max_gap_s``), or lies above or
       below it (in its columns, at least half the narrower width, across a gap of at most a
       quarter of the two together's height) while no taller: a part or the shadow of that person (legs cut off by a flare, a shadow on a wall). A small person
       who stays that close to a tall one (a child holding a hand) is dropped too: follow
       them with ``--target``;
    5. *stitched*: a tracklet whose first own blob comes within ``max_gap_s`` after another's
       last own blob (sightings on a shared blob aside), its centre within ``stitch_distance``
       of the other's heights of the other's last centre and its height within
       ``stitch_height_ratio`` of the other's (heights: the median of each one's own blobs,
       not a last blob that may be broken), continues it (a person lost for a
       moment, e.g. through a jump, a flip or a split of their blob, comes back as a new
       tracklet); each tracklet continues at most one, nearest first, in order of start;
    6. *never whole*: a person (stitched) whose frames are ``ok`` for less than
       ``min_whole_s`` seconds: always cut by the border, split or overlapping someone, so
       its track would hold next to no valid frame.

    A person's frame is ``occluded`` only where their blob is shared with another *person*
    (fragments, rejected tracklets and their own earlier tracklets do not count).

    Memory: the blobs of every frame (cropped masks), not the frames.

    Parameters
    ----------
    pairs : iterable of (Frame, Mask)
    fps : float
    params : TargetParams, optional, keyword-only

    Returns
    -------
    People
        ``frames`` of a stitched person follow each of its tracklets in turn.
    """
    p = params or TargetParams()
    linker = PersonLinker(p, fps=fps)
    all_links = [linker.update(m.index, m.mask, f.image) for f, m in pairs]
    seen = _sightings(all_links)
    gap = max(1, int(round(p.max_gap_s * fps)))
    rejected: dict[int, str] = {}
    ids = []
    for t in sorted(seen, key=lambda i: (seen[i].frames[0], i)):
        s = seen[t]
        own = ~s.merged
        if len(s.frames) < p.min_presence_s * fps:
            rejected[t] = "short-lived"
        elif len(s.frames) < p.min_seen_fraction * (s.frames[-1] - s.frames[0] + 1):
            rejected[t] = "comes and goes"
        elif own.any() and float(np.median(s.height[own] / np.maximum(s.width[own], 1.0))) < p.min_aspect:
            rejected[t] = "not person-shaped"
        else:
            ids.append(t)

    size = {t: (float(np.median(seen[t].height)), len(seen[t].frames), -t) for t in ids}

    def fragment_of(t) -> int | None:
        s = seen[t]
        near_any = np.zeros(len(s.frames), bool)  # near some larger one (a person seen as several tracklets in turn)
        best, best_n = None, 0
        for o in ids:
            so = seen[o]
            if size[o] <= size[t]:  # only a larger one (taller, else seen longer, else older)
                continue
            c, h, w, inside = so.held(s.frames, so.frames[-1] + gap)
            shares = np.array([o in x for x in s.others], bool)
            small = (s.height <= p.fragment_height_ratio * h) & (
                np.linalg.norm(s.centre - c, axis=1) <= p.fragment_distance * h)
            # above or below it, in its columns, across a gap of at most a quarter of the two together's height
            cols = np.minimum(s.centre[:, 0] + s.width / 2, c[:, 0] + w / 2) \
                - np.maximum(s.centre[:, 0] - s.width / 2, c[:, 0] - w / 2)
            rows_gap = np.abs(s.centre[:, 1] - c[:, 1]) - (s.height + h) / 2
            stacked = (s.height <= h) & (cols >= 0.5 * np.minimum(s.width, w)) & (rows_gap <= 0.25 * (s.height + h + rows_gap))
            hit = shares | (inside & (small | stacked))
            near_any |= hit
            if np.count_nonzero(hit) > best_n:
                best, best_n = o, int(np.count_nonzero(hit))
        return best if np.count_nonzero(near_any) >= p.fragment_fraction * len(s.frames) else None

    frag = {t: fragment_of(t) for t in ids}
    rejected.update({t: f"fragment of {o}" for t, o in frag.items() if o is not None})
    ids = [t for t in ids if frag[t] is None]
    nxt: dict[int, int] = {}
    prev: dict[int, int] = {}
    own = {t: np.flatnonzero(~seen[t].merged) for t in ids}  # a tracklet's frames on a blob of its own
    for b in ids:
        if not len(own[b]):
            continue
        sb, kb = seen[b], own[b][0]
        start, cb, hb = sb.frames[kb], sb.centre[kb], float(np.median(sb.height[own[b]]))
        best, best_d = None, None
        for a in ids:
            sa = seen[a]
            if a == b or a in nxt or not len(own[a]):
                continue
            ka = own[a][-1]
            if not 0 < start - sa.frames[ka] <= gap:
                continue
            ha = float(np.median(sa.height[own[a]]))  # its size over its life, not its last (maybe broken) blob
            d = float(np.linalg.norm(cb - sa.centre[ka])) / max(ha, 1.0)
            if d <= p.stitch_distance and abs(math.log(max(hb, 1.0) / max(ha, 1.0))) <= math.log(p.stitch_height_ratio) \
                    and (best_d is None or d < best_d):
                best, best_d = a, d
        if best is not None:
            nxt[best], prev[b] = b, best
    chains: list[list[int]] = []
    for t in ids:
        if t in prev:
            continue
        chain = [t]
        while chain[-1] in nxt:
            chain.append(nxt[chain[-1]])
        rejected.update({c: f"stitched into {t}" for c in chain[1:]})
        chains.append(chain)
    members = {t for c in chains for t in c}
    not_people = frozenset(set(seen) - members)
    persons, frames, scores = [], {}, {}
    for c in chains:
        ignore = not_people | frozenset(c)
        per = [target_frame(lk, c[0], ignore=ignore, thin_gap=p.max_split_gap) for lk in all_links]
        for t in c[1:]:
            first = int(seen[t].frames[own[t][0]])
            per[first:] = [target_frame(lk, t, ignore=ignore, thin_gap=p.max_split_gap) for lk in all_links[first:]]
        per = _mark_shrunk(per, p, fps)
        if sum(tf.ok for tf in per) < p.min_whole_s * fps:
            rejected[c[0]] = "never whole"
            rejected.update({t: "never whole" for t in c[1:]})
            continue
        persons.append(c[0])
        frames[c[0]] = per
        scores[c[0]] = sum(linker.tracklets[t].score for t in c)
    return People(persons=persons, frames=frames, scores=scores, rejected=rejected)


class RecordedTarget:
    """One person of :func:`link_people`, replayed: a segmenter of their masks and their statuses.

    ``track_frames(..., stages=replace(stages, segmenter=rec.segmenter()), target=rec)``
    tracks the person without segmenting the video again.

    Parameters
    ----------
    frames : list of TargetFrame
        The person's frames (``People.frames[id]``), in video order.
    label : str
        How :meth:`describe` names the person (e.g. ``"person 2"``).
    """

    def __init__(self, frames: list, *, label: str):
        self.frames = list(frames)
        self.label = label
        self._by_index = {tf.index: tf for tf in self.frames}

    def describe(self) -> str:
        return f"{self.label} (--all-people)"

    def use_scale(self, scale) -> None:
        """Nothing to map: the recorded masks are at the working size already (the pass that
        linked the people ran at it)."""

    def segmenter(self):
        """A :class:`~recogpose_core.Segmenter` yielding the person's masks (empty when invalid)."""
        return _RecordedSegmenter(self)

    def select(self, pairs: Iterable[tuple[Frame, Mask]]) -> Iterator[tuple[Frame, Mask, TargetFrame]]:
        """``(frame, mask, TargetFrame)`` of the recorded person for every frame (as :meth:`TargetSelector.select`)."""
        for frame, mask in pairs:
            tf = self._by_index.get(mask.index)
            if tf is None:
                raise InputError(f"frame {mask.index} was not linked (the video changed between the two passes?)")
            yield frame, Mask(index=mask.index, mask=tf.mask), tf


from ._stages import Segmenter  # noqa: E402  (the stage base; _stages does not import this module)


class _RecordedSegmenter(Segmenter):
    name = "recorded_person"

    def __init__(self, recorded: RecordedTarget):
        super().__init__()
        self._rec = recorded

    def segment(self, frames, *, background=None):
        for fr in frames:
            tf = self._rec._by_index.get(fr.index)
            shape = fr.image.shape[:2]
            yield Mask(index=fr.index, mask=np.zeros(shape, bool) if tf is None else tf.mask)
