"""Pictures of a track: skeletons drawn on video frames, and a 3D skeleton plot."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ._bvh_export import TRACK_BVH_PARENTS
from ._outdir import write_figure_atomic
from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = ["SKELETON_BONES", "draw_skeleton", "draw_mask", "plot_skeleton_3d"]

SKELETON_BONES: tuple[tuple[int, int], ...] = tuple(
    (p, c) for c, p in enumerate(TRACK_BVH_PARENTS) if p >= 0
)
"""(parent, child) index pairs of the 15 HumanEva joints."""

_LEFT = {i for i, n in enumerate(HUMANEVA_JOINTS) if n.startswith("l_")}
_RIGHT = {i for i, n in enumerate(HUMANEVA_JOINTS) if n.startswith("r_")}


def _bone_colour(c: int) -> tuple[int, int, int]:
    if c in _LEFT:
        return (255, 160, 0)   # BGR: blue-ish for left
    if c in _RIGHT:
        return (0, 110, 255)   # orange for right
    return (60, 230, 60)


def draw_skeleton(image: np.ndarray, joints_2d: np.ndarray, *, thickness: int = 2) -> np.ndarray:
    """Draw the 15-joint skeleton on a copy of a BGR image.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8
    joints_2d : ndarray of shape (15, 2)
        Pixels; NaN joints are skipped.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
    """
    img = np.array(image, dtype=np.uint8, copy=True)
    j = np.asarray(joints_2d, dtype=np.float64)
    if j.shape != (len(HUMANEVA_JOINTS), 2):
        raise ValueError(f"joints_2d must have shape (15, 2), got {j.shape}")
    for p, c in SKELETON_BONES:
        if np.all(np.isfinite(j[[p, c]])):
            a = tuple(int(round(v)) for v in j[p])
            b = tuple(int(round(v)) for v in j[c])
            cv2.line(img, a, b, _bone_colour(c), thickness, cv2.LINE_AA)
    for i in range(j.shape[0]):
        if np.all(np.isfinite(j[i])):
            cv2.circle(img, tuple(int(round(v)) for v in j[i]), thickness + 1, (255, 255, 255), -1, cv2.LINE_AA)
    return img


def draw_mask(image: np.ndarray, mask: np.ndarray, *, colour=(0, 200, 255), alpha: float = 0.35) -> np.ndarray:
    """Tint the foreground of a BGR image (copy) and outline it."""
    img = np.array(image, dtype=np.uint8, copy=True)
    m = np.asarray(mask, dtype=bool)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask shape {m.shape} does not match image {img.shape[:2]}")
    tint = np.empty_like(img)
    tint[:] = colour
    img[m] = (img[m] * (1 - alpha) + tint[m] * alpha).astype(np.uint8)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, colour, 1, cv2.LINE_AA)
    return img


def plot_skeleton_3d(track: PoseTrack, path, *, n_views: int = 6, title: str = "") -> Path:
    """Save a PNG of the 3D skeleton at ``n_views`` frames spread over the track.

    Axes are the track's camera-aligned axes (x right, y up, z toward the camera), cm.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    valid = np.flatnonzero(track.valid)
    if valid.size == 0:
        raise ValueError("the track has no valid frame to plot")
    picks = valid[np.linspace(0, valid.size - 1, min(n_views, valid.size)).astype(int)]
    fig = plt.figure(figsize=(3.0 * len(picks), 3.6))
    for i, f in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), i + 1, projection="3d")
        j = track.joints_3d[f]
        for p, c in SKELETON_BONES:
            col = np.array(_bone_colour(c)[::-1]) / 255.0
            # plot with z (toward camera) as depth axis, y up
            ax.plot([j[p, 0], j[c, 0]], [j[p, 2], j[c, 2]], [j[p, 1], j[c, 1]], color=col, lw=2)
        ax.set_xlim(-90, 90)
        ax.set_ylim(-90, 90)
        ax.set_zlim(-110, 90)
        ax.set_xlabel("x")
        ax.set_ylabel("z")
        ax.set_zlabel("y")
        ax.view_init(elev=12, azim=-70)
        ax.set_title(f"frame {int(track.frame_index[f])}", fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return write_figure_atomic(fig, path, dpi=90)
