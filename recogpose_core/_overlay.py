"""Pictures of a track: skeletons drawn on video frames, and a 3D skeleton plot."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ._bvh_export import TRACK_BVH_PARENTS
from ._outdir import write_figure_atomic
from ._skeleton import HUMANEVA_JOINTS
from ._types import PoseTrack

__all__ = ["SKELETON_BONES", "KEY_JOINTS", "draw_skeleton", "draw_mask", "plot_skeleton_3d"]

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


KEY_JOINTS: tuple[str, ...] = ("head", "l_wrist", "r_wrist", "l_ankle", "r_ankle")
"""Joints whose trajectories :func:`plot_skeleton_3d` draws."""


def _draw_skeleton_3d(ax, joints: np.ndarray, *, label: str) -> None:
    """One 3D skeleton on a matplotlib 3D axis (z toward the camera as depth, y up)."""
    for p, c in SKELETON_BONES:
        col = np.array(_bone_colour(c)[::-1]) / 255.0
        ax.plot([joints[p, 0], joints[c, 0]], [joints[p, 2], joints[c, 2]], [joints[p, 1], joints[c, 1]],
                color=col, lw=2.2)
    ax.scatter(joints[:, 0], joints[:, 2], joints[:, 1], s=6, color="0.2", depthshade=False)
    ax.set_xlim(-50, 50)
    ax.set_ylim(-50, 50)
    ax.set_zlim(-100, 75)
    ax.set_box_aspect((1, 1, 1.75), zoom=1.25)
    ax.set_xticklabels([])
    ax.set_yticklabels([])
    ax.set_zticklabels([])
    ax.view_init(elev=10, azim=-70)
    ax.set_title(label, fontsize=9, pad=0)


def plot_skeleton_3d(track: PoseTrack, path, *, truth: PoseTrack | None = None, n_views: int = 10,
                     title: str = "", key_joints=KEY_JOINTS) -> Path:
    """Save a PNG of the 3D track over time: a strip of skeletons and key-joint trajectories.

    Top: the skeleton at ``n_views`` frames spread over the track's valid frames, seen from the
    camera's side (x right, y up, z toward the camera, cm), with the ground truth below it when
    given. Bottom: the x, y and z of ``key_joints`` over time (the truth dashed); the frames of
    the strip are marked.

    Parameters
    ----------
    track : PoseTrack
    path : path
        The PNG (written atomically).
    truth : PoseTrack, optional, keyword-only
        The ground truth in the track's axes (:func:`~recogpose_core._metrics.ground_truth_track`),
        matched to the track by frame index.
    n_views : int, keyword-only
        Skeletons in the strip (fewer if the track has fewer valid frames).
    title : str, keyword-only
    key_joints : sequence of str, keyword-only
        HumanEva joint names of the trajectory panels.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        ``n_views`` < 1, an unknown joint name, or a track without a valid frame.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    unknown = [j for j in key_joints if j not in HUMANEVA_JOINTS]
    if unknown:
        raise ValueError(f"unknown joint {unknown[0]!r}; key_joints must be among {', '.join(HUMANEVA_JOINTS)}")
    valid = np.flatnonzero(track.valid)
    if valid.size == 0:
        raise ValueError("the track has no valid frame to plot")
    picks = valid[np.linspace(0, valid.size - 1, min(n_views, valid.size)).astype(int)]
    truth_row = {}
    if truth is not None:
        truth_row = {int(f): k for k, f in enumerate(truth.frame_index) if truth.valid[k]}
    rows = [("track", track, {int(f): k for k, f in enumerate(track.frame_index)})]
    if truth is not None:
        rows.append(("ground truth", truth, truth_row))
    ncol = len(picks)
    fig = plt.figure(figsize=(max(8.0, 1.6 * ncol), 3.0 * len(rows) + 2.6))
    grid = fig.add_gridspec(len(rows) + 1, 1, height_ratios=[3.0] * len(rows) + [2.6], hspace=0.12)
    fps = track.fps if track.fps > 0 else 1.0
    for r, (name, tr, lookup) in enumerate(rows):
        sub = grid[r].subgridspec(1, ncol, wspace=0.0)
        for i, f in enumerate(picks):
            frame = int(track.frame_index[f])
            ax = fig.add_subplot(sub[0, i], projection="3d")
            k = lookup.get(frame)
            if k is None:
                ax.set_axis_off()
                ax.set_title(f"frame {frame}: none", fontsize=9)
                continue
            _draw_skeleton_3d(ax, tr.joints_3d[k], label=f"frame {frame} ({frame / fps:.2f} s)")
        box = grid[r].get_position(fig)
        fig.text(0.005, (box.y0 + box.y1) / 2, name, rotation=90, va="center", fontsize=11,
                 fontweight="bold")
    traj = grid[len(rows)].subgridspec(1, 3, wspace=0.25)
    t = np.asarray(track.frame_index) / fps
    colours = plt.get_cmap("tab10").colors
    for a, (axis, label) in enumerate(((0, "x (right)"), (1, "y (up)"), (2, "z (toward camera)"))):
        ax = fig.add_subplot(traj[0, a])
        for c, jname in enumerate(key_joints):
            j = HUMANEVA_JOINTS.index(jname)
            y = np.where(track.valid, track.joints_3d[:, j, axis], np.nan)
            ax.plot(t, y, color=colours[c % 10], lw=1.3, label=jname)
            if truth is not None:
                ax.plot(np.asarray(truth.frame_index) / fps, truth.joints_3d[:, j, axis], color=colours[c % 10],
                        lw=1.0, ls="--")
        for f in picks:
            ax.axvline(t[f], color="0.85", lw=0.8, zorder=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{label}, cm")
        ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              title="track" + (" (truth dashed)" if truth is not None else ""), title_fontsize=8)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0.04, right=0.9, top=0.93 if title else 0.97, bottom=0.08)
    return write_figure_atomic(fig, path, dpi=90)
