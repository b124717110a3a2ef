"""The orientation cue of the side vote (plugins/chaining/_side_edges.py) on two drawn crossing legs."""

import cv2
import numpy as np
import pytest

from recogpose_plugins.chaining._side_cue import edge_sample
from recogpose_plugins.chaining._side_edges import (
    HALF_WIDTHS, fitted_half_width, occlusion_orientation_score, segment_normals)

# two legs (hip, knee, ankle), pixels: leg A straight down, leg B swinging across it below the knee
LEG_A = np.array([[100.0, 40.0], [100.0, 110.0], [100.0, 180.0]])
LEG_B = np.array([[104.0, 40.0], [96.0, 110.0], [60.0, 170.0]])


def _draw(near: str, *, thick: int = 16, width: int = 200, height: int = 200):
    """Torso above, the far leg then the near leg over it (different greys, so the near leg's
    outline is an image edge through the overlap); (image BGR, mask)."""
    img = np.full((height, width), 30, np.uint8)
    mask = np.zeros((height, width), np.uint8)
    order = (("b", LEG_B), ("a", LEG_A)) if near == "a" else (("a", LEG_A), ("b", LEG_B))
    for canvas, fill in ((img, None), (mask, 1)):
        cv2.rectangle(canvas, (88, 5), (116, 45), 150 if fill is None else fill, -1)
        for name, leg in order:
            grey = (210 if name == near else 120) if fill is None else fill
            for k in range(2):
                cv2.line(canvas, tuple(int(v) for v in leg[k]), tuple(int(v) for v in leg[k + 1]), grey, thick)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), mask.astype(bool)


@pytest.mark.parametrize("near", ["a", "b"])
def test_the_leg_drawn_in_front_wins_and_the_score_is_antisymmetric(near):
    img, mask = _draw(near)
    s = edge_sample(img, mask)
    ab = occlusion_orientation_score(s, np.stack([LEG_A, LEG_B]))
    ba = occlusion_orientation_score(s, np.stack([LEG_B, LEG_A]))
    assert ab is not None and ba is not None
    sign = 1.0 if near == "a" else -1.0
    assert sign * ab[0] > 0.3, ab
    assert ba[0] == pytest.approx(-ab[0]) and ba[1] == ab[1]


def test_same_grey_legs_keep_the_verdict_from_their_shading():
    """One cloth (the same grey) for both legs, the near leg's edge a dark rim line as shading draws it."""
    img, mask = _draw("b")
    grey = np.where(mask, 170, 30).astype(np.uint8)
    for k in range(2):  # the near leg's outline: a thin dark line on each side of its axis
        d = LEG_B[k + 1] - LEG_B[k]
        nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        for side in (-1, 1):
            p, q = LEG_B[k] + side * 8 * nrm, LEG_B[k + 1] + side * 8 * nrm
            cv2.line(grey, tuple(int(v) for v in p), tuple(int(v) for v in q), 90, 2)
    grey[~mask] = 30
    r = occlusion_orientation_score(edge_sample(grey, mask), np.stack([LEG_B, LEG_A]))
    assert r is not None and r[0] > 0.2, r


def test_no_verdict_without_an_overlap_or_with_bad_input():
    far_b = LEG_B + np.array([80.0, 0.0])  # the legs apart: no pixel in both bands
    img, mask = _draw("a")
    s = edge_sample(img, mask)
    assert occlusion_orientation_score(s, np.stack([LEG_A, far_b])) is None
    assert occlusion_orientation_score(s, np.stack([LEG_A, np.full((3, 2), np.nan)])) is None
    with pytest.raises(ValueError, match="shape"):
        occlusion_orientation_score(s, LEG_A)
    with pytest.raises(ValueError, match="half_width"):
        occlusion_orientation_score(s, np.stack([LEG_A, LEG_B]), half_width=0.0)


def test_parallel_legs_abstain():
    """Where the legs run parallel their normals agree: the overlap has no crossing pixels, no verdict,
    however large it is."""
    img, mask = _draw("a")
    s = edge_sample(img, mask)
    assert occlusion_orientation_score(s, np.stack([LEG_A, LEG_A + np.array([3.0, 0.0])])) is None
    assert occlusion_orientation_score(s, np.stack([LEG_A, LEG_A + np.array([3.0, 0.0])]), min_pixels=1e-9) is None


def test_segment_normals_are_unit_and_perpendicular():
    P = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, 10.0]])
    n = segment_normals(P)
    d = np.diff(P, axis=0)
    assert np.allclose((n * d).sum(1), 0.0)
    assert np.allclose(np.linalg.norm(n[[0, 2]], axis=1), 1.0) and np.all(n[1] == 0.0)


@pytest.mark.parametrize("thick", [10, 16, 24])
def test_fitted_half_width_follows_the_drawn_legs(thick):
    """Legs drawn ``thick`` px wide: the half-width whose bands best match the silhouette is within a
    grid step of half the thickness (a fraction of the silhouette height)."""
    img, mask = _draw("a", thick=thick)
    s = edge_sample(img, mask)
    hw, iou = fitted_half_width(s, np.stack([LEG_A, LEG_B]))
    assert iou > 0.8
    step = HALF_WIDTHS[1] - HALF_WIDTHS[0]
    assert abs(hw * s.height - thick / 2) <= step * s.height + 1.0, (hw * s.height, thick / 2)
    with pytest.raises(ValueError, match="grid"):
        fitted_half_width(s, np.stack([LEG_A, LEG_B]), grid=[])


def test_the_fitted_lines_find_the_front_leg_of_wide_legs():
    """Legs wider than the fixed side lines' 0.035 body heights (0.065 here): with the half-width fitted
    the lines lie on the drawn outline and the front leg wins either way round."""
    from recogpose_plugins.chaining._side_cue import edge_order_score

    for near, sign in (("a", 1.0), ("b", -1.0)):
        img, mask = _draw(near, thick=24)
        s = edge_sample(img, mask)
        legs = np.stack([LEG_A, LEG_B])
        r = edge_order_score(s, legs, half_width=fitted_half_width(s, legs)[0])
        assert r is not None and sign * r[1] > 0.1, (near, r)


def test_local_depth_order_flips_the_verdict():
    """With the bones' depths given, the score says whether the image agrees with that depth order:
    leg A drawn in front and nearer -> > 0; the same image with B said nearer -> the same magnitude, < 0."""
    img, mask = _draw("a")
    s = edge_sample(img, mask)
    legs = np.stack([LEG_A, LEG_B])
    plain = occlusion_orientation_score(s, legs)
    a_near = occlusion_orientation_score(s, legs, depth=np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]))
    b_near = occlusion_orientation_score(s, legs, depth=np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    assert plain[0] > 0.3 and a_near[0] == pytest.approx(plain[0]) and b_near[0] == pytest.approx(-plain[0])
    with pytest.raises(ValueError, match="depth"):
        occlusion_orientation_score(s, legs, depth=np.zeros(3))


@pytest.mark.parametrize("model", ["fitted", "orientation"])
def test_side_vote_params_pick_the_cue(model):
    """``side_cue_model`` selects the per-frame cue of the vote: on the drawn legs (A in front and the
    nearer leg in 3D) the vote agrees with the track, and with the legs' depths the other way round it
    is against."""
    from recogpose_core import HUMANEVA_JOINTS
    from recogpose_plugins.chaining._side_cue import LEG, SideCueParams, SideVote

    img, mask = _draw("a")
    s = edge_sample(img, mask)
    vote = SideVote(SideCueParams(side_cue=True, side_cue_model=model))
    j2 = np.zeros((len(HUMANEVA_JOINTS), 2))
    j3 = np.zeros((len(HUMANEVA_JOINTS), 3))
    j2[list(LEG["l"])], j2[list(LEG["r"])] = LEG_A, LEG_B
    j3[list(LEG["l"]), 2], j3[list(LEG["r"]), 2] = 5.0, -5.0  # the left leg (A) nearer the camera
    assert vote._vote(s, j3, j2) > 0
    j3[:, 2] *= -1.0
    assert vote._vote(s, j3, j2) < 0


def test_model_cue_is_the_models_score_and_refuses_an_unknown_model():
    from recogpose_plugins.chaining._side_cue import edge_order_score
    from recogpose_plugins.chaining._side_edges import model_cue

    img, mask = _draw("b")
    s = edge_sample(img, mask)
    legs = np.stack([LEG_B, LEG_A])
    assert model_cue(s, legs, model="orientation") == occlusion_orientation_score(s, legs)[0]
    assert model_cue(s, legs, model="fitted") == edge_order_score(
        s, legs, half_width=fitted_half_width(s, legs)[0])[1]
    with pytest.raises(ValueError, match="model"):
        model_cue(s, legs, model="lines")
