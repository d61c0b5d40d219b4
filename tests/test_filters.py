import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from monitor.indicators.filters import ConfidenceSmoother, WheelRateFilter


def test_block_filter_equals_one_filterpy_filter_per_wheel():
    rng = np.random.default_rng(0)
    n, var, q = 3, 1e-4, 20.0
    block = WheelRateFilter(n, var, q, max_rate_rad_s=1e9)
    singles = []
    t = 0.0
    angles = rng.normal(size=n)
    for k in range(40):
        dt = 0.01 + 0.02 * rng.random()
        t += dt
        angles = angles + dt * np.array([1.0, -2.0, 0.5]) + 0.01 * rng.normal(size=n)
        block.update(t, angles)
        if k == 0:
            for i in range(n):
                f = KalmanFilter(dim_x=2, dim_z=1)
                f.H = np.array([[1.0, 0.0]])
                f.R = np.array([[var]])
                f.x = np.array([[angles[i]], [0.0]])
                f.P = np.diag([var, 100.0])
                singles.append(f)
            last = t
            continue
        for i, f in enumerate(singles):
            d = t - last
            f.F = np.array([[1.0, d], [0.0, 1.0]])
            f.Q = Q_discrete_white_noise(dim=2, dt=d, var=q)
            f.predict()
            f.update(np.array([[angles[i]]]))
        last = t
    np.testing.assert_allclose(block.rate_rad_s, [f.x[1, 0] for f in singles], rtol=1e-10, atol=1e-12)


def test_rate_filter_tracks_a_constant_rate():
    f = WheelRateFilter(2, 1e-6, 10.0)
    for k in range(50):
        t = 0.02 * k
        f.update(t, np.array([2.0 * t, -1.0 * t]))
    assert f.ready
    np.testing.assert_allclose(f.rate_rad_s, [2.0, -1.0], rtol=1e-3)


def test_rate_filter_rejects_bad_input():
    f = WheelRateFilter(2, 1e-6, 10.0)
    with pytest.raises(ValueError, match="finite"):
        f.update(0.0, np.array([0.0, np.nan]))
    f.update(0.0, np.zeros(2))
    with pytest.raises(ValueError, match="must increase"):
        f.update(0.0, np.zeros(2))


def test_smoother_smooths_and_stays_in_range():
    s = ConfidenceSmoother(0.5, 0.05)
    rng = np.random.default_rng(1)
    raw = np.clip(0.7 + 0.2 * rng.standard_normal(500), 0, 1)
    out = np.array([s.update(0.02 * k, float(c)) for k, c in enumerate(raw)])
    assert np.all((out >= 0) & (out <= 1))
    assert np.std(out[100:]) < 0.5 * np.std(raw[100:])
    assert abs(np.mean(out[100:]) - np.mean(raw[100:])) < 0.05
