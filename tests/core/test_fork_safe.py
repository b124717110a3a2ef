"""Forks are started with OpenCV's thread pool stopped, and both sides get their thread count back."""

import cv2
import numpy as np
import pytest

from recogpose_core.parallel import can_fork, fork_map, fork_safe

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs fork")


@pytest.fixture
def cv2_threads():
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    yield 2
    cv2.setNumThreads(before)


def test_fork_safe_stops_the_pool_and_restores_it(cv2_threads):
    with fork_safe():
        assert cv2.getNumThreads() <= 1
    assert cv2.getNumThreads() == cv2_threads


def test_fork_map_children_compute_with_the_parents_thread_count(cv2_threads):
    img = (np.arange(64 * 80) % 7 == 0).astype(np.uint8).reshape(64, 80)
    k = np.ones((5, 5), np.uint8)

    def call(i):
        cv2.dilate(img, k)  # a parallel OpenCV call right after the fork
        return cv2.getNumThreads(), cv2.dilate(img, k, iterations=i + 1)

    for _ in range(3):  # forks right after parallel calls of the parent
        cv2.dilate(img, k)
        out = fork_map(call, 4, workers=2)
        assert [n for n, _ in out] == [cv2_threads] * 4
        for i, (_, d) in enumerate(out):
            np.testing.assert_array_equal(d, cv2.dilate(img, k, iterations=i + 1))
    assert cv2.getNumThreads() == cv2_threads
