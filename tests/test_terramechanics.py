"""Wheel-soil model: closed forms, invariants, table vs direct, and the real single-wheel data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.config import load_soil
from monitor.sim.terramechanics import (
    WheelSoilTable,
    kinematic_ratio,
    slip_from_speeds,
    solve_entry_angle,
    wheel_forces,
    wheel_stresses,
    wheel_thrust_resistance,
)

DATASETS = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
SOIL = load_soil("cmu_sandbox")


def test_slip_conventions():
    assert_allclose(slip_from_speeds([1.0, 0.5, 0.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.5, 0.0]), [0.0, 0.5, 1.0, -0.5, 0.0])
    assert_allclose(kinematic_ratio([0.0, 0.5, -0.5, 1.0]), [1.0, 0.5, 2.0, 0.0])
    with pytest.raises(ValueError, match="slip"):
        kinematic_ratio([1.5])


def test_front_region_is_bekker():
    th1 = np.array(0.5)
    theta, sigma, tau = wheel_stresses(SOIL, 0.05, 0.04, th1, np.array(0.2), n_theta=101)
    k_eq = SOIL.k_c / 0.04 + SOIL.k_phi
    th_m = (0.4 + 0.15 * 0.2) * 0.5
    front = theta >= th_m
    expect = k_eq * 0.05**SOIL.sinkage_exponent * (np.cos(theta) - math.cos(0.5)) ** SOIL.sinkage_exponent
    assert_allclose(sigma[front], expect[front], rtol=1e-12)
    assert sigma[-1] == pytest.approx(0.0, abs=1e-9)
    # Janosi-Hanamoto: |tau| below the Coulomb-Mohr envelope everywhere
    assert np.all(np.abs(tau) <= SOIL.cohesion_pa + sigma * math.tan(SOIL.friction_angle_rad) + 1e-9)


def test_drawbar_is_thrust_minus_resistance():
    th1, s = np.array([0.3, 0.6]), np.array([0.1, 0.7])
    _, dp, _ = wheel_forces(SOIL, 0.05, 0.04, th1, s, rear_ratio=0.6)
    h, r = wheel_thrust_resistance(SOIL, 0.05, 0.04, th1, s, rear_ratio=0.6)
    assert_allclose(dp, h - r, rtol=1e-12)
    assert np.all(r > 0)


@settings(max_examples=40, deadline=None)
@given(load=st.floats(1.0, 40.0), slip=st.floats(-1.0, 1.0))
def test_entry_angle_carries_the_load(load, slip):
    th1 = solve_entry_angle(SOIL, 0.05, 0.04, np.array([load]), np.array([slip]), rear_ratio=0.6)
    w, dp, t = wheel_forces(SOIL, 0.05, 0.04, th1, np.array([slip]), rear_ratio=0.6)
    assert 0.0 < th1[0] < math.pi / 2
    assert_allclose(w, [load], rtol=1e-6)
    # torque has the sign of the slip away from free rolling (zero torque sits at a small skid)
    assert np.sign(t[0]) == np.sign(slip) or abs(slip) < 0.3


def test_burying_load_is_an_error():
    with pytest.raises(ValueError, match="buries"):
        solve_entry_angle(SOIL, 0.05, 0.04, np.array([5000.0]), np.array([0.0]))


def test_table_matches_direct_model():
    tab = WheelSoilTable.build(SOIL, 0.05, 0.04, 40.0, n_slip=41, n_load=11, rear_ratio=0.6)
    s, w = tab.slip[7], tab.load_n[4]
    dp, t, z = tab.lookup(s, w)
    th1 = solve_entry_angle(SOIL, 0.05, 0.04, np.array([w]), np.array([s]), rear_ratio=0.6)
    _, dp_d, t_d = wheel_forces(SOIL, 0.05, 0.04, th1, np.array([s]), rear_ratio=0.6)
    assert_allclose([dp, t, z], [dp_d[0], t_d[0], 0.05 * (1 - math.cos(th1[0]))], rtol=1e-4, atol=1e-6)
    # scaled lookup with factor 1 is the plain lookup; more strength -> more pull and torque
    dp1, t1, z1 = tab.lookup_scaled(0.3, 20.0, 1.0)
    assert_allclose([dp1, t1, z1], tab.lookup(0.3, 20.0))
    dp2, t2, _ = tab.lookup_scaled(0.3, 20.0, 1.2)
    assert dp2 > dp1 and t2 > t1
    # pull grows with slip (driving) on sand
    dps, _, _ = tab.lookup(np.array([0.0, 0.2, 0.5, 0.9]), 20.0)
    assert np.all(np.diff(dps) > 0)


def _single_wheel_summary():
    f = DATASETS / "terramechanics-single-wheel" / "trial_summary_upstream.csv"
    if not f.is_file():
        raise FileNotFoundError(f"shared dataset missing: {f} (CI must provide shared/ beside the clone)")
    return np.genfromtxt(f, delimiter=",", names=True, dtype=None, encoding=None)


def test_model_against_single_wheel_testbed():
    """Sinkage vs slip of the K10-mini wheel on the CMU sand (beta = 0): sign and order of magnitude."""
    d = _single_wheel_summary()
    for wheel in ("grousered", "smooth"):
        m = (d["beta_nominal_deg"] == 0) & (d["wheel"] == wheel) & (d["slip"] >= -0.05)
        slip, load = d["slip"][m], -d["avg_Fz_N"][m]
        sink_meas = d["sinkage_mm"][m] * 1e-3
        th1 = solve_entry_angle(SOIL, 0.058, 0.05, load, slip, rear_ratio=0.6)
        sink_model = 0.058 * (1 - np.cos(th1))
        slope_meas = np.polyfit(slip, sink_meas, 1)[0]
        slope_model = np.polyfit(slip, sink_model, 1)[0]
        assert slope_meas > 0 and slope_model > 0, wheel  # sinkage grows with slip in both
        ratio = sink_model / sink_meas
        assert np.all((ratio > 0.3) & (ratio < 3.0)), (wheel, ratio)  # same order of magnitude
        # and the drawbar pull the model predicts is within 3 N of the measured one (driving range)
        _, dp, _ = wheel_forces(SOIL, 0.058, 0.05, th1, slip, rear_ratio=0.6)
        assert np.sqrt(np.mean((dp - (-d["avg_Fy_N"][m])) ** 2)) < 3.0
