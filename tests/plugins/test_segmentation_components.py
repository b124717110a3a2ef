"""The graph cut's labelling of the seed regions: the same labels and boxes as OpenCV's
statistics, with few components and with many."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recogpose_plugins.segmentation._graphcut import _FEW_COMPONENTS, _components, graph_cut, neighbour_weights


def _blobs(n_blobs: int, seed: int, *, specks: float = 0.003, shape=(90, 130)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros(shape, np.uint8)
    for _ in range(n_blobs):
        y, x = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        h, w = rng.integers(1, 12, size=2)
        img[y : y + h, x : x + w] = 1
    img[rng.random(shape) < specks] = 1  # specks (single-pixel components, some at the edge)
    return img


@pytest.mark.parametrize("n_blobs, seed, specks", [(0, 0, 0.0), (1, 1, 0.0), (3, 2, 0.0), (6, 3, 0.0005), (0, 6, 0.003),
                                                   (40, 4, 0.003), (120, 5, 0.003)])
def test_components_equal_opencv_statistics(n_blobs, seed, specks):
    img = _blobs(n_blobs, seed, specks=specks)
    n, labels, boxes = _components(img)
    n_ref, labels_ref, stats, _ = cv2.connectedComponentsWithStats(img, connectivity=8, ltype=cv2.CV_32S)
    assert n == n_ref
    assert np.array_equal(labels, labels_ref)
    assert len(boxes) == n and boxes[0] is None
    for lab in range(1, n):
        assert tuple(boxes[lab]) == tuple(int(v) for v in stats[lab, :4]), lab


def test_components_cover_both_paths():
    few = max(_components(_blobs(k, 10 + k, specks=0.0))[0] - 1 for k in range(1, 4))
    many = _components(_blobs(120, 5))[0] - 1
    assert few <= _FEW_COMPONENTS < many


def test_graph_cut_many_regions_equals_full_frame_cut():
    """More seed regions than the one-by-one boxes take: the cut equals the full-frame cut."""
    rng = np.random.default_rng(7)
    h, w = 80, 120
    delta = (0.6 * rng.random((h, w))).astype(np.float32)
    for k in range(12):
        y, x = 4 + 24 * (k // 4), 4 + 28 * (k % 4)
        delta[y : y + 6, x : x + 5] = 4.0 + rng.random((6, 5)).astype(np.float32)
    value = rng.random((h, w)).astype(np.float32)
    mu = rng.random((h, w)).astype(np.float32)

    def weights(y0, y1, x0, x1):
        return neighbour_weights(value[y0:y1, x0:x1], mu[y0:y1, x0:x1], tau=0.1, edge_c=0.25)

    kw = dict(delta_fg=1.2, nu=3.0, diagonal_c=0.3204, min_c=0.25, seed_window=7)
    roi = graph_cut(delta, weights, roi_margin=3, **kw)
    assert roi.any()
    assert np.array_equal(roi, graph_cut(delta, weights, roi_margin=None, **kw))
