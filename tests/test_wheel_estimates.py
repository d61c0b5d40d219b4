"""Per-wheel slip and sinkage estimates from the CI's contact model, read the other way round."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.config import load_rover, load_soil
from monitor.indicators import AwsMonitor
from monitor.indicators import equations as eq
from monitor.indicators.current import CurrentIndicator, _mobilised
from monitor.messages import ImuSample, WheelStates


def forward_currents(ci, slip, pitch, roll=None):
    """Motor currents that the model says the wheels draw at the given slips (B, n_wheels): the
    reference quadrature of Wong's arc shear (not the indicator's table) on the CI's contact."""
    roll = np.zeros_like(pitch) if roll is None else roll
    _, _, length, f_max, _ = ci._contact(pitch, roll)
    lam = ci.traction.rear_contact_ratio
    share = np.zeros_like(slip)
    for k, r in enumerate(ci._radius):
        theta1 = length[:, k] / (r * (1.0 + lam))
        share[:, k] = eq.arc_shear_mobilization(slip[:, k], theta1, float(r), ci.soil.shear_modulus_m, lam,
                                                n_points=2001)
    torque = (ci.traction.traction_factor * f_max * share * ci._radius) @ ci._wheel_to_motor
    return torque * ci._amps_per_nm + ci._no_load_a


@pytest.mark.parametrize("rover, soil", [("fluffy", "cmu_sandbox"), ("fluffy", "dry_sand"), ("husky", "snow")])
def test_estimates_invert_the_model(rover, soil):
    r = load_rover(rover)
    ci = CurrentIndicator(r, load_soil(soil))
    rng = np.random.default_rng(4)
    pitch = rng.uniform(-0.25, 0.25, 40)
    roll = rng.uniform(-0.1, 0.1, 40)
    # a motor driving several wheels (the Husky) gives them one common slip
    per_motor = rng.uniform(-0.95, 0.95, (40, len(r.motors)))
    slip = per_motor @ ci._wheel_to_motor.T
    est, sinkage = ci.wheel_estimates(forward_currents(ci, slip, pitch, roll), pitch, roll)
    ok = np.isfinite(est)
    assert ok.mean() > 0.8                      # NaN only where the wheel's slip is unobservable
    np.testing.assert_allclose(est[ok], slip[ok], atol=3e-3)   # the table against the reference quadrature
    pos = ok & (slip > -0.5)
    np.testing.assert_allclose(est[pos], slip[pos], atol=2e-4)
    assert np.all(sinkage > 0) and np.all(sinkage <= np.array([w.radius_m for w in r.wheels]))


def test_full_slip_and_beyond_is_one_and_no_torque_is_a_skid():
    ci = CurrentIndicator(load_rover("fluffy"), load_soil("cmu_sandbox"))
    pitch = np.zeros(4)
    full = forward_currents(ci, np.ones((1, 6)), pitch[:1])[0]
    rolling = forward_currents(ci, np.zeros((1, 6)), pitch[:1])[0]
    cur = np.stack([full, 1.5 * full, ci._no_load_a, rolling])
    est, _ = ci.wheel_estimates(cur, pitch)
    np.testing.assert_allclose(est[0], 1.0, atol=1e-5)
    assert np.all(est[1] == 1.0)          # above the soil's limit: the wheel spins
    # a wheel sunk 8-13 mm shears the sand even at zero slip (the arc is longer than its chord):
    # rolling takes current above I_0, and no torque at all means the wheel is pushed (skids)
    assert np.all(rolling > ci._no_load_a + 0.01)
    assert np.all((-0.3 < est[2]) & (est[2] < -0.01))
    np.testing.assert_allclose(est[3], 0.0, atol=1e-4)


def test_arc_shear_reduces_to_janosi_hanamoto():
    """Wong's arc shear share equals the linear-displacement share at full slip (exactly) and on a
    shallow contact; it is increasing in slip, -1 for a locked wheel, > 0 at zero slip when deep."""
    r, k, lam = 0.05, 0.021, 0.6
    for th1 in (0.05, 0.4, 0.75, 1.2):
        full = eq.arc_shear_mobilization(1.0, th1, r, k, lam, n_points=4001)
        assert full == pytest.approx(eq.shear_mobilization(1.0, r * th1 * (1 + lam), k), rel=1e-6)
    s = np.linspace(0.05, 1.0, 20)
    shallow = eq.arc_shear_mobilization(s, 0.03, r, k, lam, n_points=801)
    np.testing.assert_allclose(shallow, eq.shear_mobilization(s, r * 0.03 * (1 + lam), k), rtol=5e-3)
    deep = eq.arc_shear_mobilization(np.linspace(-0.99, 1.0, 200), 0.75, r, k, lam)
    assert np.all(np.diff(deep) > 0)
    assert eq.arc_shear_mobilization(-1.0, 0.75, r, k, lam) == -1.0
    assert eq.arc_shear_mobilization(0.0, 0.75, r, k, lam) > 0.1
    with pytest.raises(ValueError, match="theta1_rad"):
        eq.arc_shear_mobilization(0.5, 0.0, r, k, lam)
    with pytest.raises(ValueError, match="slip"):
        eq.arc_shear_mobilization(1.5, 0.5, r, k, lam)


def test_estimates_from_the_worlds_wong_reece_torque():
    """The world's wheel (Wong-Reece stresses, its own slip-sinkage) read through the CI's model:
    within 0.025 of the true slip at Fluffy's loads, flat and 12 deg (0.015 up to 60 % slip). The
    linear displacement alone (the earlier model) reads 0.06-0.09 high at rolling slips: it has no
    torque at zero slip."""
    from monitor.sim.terramechanics import WheelSoilTable

    rover, soil = load_rover("fluffy"), load_soil("cmu_sandbox")
    ci = CurrentIndicator(rover, soil)
    tab = WheelSoilTable.build(soil, 0.05, 0.06, 60.0, rear_ratio=ci.traction.rear_contact_ratio)
    slips = np.array([0.05, 0.15, 0.25, 0.4, 0.6, 0.85])
    for pitch_deg in (0.0, 12.0):
        pitch = np.full(slips.size, np.radians(pitch_deg))
        loads = ci.wheel_loads_n(pitch, np.zeros_like(pitch))
        torque = np.stack([tab.lookup(slips, loads[:, j])[1] for j in range(6)], axis=1)
        est, _ = ci.wheel_estimates(torque * ci._amps_per_nm + ci._no_load_a, pitch)
        ok = np.isfinite(est)
        assert ok[:, [1, 2, 4, 5]].all()
        truth = np.broadcast_to(slips[:, None], est.shape)
        np.testing.assert_allclose(est[ok], truth[ok], atol=0.025)
        np.testing.assert_allclose(est[:5][ok[:5]], truth[:5][ok[:5]], atol=0.015)
        # the linear model on the same torques
        _, _, length, f_max, _ = ci._contact(pitch, np.zeros_like(pitch))
        jj = length / soil.shear_modulus_m
        g = ci.traction.traction_factor * f_max * ci._radius
        x = np.linspace(0.0, 1.0, 20001)
        lin = np.array([[np.interp(torque[i, j] / g[i, j], _mobilised(x * jj[i, j]), x) for j in (1, 2)]
                        for i in range(2)])
        assert np.all(lin - slips[:2, None] > 0.05)


@settings(max_examples=60, deadline=None)
@given(i1=st.floats(0.0, 0.6), di=st.floats(0.0, 0.3), pitch=st.floats(-0.3, 0.3))
def test_more_current_never_means_less_slip(i1, di, pitch):
    ci = CurrentIndicator(load_rover("fluffy"), load_soil("cmu_sandbox"))
    cur = np.array([np.full(6, i1), np.full(6, i1 + di)])
    est, _ = ci.wheel_estimates(cur, np.full(2, pitch))
    ok = np.isfinite(est).all(axis=0)            # observability depends on the attitude, not the current
    assert np.array_equal(np.isfinite(est[0]), np.isfinite(est[1]))
    assert np.all(est[1, ok] >= est[0, ok] - 1e-9)
    assert np.all((-1.0 <= est[:, ok]) & (est[:, ok] <= 1.0))


def test_the_ci_status_carries_the_estimates_live_and_in_replay():
    """The values ``slip_<wheel>`` and ``sinkage_<wheel>_m`` that slipmon evaluate scores: the same
    numbers from a live sample and from a batch replay."""
    rover, soil = load_rover("fluffy"), load_soil("cmu_sandbox")
    ci = CurrentIndicator(rover, soil)
    rng = np.random.default_rng(9)
    msgs = []
    for k in range(30):
        t = 1.0 + 0.02 * k
        pitch = 0.2 * k / 30
        cur = forward_currents(ci, np.full((1, 6), 0.03 * k), np.array([pitch]))[0] + rng.normal(0, 0.005, 6)
        msgs.append(ImuSample(stamp_s=t - 0.001, gyro_rad_s=np.zeros(3), pitch_rad=pitch, roll_rad=0.01))
        msgs.append(WheelStates(stamp_s=t, wheel_ids=rover.wheel_ids, steer_rad=np.zeros(6),
                                rate_rad_s=np.full(6, 0.75), motor_ids=rover.motor_ids, current_a=cur))
    live = AwsMonitor(rover, soil)
    live_vals = []
    for m in msgs:
        live.update(m)
        if isinstance(m, WheelStates):
            live_vals.append(dict(live.evaluate(m.stamp_s).indicators["current"].values))
    replayed = [dict(s.indicators["current"].values) for s in AwsMonitor(rover, soil).replay(msgs)]
    def same(a, b):   # NaN (an unobservable slip) equals NaN here
        return a.keys() == b.keys() and all(x == b[k] or (np.isnan(x) and np.isnan(b[k])) for k, x in a.items())

    assert len(replayed) == len(live_vals) and all(same(a, b) for a, b in zip(replayed, live_vals, strict=True))
    last = live_vals[-1]
    expect, sink = ci.wheel_estimates(msgs[-1].current_a[None, :], np.array([0.2 * 29 / 30]), np.array([0.01]))
    for j, wid in enumerate(rover.wheel_ids):
        assert last[f"slip_{wid}"] == pytest.approx(expect[0, j], abs=1e-12, nan_ok=True)
        assert last[f"sinkage_{wid}_m"] == pytest.approx(sink[0, j], abs=1e-15)
    assert 0.5 < np.nanmean([last[f"slip_{w}"] for w in rover.wheel_ids]) < 1.0   # ~0.87 was driven


def test_a_measured_imax_scales_the_model():
    """With a measured I_max for a motor, that current is full slip for its wheel."""
    from dataclasses import replace

    r = load_rover("fluffy")
    measured = {m: 0.25 for m in r.motor_ids}
    r2 = replace(r, current=replace(r.current, max_traction_current_a=measured))
    ci = CurrentIndicator(r2, load_soil("cmu_sandbox"))
    pitch = np.zeros(2)
    no_load = ci._no_load_a
    cur = np.stack([np.full(6, 0.25), no_load + 0.5 * (0.25 - no_load)])
    est, _ = ci.wheel_estimates(cur, pitch)
    np.testing.assert_allclose(est[0], 1.0, atol=1e-5)
    assert np.all((0.0 < est[1]) & (est[1] < 1.0))


def test_a_lightly_loaded_wheel_has_no_slip_estimate():
    """Fluffy climbing 17 deg: the lever rule leaves its front wheels ~2 N, so the current from no
    thrust to full slip spans ~14 mA, about the current noise: NaN, not a number that swings
    between -1 and 1. The centre and rear wheels keep their estimates; more noise hides more."""
    from dataclasses import replace

    r = load_rover("fluffy")
    front = [r.wheel_ids.index(w) for w in ("fl", "fr")]
    others = [i for i in range(6) if i not in front]
    ci = CurrentIndicator(r, load_soil("cmu_sandbox"))
    steep, flat = np.array([np.radians(17.0)]), np.zeros(1)
    for pitch, front_ok in ((steep, False), (flat, True)):
        est, _ = ci.wheel_estimates(forward_currents(ci, np.full((1, 6), 0.5), pitch), pitch)
        assert np.all(np.isfinite(est[0, front]) == front_ok)
        assert np.all(np.isfinite(est[0, others]))
    noisy = CurrentIndicator(replace(r, current=replace(r.current, current_noise_a=0.1)), load_soil("cmu_sandbox"))
    est, _ = noisy.wheel_estimates(forward_currents(noisy, np.full((1, 6), 0.5), flat), flat)
    assert np.all(np.isnan(est))                # 0.1 A of noise: no wheel's slip is observable
