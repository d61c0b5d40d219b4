"""The wheel-leg impact simulator: physics sanity, Algorithm 1, sensors, determinism, datasets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from monitor.contact.parameters import slippage_m
from monitor.sim.impacts import ImpactSpec, dataset_specs, load_dataset, save_dataset, simulate_impacts


@pytest.fixture(scope="module")
def feet() -> list:
    specs = [
        ImpactSpec(mode, terr, math.radians(sl), 0.0, 0.15, 40.0)
        for mode in ("planar_foot", "locked_wheel")
        for terr in ("garnet_sand", "desert_sand")
        for sl in (0.0, 10.0)
    ]
    # two more planar feet at a low and a high carriage speed (same batch: no extra time steps)
    specs += [ImpactSpec("planar_foot", "garnet_sand", 0.0, 0.0, v, 40.0) for v in (0.05, 0.25)]
    return simulate_impacts(specs, seed=3)


def test_force_control_holds_fg(feet) -> None:
    for imp in feet:
        fz = imp.ft[:, 2] - np.median(imp.ft[:20, 2])
        s, e = imp.segment_start, imp.segment_end
        mid = fz[s + (e - s) // 3 : s + 2 * (e - s) // 3]
        # PID on F_g - F_d keeps the supporting force at the 40 N set-point (noise 0.25 N)
        assert abs(np.mean(mid) - 40.0) < 1.5, imp.spec


def test_sinkage_ordering_and_softer_soil(feet) -> None:
    by = {(i.spec.mode, i.spec.terrain, round(math.degrees(i.spec.slope_rad))): i for i in feet[:-2]}
    # smaller contact area -> higher pressure -> deeper (locked rim vs planar foot)
    assert by["locked_wheel", "garnet_sand", 0].sinkage_m > by["planar_foot", "garnet_sand", 0].sinkage_m
    # desert sand (k_phi 1.5 MN) is softer than garnet sand (k_phi 2.4 MN)
    assert by["planar_foot", "desert_sand", 0].sinkage_m > by["planar_foot", "garnet_sand", 0].sinkage_m
    # an uphill slope adds backward load on the sole, against the forward drag of the transition
    assert by["planar_foot", "desert_sand", 10].d1_m > by["planar_foot", "desert_sand", 0].d1_m
    for imp in feet:
        assert imp.sinkage_m > 0
        assert imp.t_state1_s < imp.t_state2_s < imp.t_state3_s


def test_eq1_consistency(feet) -> None:
    for imp in feet:
        t1 = imp.t_state2_s - imp.t_state1_s
        assert imp.omega_rad_s == 0.0
        assert imp.d1_m == pytest.approx(float(slippage_m(0.0, 0.07, t1, imp.travel1_m)))


def test_sensor_rates_and_shapes(feet) -> None:
    imp = feet[0]
    assert imp.ft.shape[1] == 6 and imp.imu.shape[1] == 6
    assert imp.imu.shape[0] == 2 * imp.ft.shape[0]
    assert imp.ft_rate_hz == 200.0 and imp.imu_rate_hz == 400.0
    # hanging foot before contact: the IMU reads ~ +g on z
    assert abs(np.mean(imp.imu[:40, 5]) - 9.80665) < 0.05


def test_deterministic() -> None:
    spec = ImpactSpec("planar_foot", "quartz_sand", 0.0, 0.0, 0.1, 30.0)
    a, c = simulate_impacts([spec, spec], seed=5)  # impact i draws its noise from [seed, i]
    b = simulate_impacts([spec], seed=5)[0]
    np.testing.assert_array_equal(a.ft, b.ft)
    assert not np.array_equal(a.ft, c.ft)
    assert a.sinkage_m == b.sinkage_m  # an impact does not depend on its batch-mates
    # the truth is noise-free, but the force controller acts on noisy readings: nearly the same
    assert c.sinkage_m == pytest.approx(a.sinkage_m, abs=1e-5)


def test_millet_mode_ordering_from_physics() -> None:
    specs = [ImpactSpec(mode, "millet", 0.0, 0.0, 0.15, 27.0) for mode in ("planar_foot", "locked_wheel")]
    specs.append(ImpactSpec("driving_wheel", "millet", 0.0, 0.0, 0.3, 27.0))  # short period T = 6 pi r / V
    pf, lw, dw = simulate_impacts(specs, seed=1)
    # contact area / pressure (Bekker) and the turning rim's slip-sinkage
    assert pf.sinkage_m < lw.sinkage_m < dw.sinkage_m
    # the feet are carried forward at V until F_g is reached (Algorithm 1): the deeper rim takes
    # longer to reach F_g, so it is dragged further (D1 = -d1 < 0 for omega = 0)
    assert lw.d1_m < pf.d1_m < 0.0
    assert lw.t_state2_s - lw.t_state1_s > pf.t_state2_s - pf.t_state1_s


def test_feet_dragged_at_v_until_fg(feet) -> None:
    """Transitional slippage of a foot: the carriage's V times t1, less the leg's spring lag."""
    slow, fast = feet[-2:]
    for imp in (slow, fast):
        t1 = imp.t_state2_s - imp.t_state1_s
        drag = imp.spec.speed_m_s * t1
        # the sole lags its reference by at most (shear strength / k_x): ~40 N tan(38 deg) / 2 kN/m
        assert 0.0 < imp.travel1_m <= drag + 1e-3
        assert imp.travel1_m > drag - 0.02
    assert fast.d1_m < slow.d1_m < 0.0


def test_driving_wheel_kinematics_imposed_by_testbed() -> None:
    """The carriage imposes V, the servo omega = V / (r (1 - s_c)): D2 = (r omega - V) t2 + compliance."""
    from dataclasses import replace

    from monitor.contact.config import load_wheel_leg

    spec = [ImpactSpec("driving_wheel", "desert_sand", 0.0, 0.0, 0.2, 40.0)]
    rolling = simulate_impacts(spec, seed=4)[0]
    leg = load_wheel_leg()
    assert leg.commanded_slip == 0.0
    np.testing.assert_allclose(rolling.omega_rad_s, 0.2 / leg.wheel_radius_m)
    # omega r = V: only the leg's horizontal compliance separates the axle from the carriage
    assert abs(rolling.d2_m) < 0.005 and abs(rolling.d1_m) < 0.005
    t2 = rolling.t_state3_s - rolling.t_state2_s
    np.testing.assert_allclose(rolling.travel2_m, 0.2 * t2, atol=0.005)
    slipping = simulate_impacts(spec, replace(leg, commanded_slip=0.05), seed=4)[0]
    t2 = slipping.t_state3_s - slipping.t_state2_s
    expected = (slipping.omega_rad_s * leg.wheel_radius_m - 0.2) * t2
    np.testing.assert_allclose(slipping.d2_m, expected, atol=0.005)
    assert slipping.d2_m > 0.03


def test_dataset_sizes_and_io(tmp_path) -> None:
    assert len(dataset_specs("nm")) == 1560
    assert sum(s.mode == "driving_wheel" for s in dataset_specs("nm")) == 360
    assert len(dataset_specs("em")) == 360 and len(dataset_specs("mixture")) == 90
    loads = [s.load_n for s in dataset_specs("em")]
    assert 22.5 <= min(loads) and max(loads) <= 32.0
    assert max(abs(math.degrees(s.slope_rad)) for s in dataset_specs("nm") if s.mode == "driving_wheel") == 5.0
    specs = [s for s in dataset_specs("mixture", repeats=1) if s.mode != "driving_wheel"][:2]
    imps = simulate_impacts(specs, seed=0)
    save_dataset(tmp_path / "d.npz", imps)
    ds = load_dataset(tmp_path / "d.npz")
    assert len(ds) == 2
    np.testing.assert_array_equal(ds.ft_of(1), imps[1].ft)
    assert ds.targets_m()[0, 0] == pytest.approx(imps[0].sinkage_m)
    with pytest.raises(ValueError, match="not"):
        (tmp_path / "bad.npz").write_bytes(b"junk")
        load_dataset(tmp_path / "bad.npz")


def test_spec_validation() -> None:
    with pytest.raises(ValueError, match="mode"):
        ImpactSpec("hopping", "millet", 0, 0, 0.1, 30)
    with pytest.raises(ValueError, match="speed_m_s"):
        ImpactSpec("driving_wheel", "millet", 0, 0, 0.0, 30)
    with pytest.raises(ValueError, match="unknown terrain"):
        simulate_impacts([ImpactSpec("planar_foot", "mud", 0, 0, 0.1, 30)])


def test_wheel_leg_config_validates_testbed_fields() -> None:
    import copy

    from monitor.config import ConfigError, read_toml
    from monitor.contact.config import contact_config_dir, wheel_leg_from_dict

    raw = read_toml(contact_config_dir() / "wheel_leg.toml")
    bad = copy.deepcopy(raw)
    bad["testbed"]["commanded_slip"] = 0.6
    with pytest.raises(ConfigError, match="commanded_slip"):
        wheel_leg_from_dict(bad)
    bad = copy.deepcopy(raw)
    bad["controller"]["leg_stiffness_x_n_m"] = 0.0
    with pytest.raises(ConfigError, match="leg_stiffness_x_n_m"):
        wheel_leg_from_dict(bad)


# ----------------------------------------------------------------------------- truth at the exact crossings


def test_truth_events_locates_crossings_within_the_step() -> None:
    from monitor.sim.impacts import truth_events

    dt = 0.625e-3
    t = np.arange(4000) * dt
    t_touch, t_peak = 0.40021, 0.80033  # not on the step grid
    # the force of step k is computed from the depth after step k - 1: z crosses 0 at t_touch
    z = 0.01 * (t + dt - t_touch)
    # a parabolic peak, then a linear fall (matching slope) through zero at t_break
    t_knee = t_peak + 0.2
    f_knee, slope = 40.0 - 160.0 * 0.2**2, -320.0 * 0.2
    t_break = t_knee - f_knee / slope
    f = np.where(t <= t_knee, 40.0 - 160.0 * (t - t_peak) ** 2, f_knee + slope * (t - t_knee))
    f = np.where(t > t_touch, f, 0.0)
    x = 0.02 * t - 0.003 * np.maximum(t - t_peak, 0.0)
    ev = truth_events(f, x, z, dt, fg=40.0)
    # state 1: the depth's zero crossing; state 3: the force's (both linear here: exact)
    assert ev.t_state1_s == pytest.approx(t_touch, abs=1e-12)
    assert ev.x1_m == pytest.approx(0.02 * t_touch, abs=1e-12)
    assert ev.t_state3_s == pytest.approx(t_break, abs=1e-12)
    assert ev.x3_m == pytest.approx(0.02 * t_break - 0.003 * (t_break - t_peak), abs=1e-12)
    # state 2: the vertex of the parabola through the maximum sample and its neighbours (exact)
    assert ev.t_state2_s == pytest.approx(t_peak, abs=1e-12)
    assert ev.x2_m == pytest.approx(0.02 * t_peak, abs=0.003 * dt)  # x has a kink there
    # the 800 Hz samples of the old truth were up to 1.25 ms off
    assert abs(np.ceil(t_break / (2 * dt)) * 2 * dt - t_break) > dt
    # the driving wheel: state 3 is the end of the period, positions interpolated there
    ev_w = truth_events(f, x, z, dt, fg=40.0, t3_s=1.23456)
    assert ev_w.t_state3_s == pytest.approx(1.23456, abs=1e-12)
    np.testing.assert_allclose(ev_w.x3_m, 0.02 * 1.23456 - 0.003 * (1.23456 - t_peak), atol=1e-12)
    with pytest.raises(ValueError, match="no contact"):
        truth_events(np.zeros(10), np.zeros(10), np.zeros(10), dt, fg=40.0)
    with pytest.raises(ValueError, match="never breaks"):
        truth_events(np.ones(100), np.zeros(100), np.zeros(100), dt, fg=1.0)


def test_uphill_cohesive_truth_state3_is_the_step_rate_zero_crossing(monkeypatch) -> None:
    """Desert / garnet sand uphill: the supporting force reaches 0 1-2 ms before contact is lost
    and cohesion then releases the sole by mm; the truth's state 3 is the force's zero crossing
    (located within the 0.625 ms simulation step), not the first 800 Hz sample after it, which
    made D2 bimodal (0 or ~3.5 mm above the spring's value). Where the contact breaks in the very
    step of the crossing, state 3 is the earlier of the two (tests/test_sim_truth_break.py)."""
    import monitor.sim.impacts as sim

    captured: list[tuple] = []
    real = sim.truth_events

    def spy(f, x, z, dt, **kw):  # type: ignore[no-untyped-def]
        captured.append((np.array(f), np.array(x), dt, np.array(kw["normal_n"])))
        return real(f, x, z, dt, **kw)

    monkeypatch.setattr(sim, "truth_events", spy)
    specs = [
        ImpactSpec("planar_foot", terr, math.radians(sl), math.radians(30.0), v, 40.0)
        for terr, sl in (("desert_sand", 5.0), ("garnet_sand", 5.0), ("desert_sand", 10.0))
        for v in (0.1, 0.16, 0.24)
    ]
    impacts = simulate_impacts(specs, seed=2)
    assert len(captured) == len(impacts)
    dt_truth_old = 2 * captured[0][2]
    held = 0
    for imp, (f, x, dt, nn) in zip(impacts, captured, strict=True):
        k2 = imp.t_state2_s / dt
        j3 = int(np.ceil(k2)) + int(np.flatnonzero(f[int(np.ceil(k2)) :] <= 0.0)[0])
        # the step in which the force falls to zero, and the linear crossing within it
        assert (j3 - 1) * dt <= imp.t_state3_s <= j3 * dt, imp.spec
        assert f[j3 - 1] > 0.0 >= f[j3]
        crossing = (j3 - 1 + f[j3 - 1] / (f[j3 - 1] - f[j3])) * dt
        if nn[j3] <= 0.0:  # the contact broke in that step: the earlier of break and crossing
            assert imp.t_state3_s <= crossing + 1e-12, imp.spec
            continue
        held += 1  # the force crossed zero while the sole was held
        assert imp.t_state3_s == pytest.approx(crossing, abs=1e-12)
        # D2 = -d2 for a foot, with the travel interpolated at the same times
        idx = np.arange(f.size)
        d2 = np.interp(imp.t_state3_s / dt, idx, x) - np.interp(k2, idx, x)
        assert imp.travel2_m == pytest.approx(d2, abs=1e-12)
        assert imp.d2_m == pytest.approx(-d2, abs=1e-12)
    assert held >= 3
    # the old truth (first 800 Hz sample with the force <= 0) lands up to 1.25 ms later
    late = [
        (int(np.flatnonzero((f[::2] <= 0.0) & (np.arange(f[::2].size) * dt_truth_old > imp.t_state2_s))[0]))
        * dt_truth_old
        - imp.t_state3_s
        for imp, (f, _, _, _) in zip(impacts, captured, strict=True)
    ]
    assert max(late) > captured[0][2]  # at least one impact was more than one step late before
