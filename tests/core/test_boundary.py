"""Tests of recogpose_core._boundary on tiny synthetic masks."""

import numpy as np
import pytest

from recogpose_core._boundary import (
    CHAIN_STEPS,
    chain_code,
    chain_to_contour,
    extract_boundary,
    largest_component,
    resample_closed,
)


def _square(h=12, w=12, y0=3, y1=8, x0=2, x1=9):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def _signed_area_ydown(c):
    x, y = c[:, 0].astype(float), c[:, 1].astype(float)
    return 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def test_empty_mask_gives_none():
    assert extract_boundary(np.zeros((5, 7), bool)) is None
    assert largest_component(np.zeros((5, 7), bool)) is None


def test_single_pixel_gives_none():
    m = np.zeros((5, 5), bool)
    m[2, 2] = True
    assert extract_boundary(m) is None


def test_square_contour_start_orientation_and_chain():
    m = _square()
    b = extract_boundary(m, n_points=20)
    c = b.contour
    # every boundary pixel of the 5x7 rectangle, once: perimeter pixels = 2*(5+7)-4
    assert c.shape == (20, 2)
    assert set(map(tuple, c)) == {
        (x, y) for y in range(3, 8) for x in range(2, 9) if y in (3, 7) or x in (2, 8)
    }
    # topmost, then leftmost
    assert tuple(c[0]) == (2, 3)
    # clockwise on screen: from the top-left corner the boundary heads right (+x)
    assert tuple(c[1]) == (3, 3)
    assert _signed_area_ydown(c) > 0
    # chain code: 6 steps right (code 0), 4 down (6), 6 left (4), 4 up (2)
    assert b.chain.tolist() == [0] * 6 + [6] * 4 + [4] * 6 + [2] * 4
    np.testing.assert_array_equal(chain_to_contour(b.chain, c[0]), c)


def test_chain_code_directions_documented():
    # code c is a step of CHAIN_STEPS[c]; 2 is up on screen (dy = -1)
    assert tuple(CHAIN_STEPS[0]) == (1, 0)
    assert tuple(CHAIN_STEPS[2]) == (0, -1)
    assert tuple(CHAIN_STEPS[6]) == (0, 1)
    contour = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
    assert chain_code(contour).tolist() == [0, 6, 4, 2]
    diamond = np.array([[1, 0], [2, 1], [1, 2], [0, 1]])
    assert chain_code(diamond).tolist() == [7, 5, 3, 1]
    with pytest.raises(ValueError, match="8-connected"):
        chain_code(np.array([[0, 0], [3, 0]]))


def test_l_shape_clockwise_from_topmost_leftmost():
    m = np.zeros((10, 10), bool)
    m[1:9, 2:4] = True  # vertical bar
    m[7:9, 2:8] = True  # foot to the right
    b = extract_boundary(m, n_points=50)
    c = b.contour
    assert tuple(c[0]) == (2, 1)
    assert tuple(c[1]) == (3, 1)  # heads right first: clockwise on screen
    assert _signed_area_ydown(c) > 0
    # points: first at the start pixel, all on the boundary pixels' polyline
    np.testing.assert_allclose(b.points[0], [2, 1])
    assert b.points.dtype == np.float32 and b.points.shape == (50, 2)
    # chain reconstructs the contour
    np.testing.assert_array_equal(chain_to_contour(b.chain, c[0]), c)
    # the code is closed: steps sum to zero
    assert CHAIN_STEPS[b.chain].sum(axis=0).tolist() == [0, 0]


def test_two_blobs_keeps_largest():
    m = np.zeros((20, 30), bool)
    m[1:4, 1:4] = True  # small blob, higher up
    m[6:18, 10:25] = True  # big blob
    b = extract_boundary(m, n_points=30)
    assert b.contour[:, 0].min() == 10 and b.contour[:, 1].min() == 6
    assert tuple(b.contour[0]) == (10, 6)
    crop, off = largest_component(m)
    assert off == (10, 6) and crop.shape == (12, 15) and crop.all()


def test_diagonally_touching_pixels_are_one_component():
    m = np.zeros((8, 8), bool)
    m[1:3, 1:3] = True
    m[3:6, 3:6] = True  # touches the first blob at a corner only: 8-connected
    crop, off = largest_component(m)
    assert off == (1, 1) and crop.sum() == 4 + 9


def test_points_evenly_spaced_by_arc_length():
    m = _square(h=40, w=40, y0=5, y1=25, x0=10, x1=30)  # 20x20 block: perimeter 76 px
    b = extract_boundary(m, n_points=19)
    p = b.points.astype(float)

    def arc(x, y):  # arc length along the clockwise perimeter from the top-left pixel
        if y == 5:
            return x - 10
        if x == 29:
            return 19 + (y - 5)
        if y == 24:
            return 38 + (29 - x)
        return 57 + (24 - y)

    s = np.array([arc(*q) for q in p])
    np.testing.assert_allclose(s, 4.0 * np.arange(19), atol=1e-4)  # 76 px / 19 = 4 px
    np.testing.assert_allclose(p[1], [14, 5])  # clockwise: along the top edge to the right


def test_resample_closed_arc_length_with_diagonals():
    tri = np.array([[0, 0], [3, 0], [0, 4]], float)  # perimeter 12
    r = resample_closed(tri, 12)
    s = np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T)
    assert r.shape == (12, 2)
    np.testing.assert_allclose(r[:4], [[0, 0], [1, 0], [2, 0], [3, 0]])
    np.testing.assert_allclose(r[4], [3 - 0.6, 0.8])  # 1 unit along the 3-4-5 hypotenuse
    assert np.all(s <= 1.0 + 1e-9)
    np.testing.assert_allclose(resample_closed(np.array([[2.0, 3.0]]), 4), [[2, 3]] * 4)


def test_bad_input_messages():
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        extract_boundary(np.zeros((3, 3, 3), bool))
    with pytest.raises(ValueError, match="n_points"):
        extract_boundary(_square(), n_points=2)
    with pytest.raises(ValueError, match="boolean"):
        extract_boundary(np.zeros((3, 3), np.float32))


def test_integer_mask_and_hole_ignored():
    m = _square(h=14, w=14, y0=2, y1=12, x0=2, x1=12).astype(np.uint8) * 255
    m[5:9, 5:9] = 0  # a hole: only the outer boundary is traced
    b = extract_boundary(m, n_points=10)
    assert b.contour.shape[0] == 36
    assert b.contour[:, 0].min() == 2 and b.contour[:, 0].max() == 11


def test_mask_touching_the_image_border():
    m = np.zeros((6, 6), bool)
    m[0:3, 0:4] = True
    b = extract_boundary(m, n_points=10)
    assert tuple(b.contour[0]) == (0, 0) and tuple(b.contour[1]) == (1, 0)
    assert b.contour.shape[0] == 2 * (3 + 4) - 4


def test_points_equal_generic_polyline_resampling():
    rng = np.random.default_rng(1)
    m = np.zeros((40, 40), np.uint8)
    import cv2

    cv2.fillPoly(m, [rng.integers(5, 35, size=(7, 2)).astype(np.int32)], 1)
    b = extract_boundary(m.astype(bool), n_points=37)
    np.testing.assert_allclose(b.points, resample_closed(b.contour, 37), atol=1e-4)
