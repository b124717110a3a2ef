"""Depth-order side vote (plugins/chaining/_side_cue.py) on tiny drawn profile walkers."""

import cv2
import numpy as np
import pytest

from recogpose_core import HUMANEVA_JOINTS, PoseTrack
from recogpose_plugins.chaining._side_cue import (
    LEG, SideCueParams, SideVote, crossing_starts, edge_order_score, edge_sample, exchange_sides, side_vote)

J = {n: i for i, n in enumerate(HUMANEVA_JOINTS)}
S, TX, TY = 1.0, 150.0, 110.0  # orthographic registration: u = TX + S x, v = TY - S y


def _pose(phase: float) -> np.ndarray:
    """A profile walker (facing image-left, the left hip nearer the camera), cm, pelvis-relative;
    ``phase`` in [-1, 1]: the left ankle this far forward (image-left) of the hip, times 12 cm."""
    p = np.zeros((15, 3))
    p[J["thorax"]] = (0, 45, 0)
    p[J["head"]] = (0, 75, 0)
    for s, z in (("l", 9.0), ("r", -9.0)):
        k = 1.0 if s == "l" else -1.0
        p[J[f"{s}_shoulder"]] = (0, 45, z)
        p[J[f"{s}_elbow"]] = (-6 * k * phase, 20, z)
        p[J[f"{s}_wrist"]] = (-10 * k * phase, 0, z)
        p[J[f"{s}_hip"]] = (0, 0, z)
        p[J[f"{s}_knee"]] = (-6 * k * phase, -40, z)
        p[J[f"{s}_ankle"]] = (-12 * k * phase, -80, z)
    return p


def _image(j3: np.ndarray, *, near: str) -> tuple[np.ndarray, np.ndarray]:
    """The walker drawn: torso and head, the far leg (grey 120) then the near leg (grey 200) over
    it, on a dark background; (image BGR, mask)."""
    j2 = _project(j3)
    img = np.full((220, 300), 40, np.uint8)
    mask = np.zeros((220, 300), np.uint8)
    thick = 12  # about 0.07 of the silhouette's height
    for canvas, grey in ((img, None), (mask, 1)):
        pt = lambda n: tuple(int(round(v)) for v in j2[J[n]])  # noqa: E731
        cv2.line(canvas, pt("pelvis"), pt("head"), 160 if grey is None else grey, 18)
        for s in ("r", "l") if near == "l" else ("l", "r"):
            g = (200 if s == near else 120) if grey is None else grey
            cv2.line(canvas, pt(f"{s}_hip"), pt(f"{s}_knee"), g, thick)
            cv2.line(canvas, pt(f"{s}_knee"), pt(f"{s}_ankle"), g, thick)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), mask.astype(bool)


def _project(j3: np.ndarray) -> np.ndarray:
    return np.stack([TX + S * j3[..., 0], TY - S * j3[..., 1]], axis=-1)


def _legs(j2, first, second):
    return np.stack([j2[list(LEG[first])], j2[list(LEG[second])]])


def test_edge_order_score_finds_the_leg_drawn_in_front():
    j3 = _pose(0.35)  # the legs close: their bands overlap along the shins
    j2 = _project(j3)
    for near in ("l", "r"):
        img, mask = _image(j3, near=near)
        s = edge_sample(img, mask)
        far = "r" if near == "l" else "l"
        a = edge_order_score(s, _legs(j2, near, far))
        b = edge_order_score(s, _legs(j2, far, near))
        assert a is not None and b is not None
        assert a[0] > 0 and a[1] > 0.3, a
        assert b[0] == -a[0] and b[1] == -a[1] and b[2] == a[2]


def test_edge_sample_crop_keeps_the_frame_gradients():
    j3 = _pose(0.35)
    img, mask = _image(j3, near="l")
    s = edge_sample(img, mask)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    x0, y0 = s.origin
    h, w = s.mask.shape
    np.testing.assert_array_equal(s.grad[0], gx[y0:y0 + h, x0:x0 + w])
    assert s.height == np.ptp(np.flatnonzero(mask.any(1))) + 1
    assert edge_sample(img, np.zeros_like(mask)) is None


def test_legs_apart_give_no_verdict():
    j3 = _pose(1.0)
    j3[J["l_ankle"], 0], j3[J["r_ankle"], 0] = -40, 40  # a wide stride: the shins never overlap
    j3[J["l_knee"], 0], j3[J["r_knee"], 0] = -20, 20
    img, mask = _image(j3, near="l")
    assert edge_order_score(edge_sample(img, mask), _legs(_project(j3), "l", "r")) is None


def test_exchange_sides_mirrors_limbs_and_moves_2d_by_the_projection():
    j3 = _pose(0.5)
    j2 = _project(j3)
    n3, n2 = exchange_sides(j3[None], j2[None], arms=True)
    # the sagittal plane is z = 0: the left limbs take the right ones' x, y
    for joint in ("knee", "ankle", "elbow", "wrist"):
        np.testing.assert_allclose(n3[0, J[f"l_{joint}"], :2], j3[J[f"r_{joint}"], :2])
        np.testing.assert_allclose(n3[0, J[f"l_{joint}"], 2], j3[J[f"l_{joint}"], 2])
    np.testing.assert_allclose(n2[0], _project(n3[0]), atol=1e-9)
    legs_only = exchange_sides(j3[None], j2[None], arms=False)[0]
    np.testing.assert_array_equal(legs_only[0, J["l_wrist"]], j3[J["l_wrist"]])
    back3, back2 = exchange_sides(n3, n2)
    np.testing.assert_allclose(back3[0], j3, atol=1e-9)
    with pytest.raises(ValueError):
        exchange_sides(j3, j2)


def test_side_vote_exchanges_only_runs_with_enough_evidence():
    n = 12
    valid = np.ones(n, bool)
    starts = np.zeros(n, np.int64)
    starts[[0, 4, 8]] = (2, 1, 1)
    votes = np.array([0.5] * 4 + [-1.0] * 4 + [0.2] * 4)
    ex = side_vote(votes, valid, starts, threshold=3.0)
    np.testing.assert_array_equal(ex, [False] * 4 + [True] * 4 + [False] * 4)
    assert not side_vote(votes, valid, starts, threshold=4.5).any()  # -4 against: not enough
    # the state changes only where a unit starts: frames 2-3 against cannot go alone
    assert not side_vote(np.array([1.0] * 2 + [-1.0] * 2 + [1.0] * 8), valid, starts, threshold=1.0).any()
    # an invalid frame ends a run: each run is held at the track's naming at both its ends
    valid2 = valid.copy()
    valid2[6] = False
    s2 = starts.copy()
    s2[7] = 2
    ex2 = side_vote(np.where(valid2, -1.0, 0.0), valid2, s2, threshold=5.5)
    np.testing.assert_array_equal(ex2, [True] * 6 + [False] * 6)  # 6 against, 5 against
    # the confidence gate: a stretch whose votes are not mostly against is kept
    mixed = np.array([0.5] * 4 + [-1.0, -1.0, 1.0, -1.0] + [0.2] * 4)
    assert side_vote(mixed, valid, starts, threshold=1.0, agreement=0.7).any()
    assert not side_vote(mixed, valid, starts, threshold=1.0, agreement=0.8).any()
    with pytest.raises(ValueError):
        side_vote(votes, valid, starts, threshold=-1)
    with pytest.raises(ValueError):
        side_vote(votes, valid, starts, threshold=1.0, agreement=1.5)


def test_crossing_starts():
    j2 = np.zeros((6, 15, 2))
    j2[:, J["l_ankle"], 0] = [1, 2, -1, -2, 1, 1]
    valid = np.array([True, True, True, True, False, True])
    np.testing.assert_array_equal(crossing_starts(j2, valid, np.arange(6)), [2, 0, 1, 0, 0, 2])


def test_side_vote_repairs_a_track_whose_legs_are_named_the_wrong_way():
    """A walker whose right leg is drawn in front on every frame; the track (left hip nearer)
    has the near leg where the image's far leg is: the vote exchanges the run, and a track
    named as drawn is kept."""
    phases = np.array([0.45, 0.3, -0.3, -0.45])  # the legs overlap partly (wholly: no outline to tell), and cross
    truth = np.stack([_pose(p) for p in phases])
    frames = [_image(_pose(p), near="r") for p in phases]  # the image's near leg: the track's right
    params = SideCueParams(side_cue=True, side_cue_threshold=0.1)  # 3 whole votes at 30 fps
    for wrong in (True, False):
        j3 = truth.copy()
        if not wrong:  # the track named as drawn: its left leg where the drawn near (right) leg is
            j3 = exchange_sides(truth, _project(truth), arms=True)[0]
        track = PoseTrack(fps=30.0, frame_index=np.arange(len(phases)), valid=np.ones(len(phases), bool),
                          joints_3d=j3, joints_2d=_project(j3), facing_deg=np.full(len(phases), -90.0))
        vote = SideVote.of(params)
        for i, (img, m) in enumerate(frames):
            vote.observe(i, img, m)
        out = vote.apply(track)
        np.testing.assert_array_equal(out.diagnostics["side_exchanged"], float(wrong))
        assert (out.diagnostics["side_vote"] < 0).all() == wrong
        if wrong:
            np.testing.assert_allclose(out.joints_2d[:, J["l_ankle"]], track.joints_2d[:, J["r_ankle"]], atol=1e-6)
        else:
            np.testing.assert_array_equal(out.joints_3d, track.joints_3d)
    assert SideVote.of(SideCueParams()) is None


def test_rows_voted_as_they_are_decided_give_the_end_vote_and_keep_no_samples():
    """The pipeline votes on each row as the chain decides it and drops its sample: the applied
    track and its diagnostics are those of one vote over every kept sample at the end."""
    from recogpose_core._pipeline import track_row

    phases = np.array([0.45, 0.3, -0.3, -0.45, 0.3])
    j3 = np.stack([_pose(p) for p in phases])
    track = PoseTrack(fps=30.0, frame_index=np.arange(len(phases)), valid=np.array([1, 1, 1, 1, 0], bool),
                      joints_3d=j3, joints_2d=_project(j3), facing_deg=np.full(len(phases), -90.0))
    params = SideCueParams(side_cue=True, side_cue_threshold=0.1)
    at_end, by_row = SideVote.of(params), SideVote.of(params)
    for i, p in enumerate(phases):
        img, m = _image(_pose(p), near="r")
        at_end.observe(i, img, m)
        by_row.add(i, SideVote.sample(img, m))
    for i in range(len(phases)):
        by_row.vote_row(track_row(track, i))
    assert not by_row.samples and len(by_row.voted) == 4  # the invalid row's sample dropped unvoted
    a, b = at_end.apply(track), by_row.apply(track)
    assert a.diagnostics["side_exchanged"][0] == 1.0
    for k in ("side_vote", "side_exchanged"):
        np.testing.assert_array_equal(a.diagnostics[k], b.diagnostics[k])
    np.testing.assert_array_equal(a.joints_3d, b.joints_3d)
    np.testing.assert_array_equal(a.joints_2d, b.joints_2d)
    assert not by_row.voted  # apply ends the run
