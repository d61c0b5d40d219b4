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


def _mixed_messages(rover, soil):
    """A drive with slipping, gaps, IMUs without attitude, encoder counts, foreign ids and reordering."""
    drive = SimpleDrive(duration_s=40.0, seed=5, flat_length_m=0.5, slope_rad=math.radians(17.0))
    cpr = np.array([w.encoder_counts_per_rev for w in rover.wheels])
    msgs, prev = [], None
    for k, s in enumerate(simulate_simple_drive(rover, soil, drive)):
        w = s.wheels
        assert w.counts is not None  # the simple drive publishes encoder counts (the rate filter runs)
        if 600 <= k < 900:  # rates instead of counts for a while
            rate = (w.counts - prev.counts) * 2 * math.pi / cpr / (w.stamp_s - prev.stamp_s)
            w = WheelStates(stamp_s=w.stamp_s, wheel_ids=w.wheel_ids, steer_rad=w.steer_rad, rate_rad_s=rate,
                            motor_ids=w.motor_ids, current_a=w.current_a)
        prev = s.wheels
        imus = list(s.imu)
        if 300 <= k < 350:
            imus = []  # IMU gap: gyro stale
        elif 400 <= k < 450:
            imus = [ImuSample(stamp_s=i.stamp_s, gyro_rad_s=i.gyro_rad_s, accel_m_s2=i.accel_m_s2) for i in imus]
        elif 450 <= k < 480:
            imus = [ImuSample(stamp_s=i.stamp_s, gyro_rad_s=i.gyro_rad_s) for i in imus]  # no attitude: CI warns
        if 1000 <= k < 1010:
            continue  # wheel gap: everything stale
        msgs += [*imus, *([s.cmd] if s.cmd else []), w]
        if k == 1200:
            msgs.append(WheelStates(stamp_s=w.stamp_s + 0.001, wheel_ids=tuple("abcdef"), steer_rad=np.zeros(6),
                                    rate_rad_s=np.ones(6)))  # foreign ids: rejected
        if k == 1300:
            msgs.append(WheelStates(stamp_s=w.stamp_s - 1.0, wheel_ids=w.wheel_ids, steer_rad=w.steer_rad,
                                    counts=w.counts))  # out of order
    return msgs


def _column(statuses, get):
    return np.array([math.nan if (v := get(s)) is None else float(v) for s in statuses])


def test_replay_columns_equal_replay_objects(fluffy, dry_sand):
    msgs = _mixed_messages(fluffy, dry_sand)
    objects = AwsMonitor(fluffy, dry_sand)
    want = objects.replay(msgs)
    columns = AwsMonitor(fluffy, dry_sand)
    got = columns.replay_columns(msgs[:1500])
    got = type(got).concatenate([got, columns.replay_columns(msgs[1500:])])  # state carries across calls
    assert got.t_s.tolist() == [s.stamp_s for s in want]
    eq = np.testing.assert_array_equal  # NaN == NaN here; values bit for bit
    eq(got.flags["fused"], _column(want, lambda s: s.flag))
    eq(got.confidence["fused"], _column(want, lambda s: s.confidence))
    eq(got.smoothed_confidence, _column(want, lambda s: s.smoothed_confidence))
    for name in ("encoder", "gyro", "current"):
        eq(got.flags[name], _column(want, lambda s, n=name: s.indicators[n].flag))
        eq(got.confidence[name], _column(want, lambda s, n=name: s.indicators[n].confidence))
        eq(got.levels[name], [int(s.indicators[name].level) for s in want])
    assert columns.counters.to_dict() == objects.counters.to_dict()
    assert columns.counters.rejected["wheels"] == 1 and columns.counters.out_of_order["wheels"] == 1
    assert columns.last_status.to_dict() == objects.last_status.to_dict()
    # every kind of instant was exercised
    lv = {name: set(got.levels[name].tolist()) for name in got.levels}
    assert {int(Level.OK), int(Level.STALE)} <= lv["gyro"] and int(Level.WARN) in lv["current"]
    assert {0.0, 1.0} <= set(got.flags["fused"].tolist()) and np.isnan(got.flags["fused"]).any()


def test_replay_columns_values_equal_status_values(fluffy, dry_sand):
    msgs = _mixed_messages(fluffy, dry_sand)[:2000]
    want = AwsMonitor(fluffy, dry_sand).replay(msgs)
    got = AwsMonitor(fluffy, dry_sand).replay_columns(msgs, values=True)
    for name in ("encoder", "gyro", "current"):
        keys = {k for s in want for k in s.indicators[name].values}
        assert keys and set(got.values[name]) == keys
        for key in keys:
            np.testing.assert_array_equal(got.values[name][key],
                                          _column(want, lambda s, n=name, k=key: s.indicators[n].values.get(k)))
    only = AwsMonitor(fluffy, dry_sand).replay_columns(msgs, values=("v_ref",))
    assert set(only.values["encoder"]) == {"v_ref_m_s"} and only.values["current"] == {}
    assert AwsMonitor(fluffy, dry_sand).replay_columns(msgs).values == {"encoder": {}, "gyro": {}, "current": {}}


def test_replay_columns_fall_back_to_status_objects_when_a_spot_check_fails(fluffy, dry_sand, monkeypatch):
    msgs = _mixed_messages(fluffy, dry_sand)[:2500]
    fast = AwsMonitor(fluffy, dry_sand).replay_columns(msgs, values=True)
    monkeypatch.setattr(AwsMonitor, "_columns_agree", lambda self, batch, n: False)
    slow = AwsMonitor(fluffy, dry_sand).replay_columns(msgs, values=True)
    for a, b in ((fast.flags, slow.flags), (fast.confidence, slow.confidence), (fast.levels, slow.levels)):
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(fast.smoothed_confidence, slow.smoothed_confidence)
    for name in fast.values:
        assert set(fast.values[name]) == set(slow.values[name])
        for key in fast.values[name]:
            np.testing.assert_array_equal(fast.values[name][key], slow.values[name][key])


def test_estimate_columns_come_from_the_batch_and_equal_the_status_values(fluffy, dry_sand, monkeypatch):
    import monitor.indicators.monitor as monitor_mod

    prefixes = ("slip_", "sinkage_")
    msgs = _mixed_messages(fluffy, dry_sand)[:3000]
    want = AwsMonitor(fluffy, dry_sand).replay(msgs)
    keys = {k for s in want for ind in s.indicators.values() for k in ind.values if k.startswith(prefixes)}
    assert keys, "the current indicator publishes per-wheel slip and sinkage estimates"
    slow_rows = []
    original = monitor_mod._value_columns

    def counted(status, level, n, values):
        out = original(status, level, n, values)
        slow_rows.extend([n] if out else [])
        return out

    monkeypatch.setattr(monitor_mod, "_value_columns", counted)
    got = AwsMonitor(fluffy, dry_sand).replay_columns(msgs, values=prefixes)
    found = {k for v in got.values.values() for k in v}
    assert found == keys
    assert not slow_rows  # every estimate column came from the indicators' batch forms
    for name, cols in got.values.items():
        for key, col in cols.items():
            np.testing.assert_array_equal(col, _column(want, lambda s, n=name, k=key: s.indicators[n].values.get(k)))


def test_checkpoint_and_restore_undo_a_batch_exactly(fluffy, dry_sand):
    """The daemon's guard: a batch undone by restore() leaves no trace in what follows."""
    n = len(fluffy.wheels)

    def w(t, counts):
        return WheelStates(stamp_s=t, wheel_ids=fluffy.wheel_ids, steer_rad=np.zeros(n), counts=np.full(n, counts),
                           motor_ids=fluffy.motor_ids, current_a=np.full(len(fluffy.motors), 0.05))

    first = [m for i in range(10) for m in (imu(1 + 0.02 * i), w(1 + 0.02 * i, 40.0 * i))]
    undone = [m for i in range(10, 15) for m in (imu(1 + 0.02 * i, yaw=0.3), w(1 + 0.02 * i, 90.0 * i))]
    after = [m for i in range(10, 20) for m in (imu(1 + 0.02 * i), w(1 + 0.02 * i, 40.0 * i))]
    a, b = AwsMonitor(fluffy, dry_sand), AwsMonitor(fluffy, dry_sand)
    a.replay(first)
    b.replay(first)
    saved = b.checkpoint()
    for _ in range(2):                  # a checkpoint can be restored more than once
        b.replay(undone)
        b.restore(saved)
    assert b.counters.to_dict() == a.counters.to_dict()
    want, got = a.replay(after), b.replay(after)
    assert [s.to_dict() for s in got] == [s.to_dict() for s in want]


def test_an_imu_stamped_ahead_of_the_wheel_clock_is_stale_not_fresh(fluffy, dry_sand):
    """An IMU sample from the future of the wheel clock by more than the skew tolerance (one
    publisher restarted, or a computer whose clock is ahead) is no evidence that the IMU works;
    within it (driver latencies, clocks a few ms apart) it is a normal, fresh sample."""
    from monitor.indicators.monitor import CLOCK_SKEW_S

    m = AwsMonitor(fluffy, dry_sand)
    m.update_imu(imu(50.0))
    m.update_wheels(wheels(fluffy, 50.0 - 0.9 * CLOCK_SKEW_S))
    assert m.evaluate(50.0 - 0.9 * CLOCK_SKEW_S).indicators["gyro"].level is Level.OK    # within the tolerance
    m2 = AwsMonitor(fluffy, dry_sand)
    m2.update_imu(imu(50.0))
    m2.update_wheels(wheels(fluffy, 1.0))
    st = m2.evaluate(1.0)
    assert st.indicators["gyro"].level is Level.STALE and st.state == "UNKNOWN"
    assert "clock disagrees" in st.indicators["gyro"].reason
    # wheel states stamped after the evaluation time: the same rule
    assert m2.evaluate(1.0 - 0.9 * CLOCK_SKEW_S).indicators["encoder"].level is Level.OK
    assert m2.evaluate(1.0 - 1.1 * CLOCK_SKEW_S).indicators["encoder"].level is Level.STALE
    assert "clock disagreement" in m2.evaluate(1.0 - 1.1 * CLOCK_SKEW_S).indicators["encoder"].reason


@pytest.mark.parametrize(("imu_period_s", "wheel_lag_s"), [(0.005, 0.02), (0.02, 0.05), (0.0025, 0.1)])
def test_a_fast_imu_ahead_of_lagging_wheel_states_stays_fresh(fluffy, dry_sand, imu_period_s, wheel_lag_s):
    """The newest IMU sample is routinely stamped a few IMU periods ahead of a wheel state whose
    driver has more latency: never UNKNOWN for that (it was, with a 2-IMU-period tolerance)."""
    import dataclasses

    rover = dataclasses.replace(fluffy, imu_sample_period_s=imu_period_s)
    m = AwsMonitor(rover, dry_sand)
    msgs = []
    t_imu = 0.0
    for k in range(1, 200):
        t_w = k * rover.sample_period_s
        while t_imu <= t_w + wheel_lag_s:        # the IMU samples that arrived before this wheel state
            msgs.append(imu(t_imu))
            t_imu += imu_period_s
        msgs.append(wheels(rover, t_w))
    states = [s.state for s in m.replay(msgs)]
    assert states and all(st == "GRIPPING" for st in states[5:]), set(states)


def test_receive_ages_make_a_silent_input_stale(fluffy, dry_sand):
    """The receive-time rule waits max(2 periods, SILENT_MIN_S): delivery jitter is not silence."""
    from monitor.indicators.monitor import SILENT_MIN_S

    m = AwsMonitor(fluffy, dry_sand)
    limit = max(2.0 * fluffy.imu_sample_period_s, SILENT_MIN_S)
    m.update_imu(imu(1.0))
    m.update_wheels(wheels(fluffy, 1.0))
    assert m.peek(1.0, {"imu": limit}).state == "GRIPPING"
    st = m.peek(1.0, {"imu": limit + 0.001})
    assert st.indicators["gyro"].level is Level.STALE and "IMU silent" in st.indicators["gyro"].reason
    st = m.peek(1.0, {"wheels": max(2.0 * fluffy.sample_period_s, SILENT_MIN_S) + 0.001})
    assert all(s.level is Level.STALE for s in st.indicators.values()) and st.state == "UNKNOWN"
    # replay takes one entry per message
    m2 = AwsMonitor(fluffy, dry_sand)
    out = m2.replay([imu(1.0), wheels(fluffy, 1.0), wheels(fluffy, 1.02)], receive_age_s=[None, None,
                                                                                          {"imu": limit + 0.02}])
    assert [s.state for s in out] == ["GRIPPING", "UNKNOWN"]


@pytest.mark.parametrize("rover_name", ["fluffy", "husky"])
def test_every_value_within_the_message_limits_evaluates_without_error(rover_name, dry_sand):
    """Messages at the plausible-magnitude limits (monitor/messages.py LIMITS) never overflow into
    the fuzzy engine: no exception, no numpy warning (warnings are errors here), a defined state."""
    from monitor.config import load_rover
    from monitor.messages import LIMITS

    r = load_rover(rover_name)
    n, nm = len(r.wheels), len(r.motors)
    m = AwsMonitor(r, dry_sand)
    rng = np.random.default_rng(0)

    def pick(key, k):
        lim = LIMITS[key]
        return rng.choice([-lim, lim, 0.0, 0.5 * lim, -1e-3 * lim], size=k)

    t = 1.0
    for i in range(200):
        t += r.sample_period_s
        m.update_command(DriveCommand(t, float(pick("speed_m_s", 1)[0]), float(pick("turn_rate_rad_s", 1)[0])))
        m.update_imu(ImuSample(stamp_s=t, gyro_rad_s=pick("gyro_rad_s", 3), accel_m_s2=pick("accel_m_s2", 3)))
        kw = {"rate_rad_s": pick("rate_rad_s", n)} if i % 2 else {"counts": np.round(pick("counts", n))}
        m.update_wheels(WheelStates(stamp_s=t, wheel_ids=r.wheel_ids, steer_rad=pick("steer_rad", n),
                                    motor_ids=r.motor_ids, current_a=pick("current_a", nm), **kw))
        st = m.evaluate(t)
        assert st.state in ("SLIPPING", "GRIPPING", "UNKNOWN")
        assert st.confidence is None or 0.0 <= st.confidence <= 1.0
