"""Smoother plugins: lowpass keeps smooth tracks, removes jitter, keeps bone lengths, respects
invalid frames; none is the identity."""

import numpy as np
import pytest

from recogpose_core import ConfigError, InputError, PoseTrack, Smoother
from recogpose_plugins.smoothing import BONES, LowPassSmoother, NoSmoother, register_stage_classes, valid_runs

FPS = 60.0
REST = {  # rest direction (camera frame, y up) and length (cm) of each bone, by child joint
    1: ((0, 1, 0), 50), 2: ((0, 1, 0), 30), 3: ((1, 0.2, 0), 18), 4: ((0.1, -1, 0), 30), 5: ((0, -1, 0.1), 25),
    6: ((-1, 0.2, 0), 18), 7: ((-0.1, -1, 0), 30), 8: ((0, -1, 0.1), 25),
    9: ((1, -0.3, 0), 10), 10: ((0, -1, 0), 45), 11: ((0, -1, 0), 42),
    12: ((-1, -0.3, 0), 10), 13: ((0, -1, 0), 45), 14: ((0, -1, 0), 42),
}


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([np.ones_like(a), 0 * a, 0 * a], -1),
                     np.stack([0 * a, c, -s], -1), np.stack([0 * a, s, c], -1)], -2)


def smooth_track(n=180, valid=None, facing=None):
    """A walking-like track: limbs swing at 1 Hz, body turns slowly; exact FK, fixed lengths."""
    t = np.arange(n) / FPS
    j3 = np.zeros((n, 15, 3))
    for k, (p, c) in enumerate(BONES):
        d0, length = REST[c]
        d0 = np.asarray(d0, float) / np.linalg.norm(d0)
        swing = 0.5 * np.sin(2 * np.pi * 1.0 * t + 0.7 * k) if c in (4, 5, 7, 8, 10, 11, 13, 14) else 0.05 * np.sin(2 * np.pi * 0.5 * t)
        d = np.einsum("nij,j->ni", rot_x(swing), d0)
        j3[:, c] = j3[:, p] + length * d
    j2 = 300 + 2.0 * j3[..., :2] * np.array([1, -1]) + np.array([40 * t, 0 * t]).T[:, None]  # walks right
    fac = np.rad2deg(0.3 * t) if facing is None else facing
    v = np.ones(n, bool) if valid is None else valid
    j3 = np.where(v[:, None, None], j3, np.nan)
    j2 = np.where(v[:, None, None], j2, np.nan)
    return PoseTrack(fps=FPS, frame_index=np.arange(n), valid=v, joints_3d=j3, joints_2d=j2,
                     facing_deg=np.where(v, fac, np.nan), diagnostics={"pool": np.full(n, 7.0)})


def with_noise(track, sigma, seed=0, sigma_2d=2.0, sigma_fac=5.0):
    rng = np.random.default_rng(seed)
    n = len(track)
    return PoseTrack(fps=track.fps, frame_index=track.frame_index, valid=track.valid,
                     joints_3d=track.joints_3d + rng.normal(0, sigma, (n, 15, 3)),
                     joints_2d=track.joints_2d + rng.normal(0, sigma_2d, (n, 15, 2)),
                     facing_deg=track.facing_deg + rng.normal(0, sigma_fac, n))


def bone_lengths(j3):
    return np.stack([np.linalg.norm(j3[:, c] - j3[:, p], axis=-1) for p, c in BONES], -1)


def accel(x):
    """Mean magnitude of the frame-to-frame second difference."""
    return np.nanmean(np.linalg.norm(np.diff(x, 2, axis=0), axis=-1))


def test_hook_and_bones():
    assert {(c.kind, c.name) for c in register_stage_classes()} == {("smoother", "lowpass"), ("smoother", "none")}
    assert all(issubclass(c, Smoother) for c in register_stage_classes())
    assert len(BONES) == 14 and (1, 2) in BONES and (0, 9) in BONES  # head hangs off the thorax
    seen = {0}
    for p, c in BONES:
        assert p in seen
        seen.add(c)


def test_smooth_track_is_left_unchanged():
    tr = smooth_track()
    out = LowPassSmoother().smooth(tr)
    assert np.abs(out.joints_3d - tr.joints_3d).max() < 0.5  # cm, on limbs moving ~1 m/s
    assert np.abs(out.joints_2d - tr.joints_2d).max() < 0.5  # px
    assert np.abs(out.facing_deg - tr.facing_deg).max() < 0.2
    np.testing.assert_array_equal(out.diagnostics["pool"], tr.diagnostics["pool"])


def jitter_directions(track, sigma_rad, seed=1):
    """The same skeleton (bone lengths exactly kept) with random jitter of every bone's direction."""
    rng = np.random.default_rng(seed)
    j3 = track.joints_3d
    out = np.zeros_like(j3)
    for p, c in BONES:
        v = j3[:, c] - j3[:, p]
        length = np.linalg.norm(v, axis=-1, keepdims=True)
        d = v / length + rng.normal(0, sigma_rad, v.shape)
        out[:, c] = out[:, p] + length * d / np.linalg.norm(d, axis=-1, keepdims=True)
    return PoseTrack(fps=track.fps, frame_index=track.frame_index, valid=track.valid, joints_3d=out,
                     joints_2d=track.joints_2d, facing_deg=track.facing_deg)


def test_jitter_is_removed():
    clean = smooth_track()
    noisy = with_noise(clean, 1.5)
    out = LowPassSmoother().smooth(noisy)
    for key in ("joints_3d", "joints_2d"):
        a_noisy, a_out = accel(getattr(noisy, key)), accel(getattr(out, key))
        assert a_out < 0.2 * a_noisy
        err_noisy = np.abs(getattr(noisy, key) - getattr(clean, key)).mean()
        assert np.abs(getattr(out, key) - getattr(clean, key)).mean() < 0.7 * err_noisy
    assert accel(out.facing_deg[:, None]) < 0.2 * accel(noisy.facing_deg[:, None])
    # lower cut-off: smoother still
    assert accel(LowPassSmoother(cutoff_hz=2.0).smooth(noisy).joints_3d) < accel(out.joints_3d)


def test_bone_lengths_are_kept():
    clean = smooth_track()
    noisy = jitter_directions(clean, 0.05)
    out = LowPassSmoother().smooth(noisy)
    np.testing.assert_allclose(bone_lengths(out.joints_3d), bone_lengths(clean.joints_3d), rtol=1e-9)
    assert accel(out.joints_3d) < 0.2 * accel(noisy.joints_3d)
    assert np.abs(out.joints_3d - clean.joints_3d).mean() < 0.5 * np.abs(noisy.joints_3d - clean.joints_3d).mean()


def test_invalid_frames_stay_invalid_and_break_runs():
    valid = np.ones(150, bool)
    valid[60:64] = False
    tr = with_noise(smooth_track(150, valid=valid), 1.0)
    out = LowPassSmoother().smooth(tr)
    np.testing.assert_array_equal(out.valid, valid)
    assert np.isnan(out.joints_3d[60:64]).all() and np.isnan(out.facing_deg[60:64]).all()
    assert np.isfinite(out.joints_3d[valid]).all() and np.isfinite(out.joints_2d[valid]).all()
    # the runs are filtered independently: changing the second run leaves the first untouched
    j3 = tr.joints_3d.copy()
    j3[64:] += 25.0
    tr2 = PoseTrack(fps=FPS, frame_index=tr.frame_index, valid=valid, joints_3d=j3, joints_2d=tr.joints_2d, facing_deg=tr.facing_deg)
    out2 = LowPassSmoother().smooth(tr2)
    np.testing.assert_array_equal(out2.joints_3d[:60], out.joints_3d[:60])
    # a one-frame run and a gap in frame numbers are handled too
    assert valid_runs(np.array([1, 0, 1, 1, 1], bool), np.array([0, 1, 2, 3, 9])) == [(0, 1), (2, 4), (4, 5)]


def test_facing_through_plus_minus_180_has_no_glitch():
    n = 120
    fac = 170 + 20 * np.arange(n) / n  # 170 -> 190 deg, stored wrapped to [-180, 180)
    wrapped = (fac + 180) % 360 - 180
    tr = smooth_track(n, facing=wrapped)
    out = LowPassSmoother().smooth(tr)
    diff = (out.facing_deg - wrapped + 180) % 360 - 180
    assert np.abs(diff).max() < 0.5
    assert (out.facing_deg >= -180).all() and (out.facing_deg < 180).all()


def test_cutoff_above_nyquist_and_none_smoother():
    tr = with_noise(smooth_track(40), 1.0)
    out = LowPassSmoother(cutoff_hz=40.0).smooth(tr)  # Nyquist is 30 Hz
    np.testing.assert_allclose(out.joints_3d, tr.joints_3d, atol=1e-9)
    assert NoSmoother().smooth(tr) is tr
    with pytest.raises(ConfigError):
        LowPassSmoother(cutoff_hz=0)
    with pytest.raises(ConfigError):
        NoSmoother(cutoff_hz=3)
    with pytest.raises(InputError):
        LowPassSmoother().smooth(np.zeros((3, 15, 3)))
