"""AwsMonitor: fusion, staleness, encoder counts, ordering, replay == live."""

import math

import numpy as np
import pytest

from monitor.indicators import AwsMonitor
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates
from monitor.sim.simple_drive import SimpleDrive, simulate_simple_drive
from monitor.status import Level


def wheels(rover, t, rate=1.2, steer=0.0, currents=None, ids=None):
    n = len(rover.wheels)
    return WheelStates(stamp_s=t, wheel_ids=ids or rover.wheel_ids, steer_rad=np.full(n, steer),
                       rate_rad_s=np.full(n, rate), motor_ids=rover.motor_ids,
                       current_a=np.full(len(rover.motors), 0.05) if currents is None else currents)


def imu(t, yaw=0.0, pitch=0.0):
    return ImuSample(stamp_s=t, gyro_rad_s=np.array([0.0, 0.0, yaw]), pitch_rad=pitch, roll_rad=0.0)


def test_gripping_when_all_fresh_and_agreeing(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    m.update_command(DriveCommand(0.0, 0.06))
    m.update_imu(imu(1.0))
    m.update_wheels(wheels(fluffy, 1.0))
    st = m.evaluate(1.0)
    assert st.state == "GRIPPING" and st.flag is False and st.level is Level.OK
    assert 0 <= st.confidence <= 0.5 and st.smoothed_confidence is not None


def test_no_imu_is_unknown_not_gripping(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    m.update_wheels(wheels(fluffy, 1.0))
    st = m.evaluate(1.0)
    assert st.indicators["gyro"].level is Level.STALE
    assert st.indicators["current"].level is Level.WARN  # pitch unknown, assumed level
    assert st.state == "UNKNOWN" and st.flag is None and st.confidence is None
    assert "gyro" in st.reason


def test_stale_inputs_within_twice_the_period_and_recovery(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    p = fluffy.sample_period_s
    m.update_imu(imu(1.0))
    m.update_wheels(wheels(fluffy, 1.0))
    assert m.evaluate(1.0 + 1.9 * p).state == "GRIPPING"
    st = m.evaluate(1.0 + 2.1 * p)
    assert st.state == "UNKNOWN"
    assert all(s.level is Level.STALE for s in st.indicators.values())
    t = 5.0
    m.update_imu(imu(t))
    m.update_wheels(wheels(fluffy, t))
    assert m.evaluate(t).state == "GRIPPING"  # recovers by itself


def test_a_flag_raised_by_one_usable_indicator_is_slipping_even_if_another_is_stale(fluffy, dry_sand):
    from monitor.indicators import CurrentIndicator

    ci = CurrentIndicator(fluffy, dry_sand)
    currents = np.full(len(fluffy.motors), 0.05)  # motors left out of the CI (if any) draw little
    currents[[fluffy.motor_ids.index(m) for m in ci.motor_ids]] = ci.max_traction_current_a(0.0).ravel()
    m = AwsMonitor(fluffy, dry_sand)
    m.update_wheels(wheels(fluffy, 1.0, currents=currents))  # no IMU: GI stale, CI warns (pitch assumed 0)
    st = m.evaluate(1.0)
    assert st.state == "SLIPPING" and st.flag is True and "current" in st.reason


def test_or_fusion_of_gyro_flag(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    m.update_imu(imu(1.0, yaw=0.5))  # gyro sees a fast turn the encoders do not
    m.update_wheels(wheels(fluffy, 1.0))
    st = m.evaluate(1.0)
    assert st.indicators["gyro"].flag is True and st.indicators["encoder"].flag is False
    assert st.state == "SLIPPING" and st.confidence == pytest.approx(st.indicators["gyro"].confidence)


def test_husky_runs_with_two_indicators(husky, dry_sand):
    m = AwsMonitor(husky, dry_sand)
    m.update_imu(imu(1.0))
    m.update_wheels(wheels(husky, 1.0, rate=0.3 / 0.1651, currents=np.array([3.0, 3.0])))
    st = m.evaluate(1.0)
    assert st.indicators["encoder"].level is Level.NOT_APPLICABLE
    assert st.state == "GRIPPING"


def test_out_of_order_and_duplicates_are_counted(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    assert m.update_wheels(wheels(fluffy, 2.0))
    assert not m.update_wheels(wheels(fluffy, 1.0))
    assert not m.update_wheels(wheels(fluffy, 2.0))
    assert m.counters.out_of_order["wheels"] == 1 and m.counters.duplicate["wheels"] == 1
    assert m.counters.accepted["wheels"] == 1


def test_unknown_wheel_ids_rejected_and_counted(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    bad = wheels(fluffy, 1.0, ids=("fl", "cl", "rl", "fr", "cr", "xx"))
    with pytest.raises(MessageError, match="unknown id.*xx"):
        m.update_wheels(bad)
    assert m.counters.rejected["wheels"] == 1


def test_wheel_order_is_by_id(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    ids = tuple(reversed(fluffy.wheel_ids))
    rates = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    msg = WheelStates(stamp_s=1.0, wheel_ids=ids, steer_rad=np.zeros(6), rate_rad_s=rates)
    m.update_wheels(msg)
    assert m._wheel_rates is not None
    np.testing.assert_array_equal(m._wheel_rates, rates[::-1])


def test_encoder_counts_give_the_rates(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    cpr = np.array([w.encoder_counts_per_rev for w in fluffy.wheels])
    rate = 1.2
    for k in range(60):
        t = 0.02 * k
        counts = np.floor(rate * t / (2 * math.pi) * cpr)
        m.update_imu(imu(t))
        m.update_wheels(WheelStates(stamp_s=t, wheel_ids=fluffy.wheel_ids, steer_rad=np.zeros(6), counts=counts,
                                    motor_ids=fluffy.motor_ids, current_a=np.full(6, 0.05)))
        st = m.evaluate(t)
        if k == 1:
            assert st.indicators["encoder"].level is Level.STALE and "settling" in st.indicators["encoder"].reason
    assert st.state == "GRIPPING"
    np.testing.assert_allclose(m._wheel_rates, rate, rtol=0.02)


def test_encoder_reset_is_detected(fluffy, dry_sand):
    m = AwsMonitor(fluffy, dry_sand)
    cpr = fluffy.wheels[0].encoder_counts_per_rev
    for k in range(20):
        t = 0.02 * k
        c = np.full(6, np.floor(1.2 * t / (2 * math.pi) * cpr))
        if k >= 10:
            c = c - 1e6  # the publisher restarted its counters
        m.update_wheels(WheelStates(stamp_s=t, wheel_ids=fluffy.wheel_ids, steer_rad=np.zeros(6), counts=c))
    assert m._rate_filter.resets == 6
    np.testing.assert_allclose(m._wheel_rates, 1.2, rtol=0.1)


def test_replay_equals_live(fluffy, dry_sand):
    # the paper's steepest platform (17 deg) after a short approach: gripping, then slipping
    drive = SimpleDrive(duration_s=50.0, seed=3, flat_length_m=0.5, slope_rad=math.radians(17.0))
    samples = simulate_simple_drive(fluffy, dry_sand, drive)
    live = AwsMonitor(fluffy, dry_sand)
    msgs, live_out = [], []
    for s in samples:
        batch = [*s.imu, *([s.cmd] if s.cmd else []), s.wheels]
        msgs.extend(batch)
        for msg in batch:
            live.update(msg)
        live_out.append(live.evaluate(s.stamp_s))
    replayed = AwsMonitor(fluffy, dry_sand).replay(msgs)
    assert len(replayed) == len(live_out)
    assert [a.to_dict() for a in replayed] == [b.to_dict() for b in live_out]
    assert any(a.flag for a in replayed), "the slope makes the rover slip"


def test_status_to_dict_is_json(fluffy, dry_sand):
    import json

    m = AwsMonitor(fluffy, dry_sand)
    m.update_wheels(wheels(fluffy, 1.0))
    d = json.loads(json.dumps(m.evaluate(1.0).to_dict()))
    assert d["state"] == "UNKNOWN" and d["indicators"]["gyro"]["level"] == "STALE"
