"""Q_mom's frame-rate factor r^p (``motion_rate_scales(momentum_power=...)``, the chainer's
``rate_momentum_power``): r^4 keeps a smooth motion's Q_mom, r^3 a random-acceleration motion's
expected Q_mom."""

from types import SimpleNamespace

import numpy as np
import pytest

from recogpose_core._motion_terms import motion_rate_scales
from recogpose_plugins.chaining import MomentumViterbi
from recogpose_plugins.chaining._momentum_viterbi import _ChainModel


def _random_acceleration_path(n_s: float, *, fine_hz: float, seed: int) -> np.ndarray:
    """A 3D point whose velocity is a random walk (white-noise acceleration), sampled at ``fine_hz``."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / fine_hz
    n = int(n_s * fine_hz)
    vel = np.cumsum(rng.normal(0.0, np.sqrt(dt), (n, 3)), axis=0)  # Wiener velocity, unit intensity
    return np.cumsum(vel * dt, axis=0)


def _mean_q(path: np.ndarray, step: int) -> float:
    """Mean squared second difference (Q_mom of one unit mass) of the path taken every ``step`` samples."""
    x = path[::step]
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return float(np.mean(np.sum(d2 * d2, axis=1)))


def test_power_3_makes_a_random_acceleration_motions_q_mom_rate_independent():
    """Sampled at 60 and at 20 fps, a white-noise-acceleration path's mean Q_mom differs about
    27-fold (dt^3); the factor r^3 takes that out, r^4 does not."""
    path = _random_acceleration_path(400.0, fine_hz=240.0, seed=4)
    q60, q20 = _mean_q(path, 4), _mean_q(path, 12)
    assert q20 / q60 == pytest.approx(27.0, rel=0.1)
    mom3, _ = motion_rate_scales(20.0, 60.0, momentum_power=3.0)
    mom4, _ = motion_rate_scales(20.0, 60.0)
    assert mom3 * q20 == pytest.approx(q60, rel=0.1)
    assert mom4 * q20 == pytest.approx(q60 / 3.0, rel=0.1)


def test_motion_rate_scales_power():
    assert motion_rate_scales(30.0, 60.0, momentum_power=3.0) == (0.125, 0.5)
    assert motion_rate_scales(30.0, 60.0) == (0.0625, 0.5)
    assert motion_rate_scales(60.0, 60.0, momentum_power=3.0) == (1.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        motion_rate_scales(25.0, 0.0, momentum_power=3.0)


def test_chainer_uses_its_power_in_the_chain_and_the_repair_only_when_asked():
    def model(**kw):  # the two methods read only the params and the library's frame rate
        return SimpleNamespace(params=MomentumViterbi(**kw).params, library=SimpleNamespace(fps=60.0))

    m3 = model(rate_normalize=True, rate_momentum_power=3.0)
    assert _ChainModel.rate_scales(m3, 25.0) == pytest.approx(((25 / 60) ** 3, 25 / 60))
    assert _ChainModel.swap_scale(m3, 25.0) == pytest.approx((25 / 60) ** 3)
    assert _ChainModel.rate_scales(m3, 60.0) == (1.0, 1.0)
    m4 = model(rate_normalize=True)  # the default: a smooth motion's factor
    assert _ChainModel.rate_scales(m4, 30.0) == (0.0625, 0.5)
    off = model(rate_momentum_power=3.0)  # without rate_normalize the chain keeps the paper's terms
    assert _ChainModel.rate_scales(off, 30.0) == (1.0, 1.0)
    with pytest.raises(ValueError):
        MomentumViterbi(rate_momentum_power=1.0)
