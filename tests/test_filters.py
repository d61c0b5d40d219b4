import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.indicators.filters import (
    ConfidenceSmoother,
    ReferenceConfidenceSmoother,
    ReferenceWheelRateFilter,
    WheelRateFilter,
)


def test_block_filter_equals_one_filterpy_filter_per_wheel():
    rng = np.random.default_rng(0)
    n, var, q = 3, 1e-4, 20.0
    for cls in (WheelRateFilter, ReferenceWheelRateFilter):
        block = cls(n, var, q, max_rate_rad_s=1e9)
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
        np.testing.assert_allclose(block.covariances, [f.P for f in singles], rtol=1e-10, atol=1e-14)


def _random_run(seed: int, n: int, steps: int, p_jump: float):
    """Irregular sample times, wheels at different rates, occasional encoder resets on single wheels."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 5.0)
    angle = rng.normal(0.0, 10.0, size=n)
    rate = rng.normal(0.0, 3.0, size=n)
    for _ in range(steps):
        dt = rng.choice([0.02, 0.02, 0.02, rng.uniform(1e-4, 0.2)])
        t += dt
        rate = rate + rng.normal(0.0, 0.5, size=n) * dt
        angle = angle + rate * dt + rng.normal(0.0, 1e-3, size=n)
        jumps = rng.random(n) < p_jump
        angle[jumps] -= rng.uniform(1e3, 1e6, size=int(jumps.sum()))  # counter restarted
        meas = angle.copy()
        yield t, meas


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), p_jump=st.sampled_from([0.0, 0.01, 0.1]),
       settle=st.integers(0, 6))
def test_closed_form_rate_filter_equals_filterpy(seed, n, p_jump, settle):
    rng = np.random.default_rng(seed)
    var, q = 10.0 ** rng.uniform(-7, -2), 10.0 ** rng.uniform(-1, 2)
    fast = WheelRateFilter(n, var, q, settle_samples=settle)
    ref = ReferenceWheelRateFilter(n, var, q, settle_samples=settle)
    for t, meas in _random_run(seed, n, 150, p_jump):
        fast.update(t, meas)
        ref.update(t, meas)
        np.testing.assert_allclose(fast.rate_rad_s, ref.rate_rad_s, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.angle_rad, ref.angle_rad, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.covariances, ref.covariances, rtol=1e-9, atol=1e-15)
        assert fast.ready == ref.ready
        assert fast.resets == ref.resets


def test_a_reset_wheel_settles_again_and_the_others_keep_their_state():
    f = WheelRateFilter(3, 1e-6, 10.0, settle_samples=3)
    for k in range(10):
        f.update(0.02 * k, np.array([1.0, 2.0, -1.0]) * 0.02 * k)
    assert f.ready
    cov_before = f.covariances
    f.update(0.2, np.array([0.2, 0.4 - 5e5, -0.2]))
    assert f.resets == 1 and not f.ready
    np.testing.assert_array_equal(f.covariances[1], np.diag([1e-6, 100.0]))
    assert f.covariances[0, 0, 0] < cov_before[0, 0, 0] + 1e-9
    for k in range(11, 14):
        f.update(0.02 * k, np.array([1.0, 2.0, -1.0]) * 0.02 * k - np.array([0.0, 5e5, 0.0]))
    assert f.ready
    np.testing.assert_allclose(f.rate_rad_s, [1.0, 2.0, -1.0], rtol=0.05)


def test_rate_filter_tracks_a_constant_rate():
    f = WheelRateFilter(2, 1e-6, 10.0)
    for k in range(50):
        t = 0.02 * k
        f.update(t, np.array([2.0 * t, -1.0 * t]))
    assert f.ready
    np.testing.assert_allclose(f.rate_rad_s, [2.0, -1.0], rtol=1e-3)


@pytest.mark.parametrize("cls", [WheelRateFilter, ReferenceWheelRateFilter])
def test_rate_filter_rejects_bad_input(cls):
    with pytest.raises(ValueError, match="n_wheels"):
        cls(0, 1e-6, 10.0)
    with pytest.raises(ValueError, match="angle_var_rad2"):
        cls(2, 0.0, 10.0)
    f = cls(2, 1e-6, 10.0)
    with pytest.raises(ValueError, match="finite"):
        f.update(0.0, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="finite"):
        f.update(0.0, np.zeros(3))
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


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_closed_form_smoother_equals_filterpy(seed):
    rng = np.random.default_rng(seed)
    q, r = 10.0 ** rng.uniform(-3, 1), 10.0 ** rng.uniform(-3, 0)
    fast, ref = ConfidenceSmoother(q, r), ReferenceConfidenceSmoother(q, r)
    t = 0.0
    for _ in range(300):
        u = rng.random()
        if u < 0.03:
            fast.reset()
            ref.reset()
            continue
        t += 0.0 if u < 0.05 else rng.choice([0.02, rng.uniform(1e-4, 1.0)])  # repeated stamps restart too
        c = float(rng.choice([rng.random(), 0.0, 1.0]))
        a, b = fast.update(t, c), ref.update(t, c)
        assert type(a) is float
        assert a == pytest.approx(b, rel=1e-12, abs=1e-13)


@pytest.mark.parametrize("cls", [ConfidenceSmoother, ReferenceConfidenceSmoother])
def test_smoother_rejects_out_of_range(cls):
    with pytest.raises(ValueError, match="confidence"):
        cls(0.5, 0.05).update(0.0, 1.5)
