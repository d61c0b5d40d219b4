"""Rover world: loads, terrain, ground truth, determinism and physical trends."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from monitor.config import GRAVITY_M_S2, ConfigError
from monitor.sim.scenario import Mound, Terrain, load_scenario, scenario_from_dict
from monitor.sim.world import aws_truth, simulate, terrain_height_m, terrain_slope_rad, wheel_loads_n


def _sc(**over):
    d = {
        "name": "t",
        "rover": "fluffy",
        "soil": "cmu_sandbox",
        "seed": 3,
        "duration_s": 12.0,
        "drive": {"speed_m_s": 0.06},
        "terrain": {"profile": "flat"},
    }
    for k, v in over.items():
        d[k] = v
    return scenario_from_dict(copy.deepcopy(d))


def test_loads_level_and_on_slope(fluffy):
    lv = wheel_loads_n(fluffy, 0.0)[0]
    assert_allclose(lv, [w.load_fraction * fluffy.weight_n for w in fluffy.wheels], rtol=1e-12)
    th = math.radians(12)
    up = wheel_loads_n(fluffy, th)[0]
    assert up.sum() == pytest.approx(fluffy.weight_n * math.cos(th))
    i_f, i_r = fluffy.wheel_index("fl"), fluffy.wheel_index("rl")
    assert up[i_f] < lv[i_f] * math.cos(th) and up[i_r] > lv[i_r] * math.cos(th)  # climbing unloads the front
    assert np.all(wheel_loads_n(fluffy, np.linspace(-0.5, 0.5, 11)) >= 0)


def test_loads_two_axle(husky):
    lv = wheel_loads_n(husky, 0.0)[0]
    assert_allclose(lv, husky.weight_n / 4)
    up = wheel_loads_n(husky, 0.2)[0]
    assert up[husky.wheel_index("rl")] > up[husky.wheel_index("fl")]


def test_terrain_profiles():
    t = Terrain(profile="slope", approach_m=2.0, length_m=3.0, slope_rad=math.radians(12))
    assert_allclose(
        terrain_height_m(t, [0.0, 2.0, 5.0, 7.0]),
        [0, 0, 3 * math.tan(math.radians(12))] * 1 + [3 * math.tan(math.radians(12))],
    )
    assert terrain_slope_rad(t, np.array([3.0]))[0] == pytest.approx(math.radians(12), rel=1e-6)
    m = Terrain(profile="mounds", mounds=(Mound(1.0, 0.2, 2.0),), period_m=4.0)
    assert_allclose(terrain_height_m(m, [1.0, 5.0, 0.0, 2.0, 3.0]), [0.2, 0.2, 0.0, 0.0, 0.0], atol=1e-12)


def test_aws_truth_definition():
    slip = np.array([[0.5, 0.5], [0.5, 0.1], [0.05, 0.05], [0.5, 0.5]])
    v = np.array([0.02, 0.02, 0.058, 0.0])
    vn = np.array([0.06, 0.06, 0.06, 0.0])
    assert aws_truth(v, vn, slip, 0.25).tolist() == [True, False, False, False]


def test_same_seed_same_run_and_seed_matters():
    a, b = simulate(_sc()), simulate(_sc())
    for f in ("counts", "current_a", "gyro_rad_s", "slip", "sinkage_m"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    c = simulate(_sc(seed=4))
    assert not np.array_equal(a.gyro_rad_s, c.gyro_rad_s)


def test_physics_trends():
    flat = simulate(_sc())
    slope = simulate(_sc(terrain={"profile": "slope", "approach_m": 0.0, "length_m": 5.0, "slope_deg": 6.0}))
    hard = simulate(_sc(soil="high_traction"))
    held = simulate(_sc(forces=[{"start_s": 4.0, "end_s": 12.0, "force_n": 8.0}]))
    s_flat = float(np.median(flat.slip[200:]))
    assert 0.0 < float(np.median(hard.slip[200:])) < 0.05 < s_flat
    assert float(np.median(slope.slip[200:])) > s_flat + 0.1
    assert float(np.median(held.slip[300:])) > s_flat + 0.1
    assert not hard.aws.any()
    # sinkage positive, true speed = nominal * (1 - slip) on flat straight driving
    assert np.all(flat.sinkage_m >= 0)
    k = 400
    assert flat.body_speed_m_s[k] == pytest.approx(0.06 * (1 - flat.slip[k].mean()), rel=0.03)


def test_currents_follow_motor_model(fluffy):
    quiet = {
        k: 0.0
        for k in (
            "gyro_noise_rad_s",
            "gyro_bias_rad_s",
            "gyro_bias_walk_rad_s_per_sqrt_s",
            "accel_noise_m_s2",
            "attitude_noise_rad",
            "current_noise_a",
            "current_ripple_fraction",
            "current_lsb_a",
            "steer_noise_rad",
            "steer_lsb_rad",
            "wheel_speed_jitter",
        )
    }
    r = simulate(_sc(sensors=quiet))
    m = fluffy.motor(fluffy.wheels[1].motor)
    expect = m.no_load_current_a + r.torque_nm[:, 1] / (m.gear_ratio * m.efficiency * m.torque_constant_nm_a)
    assert_allclose(r.current_a[:, fluffy.motor_ids.index(fluffy.wheels[1].motor)], expect, rtol=1e-9)


def test_sensor_rates_and_gyro(fluffy):
    r = simulate(_sc(drive={"speed_m_s": 0.06, "turn_rate_deg_s": 4.0}))
    assert np.median(np.diff(r.t_s)) == pytest.approx(fluffy.sample_period_s)
    assert np.median(np.diff(r.t_imu_s)) <= fluffy.sample_period_s + 1e-12
    late = r.t_imu_s > 5
    assert np.mean(r.gyro_rad_s[late, 2]) == pytest.approx(math.radians(4.0) * (1 - np.median(r.slip)), rel=0.2)
    az = np.mean(r.accel_m_s2[:, 2])
    assert az == pytest.approx(GRAVITY_M_S2, rel=0.01)


def test_scenario_errors_name_the_field():
    with pytest.raises(ConfigError, match="drive.speed_m_s"):
        _sc(drive={"speed_m_s": "fast"})
    with pytest.raises(ConfigError, match="terrain.profile"):
        _sc(terrain={"profile": "moon"})
    with pytest.raises(ConfigError, match=r"forces\[0\].end_s"):
        _sc(forces=[{"start_s": 5.0, "end_s": 1.0, "force_n": 1.0}])
    with pytest.raises(ConfigError, match="unknown key"):
        _sc(wind=1)


def test_shipped_scenarios_load():
    from monitor.sim.scenario import shipped_scenarios

    names = shipped_scenarios()
    assert {"slope_12deg", "mounds", "gi_turn_strings", "high_traction"} <= set(names)
    for n in names:
        sc = load_scenario(n)
        assert sc.speed_m_s != 0
