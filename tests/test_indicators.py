"""The EI, GI and CI: rule tables, properties, applicability and bad input."""

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.indicators import CurrentIndicator, EncoderIndicator, GyroIndicator
from monitor.indicators.systems import ENCODER_RULES, GYRO_RULES
from monitor.status import Level


@functools.cache
def _cached(cls, rover):
    return cls(rover)


@functools.cache
def _ci(rover, soil):
    return CurrentIndicator(rover, soil)


def _all_motors(ci, included_a, others_a=0.0):
    """Currents in rover motor order from values for the CI's included motors (others: ``others_a``)."""
    cur = np.full(len(ci.rover.motors), others_a, dtype=float)
    cur[ci._motor_index] = included_a
    return cur


CENTROID = {"low": 1 / 6, "med": 0.5, "high": 5 / 6}  # centroids of the output triangles
CRISP = {"small": 0.0, "large": 0.3}                   # input points with membership 1 (default memberships)


def _nearest_term(c):
    return min(CENTROID, key=lambda k: abs(CENTROID[k] - c))


@pytest.mark.parametrize("terms, expected", ENCODER_RULES)
def test_table_I_one_point_per_rule(fluffy, terms, expected):
    ei = EncoderIndicator(fluffy)
    x = {k: CRISP[t] for k, t in zip(("front_center", "front_rear", "center_rear"), terms, strict=True)}
    c = ei._evaluate(x)["confidence"]
    assert c == pytest.approx(CENTROID[expected], abs=1e-9)
    assert _nearest_term(c) == expected


@pytest.mark.parametrize("terms, expected", GYRO_RULES)
def test_table_II_one_point_per_rule(fluffy, terms, expected):
    gi = GyroIndicator(fluffy)
    assert gi.pairs == ("front", "center", "rear")
    c = gi._evaluate({p: CRISP[t] for p, t in zip(gi.pairs, terms, strict=True)})["confidence"]
    assert _nearest_term(c) == expected


def test_table_II_rule_5_is_low():
    assert GYRO_RULES[4] == (("large", "small", "small"), "low")


def _speeds(fluffy, left, right):
    """Rates for (front, center, rear) linear speeds per side, in rover wheel order."""
    rates = np.zeros(len(fluffy.wheels))
    for side, v in (("left", left), ("right", right)):
        for axle, vi in zip(("front", "center", "rear"), v, strict=True):
            w = fluffy.wheel(side, axle)
            rates[fluffy.wheel_index(w.id)] = vi / w.radius_m
    return rates


def test_ei_gripping_and_slipping(fluffy):
    ei = EncoderIndicator(fluffy)
    same = _speeds(fluffy, [0.06] * 3, [0.06] * 3)
    st_ok = ei.evaluate(same, np.zeros(6), 0.06, stamp_s=1.0)
    assert st_ok.level is Level.OK and st_ok.flag is False and st_ok.confidence < 0.2
    # rear wheels spinning 60 % faster on both sides: Table I rule 4 (S, L, L) -> High
    rear = _speeds(fluffy, [0.06, 0.06, 0.096], [0.06, 0.06, 0.096])
    st = ei.evaluate(rear, np.zeros(6), 0.06)
    assert st.flag is True and st.confidence > 0.8
    # only one side disagreeing: no AWS (the other side grips)
    one = _speeds(fluffy, [0.06, 0.06, 0.096], [0.06] * 3)
    st1 = ei.evaluate(one, np.zeros(6), 0.06)
    assert st1.flag is False and st1.values["confidence_left"] > 0.8 > st1.values["confidence_right"]


def test_ei_scales_with_commanded_speed(fluffy):
    ei = EncoderIndicator(fluffy)
    slow = ei.evaluate(_speeds(fluffy, [0.06, 0.06, 0.075], [0.06, 0.06, 0.075]), np.zeros(6), 0.06)
    fast = ei.evaluate(_speeds(fluffy, [0.3, 0.3, 0.375], [0.3, 0.3, 0.375]), np.zeros(6), 0.30)
    assert slow.confidence == pytest.approx(fast.confidence, abs=1e-9)


def test_ei_not_applicable_on_four_wheels(husky):
    st = EncoderIndicator(husky).evaluate(np.zeros(4), np.zeros(4))
    assert st.level is Level.NOT_APPLICABLE and st.flag is None and "center" in st.reason


speed = st.floats(0.02, 0.5)
dev = st.floats(0.0, 1.0)


@settings(max_examples=150, deadline=None)
@given(v=speed, devs=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6), steer=st.floats(-1.2, 1.2))
def test_ei_confidence_in_unit_interval(fluffy, v, devs, steer):
    ei = _cached(EncoderIndicator, fluffy)
    rates = _speeds(fluffy, [v * (1 + d) for d in devs[:3]], [v * (1 + d) for d in devs[3:]])
    st_ = ei.evaluate(rates, np.full(6, steer), v)
    assert 0.0 <= st_.confidence <= 1.0
    assert st_.flag == (st_.values["confidence_left"] > 0.5 and st_.values["confidence_right"] > 0.5)


@settings(max_examples=150, deadline=None)
@given(v=speed, wheel=st.integers(0, 2), d1=dev, d2=dev)
def test_ei_monotone_in_one_wheels_slip(fluffy, v, wheel, d1, d2):
    """More speed disagreement of a slipping wheel never lowers the EI confidence."""
    ei = _cached(EncoderIndicator, fluffy)
    lo, hi = sorted((d1, d2))

    def conf(d):
        s = [v, v, v]
        s[wheel] = v * (1 + d)
        return ei.evaluate(_speeds(fluffy, s, s), np.zeros(6), v).confidence

    assert conf(hi) >= conf(lo) - 1e-12


@settings(max_examples=150, deadline=None)
@given(e1=st.floats(0, 0.5), e2=st.floats(0, 0.5), which=st.sampled_from(["center", "rear", "all"]))
def test_gi_monotone_in_turn_rate_error(fluffy, e1, e2, which):
    gi = _cached(GyroIndicator, fluffy)
    lo, hi = sorted((e1, e2))

    def conf(e):
        x = {p: (e if which in (p, "all") else 0.0) for p in gi.pairs}
        return gi._evaluate(x)["confidence"]

    assert conf(hi) >= conf(lo) - 1e-12


def test_gi_flags_a_pair_disagreeing_with_the_gyro(fluffy):
    gi = GyroIndicator(fluffy)
    v = 0.06
    straight = _speeds(fluffy, [v] * 3, [v] * 3)
    assert gi.evaluate(straight, np.zeros(6), 0.0, v).flag is False
    # the encoders say "straight" but the gyro sees a 4 deg/s turn: every pair disagrees
    st_ = gi.evaluate(straight, np.zeros(6), math.radians(4) * 3, v)
    assert st_.flag is True and st_.values["w_gyro_rad_s"] == pytest.approx(math.radians(12))


def test_gi_two_pairs_on_husky(husky):
    gi = GyroIndicator(husky)
    assert gi.pairs == ("front", "rear") and gi.applicable
    rates = np.array([0.3, 0.3, 0.3, 0.3]) / 0.1651
    assert gi.evaluate(rates, np.zeros(4), 0.0, 0.3).flag is False
    assert gi.evaluate(rates, np.zeros(4), 0.8, 0.3).flag is True


def test_ci_flags_at_the_maximum_traction_current(fluffy, dry_sand):
    ci = CurrentIndicator(fluffy, dry_sand)
    assert ci.motor_ids == ("cl", "rl", "cr", "rr")  # the paper leaves the front motors out (fluffy.toml)
    imax = ci.max_traction_current_a(0.0)
    assert ci.evaluate(_all_motors(ci, imax), 0.0).flag is True
    assert ci.evaluate(_all_motors(ci, imax * 0.5), 0.0).flag is False
    # one motor far from I_max: not all-wheel slippage
    cur = imax.copy()
    cur[0] *= 0.5
    assert ci.evaluate(_all_motors(ci, cur), 0.0).flag is False
    # 10 % below I_max is the boundary of Eq. 3 (confidence 0.5)
    inside = ci.evaluate(_all_motors(ci, imax * (0.9 + 1e-6)), 0.0)
    outside = ci.evaluate(_all_motors(ci, imax * (0.9 - 1e-6)), 0.0)
    assert inside.flag is True and outside.flag is False
    assert inside.confidence == pytest.approx(0.5, abs=1e-4) == outside.confidence
    # Eq. 4 is two-sided: far above I_max is not "at the soil's limit"
    assert ci.evaluate(_all_motors(ci, imax * 1.5), 0.0).flag is False


def test_ci_pitch_widens_the_band_and_moves_the_load(fluffy, dry_sand):
    ci = CurrentIndicator(fluffy, dry_sand)
    pitch = math.radians(15)
    imax0, imax = ci.max_traction_current_a(0.0), ci.max_traction_current_a(pitch)
    assert ci.evaluate(_all_motors(ci, imax0 * 0.85), 0.0).flag is False
    assert ci.evaluate(_all_motors(ci, imax * 0.85), pitch).flag is True  # C_theta |theta| widens the band
    # climbing moves load from the front onto the centre and rear wheels (rocker-bogie lever rule)
    assert np.all(imax > imax0)
    w0, w = ci.wheel_loads_n(0.0)[0], ci.wheel_loads_n(pitch)[0]
    front = [fluffy.wheel_index("fl"), fluffy.wheel_index("fr")]
    assert np.all(w[front] < w0[front])
    assert w.sum() == pytest.approx(fluffy.weight_n * math.cos(pitch))
    # without load transfer (the paper's reading) every I_max falls with the slope
    flat = dataclasses.replace(fluffy, current=dataclasses.replace(fluffy.current, load_transfer=False))
    cf = CurrentIndicator(flat, dry_sand)
    assert np.all(cf.max_traction_current_a(pitch) < cf.max_traction_current_a(0.0))


@settings(max_examples=100, deadline=None)
@given(f1=st.floats(0, 2), f2=st.floats(0, 2), pitch=st.floats(-0.4, 0.4))
def test_ci_confidence_falls_with_distance_from_imax(fluffy, dry_sand, f1, f2, pitch):
    ci = _ci(fluffy, dry_sand)
    imax = ci.max_traction_current_a(pitch)
    near, far = sorted((abs(1 - f1), abs(1 - f2)))
    c_near = ci.evaluate(_all_motors(ci, imax * (1 - near)), pitch).confidence
    c_far = ci.evaluate(_all_motors(ci, imax * (1 - far)), pitch).confidence
    assert 0.0 <= c_far <= c_near + 1e-12 <= 1.0 + 1e-12


def test_ci_measured_imax_and_shared_motors(fluffy, husky, dry_sand):
    cfg = dataclasses.replace(fluffy, current=dataclasses.replace(fluffy.current,
                                                                  max_traction_current_a={"cl": 0.77}))
    ci = CurrentIndicator(cfg, dry_sand)
    assert ci.max_traction_current_a(0.3)[ci.motor_ids.index("cl")] == pytest.approx(0.77)
    ch = CurrentIndicator(husky, dry_sand)
    assert ch.motor_ids == ("left", "right")  # one motor drives two wheels per side


def test_ci_excluded_wheels(fluffy, dry_sand):
    wheels = tuple(dataclasses.replace(w, current_indicator=True) for w in fluffy.wheels)
    all6 = CurrentIndicator(dataclasses.replace(fluffy, wheels=wheels), dry_sand)
    assert all6.motor_ids == fluffy.motor_ids
    ci = CurrentIndicator(fluffy, dry_sand)
    assert set(ci.motor_ids) == {"cl", "rl", "cr", "rr"}
    imax = ci.max_traction_current_a(0.0)
    assert_allclose(imax, all6.max_traction_current_a(0.0)[all6._motor_index[ci._motor_index]])
    cur = np.zeros(6)
    for j, m in enumerate(ci.motor_ids):
        cur[fluffy.motor_ids.index(m)] = imax[j]
    assert ci.evaluate(cur, 0.0).flag is True  # the front motors (at 0 A) no longer matter
    assert all6.evaluate(cur, 0.0).flag is False
    none = dataclasses.replace(fluffy, wheels=tuple(dataclasses.replace(w, current_indicator=False)
                                                    for w in fluffy.wheels))
    st_ = CurrentIndicator(none, dry_sand).evaluate(np.zeros(6))
    assert st_.level is Level.NOT_APPLICABLE


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda f, s: EncoderIndicator(f).evaluate(np.full(6, np.nan), np.zeros(6)), "rate_rad_s: non-finite"),
        (lambda f, s: EncoderIndicator(f).evaluate(np.zeros(5), np.zeros(6)), "expected 6 values"),
        (lambda f, s: GyroIndicator(f).evaluate(np.zeros(6), np.zeros(6), np.inf), "yaw_rate_rad_s"),
        (lambda f, s: CurrentIndicator(f, s).evaluate(np.zeros(4)), "expected 6 values"),
        (lambda f, s: CurrentIndicator(f, s).evaluate(np.zeros(6), np.nan), "pitch_rad"),
    ],
)
def test_bad_input_raises(fluffy, dry_sand, call, match):
    with pytest.raises(ValueError, match=match):
        call(fluffy, dry_sand)


def test_ci_fast_imax_equals_the_equations(fluffy, husky, dry_sand):
    """The per-sample I_max path against the documented closed forms of monitor.indicators.equations."""
    from monitor.config import load_soil
    from monitor.indicators import equations as eq

    cmu = load_soil("cmu_sandbox")
    for rover, soil in ((fluffy, dry_sand), (husky, load_soil("high_traction")), (fluffy, load_soil("loose_sand")),
                        (fluffy, cmu)):
        ci = CurrentIndicator(rover, soil)
        terr = rover.current.traction(soil.name)
        if soil is cmu:
            assert terr.rear_contact_ratio == pytest.approx(0.6) and terr.traction_factor != 1.0
        for pitch, roll in ((0.0, 0.0), (0.2, -0.05), (-0.3, 0.1)):
            got = ci.max_traction_current_a(pitch, roll)
            loads = eq.suspension_loads_n(rover, pitch)[0] * math.cos(roll)
            for j, mid in enumerate(ci.motor_ids):
                motor = rover.motor(mid)
                torque = 0.0
                for i, w in enumerate(rover.wheels):
                    if w.motor != mid:
                        continue
                    z = max(eq.bekker_static_sinkage(loads[i], w.width_m, w.radius_m, soil.sinkage_exponent,
                                                     soil.k_c, soil.k_phi), rover.current.min_sinkage_m)
                    area = eq.contact_patch_area(z, w.width_m, w.radius_m, terr.rear_contact_ratio)
                    f = eq.max_tractive_force(area, soil.cohesion_pa, loads[i], soil.friction_angle_rad)
                    f *= eq.shear_mobilization(1.0, area / w.width_m, soil.shear_modulus_m)
                    torque += terr.traction_factor * f * w.radius_m
                expected = eq.max_traction_current(torque, 1.0, motor.gear_ratio, motor.torque_constant_nm_a,
                                                   motor.efficiency, motor.no_load_current_a)
                assert got[j] == pytest.approx(expected, rel=1e-12)
