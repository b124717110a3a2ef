"""``lowpass``: zero-phase low-pass smoothing of a pose track (section 2.4, last paragraph).

The paper smooths "each parameter" of "a pose parameterization, chosen such that no
parameter includes a discontinuity within the human range of motion". This one is:

* each bone of the HumanEva skeleton (pelvis->thorax->head, thorax->shoulder->elbow->wrist,
  pelvis->hip->knee->ankle; :data:`BONES`) as the *unit direction vector* of the bone in the
  camera frame: three numbers that vary continuously for any rotation (no angle wraps, no
  gimbal lock), renormalized to unit length after filtering, and the bone's length,
  filtered as its own parameter: a track of constant bone lengths (library poses are
  scaled to standard lengths, section 2.2) keeps them exactly, and length jitter (from a
  per-frame scale) is smoothed too;
* the pelvis position (root-relative tracks have it at 0; kept general);
* the facing angle as ``(cos, sin)``, turned back into degrees by ``atan2`` (continuous
  through +-180);
* the 2D joints, coordinate by coordinate (pixel positions are continuous).

Each parameter is filtered over time by a Butterworth low-pass of order ``order`` and
cut-off ``cutoff_hz`` (relative to ``track.fps``), run forward and backward (zero phase,
``scipy.signal.sosfiltfilt``, odd extension at the ends so that trends are kept). Filtering
is applied separately to each run of consecutive valid frames (an invalid frame, or a jump
in ``frame_index``, ends a run); invalid frames stay invalid and untouched. A cut-off at or
above the Nyquist rate ``fps / 2`` leaves the track unchanged.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from recogpose_core import (
    CANONICAL_PARENTS,
    HUMANEVA_INDEX,
    HUMANEVA_JOINTS,
    InputError,
    PoseTrack,
    Smoother,
    StageParams,
    wrap_degrees,
)

__all__ = ["LowPassSmoother", "LowPassParams", "BONES", "valid_runs", "lowpass_filter"]


def _humaneva_bones() -> tuple[tuple[int, int], ...]:
    """``(parent, child)`` pairs of HumanEva joint indices, parents before children."""
    pos = {c: h for h, c in enumerate(HUMANEVA_INDEX)}
    bones = []
    for h, c in enumerate(HUMANEVA_INDEX):
        p = CANONICAL_PARENTS[c]
        while p >= 0 and p not in pos:  # skip joints the 15-joint set lacks (neck)
            p = CANONICAL_PARENTS[p]
        if p >= 0:
            bones.append((pos[p], h))
    return tuple(bones)


BONES: tuple[tuple[int, int], ...] = _humaneva_bones()
"""The 14 bones ``(parent, child)`` of the 15 HumanEva joints, in an order where every
parent is placed before its children (the pelvis, index 0, is the root)."""


class LowPassParams(StageParams):
    """Parameters of :class:`LowPassSmoother`."""

    cutoff_hz: float = Field(
        6.0,
        gt=0.0,
        le=1000.0,
        description="Low-pass cut-off frequency (Hz, relative to the track's fps). The paper does not "
        "state one; 6 Hz is the usual cut-off for human movement (gait harmonics lie below it).",
    )
    order: int = Field(2, ge=1, le=8, description="Butterworth order (doubled by the forward-backward pass).")


def valid_runs(valid: np.ndarray, frame_index: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Half-open ``(start, stop)`` row ranges of consecutive valid frames.

    Parameters
    ----------
    valid : ndarray of shape (F,), bool
    frame_index : ndarray of shape (F,), int, optional
        A jump of more than one frame also ends a run.

    Returns
    -------
    list of (int, int)
    """
    v = np.asarray(valid, bool)
    cont = np.zeros(v.shape[0], bool)  # row i continues the run of row i - 1
    cont[1:] = v[1:] & v[:-1]
    if frame_index is not None:
        cont[1:] &= np.diff(np.asarray(frame_index)) == 1
    starts = np.flatnonzero(v & ~cont)
    stops = np.flatnonzero(v & ~np.append(cont[1:], False)) + 1
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def lowpass_filter(x: np.ndarray, *, fps: float, cutoff_hz: float, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a series along axis 0.

    Parameters
    ----------
    x : ndarray of shape (n, ...), float
        ``n`` consecutive samples at ``fps``.
    fps, cutoff_hz : float
    order : int

    Returns
    -------
    ndarray of shape (n, ...), float64
        ``x`` itself (as float64) when ``n < 2`` or the cut-off is at or above Nyquist.
    """
    from scipy.signal import butter, sosfiltfilt  # imported here: scipy.signal costs ~1 s at every CLI start

    x = np.asarray(x, np.float64)
    wn = cutoff_hz / (0.5 * fps)
    if x.shape[0] < 2 or wn >= 1.0:
        return x.copy()
    sos = butter(order, wn, output="sos")
    default_pad = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    return sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=min(default_pad, x.shape[0] - 1))


def _smooth_run(j3, j2, facing, *, fps, cutoff_hz, order):
    """Smooth one run of valid frames: j3 (n,15,3), j2 (n,15,2), facing (n,) degrees."""
    par = np.array([p for p, _ in BONES])
    chi = np.array([c for _, c in BONES])
    vec = j3[:, chi] - j3[:, par]  # (n, 14, 3)
    length = np.linalg.norm(vec, axis=-1, keepdims=True)
    direction = np.divide(vec, length, out=np.zeros_like(vec), where=length > 0)
    filt = dict(fps=fps, cutoff_hz=cutoff_hz, order=order)
    d = lowpass_filter(direction, **filt)
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    ok = norm > 1e-6  # a direction reversing within the filter window: keep the original
    d = np.where(ok, d / np.where(ok, norm, 1.0), direction)
    length = np.maximum(lowpass_filter(length, **filt), 0.0)
    out3 = np.empty_like(j3)
    out3[:, 0] = lowpass_filter(j3[:, 0], **filt)
    for k, (p, c) in enumerate(BONES):  # parents are placed before their children
        out3[:, c] = out3[:, p] + length[:, k] * d[:, k]
    out2 = lowpass_filter(j2, **filt)
    a = np.deg2rad(facing)
    cs = lowpass_filter(np.stack([np.cos(a), np.sin(a)], -1), **filt)
    fac = np.rad2deg(np.arctan2(cs[:, 1], cs[:, 0]))
    fac = np.where(np.hypot(cs[:, 0], cs[:, 1]) > 1e-6, wrap_degrees(fac), facing)
    return out3, out2, fac


class LowPassSmoother(Smoother):
    """Zero-phase Butterworth low-pass of bone directions, facing (cos, sin) and 2D joints."""

    name: ClassVar[str] = "lowpass"
    Params: ClassVar[type[StageParams]] = LowPassParams

    def prepare(self) -> None:
        """Import what :meth:`smooth` needs (``scipy.signal``, about 1 s of CPU) before its first
        call: ``track_frames`` calls this in a thread while its front process fits the background."""
        import scipy.signal  # noqa: F401

    def smooth(self, track: PoseTrack) -> PoseTrack:
        """Smoothed copy of ``track`` (module docstring).

        Parameters
        ----------
        track : PoseTrack
            ``joints_3d`` (F, 15, 3) cm, ``joints_2d`` (F, 15, 2) px, ``facing_deg`` (F,).

        Returns
        -------
        PoseTrack
            Same frames, validity and diagnostics; valid frames smoothed run by run
            (constant bone lengths are kept); invalid frames copied as they are.
        """
        if not isinstance(track, PoseTrack):
            raise InputError(f"lowpass smoother needs a recogpose_core.PoseTrack, got {type(track).__name__}")
        j3 = np.array(track.joints_3d, dtype=np.float64)
        j2 = np.array(track.joints_2d, dtype=np.float64)
        fac = np.array(track.facing_deg, dtype=np.float64)
        prm = self.params
        for a, b in valid_runs(track.valid, track.frame_index):
            j3[a:b], j2[a:b], fac[a:b] = _smooth_run(
                j3[a:b], j2[a:b], fac[a:b], fps=float(track.fps), cutoff_hz=prm.cutoff_hz, order=prm.order
            )
        return PoseTrack(
            fps=track.fps,
            frame_index=track.frame_index,
            valid=track.valid,
            joints_3d=j3,
            joints_2d=j2,
            facing_deg=fac,
            joint_names=HUMANEVA_JOINTS,
            diagnostics=dict(track.diagnostics),
        )
