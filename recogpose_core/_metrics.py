"""Error measures of section 3.1 (and PA-MPJPE, the modern convention).

* **2D error** (pixels): mean over the 15 HumanEva joints of the distance between the track's
  own 2D registration (``PoseTrack.joints_2d``, from the chainer's registration of the
  library silhouette to the image) and the ground-truth projections.
* **3D relative error** (cm): root (pelvis) relative, with the track rotated about the
  vertical axis into the world frame first. A track lives in camera-aligned axes (x right,
  y up, z toward the camera, zero pitch) and was recovered under the library's oblique
  (orthographic) projection; section 3.1 and Figure 3 rotate it by the camera yaw with the
  pitch removed, corrected for the subject's horizontal image position: the subject at
  pixel column ``u`` is seen along a ray turned by ``alpha = atan((u - cx) / f)`` from the
  optical axis, so world-from-track is ``rotation_y(yaw - alpha)``. ``u`` is the
  ground-truth pelvis column. Scale is not fitted: the track is in cm through the library's
  ``cm_per_unit`` (median training-subject height), as in the paper. The mean runs over all 15
  joints (the pelvis contributes 0).
* **PA-MPJPE** (cm): mean joint error after the similarity transform (rotation, uniform
  scale, translation; Procrustes) that best aligns the track to the ground truth per frame.

Frames where the track is invalid are excluded from the means and reported as coverage.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ._errors import InputError
from ._geometry import rotation_y, wrap_degrees
from ._pose import normalize_pose
from ._skeleton import HUMANEVA_INDEX, HUMANEVA_JOINTS
from ._outdir import write_bytes_atomic, write_figure_atomic
from ._types import PoseTrack
from .synth._camera import camera_yaw_deg
from .synth._gt import GroundTruth

__all__ = [
    "RotationCorrection",
    "EvaluationResult",
    "evaluate",
    "evaluation_rotation_deg",
    "joint_errors_2d",
    "relative_errors_3d",
    "procrustes_errors",
    "representation_track",
    "ground_truth_track",
    "pooled_summary",
    "write_evaluation_csv",
    "plot_evaluation",
]

RotationCorrection = Literal["figure3", "camera_yaw", "none"]


def evaluation_rotation_deg(gt: GroundTruth, *, correction: RotationCorrection = "figure3") -> np.ndarray:
    """Per-frame yaw taking camera-aligned track axes into the world frame (Figure 3).

    Parameters
    ----------
    gt : GroundTruth
    correction : {"figure3", "camera_yaw", "none"}
        ``"figure3"``: camera yaw (pitch removed) minus ``atan((u - cx) / fx)`` of the
        ground-truth pelvis column ``u``; ``"camera_yaw"``: the yaw alone; ``"none"``: 0
        (for ablation: camera axes compared directly with world axes).

    Returns
    -------
    ndarray of shape (F,), float64
        Degrees; world-from-track is ``rotation_y(angle)``.
    """
    n = len(gt)
    if correction == "none":
        return np.zeros(n)
    yaw = np.full(n, camera_yaw_deg(gt.camera.R))
    if correction == "camera_yaw":
        return yaw
    if correction != "figure3":
        raise ValueError(f"correction must be 'figure3', 'camera_yaw' or 'none', got {correction!r}")
    K = gt.camera.K
    alpha = np.degrees(np.arctan((gt.joints_2d[:, 0, 0] - K[0, 2]) / K[0, 0]))
    return yaw - alpha


def joint_errors_2d(pred, truth) -> np.ndarray:
    """Per-joint pixel distances, (F, J), for (F, J, 2) arrays (NaN propagates)."""
    return np.linalg.norm(np.asarray(pred, float) - np.asarray(truth, float), axis=-1)


def relative_errors_3d(track_cam, truth_world, rotation_deg) -> np.ndarray:
    """Per-joint root-relative 3D distances after the vertical-axis rotation (section 3.1).

    Parameters
    ----------
    track_cam : ndarray (F, 15, 3)
        Track joints, camera-aligned axes, cm.
    truth_world : ndarray (F, 15, 3)
        Ground-truth joints, world cm.
    rotation_deg : ndarray (F,)
        World-from-track yaw (:func:`evaluation_rotation_deg`).

    Returns
    -------
    ndarray (F, 15), cm
    """
    t = np.asarray(track_cam, float)
    g = np.asarray(truth_world, float)
    if t.shape != g.shape or t.ndim != 3 or t.shape[-1] != 3:
        raise ValueError(f"track and truth must both have shape (F, J, 3), got {t.shape} and {g.shape}")
    t = t - t[:, :1]
    g = g - g[:, :1]
    R = rotation_y(np.asarray(rotation_deg, float).reshape(-1))
    if R.shape[0] != t.shape[0]:
        raise ValueError(f"rotation_deg must have {t.shape[0]} entries, got {R.shape[0]}")
    return np.linalg.norm(np.einsum("fij,fkj->fki", R, t) - g, axis=-1)


def procrustes_errors(pred, truth) -> np.ndarray:
    """Per-joint distances after per-frame similarity (Procrustes) alignment, (F, J).

    Rotation (proper, no reflection), uniform scale and translation aligning ``pred``
    (F, J, 3) to ``truth`` (F, J, 3) in the least-squares sense (Umeyama). Frames with NaN
    give NaN.
    """
    x = np.asarray(pred, float)
    y = np.asarray(truth, float)
    if x.shape != y.shape or x.ndim != 3 or x.shape[-1] != 3:
        raise ValueError(f"pred and truth must both have shape (F, J, 3), got {x.shape} and {y.shape}")
    bad = ~(np.isfinite(x).all(axis=(1, 2)) & np.isfinite(y).all(axis=(1, 2)))
    x = np.where(bad[:, None, None], 0.0, x)
    y = np.where(bad[:, None, None], 0.0, y)
    xc = x - x.mean(axis=1, keepdims=True)
    yc = y - y.mean(axis=1, keepdims=True)
    cov = np.einsum("fji,fjk->fik", yc, xc)            # sum_j y_j x_j^T
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    s = s.copy()
    s[:, 2] *= d
    u = u.copy()
    u[:, :, 2] *= d[:, None]
    rot = u @ vt
    var = np.sum(xc ** 2, axis=(1, 2))
    scale = np.where(var > 0, s.sum(axis=1) / np.where(var > 0, var, 1.0), 1.0)
    aligned = scale[:, None, None] * np.einsum("fik,fjk->fji", rot, xc) + y.mean(axis=1, keepdims=True)
    err = np.linalg.norm(aligned - y, axis=-1)
    err[bad] = np.nan
    return err


@dataclass(frozen=True)
class EvaluationResult:
    """Per-frame errors of a track against synthetic ground truth (section 3.1).

    Attributes
    ----------
    name : str
        Ground-truth clip name.
    correction : str
        Rotation correction used for the 3D relative error.
    frame_index : ndarray (F,) int64
        Every ground-truth frame.
    valid : ndarray (F,) bool
        The track has a valid pose for the frame.
    error_2d_px : ndarray (F,) float64
        Mean 2D joint error (pixels), NaN where not valid.
    error_3d_cm : ndarray (F,) float64
        Mean 3D relative joint error (cm), NaN where not valid.
    pa_mpjpe_cm : ndarray (F,) float64
        Procrustes-aligned mean joint error (cm), NaN where not valid.
    facing_error_deg : ndarray (F,) float64
        Absolute facing error after the same rotation (degrees), NaN where unknown.
    rotation_deg : ndarray (F,) float64
        World-from-track yaw used per frame.
    per_joint_3d_cm : ndarray (15,) float64
        Mean 3D relative error of each HumanEva joint over the valid frames.
    """

    name: str
    correction: str
    frame_index: np.ndarray
    valid: np.ndarray
    error_2d_px: np.ndarray
    error_3d_cm: np.ndarray
    pa_mpjpe_cm: np.ndarray
    facing_error_deg: np.ndarray
    rotation_deg: np.ndarray
    per_joint_3d_cm: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.frame_index.shape[0])

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    def summary(self) -> dict[str, float]:
        """Mean, median and std of each series over the valid frames, plus coverage."""
        return pooled_summary([self])

    def table(self) -> str:
        """Plain-text summary table."""
        s = self.summary()
        rows = [("2D joint error (px)", "error_2d_px"), ("3D relative error (cm)", "error_3d_cm"),
                ("PA-MPJPE (cm)", "pa_mpjpe_cm"), ("facing error (deg)", "facing_error_deg")]
        lines = [f"clip {self.name}: {self.n_valid}/{self.n_frames} frames tracked "
                 f"({100 * s['coverage']:.0f}%), rotation correction: {self.correction}",
                 f"{'measure':<24}{'mean':>9}{'median':>9}{'std':>9}"]
        for label, key in rows:
            lines.append(f"{label:<24}{s[key + '_mean']:>9.2f}{s[key + '_median']:>9.2f}{s[key + '_std']:>9.2f}")
        return "\n".join(lines)


def evaluate(track: PoseTrack, gt: GroundTruth, *, correction: RotationCorrection = "figure3") -> EvaluationResult:
    """Score a pose track against the ground truth of a synthetic clip (section 3.1).

    Parameters
    ----------
    track : PoseTrack
        ``frame_index`` refers to the clip's video frames.
    gt : GroundTruth
    correction : {"figure3", "camera_yaw", "none"}
        Vertical-axis rotation applied to the track before the 3D relative error
        (:func:`evaluation_rotation_deg`).

    Returns
    -------
    EvaluationResult
        One row per ground-truth frame; frames the track does not cover are not valid.

    Raises
    ------
    InputError
        The track refers to frames the clip does not have.
    """
    n = len(gt)
    fi = np.asarray(track.frame_index)
    if fi.size and (fi.min() < 0 or fi.max() >= n):
        raise InputError(f"track covers frames {int(fi.min())}..{int(fi.max())} but clip {gt.name!r} has frames "
                         f"0..{n - 1}: evaluate the track against the clip it was computed on")
    nj = len(HUMANEVA_JOINTS)
    j3 = np.full((n, nj, 3), np.nan)
    j2 = np.full((n, nj, 2), np.nan)
    face = np.full(n, np.nan)
    valid = np.zeros(n, bool)
    ok = np.asarray(track.valid) & np.isfinite(track.joints_3d).all(axis=(1, 2))
    j3[fi[ok]] = track.joints_3d[ok]
    j2[fi[ok]] = track.joints_2d[ok]
    face[fi[ok]] = track.facing_deg[ok]
    valid[fi[ok]] = True
    rot = evaluation_rotation_deg(gt, correction=correction)
    e2 = joint_errors_2d(j2, gt.joints_2d).mean(axis=1)
    per3 = relative_errors_3d(np.where(valid[:, None, None], j3, 0.0), gt.joints_3d, rot)
    per3[~valid] = np.nan
    pa = procrustes_errors(j3, gt.joints_3d - gt.joints_3d[:, :1]).mean(axis=1)
    ferr = np.abs(wrap_degrees(face + rot - gt.facing_deg))
    per_joint = np.nanmean(per3[valid], axis=0) if valid.any() else np.full(nj, np.nan)
    return EvaluationResult(name=gt.name, correction=correction, frame_index=np.arange(n, dtype=np.int64),
                            valid=valid, error_2d_px=np.where(valid, e2, np.nan), error_3d_cm=per3.mean(axis=1),
                            pa_mpjpe_cm=pa, facing_error_deg=ferr, rotation_deg=rot, per_joint_3d_cm=per_joint)


def pooled_summary(results) -> dict[str, float]:
    """Mean, median and std by frame over several clips (frames pooled, as in Table 1).

    Parameters
    ----------
    results : sequence of EvaluationResult

    Returns
    -------
    dict
        Same keys as :meth:`EvaluationResult.summary`.
    """
    results = list(results)
    if not results:
        raise ValueError("pooled_summary needs at least one EvaluationResult")
    cat = {k: np.concatenate([getattr(r, k) for r in results])
           for k in ("error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg")}
    n = sum(r.n_frames for r in results)
    nv = sum(r.n_valid for r in results)
    out: dict[str, float] = {"n_frames": float(n), "n_valid": float(nv), "coverage": nv / max(n, 1)}
    for key, v in cat.items():
        v = v[np.isfinite(v)]
        for stat, fn in (("mean", np.mean), ("median", np.median), ("std", np.std)):
            out[f"{key}_{stat}"] = float(fn(v)) if v.size else float("nan")
    return out


def representation_track(gt: GroundTruth, *, cm_per_unit: float, skeleton=None) -> PoseTrack:
    """The ground truth as the library's pose representation expresses it (section 3.3).

    Each ground-truth pose is normalized like a library pose (standard bone lengths, units,
    pelvis yaw removed: :func:`~recogpose_core.normalize_pose`), scaled back to cm with the
    library's ``cm_per_unit`` (median training height) and turned into camera-aligned axes
    with the Figure 3 rotation; the 2D joints are the ground truth's. Its error is the floor
    a perfect recognizer reaches with that library (the paper measures 3.7 +- 0.2 cm for its
    format conversion on S1-Walking-1).

    Parameters
    ----------
    gt : GroundTruth
    cm_per_unit : float
        Centimetres per library unit (``PoseLibrary.cm_per_unit`` / ``cm_per_unit(clips)``).
    skeleton : str, optional
        The library's standard skeleton (``PoseLibrary.skeleton``; default ``"cmu_bvh"``).

    Returns
    -------
    PoseTrack
    """
    if not cm_per_unit > 0:
        raise ValueError(f"cm_per_unit must be positive, got {cm_per_unit}")
    body, facing = normalize_pose(gt.canonical_3d, skeleton=skeleton)
    rot = evaluation_rotation_deg(gt)
    az = facing - rot                                    # view azimuth of the track (facing to camera)
    cam = np.einsum("fij,fkj->fki", rotation_y(az), body[:, list(HUMANEVA_INDEX)]) * cm_per_unit
    n = len(gt)
    return PoseTrack(fps=gt.fps, frame_index=np.arange(n, dtype=np.int64), valid=np.ones(n, bool),
                     joints_3d=cam - cam[:, :1], joints_2d=gt.joints_2d.copy(), facing_deg=wrap_degrees(az))


def ground_truth_track(gt: GroundTruth, *, correction: RotationCorrection = "figure3") -> PoseTrack:
    """The ground truth in a track's camera-aligned axes (for drawing it beside a track).

    The inverse of the rotation the 3D error applies to a track (:func:`evaluation_rotation_deg`):
    pelvis-relative joints turned about the vertical axis by ``-rotation``; the facing the same
    way, the 2D joints the ground truth's.

    Parameters
    ----------
    gt : GroundTruth
    correction : {"figure3", "camera_yaw", "none"}, keyword-only

    Returns
    -------
    PoseTrack
        One valid frame per ground-truth frame, cm.
    """
    rot = evaluation_rotation_deg(gt, correction=correction)
    rel = gt.joints_3d - gt.joints_3d[:, :1]
    cam = np.einsum("fij,fkj->fki", rotation_y(-rot), rel)
    n = len(gt)
    return PoseTrack(fps=gt.fps, frame_index=np.arange(n, dtype=np.int64), valid=np.ones(n, bool), joints_3d=cam,
                     joints_2d=gt.joints_2d.copy(), facing_deg=wrap_degrees(gt.facing_deg - rot))


def write_evaluation_csv(result: EvaluationResult, path) -> None:
    """Per-frame errors as CSV (``frame, valid, error_2d_px, error_3d_cm, pa_mpjpe_cm,
    facing_error_deg, rotation_deg``; empty cells for NaN), written atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = ("error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg", "rotation_deg")
    w.writerow(("frame", "valid") + keys)
    for i in range(result.n_frames):
        vals = [getattr(result, k)[i] for k in keys]
        w.writerow([int(result.frame_index[i]), int(result.valid[i])] + ["" if not np.isfinite(v) else f"{v:.4f}" for v in vals])
    write_bytes_atomic(path, buf.getvalue().encode("utf-8"))


def plot_evaluation(result: EvaluationResult, path, *, fps: float | None = None) -> None:
    """Per-frame error plot (2D px, 3D relative cm, PA-MPJPE cm) as a PNG (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = result.frame_index / fps if fps else result.frame_index
    s = result.summary()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    axes[0].plot(x, result.error_2d_px, color="tab:blue", lw=1.2)
    axes[0].axhline(s["error_2d_px_mean"], color="tab:blue", ls="--", lw=0.8)
    axes[0].set_ylabel("2D joint error (px)")
    axes[0].set_title(f"{result.name}: 2D {s['error_2d_px_mean']:.1f} px, 3D {s['error_3d_cm_mean']:.1f} cm "
                      f"(median {s['error_3d_cm_median']:.1f}), PA-MPJPE {s['pa_mpjpe_cm_mean']:.1f} cm, "
                      f"coverage {100 * s['coverage']:.0f}%", fontsize=9)
    axes[1].plot(x, result.error_3d_cm, color="tab:red", lw=1.2, label=f"3D relative ({result.correction})")
    axes[1].plot(x, result.pa_mpjpe_cm, color="tab:green", lw=1.2, label="PA-MPJPE")
    axes[1].set_ylabel("error (cm)")
    axes[1].set_xlabel("time (s)" if fps else "frame")
    axes[1].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
        missing = ~result.valid
        if missing.any():
            ax.fill_between(x, 0, 1, where=missing, transform=ax.get_xaxis_transform(), color="0.85", lw=0)
    fig.tight_layout()
    write_figure_atomic(fig, path, dpi=110)
