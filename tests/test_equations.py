"""Closed-form values of the indicator equations (Reina et al. 2006, Eq. 1-4) and their inputs."""

import math

import numpy as np
import pytest

from monitor.indicators import equations as eq


def rigid_body_wheel_speeds(v_x, omega, positions, steer_from_kinematics=True):
    """Wheel ground velocities of a rigid body (v_x forward, yaw rate omega) at given contact points.

    Returns (speed along each wheel's heading, steering angle) for wheels steered along
    their velocity (Ackermann-consistent, as a steered rover drives without lateral slip).
    """
    vx = v_x - omega * positions[:, 1]
    vy = omega * positions[:, 0]
    steer = np.arctan2(vy, vx)
    return np.hypot(vx, vy), steer


def test_longitudinal_speed_closed_form():
    assert eq.longitudinal_speeds(2.0, math.pi / 3) == pytest.approx(1.0)
    np.testing.assert_allclose(eq.longitudinal_speeds(np.array([1.0, 1.0]), np.array([0.0, math.pi / 2])),
                               [1.0, 0.0], atol=1e-15)


def test_turning_steered_rover_has_equal_longitudinal_speed_per_side(fluffy):
    pos = np.array([w.position_m for w in fluffy.wheels])
    speed, steer = rigid_body_wheel_speeds(0.06, math.radians(4), pos)
    vl = np.asarray(eq.longitudinal_speeds(speed, steer))
    left = [i for i, w in enumerate(fluffy.wheels) if w.side == "left"]
    right = [i for i, w in enumerate(fluffy.wheels) if w.side == "right"]
    np.testing.assert_allclose(vl[left], vl[left][0], rtol=1e-12)
    np.testing.assert_allclose(vl[right], vl[right][0], rtol=1e-12)
    assert np.ptp(speed[left]) > 1e-4, "the wheels' own speeds do differ in the turn"


def test_eq1_recovers_the_turn_rate_of_a_rigid_body(fluffy):
    pos = np.array([w.position_m for w in fluffy.wheels])
    omega, v, period = math.radians(4), 0.06, 0.02
    speed, steer = rigid_body_wheel_speeds(v, omega, pos)
    d = speed * period
    for axle in ("front", "center", "rear"):
        li = fluffy.wheel_index(fluffy.wheel("left", axle).id)
        ri = fluffy.wheel_index(fluffy.wheel("right", axle).id)
        w = eq.encoder_turn_rate(d[ri], steer[ri], d[li], steer[li], fluffy.track_width_m, period)
        assert w == pytest.approx(omega, rel=1e-12)


def test_eq1_closed_form_numbers():
    # right wheel 0.02 m, left 0.01 m in 0.1 s, b = 0.5 m, no steering: (0.02 - 0.01)/(0.5*0.1) = 0.2 rad/s
    assert eq.encoder_turn_rate(0.02, 0.0, 0.01, 0.0, 0.5, 0.1) == pytest.approx(0.2)
    # steered 60 deg: cos = 0.5
    assert eq.encoder_turn_rate(0.04, math.pi / 3, 0.01, 0.0, 0.5, 0.1) == pytest.approx(0.2)


def test_eq2_coulomb_mohr():
    # A c + W tan(phi): 0.002 m^2 * 1000 Pa + 20 N * tan(45 deg) = 2 + 20
    assert eq.max_tractive_force(0.002, 1000.0, 20.0, math.pi / 4) == pytest.approx(22.0)


def test_bekker_sinkage_closed_form():
    # n = 1: z = (3 W / (2 (k_c + b k_phi) sqrt(2R)))^(2/3)
    w, b, r, kc, kphi = 20.0, 0.05, 0.08, 1000.0, 8e5
    expected = (3 * w / (2 * (kc + b * kphi) * math.sqrt(2 * r))) ** (2 / 3)
    assert eq.bekker_static_sinkage(w, b, r, 1.0, kc, kphi) == pytest.approx(expected, rel=1e-12)
    # more load sinks more
    assert eq.bekker_static_sinkage(40.0, b, r, 1.0, kc, kphi) > expected


def test_contact_patch_and_angle():
    r = 0.08
    z = r * (1 - math.cos(0.5))
    assert eq.contact_angle_from_sinkage(z, r) == pytest.approx(0.5)
    assert eq.contact_patch_area(z, 0.05, r) == pytest.approx(0.05 * r * 0.5)


def test_max_traction_current_closed_form():
    # F R / (N eta) / k_t + I_0 = 10 N * 0.05 m / (100 * 0.5) / 0.02 + 0.1 = 0.6 A
    assert eq.max_traction_current(10.0, 0.05, 100.0, 0.02, 0.5, 0.1) == pytest.approx(0.6)


def test_eq4_margin():
    # |1.0 - 0.95| / (0.1 * 1.0 + 0.5 * 0.1) = 0.05 / 0.15
    assert eq.current_slip_margin(1.0, 0.95, 0.1, 0.5, -0.1) == pytest.approx(1 / 3)
    # without pitch: Eq. 3, |I_max - I| <= 10 % I_max  <=>  u <= 1
    assert eq.current_slip_margin(2.0, 1.8, 0.1, 0.5, 0.0) == pytest.approx(1.0)


def test_shear_mobilization_limits():
    assert eq.shear_mobilization(1.0, 1000.0, 0.01) == pytest.approx(1.0, abs=1e-4)  # long contact: Eq. 2
    assert eq.shear_mobilization(0.0, 0.05, 0.01) == 0.0
    s = np.linspace(0.01, 1, 50)
    assert np.all(np.diff(eq.shear_mobilization(s, 0.05, 0.01)) > 0)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: eq.longitudinal_speeds(np.nan, 0.0), "speed_m_s: non-finite"),
        (lambda: eq.longitudinal_speeds(np.ones(3), np.zeros(2)), "shapes"),
        (lambda: eq.encoder_turn_rate(0.1, 0, 0.1, 0, 0.5, -0.02), "period_s: must be > 0"),
        (lambda: eq.encoder_turn_rate(0.1, 0, 0.1, 0, 0.0, 0.02), "track_width_m: must be > 0"),
        (lambda: eq.encoder_turn_rate(np.inf, 0, 0.1, 0, 0.5, 0.02), "d_right_m: non-finite"),
        (lambda: eq.max_tractive_force(-1.0, 1.0, 1.0, 0.3), "contact_area_m2"),
        (lambda: eq.max_tractive_force(1.0, 1.0, 1.0, 2.0), "friction_angle_rad"),
        (lambda: eq.bekker_static_sinkage(-1.0, 0.1, 0.1, 1.0, 1.0, 1.0), "load_n"),
        (lambda: eq.max_traction_current(1.0, 0.05, 100, 0.02, 1.5, 0.0), "efficiency"),
        (lambda: eq.current_slip_margin(0.0, 1.0, 0.1, 0.0, 0.0), "i_max_a: must be > 0"),
    ],
)
def test_bad_input_raises_clearly(call, match):
    with pytest.raises(ValueError, match=match):
        call()
