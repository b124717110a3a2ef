"""The region graph's terminal costs, computed at the free pixels next to a fixed one only, are
the bits of the former whole-window sums; the region cut equals the full-frame cut."""

import numpy as np
import pytest

from recogpose_plugins.segmentation import _graphcut as gc


def _reference_costs(base, fixed, free, c_right, c_down, *, nu, diag):
    """Pixel by pixel: each free pixel's base cost plus, neighbour after neighbour (right, left,
    down, up, down-right, up-left, down-left, up-right: the order of the former whole-window
    adds), the capacity of its edge to a fixed neighbour inside the window."""
    h, w = free.shape
    base = np.broadcast_to(np.asarray(base, np.float64), free.shape)
    out = []
    for y in range(h):
        for x in range(w):
            if not free[y, x]:
                continue
            acc = base[y, x]
            for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, -1), (1, -1), (-1, 1)):
                qy, qx = y + dy, x + dx
                if not (0 <= qy < h and 0 <= qx < w and fixed[qy, qx]):
                    continue
                if dy and dx:
                    cap = np.float64(diag)
                elif dy == 0:  # the 4-edge's C is stored at its left pixel
                    cap = np.float64(np.float32(nu) * c_right[y, min(x, qx)])
                else:  # at its upper pixel
                    cap = np.float64(np.float32(nu) * c_down[min(y, qy), x])
                acc = acc + cap
            out.append(acc)
    return np.array(out, np.float64)


def _window(rng, h, w, edge_c):
    inside = rng.random((h, w)) < 0.7
    c_right = np.where(rng.random((h, w)) < 0.3, np.float32(edge_c), np.float32(1.0)).astype(np.float32)
    c_down = np.where(rng.random((h, w)) < 0.3, np.float32(edge_c), np.float32(1.0)).astype(np.float32)
    return inside, c_right, c_down


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (2, 2), (9, 13), (31, 17)])
@pytest.mark.parametrize("edge_c", [1.0, 0.3, 0.07])
def test_fixed_neighbour_costs_are_the_former_sums(shape, edge_c):
    rng = np.random.default_rng(hash((shape, edge_c)) % 2**32)
    nu, diag = 3.0, 3.0 * 0.3204
    for _ in range(5):
        inside, c_right, c_down = _window(rng, *shape, edge_c)
        sure_fg = inside & (rng.random(shape) < 0.2)
        free = inside & ~sure_fg
        n = int(free.sum())
        idx = np.full(shape, -1, np.int32)
        idx[free] = np.arange(n, dtype=np.int32)
        for fixed, base in ((~inside, 1.2), (sure_fg, rng.random(shape) * 5)):
            cost = np.asarray(base, np.float64)[free] if np.ndim(base) else np.full(n, 1.2)
            want = _reference_costs(base, fixed, free, c_right, c_down, nu=nu, diag=diag)
            gc._fixed_neighbour_costs(cost, fixed, free & gc._near(fixed), idx, c_right, c_down, nu=nu, diag=diag)
            assert cost.dtype == np.float64
            assert cost.tobytes() == want.tobytes()


def test_region_cut_equals_full_cut_with_fixed_foreground():
    rng = np.random.default_rng(3)
    h, w = 40, 50
    yy, xx = np.mgrid[:h, :w]
    delta = (rng.random((h, w)) * 0.8).astype(np.float32)
    blob = (yy - 20) ** 2 / 100 + (xx - 25) ** 2 / 150 < 1
    delta[blob] += np.float32(3.0)
    delta[18:22, 20:30] = 40.0  # fixed foreground inside the region (over all its capacities)
    c_right = np.ones((h, w), np.float32)
    c_down = np.ones((h, w), np.float32)
    c_right[blob & (rng.random((h, w)) < 0.2)] = 0.3
    kw = dict(delta_fg=1.2, nu=3.0, diagonal_c=0.3204)
    inside = np.zeros((h, w), bool)
    inside[2:-2, 2:-2] = True
    got = gc._cut_region(delta, inside, c_right, c_down, **kw)
    want = gc.graph_cut_full(delta, c_right, c_down, **kw)
    assert got.any() and np.array_equal(got, want)
    # the whole window free (no fixed background: a window at the image's corner)
    got = gc._cut_region(delta, np.ones((h, w), bool), c_right, c_down, **kw)
    assert np.array_equal(got, want)
