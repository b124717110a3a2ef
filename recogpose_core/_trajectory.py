"""The person's path on the ground, the camera's height and tilt, and planted feet (output steps).

The track is pelvis-relative (docs/formats.md). Its 2D registration places each frame's pose
in the image: the pelvis at pixel ``(u, v)`` and a scale ``s`` in pixels per cm (the fit of
``joints_2d`` to ``joints_3d``). With a pinhole camera of focal length ``f`` (px), principal
point ``(c_x, c_y)``, height ``h_c`` above the ground and downward tilt ``theta``, the pelvis
is at optical depth ``z = f / s`` and, ``y_p`` being its height above the ground (from the
pose: the lower ankle stands at the planted-ankle height),

    v - c_y = s (h_c - y_p) / cos(theta) - f tan(theta)                        (1)

so the pelvis row against its scale over the frames gives the tilt and the height
(:func:`fit_camera`, least squares with a weak prior on the tilt). The **ground frame**
(``root_world``) has its origin on the ground below the camera, y up, x the camera's right
and z the horizontal toward the camera (the track's own axes, moved to the ground):

    x = (u - c_x) / s,   y = y_p,   z = -(f / s - (h_c - y_p) sin(theta)) / cos(theta)   (2)

Depth from scale is noisy and proportional to ``f``, which the track cannot tell apart from
the distance (given, or :data:`DEFAULT_FOCAL_PER_WIDTH`). A planted foot does not move in
the world, which ties the pelvis's steps to the pose: :func:`fuse_root` solves one sparse
least-squares problem per horizontal axis (the path near (2), weighted by its noise from the
scale's measured jitter; planted ankles still from frame to frame; small acceleration).
(Estimating ``f`` from the steps as well works with true poses but not with tracked ones,
whose steps are 50-75 % of the true length on the suite, so it is not done.)
:func:`ground_track` runs it all: camera, path, contacts (:mod:`~recogpose_core._contact`),
then pins the planted feet with leg IK on a skeleton of constant bone lengths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._bvh_export import bone_lengths, constant_length_joints, fill_nearest, tpose_offsets
from ._contact import LEGS, ContactParams, contact_runs, detect_contacts, pin_feet, window_slope
from ._types import PoseTrack

__all__ = ["CameraHints", "GroundCamera", "GroundedTrack", "ANKLE_HEIGHT_PER_LEG", "DEFAULT_FOCAL_PER_WIDTH", "registration_scale",
           "fit_camera", "root_from_image", "fuse_root", "ground_track"]

ANKLE_HEIGHT_PER_LEG = 0.145
"""Height of a planted ankle joint above the ground, in leg lengths (hip-knee + knee-ankle).

The HumanEva ankle joint as the motion readers map it sits about 0.145 leg lengths above the
floor when the foot is flat (the 5th percentile of the lower ankle's height in the bundled
CMU walks and runs)."""

DEFAULT_FOCAL_PER_WIDTH = 1.0
"""Focal length assumed when none is given, in image widths (a 53 degree horizontal field of view).

Nothing in a track tells the focal length apart from the distance (the registration scale is
their ratio), so depth along the path is proportional to it: give the real one
(``--camera-focal-px``) for a metric path. Phones and webcams have about 0.7-0.9 image widths,
lab and surveillance cameras longer lenses."""

_TILT_PRIOR_DEG = (5.0, 15.0)  # mean and std of the tilt prior (cameras look slightly down)
_ROW_NOISE_CM = 5.0  # per-sample noise of eq (1)'s camera height, cm
_SAMPLES_PER_S = 5.0  # independent samples per second of a smooth track (for the prior's weight)
_STEP_NOISE_CM = 1.0  # frame-to-frame jitter of a planted ankle in the pose, cm
_ACCEL_CM_S2 = 400.0  # pelvis acceleration scale, cm/s^2
_U_NOISE_PX = 2.0  # pelvis image position noise, px
_SCALE_NOISE_MIN = 0.02  # relative noise of the registration scale, at least
_ITERATIONS = 3  # camera, path and contacts, in turn


@dataclass(frozen=True)
class CameraHints:
    """What is known of the camera (``recogpose track --camera-height-cm`` and the like).

    Attributes
    ----------
    focal_px : float, optional
        Focal length in pixels (> 0).
    tilt_deg : float, optional
        Downward tilt, degrees, in [-89, 89].
    height_cm : float, optional
        Height of the camera above the ground, cm (> 0).
    """

    focal_px: float | None = None
    tilt_deg: float | None = None
    height_cm: float | None = None

    def __post_init__(self):
        for name, lo, hi in (("focal_px", 0.0, None), ("tilt_deg", -89.0, 89.0), ("height_cm", 0.0, None)):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < lo or (hi is not None and v > hi) \
                    or (hi is None and v <= lo):
                bounds = f"in [{lo}, {hi}]" if hi is not None else f"> {lo}"
                raise ValueError(f"camera {name} must be a number {bounds}, got {v!r}")


@dataclass(frozen=True)
class GroundCamera:
    """The camera as seen from the ground frame (the model of eq 1).

    Attributes
    ----------
    focal_px : float
    tilt_deg : float
        Downward tilt (pitch), degrees.
    height_cm : float
        Optical centre above the ground.
    principal_px : (float, float)
        ``(c_x, c_y)``.
    estimated : tuple of str
        The fields estimated from the track (the others were given).
    """

    focal_px: float
    tilt_deg: float
    height_cm: float
    principal_px: tuple[float, float]
    estimated: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {"focal_px": float(self.focal_px), "tilt_deg": float(self.tilt_deg), "height_cm": float(self.height_cm),
                "principal_px": [float(x) for x in self.principal_px], "estimated": list(self.estimated)}


@dataclass(frozen=True)
class GroundedTrack:
    """A track placed in the ground frame, with planted feet.

    Attributes
    ----------
    root_world : ndarray (F, 3)
        Pelvis in the ground frame, cm (nearest valid frame's where the track has none).
    joints_world : ndarray (F, 15, 3)
        The pose on a skeleton of constant bone lengths (``offsets``), at ``root_world``,
        planted feet pinned by leg IK.
    joints_unpinned : ndarray (F, 15, 3)
        The same before pinning.
    contacts : ndarray (F, 2) bool
        Left and right foot planted.
    camera : GroundCamera
    offsets : ndarray (15, 3)
        The T-pose rest skeleton (:func:`~recogpose_core._bvh_export.tpose_offsets`).
    ankle_height_cm : float
        Height of a planted ankle.
    leg_cm : float
        Leg length.
    """

    root_world: np.ndarray
    joints_world: np.ndarray
    joints_unpinned: np.ndarray
    contacts: np.ndarray
    camera: GroundCamera
    offsets: np.ndarray
    ankle_height_cm: float
    leg_cm: float


def registration_scale(track: PoseTrack) -> np.ndarray:
    """Pixels per cm of each frame's 2D registration (least squares of ``joints_2d`` on ``joints_3d``).

    ``u - u_pelvis = s x``, ``v - v_pelvis = -s y`` (the library's orthographic registration).
    Returns (F,), NaN where the frame has no pose or no 2D joints.
    """
    j3, j2 = track.joints_3d, track.joints_2d
    d = j2 - j2[:, :1]
    num = np.sum(d[..., 0] * j3[..., 0] - d[..., 1] * j3[..., 1], axis=1)
    den = np.sum(j3[..., 0] ** 2 + j3[..., 1] ** 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = num / den
    return np.where(np.asarray(track.valid) & np.isfinite(s) & (s > 0), s, np.nan)


def _running_median(x: np.ndarray, half: int) -> np.ndarray:
    """Median over ``[i - half, i + half]`` of a series without NaN (clipped at the ends)."""
    from numpy.lib.stride_tricks import sliding_window_view

    pad = np.pad(x, half, mode="edge")
    return np.median(sliding_window_view(pad, 2 * half + 1), axis=-1)


def fit_camera(scale: np.ndarray, pelvis_v: np.ndarray, pelvis_height: np.ndarray, *, cy: float, focal_px: float,
               fps: float, tilt_deg: float | None = None, height_cm: float | None = None) -> tuple[float, float]:
    """Tilt and height of the camera from eq (1), either given or estimated.

    Each frame gives, for a tilt ``theta``, a camera height
    ``h = (v - c_y + f tan theta) cos theta / s + y_p``; the estimate is the tilt on a grid
    (-20 to 45 degrees) whose heights agree best (and with ``height_cm`` when given), with a
    Gaussian prior on the tilt (5 +- 15 degrees) weighted as ``5`` samples per second. A
    person who keeps one distance gives no tilt evidence: the prior decides.

    Parameters
    ----------
    scale, pelvis_v, pelvis_height : ndarray (N,)
        Registration scale (px/cm), pelvis image row (px), pelvis height above the ground
        (cm), on frames with a pose.
    cy, focal_px, fps : float, keyword-only
    tilt_deg, height_cm : float, optional, keyword-only
        Known values.

    Returns
    -------
    (tilt_deg, height_cm)
    """
    s, v, yp = (np.asarray(a, np.float64) for a in (scale, pelvis_v, pelvis_height))
    if s.size == 0:
        raise ValueError("fit_camera needs at least one frame")
    grid = np.array([tilt_deg], float) if tilt_deg is not None else np.arange(-20.0, 45.01, 0.25)
    th = np.radians(grid)[:, None]
    h = (v[None] - cy + focal_px * np.tan(th)) * np.cos(th) / s[None] + yp[None]
    centre = np.median(h, axis=1, keepdims=True) if height_cm is None else np.full((grid.size, 1), float(height_cm))
    n_eff = max(1.0, s.size / fps * _SAMPLES_PER_S)
    cost = np.mean((h - centre) ** 2, axis=1) / _ROW_NOISE_CM ** 2 * n_eff
    cost += ((grid - _TILT_PRIOR_DEG[0]) / _TILT_PRIOR_DEG[1]) ** 2
    cost = np.where(centre[:, 0] > 0, cost, np.inf)  # the camera is above the ground
    k = int(np.argmin(cost)) if np.isfinite(cost).any() else int(np.argmin(np.abs(grid - _TILT_PRIOR_DEG[0])))
    return float(grid[k]), float(centre[k, 0])


def root_from_image(scale: np.ndarray, pelvis_uv: np.ndarray, pelvis_height: np.ndarray,
                    camera: GroundCamera) -> np.ndarray:
    """Pelvis in the ground frame from the registration alone (eq 2).

    scale: (N,) px/cm; pelvis_uv: (N, 2) px; pelvis_height: (N,) cm -> (N, 3) cm.
    """
    th = np.radians(camera.tilt_deg)
    cx, _ = camera.principal_px
    z_cam = camera.focal_px / scale
    depth = (z_cam - (camera.height_cm - pelvis_height) * np.sin(th)) / np.cos(th)
    return np.stack([(pelvis_uv[:, 0] - cx) / scale, pelvis_height, -depth], axis=1)


def fuse_root(data: np.ndarray, sigma: np.ndarray, ankle_offsets: np.ndarray, contacts: np.ndarray, *,
              fps: float) -> np.ndarray:
    """One horizontal axis of the path: data, planted feet and smoothness in one least squares.

    Minimizes over the path ``r``::

        sum_t ((r_t - data_t) / sigma_t)^2                                             data (eq 2)
      + sum_{t, k planted at t-1 and t} ((r_t + o_kt) - (r_{t-1} + o_k,t-1))^2 / (1 cm)^2  still feet
      + sum_t (r_{t+1} - 2 r_t + r_{t-1})^2 / (400 cm/s^2 / fps^2)^2                     smoothness

    Parameters
    ----------
    data : ndarray (F,)
        The axis from eq (2); NaN where the frame has no pose (no data term).
    sigma : ndarray (F,)
        Its noise, cm.
    ankle_offsets : ndarray (F, 2)
        Left and right ankle minus pelvis along the axis, cm.
    contacts : ndarray (F, 2) bool
        Where each foot is still.
    fps : float, keyword-only

    Returns
    -------
    ndarray (F,)
    """
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    n = data.shape[0]
    ok = np.isfinite(data)
    t_data = np.flatnonzero(ok)
    blocks = [(t_data, [t_data], [np.ones(t_data.size)], data[ok], 1.0 / sigma[ok])]
    for k in range(2):
        t = np.flatnonzero(contacts[1:, k] & contacts[:-1, k]) + 1
        blocks.append((t, [t, t - 1], [np.ones(t.size), -np.ones(t.size)],
                       -(ankle_offsets[t, k] - ankle_offsets[t - 1, k]), np.full(t.size, 1.0 / _STEP_NOISE_CM)))
    t = np.arange(1, n - 1)
    blocks.append((t, [t - 1, t, t + 1], [np.ones(t.size), -2 * np.ones(t.size), np.ones(t.size)], np.zeros(t.size),
                   np.full(t.size, fps * fps / _ACCEL_CM_S2)))
    rows, cols, vals, rhs = [], [], [], []
    r0 = 0
    for t, cs, vs, b, w in blocks:
        for c, v in zip(cs, vs):
            rows.append(r0 + np.arange(t.size))
            cols.append(c)
            vals.append(v * w)
        rhs.append(b * w)
        r0 += t.size
    a = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, n))
    ata = (a.T @ a).tocsc() + sparse.identity(n, format="csc") * 1e-9
    return np.asarray(spsolve(ata, a.T @ np.concatenate(rhs))).reshape(n)


def _run_cores(contacts: np.ndarray, trim: float = 0.25) -> np.ndarray:
    """Planted runs without their first and last ``trim`` (heel strike and push-off move the ankle).

    contacts: (F, 2) bool -> (F, 2) bool
    """
    core = np.zeros_like(contacts)
    for k in range(contacts.shape[1]):
        for a, b in contact_runs(contacts[:, k]):
            cut = int(np.ceil(trim * (b - a)))
            core[a + cut:b - cut, k] = True
    return core


def ground_track(track: PoseTrack, *, image_size: tuple[int, int], camera: CameraHints = CameraHints(),
                 contact: ContactParams = ContactParams(), pin: bool = True) -> GroundedTrack:
    """Place a track in the ground frame: camera, root path, planted feet, pinned legs.

    Parameters
    ----------
    track : PoseTrack
        Needs ``joints_2d`` (its registration) on the frames it has valid.
    image_size : (int, int), keyword-only
        ``(width, height)`` of the video (the principal point is its centre).
    camera : CameraHints, keyword-only
        Known camera focal length (px), downward tilt (degrees) and height (cm). The tilt and
        height not given are estimated (:func:`fit_camera`); the focal not given is
        :data:`DEFAULT_FOCAL_PER_WIDTH` image widths.
    contact : ContactParams, keyword-only
    pin : bool, keyword-only
        Pin planted feet (else ``joints_world`` is ``joints_unpinned``).

    Returns
    -------
    GroundedTrack

    Raises
    ------
    ValueError
        No valid frame with 2D joints, or a bad camera value.
    """
    w, hgt = image_size
    if not (w > 0 and hgt > 0):
        raise ValueError(f"image_size must be positive, got {image_size!r}")
    focal_px, tilt_deg, height_cm = camera.focal_px, camera.tilt_deg, camera.height_cm
    n = len(track)
    scale = registration_scale(track)
    ok = np.isfinite(scale) & np.all(np.isfinite(track.joints_2d[:, 0]), axis=1)
    if not ok.any():
        raise ValueError("the track has no valid frame with 2D joints to place on the ground")
    offsets = tpose_offsets(track.joints_3d)
    rel = constant_length_joints(fill_nearest(track.joints_3d, ok), offsets)  # pelvis at the origin
    lengths = bone_lengths(rel)
    leg = [(lengths[ki], lengths[ai]) for _, ki, ai in LEGS]
    leg_cm = float(np.mean([a + b for a, b in leg]))
    ankle_h = ANKLE_HEIGHT_PER_LEG * leg_cm
    ankles = rel[:, [ai for _, _, ai in LEGS]]
    pelvis_h = ankle_h - ankles[:, :, 1].min(axis=1)
    uv = fill_nearest(track.joints_2d[:, 0], ok)
    s = fill_nearest(scale, ok)
    # the scale's jitter about its running median: the noise of depth from scale
    logs = np.log(s)
    half = max(1, int(round(0.125 * track.fps)))
    resid = (logs - _running_median(logs, half))[ok]
    # (at least 2 %: the orthographic registration's scale also varies with the pose, slowly)
    sig_logs = max(_SCALE_NOISE_MIN, 1.4826 * float(np.median(np.abs(resid - np.median(resid)))))
    cx, cy = (w - 1) / 2.0, (hgt - 1) / 2.0
    f = float(focal_px) if focal_px is not None else DEFAULT_FOCAL_PER_WIDTH * w
    # first contacts without the camera: the pelvis moves as the lower foot's step odometry says
    lower = np.argmin(ankles[:, :, 1], axis=1)
    step = -window_slope(ankles[np.arange(n), lower][:, [0, 2]], max(1, int(round(0.02 * track.fps))))
    step = window_slope(np.cumsum(step, axis=0), max(1, int(round(0.25 * track.fps))))
    odo = np.cumsum(step, axis=0)
    root = np.stack([odo[:, 0], pelvis_h, odo[:, 1]], axis=1)
    contacts = detect_contacts((rel + root[:, None])[:, [ai for _, _, ai in LEGS]], fps=track.fps, leg_cm=leg_cm,
                               valid=ok, params=contact)
    est = tuple(k for k, v in (("tilt_deg", tilt_deg), ("height_cm", height_cm)) if v is None)
    for _ in range(_ITERATIONS):
        tilt, h_c = fit_camera(s[ok], uv[ok, 1], pelvis_h[ok], cy=cy, focal_px=f, fps=track.fps,
                               tilt_deg=tilt_deg, height_cm=height_cm)
        img = root_from_image(s, uv, pelvis_h, GroundCamera(focal_px=f, tilt_deg=tilt, height_cm=h_c,
                                                            principal_px=(cx, cy)))
        core = _run_cores(contacts)
        sig_x = np.sqrt((_U_NOISE_PX / s) ** 2 + (img[:, 0] * sig_logs) ** 2)
        sig_z = np.abs(img[:, 2]) * sig_logs + 1.0
        x = fuse_root(np.where(ok, img[:, 0], np.nan), sig_x, ankles[:, :, 0], core, fps=track.fps)
        z = fuse_root(np.where(ok, img[:, 2], np.nan), sig_z, ankles[:, :, 2], core, fps=track.fps)
        root = np.stack([x, pelvis_h, z], axis=1)
        contacts = detect_contacts((rel + root[:, None])[:, [ai for _, _, ai in LEGS]], fps=track.fps, leg_cm=leg_cm,
                                   valid=ok, root_world=root, params=contact)
    cam = GroundCamera(focal_px=f, tilt_deg=tilt, height_cm=h_c, principal_px=(cx, cy),
                       estimated=("focal_px",) * (focal_px is None) + est)
    unpinned = rel + root[:, None]
    pinned = pin_feet(unpinned, contacts, fps=track.fps, ankle_height_cm=ankle_h, lengths=tuple(leg),
                      blend_s=contact.blend_s) if pin else unpinned
    return GroundedTrack(root_world=root, joints_world=pinned, joints_unpinned=unpinned, contacts=contacts,
                         camera=cam, offsets=offsets, ankle_height_cm=float(ankle_h), leg_cm=leg_cm)
