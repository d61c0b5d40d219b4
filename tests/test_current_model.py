"""The CI's maximum traction current model (Eq. 2 on the full-slip contact patch) and its calibration."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.config import TerrainTractionConfig, load_rover, load_soil
from monitor.indicators import equations as eq
from monitor.indicators.calibration import (
    fit_traction_factor,
    full_slip_mask,
    terrain_section,
    write_terrain_section,
)
from monitor.indicators.current import CurrentIndicator


@pytest.fixture(scope="module")
def cmu():
    return load_soil("cmu_sandbox")


def _with_terrain(rover, soil_name, **kw):
    terr = dict(rover.current.terrain)
    terr[soil_name] = TerrainTractionConfig(**kw)
    return dataclasses.replace(rover, current=dataclasses.replace(rover.current, terrain=tuple(sorted(terr.items()))))


def test_contact_patch_with_rear_arc_closed_form():
    # z = R (1 - cos 30 deg): theta_1 = pi/6; A = b R theta_1 (1 + lambda)
    r, b = 0.05, 0.06
    z = r * (1 - math.cos(math.pi / 6))
    assert eq.contact_patch_area(z, b, r) == pytest.approx(b * r * math.pi / 6)
    assert eq.contact_patch_area(z, b, r, 0.6) == pytest.approx(b * r * math.pi / 6 * 1.6)
    with pytest.raises(ValueError, match="rear_ratio"):
        eq.contact_patch_area(z, b, r, 1.0)


def test_imax_closed_form_one_wheel(fluffy, cmu):
    """cl on CMU sand, level: every step of the model by hand."""
    ci = CurrentIndicator(fluffy, cmu)
    w = fluffy.wheels[fluffy.wheel_index("cl")]
    terr = fluffy.current.traction("cmu_sandbox")
    load = fluffy.weight_n * 0.42 / 2  # the lever rule at level gives the config's split (0.21)
    n = cmu.sinkage_exponent
    z = (3 * load / ((3 - n) * (w.width_m * cmu.k_phi) * math.sqrt(2 * w.radius_m))) ** (2 / (2 * n + 1))
    length = w.radius_m * math.acos(1 - z / w.radius_m) * (1 + terr.rear_contact_ratio)
    f = w.width_m * length * cmu.cohesion_pa + load * math.tan(math.radians(29))
    j = length / cmu.shear_modulus_m
    f *= 1 - (1 - math.exp(-j)) / j
    motor = fluffy.motor("cl")
    expected = terr.traction_factor * f * w.radius_m / (motor.gear_ratio * motor.efficiency) / 0.025 + 0.05
    assert ci.max_traction_current_a(0.0)[ci.motor_ids.index("cl")] == pytest.approx(expected, rel=1e-9)


def test_imax_model_matches_wong_reece_full_slip_torque(fluffy, cmu):
    """Eq. 2 on the whole contact arc with Janosi-Hanamoto mobilisation at s = 1 against the Wong-Reece
    integral of the rim shear at 100 % slip (monitor.sim.terramechanics, rear ratio 0.6): within 3 %."""
    from monitor.sim.terramechanics import WheelSoilTable

    w = fluffy.wheels[fluffy.wheel_index("cl")]
    table = WheelSoilTable.build(cmu, w.radius_m, w.width_m, 30.0, n_slip=21, n_load=31, rear_ratio=0.6)
    rover = _with_terrain(dataclasses.replace(fluffy, current=dataclasses.replace(fluffy.current, load_transfer=False)),
                          "cmu_sandbox", rear_contact_ratio=0.6, traction_factor=1.0)
    motor = fluffy.motor("cl")
    for load in (4.0, 8.0, 12.0, 16.0, 20.0, 25.0):
        # scale the rover so that cl carries `load` on level ground
        r = dataclasses.replace(rover, mass_kg=load / (9.80665 * w.load_fraction))
        ci = CurrentIndicator(r, cmu)
        i_model = ci.max_traction_current_a(0.0)[ci.motor_ids.index("cl")] - motor.no_load_current_a
        _, torque, _ = table.lookup(1.0, load)
        i_world = float(torque) / (motor.gear_ratio * motor.efficiency * motor.torque_constant_nm_a)
        assert i_model == pytest.approx(i_world, rel=0.03), load


@settings(max_examples=60, deadline=None)
@given(mass=st.floats(2.0, 20.0), extra=st.floats(0.05, 10.0), pitch=st.floats(-0.4, 0.4),
       soil_name=st.sampled_from(["cmu_sandbox", "dry_sand", "loose_sand", "lunar_regolith"]))
def test_imax_grows_with_load_and_falls_with_pitch(mass, extra, pitch, soil_name):
    fluffy = load_rover("fluffy")
    soil = load_soil(soil_name)
    level = dataclasses.replace(fluffy, current=dataclasses.replace(fluffy.current, load_transfer=False))
    light = CurrentIndicator(dataclasses.replace(level, mass_kg=mass), soil)
    heavy = CurrentIndicator(dataclasses.replace(level, mass_kg=mass + extra), soil)
    assert np.all(heavy.max_traction_current_a(pitch) > light.max_traction_current_a(pitch))
    # for a fixed load split, less weight presses on the soil on any slope (Reina et al. Sec. II-C)
    steeper = math.copysign(abs(pitch) + 0.05, pitch if pitch else 1.0)
    assert np.all(light.max_traction_current_a(steeper) < light.max_traction_current_a(pitch))
    # with the rocker-bogie lever rule the front unloads when climbing, the centre and rear load up
    ci = CurrentIndicator(dataclasses.replace(fluffy, mass_kg=mass), soil)
    w0, w1 = ci.wheel_loads_n(abs(pitch))[0], ci.wheel_loads_n(abs(pitch) + 0.05)[0]
    front = [fluffy.wheel_index("fl"), fluffy.wheel_index("fr")]
    rear = [fluffy.wheel_index("rl"), fluffy.wheel_index("rr")]
    assert np.all(w1[front] <= w0[front] + 1e-12)
    if np.all(w1[front] > 0):  # until the front lifts off, the rear takes the load the front sheds
        assert np.all(w1[rear] > w0[rear])


def _synthetic_full_slip(rover, soil, kappa, n=400, seed=7):
    rng = np.random.default_rng(seed)
    ci = CurrentIndicator(_with_terrain(rover, soil.name, rear_contact_ratio=rover.current.traction(
        soil.name).rear_contact_ratio, traction_factor=1.0), soil)
    pitch = rng.normal(0.0, 0.002, n)
    i0 = np.array([rover.motor(m).no_load_current_a for m in ci.motor_ids])
    model = ci.max_traction_current_a(pitch) - i0
    cur = np.zeros((n, len(rover.motors)))
    cur[:, ci._motor_index] = i0 + kappa * model * (1 + 0.03 * np.sin(rng.uniform(0, 6.3, model.shape)))
    cur += rng.normal(0.0, 0.004, cur.shape)
    return cur, pitch


def test_calibration_recovers_a_known_factor(fluffy, cmu):
    cur, pitch = _synthetic_full_slip(fluffy, cmu, kappa=1.37)
    fit = fit_traction_factor(fluffy, cmu, cur, pitch)
    assert fit.traction_factor == pytest.approx(1.37, rel=5e-3)
    assert set(fit.motor_factors) == {"cl", "rl", "cr", "rr"}
    assert fit.samples == 400 and fit.rms_residual_a < 0.015
    # the configured factor does not leak into the fit (it is reset to 1 for the model)
    other = _with_terrain(fluffy, "cmu_sandbox", rear_contact_ratio=0.6, traction_factor=3.0)
    assert fit_traction_factor(other, cmu, cur, pitch).traction_factor == pytest.approx(fit.traction_factor)
    # the calibrated CI puts the full-slip currents at the centre of Eq. 4's band
    cal = CurrentIndicator(_with_terrain(fluffy, "cmu_sandbox", rear_contact_ratio=0.6,
                                         traction_factor=fit.traction_factor), cmu)
    conf, flag, u = cal.confidences(cur, pitch, cal.max_traction_current_a(pitch))
    assert np.median(u) < 0.5 and flag.mean() > 0.95


def test_calibration_bad_input(fluffy, cmu):
    with pytest.raises(ValueError, match="no full-slip samples"):
        fit_traction_factor(fluffy, cmu, np.zeros((0, 6)), np.zeros(0))
    with pytest.raises(ValueError, match="current_a: expected shape"):
        fit_traction_factor(fluffy, cmu, np.zeros((3, 4)), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        fit_traction_factor(fluffy, cmu, np.full((3, 6), np.nan), np.zeros(3))


def test_full_slip_mask_waits_for_standing():
    t = np.arange(0.0, 10.0, 0.5)
    vn = np.full(t.size, 0.06)
    v = np.where((t >= 3.0) & (t < 8.0), 0.0005, 0.05)
    m = full_slip_mask(t, v, vn, standstill=0.02, settle_s=2.0)
    assert_allclose(t[m], [5.0, 5.5, 6.0, 6.5, 7.0, 7.5])
    assert not full_slip_mask(t, np.zeros(t.size), np.zeros(t.size), 0.02, 0.0).any()  # not commanded: no slip


def test_write_terrain_section_replaces_and_appends(tmp_path, fluffy, cmu):
    from monitor.config import config_dir

    src = (config_dir() / "rovers" / "fluffy.toml").read_text()
    p = tmp_path / "fluffy.toml"
    p.write_text(src)
    cur, pitch = _synthetic_full_slip(fluffy, cmu, kappa=1.2)
    fit = fit_traction_factor(fluffy, cmu, cur, pitch)
    write_terrain_section(p, fit, "test run")
    r = load_rover(p)
    assert r.current.traction("cmu_sandbox").traction_factor == pytest.approx(fit.traction_factor, rel=1e-4)
    assert r.current.traction("cmu_sandbox").source == "test run"
    assert r.current.traction("cmu_sandbox").rear_contact_ratio == pytest.approx(0.6)
    assert p.read_text().count("[indicators.current.terrain.cmu_sandbox]") == 1
    assert r.wheels == fluffy.wheels and r.current.delta_fraction == fluffy.current.delta_fraction
    other = dataclasses.replace(fit, soil="dry_sand", rear_contact_ratio=0.0)
    write_terrain_section(p, other, 'a "quoted" run')
    r2 = load_rover(p)
    assert r2.current.traction("dry_sand").source == 'a "quoted" run'
    assert r2.current.traction("cmu_sandbox") == r.current.traction("cmu_sandbox")
    assert terrain_section(other, "x").startswith("[indicators.current.terrain.dry_sand]\n")


def test_calibrate_current_command_on_a_simulated_full_slip_run(tmp_path, capsys):
    from monitor.cli import main
    from monitor.logs.io import write_log
    from monitor.sim.scenario import load_scenario
    from monitor.sim.world import run_metadata, simulate

    sc = dataclasses.replace(load_scenario("calib_full_slip_cmu"), duration_s=9.0)
    sc = dataclasses.replace(sc, forces=(dataclasses.replace(sc.forces[0], start_s=2.0, end_s=9.0),))
    run = simulate(sc)
    assert run.stalled[-100:-1].all()  # the tether holds: every wheel at 100 % slip
    log = tmp_path / "calib.mcap"
    write_log(log, run.messages(), run_metadata(run))
    assert main(["calibrate-current", str(log)]) == 0
    out = capsys.readouterr().out
    kappa = float(out.split("kappa = ")[1].split()[0])
    assert kappa == pytest.approx(1.0, abs=0.06)  # the model with the testbed's rear arc is within a few %
    assert "[indicators.current.terrain.cmu_sandbox]" in out
    assert main(["calibrate-current", str(log), "--window", "0", "1.5"]) == 0  # rolling, not full slip: lower
    assert float(capsys.readouterr().out.split("kappa = ")[1].split()[0]) < 0.8 * kappa
    assert main(["calibrate-current", str(log), "--window", "5", "1"]) == 2


def test_suspension_loads_closed_form_and_shared_with_the_world(husky, fluffy):
    from monitor.sim.world import wheel_loads_n

    th = 0.2
    a_f = (0.256 - 0.1651 * math.tan(th)) / 0.512  # two-axle lever rule, CG moved back by h tan(theta)
    w = eq.suspension_loads_n(husky, th)[0]
    total = husky.weight_n * math.cos(th)
    assert w[husky.wheel_index("fl")] == pytest.approx(total * 0.5 * a_f, rel=1e-12)
    assert w[husky.wheel_index("rr")] == pytest.approx(total * 0.5 * (1 - a_f), rel=1e-12)
    p = np.linspace(-1.2, 1.2, 41)
    for rover in (husky, fluffy):
        assert_allclose(wheel_loads_n(rover, p), eq.suspension_loads_n(rover, p), rtol=0, atol=0)
        assert np.all(eq.suspension_loads_n(rover, p) >= 0)
        assert_allclose(eq.suspension_loads_n(rover, p).sum(axis=1), rover.weight_n * np.cos(p), rtol=1e-12)
    with pytest.raises(ValueError, match="pitch_rad"):
        eq.suspension_loads_n(fluffy, np.nan)
