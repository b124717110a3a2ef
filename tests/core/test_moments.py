"""Flow moments (eq 10), D_F (eq 11) and the P* grid (eq 15)."""

import numpy as np
import pytest

from recogpose_core import DEFAULT_ORDERS, InputError, all_orders, flow_distance, flow_moments, grid_points, moment_names, silhouette_scale

H, W = 120, 100


def rect_mask(x0, y0, w, h, shape=(H, W)):
    m = np.zeros(shape, bool)
    m[y0 : y0 + h, x0 : x0 + w] = True
    return m


def centred(mask):
    ys, xs = np.nonzero(mask)
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]].astype(np.float64)
    return xx - xs.mean(), yy - ys.mean()


def named(vec, orders):
    return dict(zip(moment_names(orders), vec.tolist()))


ALL = all_orders(2)


def test_default_is_ten_named_moments():
    m = rect_mask(10, 10, 20, 40)
    v = flow_moments(np.zeros((H, W, 2), np.float32), m)
    assert v.shape == (10,) and v.dtype == np.float32
    assert moment_names()[:5] == ("Mx10", "Mx01", "Mx20", "Mx11", "Mx02")
    assert flow_moments(np.zeros((H, W, 2)), m, orders=ALL, relative=False).shape == (12,)


def test_translation_field():
    m = rect_mask(20, 10, 30, 60)
    f = np.zeros((H, W, 2))
    f[..., 0], f[..., 1] = 2.5, -1.0
    a = named(flow_moments(f, m, orders=ALL, relative=False), ALL)
    # zeroth and pure second order moments are weighted means of a constant: the constant
    for k in ("00", "20", "02"):
        assert a["Mx" + k] == pytest.approx(2.5, abs=1e-5)
        assert a["My" + k] == pytest.approx(-1.0, abs=1e-5)
    for k in ("10", "01", "11"):  # odd weights sum to zero about the centroid
        assert a["Mx" + k] == pytest.approx(0, abs=1e-5) and a["My" + k] == pytest.approx(0, abs=1e-5)
    # relative moments remove the translation entirely
    assert np.allclose(flow_moments(f, m), 0, atol=1e-5)


def test_rotation_field_signs_and_magnitudes():
    w, h = 30, 60
    m = rect_mask(20, 10, w, h)
    dx, dy = centred(m)
    omega = 0.05  # rad/frame; F = omega * (-dy, dx): clockwise on screen (y down)
    f = np.stack([-omega * dy, omega * dx], -1)
    a = named(flow_moments(f, m), DEFAULT_ORDERS)
    # Mx01 = -omega * E[dy^2] / E|dy|, which is -omega * h / 3 for a uniform strip
    assert a["Mx01"] == pytest.approx(-omega * h / 3, rel=0.02)
    assert a["My10"] == pytest.approx(omega * w / 3, rel=0.02)
    assert a["Mx01"] < 0 < a["My10"]
    for k in ("Mx10", "My01", "Mx20", "Mx02", "My20", "My02", "Mx11", "My11"):
        assert a[k] == pytest.approx(0, abs=1e-5)
    # the opposite rotation flips the signs
    b = named(flow_moments(-f, m), DEFAULT_ORDERS)
    assert b["Mx01"] == pytest.approx(-a["Mx01"]) and b["My10"] == pytest.approx(-a["My10"])


def test_expansion_field():
    w, h = 30, 60
    m = rect_mask(20, 10, w, h)
    dx, dy = centred(m)
    s = 0.02  # the person grows by 2 % per frame (approaching the camera)
    a = named(flow_moments(np.stack([s * dx, s * dy], -1), m), DEFAULT_ORDERS)
    assert a["Mx10"] == pytest.approx(s * w / 3, rel=0.02)
    assert a["My01"] == pytest.approx(s * h / 3, rel=0.02)
    assert a["Mx10"] > 0 and a["My01"] > 0
    for k in ("Mx01", "My10", "Mx11", "My11", "Mx20", "My02"):
        assert a[k] == pytest.approx(0, abs=1e-5)
    c = named(flow_moments(np.stack([-s * dx, -s * dy], -1), m), DEFAULT_ORDERS)
    assert c["Mx10"] < 0 and c["My01"] < 0


def blob_and_field(rng, shape, offset):
    """An irregular silhouette with a flow field attached to it, placed at ``offset``."""
    h, w = 50, 40
    yy, xx = np.mgrid[:h, :w]
    local = ((xx - 20) / 18.0) ** 2 + ((yy - 25) / 24.0) ** 2 < 1
    local |= (np.abs(xx - 8) < 4) & (yy > 20)  # an "arm"
    lf = np.stack([0.3 * np.sin(yy / 7.0) + 0.01 * xx, 0.2 * np.cos(xx / 5.0) - 0.02 * yy], -1)
    m = np.zeros(shape, bool)
    f = np.zeros(shape + (2,))
    oy, ox = offset
    m[oy : oy + h, ox : ox + w] = local
    f[oy : oy + h, ox : ox + w] = lf
    f += rng.normal(0, 5, f.shape) * ~m[..., None]  # junk outside the silhouette must not count
    return f, m


def test_invariant_to_silhouette_translation():
    rng = np.random.default_rng(0)
    f1, m1 = blob_and_field(rng, (H, W), (5, 7))
    f2, m2 = blob_and_field(rng, (H, W), (60, 51))
    for kw in ({}, {"orders": ALL, "relative": False}):
        a, b = flow_moments(f1, m1, **kw), flow_moments(f2, m2, **kw)
        assert np.abs(a).max() > 1e-3
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_scale_normalisation_makes_moments_scale_invariant():
    omega, s = 0.04, 0.01
    vecs = []
    for k in (1, 3):
        m = rect_mask(5, 5, 10 * k, 30 * k, shape=(120, 100))
        dx, dy = centred(m)
        f = np.stack([-omega * dy + s * dx, omega * dx + s * dy], -1)
        raw = flow_moments(f, m)
        vecs.append((raw, flow_moments(f, m, scale=silhouette_scale(m))))
    (raw1, n1), (raw3, n3) = vecs
    assert np.abs(raw3).max() > 2.5 * np.abs(raw1).max()  # unnormalised: grows with size
    np.testing.assert_allclose(n1, n3, rtol=0.05, atol=1e-5)


def test_silhouette_scale():
    m = rect_mask(3, 4, 10, 25)
    assert silhouette_scale(m) == 25
    assert silhouette_scale(m, method="sqrt_area") == pytest.approx(np.sqrt(250))
    assert silhouette_scale(np.zeros((5, 5), bool)) == 0.0


def test_empty_mask_and_degenerate_denominators():
    z = flow_moments(np.ones((H, W, 2)), np.zeros((H, W), bool))
    assert z.shape == (10,) and not z.any()
    row = rect_mask(10, 10, 30, 1)  # one row: every moment with j > 0 has a zero denominator
    v = named(flow_moments(np.ones((H, W, 2)), row, orders=ALL, relative=False), ALL)
    assert v["Mx01"] == 0 and v["Mx02"] == 0 and v["Mx00"] == pytest.approx(1)


def test_bad_input_is_a_readable_error():
    with pytest.raises(InputError, match="shape"):
        flow_moments(np.zeros((H, W)), np.zeros((H, W), bool))
    with pytest.raises(InputError, match="does not match"):
        flow_moments(np.zeros((H, W, 2)), np.zeros((H, W + 1), bool))
    with pytest.raises(InputError, match="scale"):
        flow_moments(np.zeros((H, W, 2)), np.zeros((H, W), bool), scale=0)
    with pytest.raises(InputError, match="orders"):
        flow_moments(np.zeros((H, W, 2)), np.zeros((H, W), bool), orders=[(1, -1)])


def test_flow_distance_vectorised():
    rng = np.random.default_rng(1)
    q, lib = rng.normal(size=10), rng.normal(size=(50, 10))
    d = flow_distance(q, lib)
    assert d.shape == (50,)
    np.testing.assert_allclose(d, [np.linalg.norm(q - r) for r in lib])
    assert flow_distance(q, q[None])[0] == 0
    with pytest.raises(InputError, match="last dimension"):
        flow_distance(q, lib[:, :5])


@pytest.mark.parametrize("size", [(40, 120), (90, 260), (20, 60)])
def test_grid_points_about_target_inside_mask(size):
    w, h = size
    yy, xx = np.mgrid[:300, :200]
    m = ((xx - 100) / (w / 2)) ** 2 + ((yy - 150) / (h / 2)) ** 2 < 1
    p = grid_points(m, target=200)
    assert p.dtype == np.int64 and p.shape[1] == 2
    assert 150 <= len(p) <= 260
    assert m[p[:, 1], p[:, 0]].all()
    assert len(np.unique(p, axis=0)) == len(p)


def test_grid_points_edge_cases():
    assert grid_points(np.zeros((10, 10), bool)).shape == (0, 2)
    tiny = rect_mask(3, 3, 2, 2, shape=(10, 10))
    p = grid_points(tiny, target=200)
    assert len(p) == 4  # step 1: every pixel
    with pytest.raises(InputError):
        grid_points(tiny, target=0)


@pytest.mark.parametrize("relative", [True, False])
def test_matches_eq10_computed_pixel_by_pixel(relative):
    """The separable implementation equals eq 10 summed literally over the silhouette."""
    rng = np.random.default_rng(7)
    m = np.zeros((60, 50), bool)
    m[10:50, 12:40] = rng.random((40, 28)) < 0.7
    f = rng.normal(size=(60, 50, 2))
    orders = all_orders(3, min_order=1 if relative else 0)
    got = flow_moments(f, m, orders=orders, relative=relative, scale=2.0)
    ys, xs = np.nonzero(m)
    vals = f[ys, xs] / 2.0
    if relative:
        vals = vals - vals.mean(axis=0)
    dx, dy = xs - xs.mean(), ys - ys.mean()
    want = [sum(dx[k] ** i * dy[k] ** j * vals[k, c] for k in range(len(xs)))
            / sum(abs(dx[k]) ** i * abs(dy[k]) ** j for k in range(len(xs)))
            for c in range(2) for i, j in orders]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
