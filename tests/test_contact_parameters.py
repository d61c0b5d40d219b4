"""Unified contact parameters (Eq. 1-3, period, contact states): closed-form values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.contact import parameters as P
from monitor.contact.config import load_terrains, load_wheel_leg


def test_eq1_slippage_closed_form() -> None:
    # wheel at 2 rad/s, r = 0.07 m, for 3 s covers 0.42 m without slip; it moved 0.40 m
    assert_allclose(P.slippage_m(2.0, 0.07, 3.0, 0.40), 0.02, atol=1e-12)
    # foot modes: omega = 0, foot slid 5 mm backward (d = -0.005) -> slippage +5 mm
    assert_allclose(P.slippage_m(0.0, 0.07, 1.0, -0.005), 0.005, atol=1e-15)
    assert_allclose(P.sinkage_m(0.0, 0.012), 0.012)


def test_eq2_eq3_agree() -> None:
    r, w, v, t2 = 0.07, 2.5, 0.15, 4.0
    s2 = P.slip_ratio(v, w, r)
    assert_allclose(s2, 1 - 0.15 / 0.175)
    d2 = v * t2
    big_d2 = P.slippage_m(w, r, t2, d2)
    assert_allclose(P.slip_ratio_from_slippage(big_d2, d2), s2, rtol=1e-12)
    assert_allclose(P.slippage_from_slip_ratio(s2, d2), big_d2, rtol=1e-12)


@given(st.floats(0.1, 10.0), st.floats(0.0, 0.9), st.floats(0.1, 20.0))
def test_eq3_roundtrip(omega: float, s: float, t2: float) -> None:
    r = 0.07
    d2 = r * omega * (1 - s) * t2
    big = P.slippage_m(omega, r, t2, d2)
    assert big >= -1e-12
    assert_allclose(P.slip_ratio_from_slippage(big, d2), s, atol=1e-9)


def test_wheel_period() -> None:
    assert_allclose(P.wheel_period_s(2.0), 3 * math.pi)
    assert P.wheel_period_s(2.0) > P.min_wheel_period_s(2.0) == 2 * math.pi
    with pytest.raises(ValueError, match="factor"):
        P.wheel_period_s(2.0, factor=4.0)
    with pytest.raises(ValueError, match="omega"):
        P.wheel_period_s(0.0)


def test_bad_inputs_named() -> None:
    with pytest.raises(ValueError, match="radius_m"):
        P.slippage_m(1.0, 0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="omega"):
        P.slip_ratio(0.1, 0.0, 0.07)


def test_contact_states_from_force() -> None:
    t = np.arange(200)
    f = np.zeros(200)
    f[20:40] = np.linspace(0, 44, 20)  # ramp, peak 44 at index 39
    f[40:60] = np.linspace(43, 40, 20)  # settle at F_g = 40
    f[60:150] = 40.0
    f[150:160] = np.linspace(40, 0, 10)
    s = P.detect_contact_states(f, contact_threshold_n=0.0)
    assert (s.state1, s.state2, s.state3) == (21, 39, 159)
    s_w = P.detect_contact_states(f, contact_threshold_n=0.0, end_index=120)
    assert s_w.state3 == 120
    with pytest.raises(ValueError, match="no contact"):
        P.detect_contact_states(np.zeros(50), contact_threshold_n=0.5)
    with pytest.raises(ValueError, match="never breaks"):
        P.detect_contact_states(np.r_[np.zeros(5), np.full(20, 30.0)], contact_threshold_n=0.5)
    assert t.size == 200


def test_configs_load_and_radius() -> None:
    leg = load_wheel_leg()
    assert leg.wheel_radius_m == 0.07  # the paper's r
    assert leg.ft_rate_hz == 200.0 and leg.imu_rate_hz == 400.0
    terr = load_terrains()
    assert {"desert_sand", "quartz_sand", "garnet_sand", "millet", "quartz_garnet_mix"} <= set(terr)
    assert terr["millet"].k_phi < terr["desert_sand"].k_phi


def test_config_errors_name_field(tmp_path) -> None:
    from monitor.config import ConfigError
    from monitor.contact.config import load_terrains as lt

    p = tmp_path / "t.toml"
    p.write_text("[x]\ncohesion_pa = -1\n")
    with pytest.raises(ConfigError, match="friction_angle_cv_deg|cohesion_pa"):
        lt(p)
