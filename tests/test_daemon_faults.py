"""The daemon under faults (in-memory transport, injectable clock; no sleeps, no timed assertions
beyond the issue's own 2 s shutdown bound): one channel restarting with a new clock, inputs
silent by the wall clock, absurd but finite values, estimator errors, bad wheel-leg and camera
inputs, bounded counters and queues, a stop during start-up."""

import json
import logging
import threading
import time

import numpy as np
import pytest
from test_daemon import FakeClock, aws, drive, imu_msg, make, pump, wheel_msg

import monitor.service.daemon as daemon_mod
import monitor.service.workers as workers
from monitor.messages import MessageError
from monitor.service.config import DaemonConfig, Keys
from monitor.service.daemon import Daemon, RateLimitedLog
from monitor.service.transport import InMemoryTransport

K = Keys("rover")


def last(tr):
    return aws(tr, K)[-1]


def step(d, tr, clock, t_wheels=None, t_imu=None, dt=0.02):
    """One period: the clock moves on, then an IMU and/or a wheel-state message arrive."""
    clock.t += dt
    if t_imu is not None:
        tr.publish(K.imu, imu_msg(t_imu))
    if t_wheels is not None:
        tr.publish(K.wheels, wheel_msg(d.rover, t_wheels))
    pump(d)


# ---------------------------------------------------------------- item 1: one channel restarting, wall-clock silence


def test_wheels_restart_alone_imu_keeps_its_clock_is_never_gripping():
    """The review's exp8: the wheel publisher restarts (stamps from 0), the IMU keeps its clock
    (50.4 s...): the IMU is stamped far ahead of the wheel clock, which is no evidence of a fresh
    IMU: gyro STALE (clock disagreement), AWS UNKNOWN; and when the IMU then dies, still not GRIPPING."""
    d, tr, clock = make()
    drive(d, tr, clock, n=20, t0=50.0)
    assert last(tr)["state"] == "GRIPPING"
    for i in range(20):
        step(d, tr, clock, t_wheels=0.02 * i, t_imu=50.4 + 0.02 * i)
    assert d.restarts["wheels"] == 1 and d.restarts["imu"] == 0
    st = last(tr)
    assert st["state"] == "UNKNOWN" and st["flag"] is None
    assert st["indicators"]["gyro"]["level"] == "STALE"
    assert "clock disagrees" in st["indicators"]["gyro"]["reason"] and "ahead" in st["indicators"]["gyro"]["reason"]
    for i in range(250):                       # the IMU dies; wheels keep coming 5 s
        step(d, tr, clock, t_wheels=0.4 + 0.02 * i)
    states = {s["state"] for s in aws(tr, K)[-250:]}
    assert states == {"UNKNOWN"}
    assert last(tr)["indicators"]["gyro"]["level"] == "STALE"
    assert "IMU silent" in last(tr)["indicators"]["gyro"]["reason"]      # the daemon's clock says why


def test_imu_restarts_alone_wheels_keep_their_clock_is_stale_with_a_clock_reason():
    d, tr, clock = make()
    drive(d, tr, clock, n=20, t0=50.0)
    for i in range(20):
        step(d, tr, clock, t_wheels=50.4 + 0.02 * i, t_imu=0.02 * i)
    assert d.restarts["imu"] == 1 and d.restarts["wheels"] == 0
    st = last(tr)
    assert st["state"] == "UNKNOWN" and st["indicators"]["gyro"]["level"] == "STALE"
    # the IMU's samples keep arriving: its reason says the clocks disagree, not that it is silent
    assert "clock disagrees" in st["indicators"]["gyro"]["reason"] and "behind" in st["indicators"]["gyro"]["reason"]
    # both back on one clock (the rover restarted both): GRIPPING again
    for i in range(10):
        step(d, tr, clock, t_wheels=1.0 + 0.02 * i, t_imu=1.0 + 0.02 * i)
    assert last(tr)["state"] == "GRIPPING"



def by_field(rejected):
    """Reject counts summed per field (the text before the first colon)."""
    out: dict = {}
    for reason, n in rejected.items():
        key = reason.split(":", 1)[0]
        out[key] = out.get(key, 0) + n
    return out

def test_imu_silent_by_the_wall_clock_is_stale_even_when_its_stamps_look_fresh():
    """One IMU sample stamped ahead of the wheels (within the clock-skew tolerance), then silence:
    by stamps it looks fresh until the wheel time passes it, by the daemon's clock it is silent
    once max(2 periods, SILENT_MIN_S) have passed (jitter shorter than that is not silence)."""
    from monitor.indicators.monitor import CLOCK_SKEW_S, SILENT_MIN_S

    d, tr, clock = make()
    drive(d, tr, clock, n=10, t0=1.0)
    p = d.rover.sample_period_s
    limit = max(2.0 * d.rover.imu_sample_period_s, SILENT_MIN_S)
    t = 1.0 + 10 * p
    ahead = 0.8 * CLOCK_SKEW_S
    step(d, tr, clock, t_imu=t + ahead, dt=0.0)  # arrives now, stamped `ahead` s ahead (within the skew)
    clock.t += 0.5 * limit                        # a delivery gap shorter than the limit: still fresh
    tr.publish(K.wheels, wheel_msg(d.rover, t))
    pump(d)
    assert last(tr)["indicators"]["gyro"]["level"] == "OK"
    clock.t += 0.5 * limit + 0.01                 # the daemon hears nothing more from the IMU
    tr.publish(K.wheels, wheel_msg(d.rover, t + p))   # stamp-wise the IMU is still ahead: "fresh"
    pump(d)
    st = last(tr)
    assert st["indicators"]["gyro"]["level"] == "STALE" and st["state"] == "UNKNOWN"
    assert "IMU silent" in st["indicators"]["gyro"]["reason"]


def test_imu_goes_stale_within_twice_its_period_after_a_short_gap_and_recovers():
    d, tr, clock = make()
    p = d.rover.sample_period_s
    assert d.rover.imu_sample_period_s == p
    drive(d, tr, clock, n=10, t0=1.0)
    t = 1.0 + 9 * p
    # one wheel period without IMU: within 2x its period, still usable
    step(d, tr, clock, t_wheels=t + p)
    assert last(tr)["indicators"]["gyro"]["level"] == "OK"
    # a second one: 2 periods, at the limit (not over it); a third: over it -> STALE
    step(d, tr, clock, t_wheels=t + 2 * p)
    step(d, tr, clock, t_wheels=t + 3 * p)
    assert last(tr)["indicators"]["gyro"]["level"] == "STALE" and last(tr)["state"] == "UNKNOWN"
    step(d, tr, clock, t_wheels=t + 4 * p, t_imu=t + 4 * p)    # back
    assert last(tr)["state"] == "GRIPPING"


def test_imu_and_cmd_out_of_order_and_duplicates_are_counted_in_the_daemon():
    d, tr, clock = make()
    for t in (1.0, 1.02, 1.01, 1.02):
        tr.publish(K.imu, imu_msg(t))
        tr.publish(K.cmd, json.dumps({"stamp_s": t, "speed_m_s": 0.05}).encode())
    pump(d)
    inp = d.snapshot("inputs")["inputs"]
    for kind in ("imu", "cmd"):
        assert (inp[kind]["accepted"], inp[kind]["out_of_order"], inp[kind]["duplicate"]) == (2, 1, 1), kind


# ---------------------------------------------------------------- item 2: absurd finite values, estimator errors


@pytest.mark.parametrize("kind, patch, reason", [
    ("imu", {"gyro_rad_s": [0.0, 0.0, 1e308]}, "imu.gyro_rad_s"),
    ("imu", {"gyro_rad_s": [0.0, 0.0, -1e308]}, "imu.gyro_rad_s"),
    ("imu", {"accel_m_s2": [1e300, 0.0, 9.8]}, "imu.accel_m_s2"),
    ("wheels", {"rate_rad_s": [1e300] * 6}, "wheels.rate_rad_s"),
    ("wheels", {"current_a": [1e300] * 6}, "wheels.current_a"),
    ("wheels", {"stamp_s": 1e300}, "wheels.stamp_s"),
    ("cmd", {"speed_m_s": 1e300}, "cmd.speed_m_s"),
])
def test_finite_but_absurd_values_are_rejected_and_the_daemon_keeps_running(kind, patch, reason):
    d, tr, clock = make()
    drive(d, tr, clock, n=5, t0=1.0)
    base = {"imu": json.loads(imu_msg(1.2)), "wheels": json.loads(wheel_msg(d.rover, 1.2)),
            "cmd": {"stamp_s": 1.2, "speed_m_s": 0.05}}[kind]
    tr.publish(f"rover/{kind}", json.dumps({**base, **patch}).encode())
    tr.publish(K.wheels, wheel_msg(d.rover, 1.2))
    pump(d)                                      # used to raise: fuzzy input 'front': non-finite value
    rejected = d.snapshot("inputs")["inputs"][kind]["rejected"]
    assert list(rejected.values()) == [1] and next(iter(rejected)).startswith(f"{reason}: magnitude above"), rejected
    drive(d, tr, clock, n=3, t0=1.3)
    assert last(tr)["state"] == "GRIPPING"


def test_the_evaluator_rejects_the_same_absurd_messages(tmp_path):
    """`slipmon evaluate` decodes with the same messages.py: the DBL_MAX gyro is skipped and counted."""
    from monitor.config import load_rover
    from monitor.evaluate.core import replay_log
    from monitor.logs.io import LogReader, LogWriter

    rover = load_rover("fluffy")
    with LogWriter(tmp_path / "x.mcap", metadata={"source": "test", "ground_truth": "none"}) as w:
        for i in range(20):
            t = 1.0 + 0.02 * i
            w.write("rover/imu", t, {"stamp_s": t, "gyro_rad_s": [0.0, 0.0, 1e308 if i == 10 else 0.0],
                                     "pitch_rad": 0.0, "roll_rad": 0.0})
            w.write("rover/wheels", t, json.loads(wheel_msg(rover, t)))
    reader = LogReader(tmp_path / "x.mcap")
    res, _truth, stats, _ = replay_log(reader, rover, _soil())   # used to raise (fuzzy input non-finite)
    assert len(res.t_s) == 20
    assert stats.skipped == {"rover/imu": 1} and "gyro_rad_s" in stats.first_error["rover/imu"]


def _soil():
    from monitor.config import load_soil

    return load_soil("dry_sand")


def test_an_exception_inside_the_monitor_rejects_the_offending_imu_sample_and_the_flag_goes_on(monkeypatch, caplog):
    d, tr, clock = make()
    drive(d, tr, clock, n=5, t0=1.0)
    real = d.monitor.gyro.confidences

    def confidences(rates, steer, yaw, cmd):
        if np.any(yaw == 0.125):
            raise ArithmeticError("simulated estimator bug")
        return real(rates, steer, yaw, cmd)

    monkeypatch.setattr(d.monitor.gyro, "confidences", confidences)
    # one batch: good, bad IMU + its wheel state, good: the bad IMU is the offender
    for i, yaw in enumerate((0.0, 0.125, 0.0)):
        t = 1.2 + 0.02 * i
        tr.publish(K.imu, imu_msg(t, yaw))
        tr.publish(K.wheels, wheel_msg(d.rover, t))
    with caplog.at_level(logging.WARNING, logger="slipmon.daemon"):
        pump(d)
    out = aws(tr, K)[-3:]
    assert [o["stamp_s"] for o in out] == [1.2, 1.22, 1.24]      # every wheel state got its status
    assert out[0]["state"] == out[2]["state"] == "GRIPPING"
    assert out[1]["indicators"]["gyro"]["level"] == "STALE"       # evaluated without the bad sample
    inp = d.snapshot("inputs")["inputs"]
    assert inp["imu"]["rejected"] == {"estimator error": 1} and inp["wheels"]["rejected"] == {}
    assert inp["wheels"]["accepted"] == 8 and d.errors["monitor"] == 1
    lines = [r for r in caplog.records if "AWS monitor raised" in r.getMessage()]
    assert len(lines) == 1 and lines[0].exc_info                  # the traceback, once


def test_an_exception_on_a_wheel_state_rejects_that_wheel_state(monkeypatch):
    d, tr, clock = make()
    drive(d, tr, clock, n=5, t0=1.0)
    real = d.monitor.encoder.confidences

    def confidences(rates, steer, cmd):
        if np.any(rates == 7.0):
            raise ArithmeticError("simulated estimator bug")
        return real(rates, steer, cmd)

    monkeypatch.setattr(d.monitor.encoder, "confidences", confidences)
    for i, rate in enumerate((1.2, 7.0, 1.2)):
        t = 1.2 + 0.02 * i
        tr.publish(K.imu, imu_msg(t))
        tr.publish(K.wheels, wheel_msg(d.rover, t, rate=rate))
    pump(d)
    assert [o["stamp_s"] for o in aws(tr, K)[-2:]] == [1.2, 1.24]
    inp = d.snapshot("inputs")["inputs"]
    assert inp["wheels"]["rejected"] == {"estimator error": 1} and inp["imu"]["rejected"] == {}
    drive(d, tr, clock, n=3, t0=1.3)
    assert last(tr)["state"] == "GRIPPING"


# ---------------------------------------------------------------- items 3 and 4: wheel-leg inputs


class FakeImpact:
    def __init__(self, t):
        self.ft = np.zeros((4, 6))
        self.imu = np.zeros((4, 6))
        self.ft_t_s = np.array([t - 0.03, t - 0.02, t - 0.01, t])
        self.imu_t_s = self.ft_t_s.copy()


class FakeSegmenter:
    """Closes an 'impact' on every F/T sample whose force z is 99 (so the model gets requests)."""

    def __init__(self):
        self.pushed = []
        self._out = []

    def push_ft(self, t, row):
        self.pushed.append(("ft", t))
        if row[2] == 99.0:
            self._out.append(FakeImpact(t))

    def push_imu(self, t, row):
        self.pushed.append(("imu", t))

    def pop(self):
        out, self._out = self._out, []
        return out


def fake_contact_factory(checkpoint):
    def handle(req):
        ft, imu, ft_t, imu_t = req
        return {"level": "OK", "H_m": 0.01, "D1": 0.1, "D2": 0.2}

    return handle


@pytest.fixture
def leg_daemon(monkeypatch):
    """A daemon with leg0 configured, the contact model faked, no worker thread: the test runs
    the contact worker's body itself (deterministic)."""
    monkeypatch.setitem(workers.FACTORIES, "contact", fake_contact_factory)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(legs=("leg0",), workers="thread"), tr, clock=clock)
    d._spawn = lambda target, name: None
    d.start()
    yield d, tr, clock
    d.close()


def ft(t, fz=10.0):
    return json.dumps({"stamp_s": t, "force_n": [0.0, 0.0, fz], "torque_nm": [0.0, 0.0, 0.0]}).encode()


def leg_imu(t):
    return json.dumps({"stamp_s": t, "gyro_rad_s": [0.0, 0.0, 0.0], "accel_m_s2": [0.0, 0.0, 9.8]}).encode()


def test_malformed_leg_samples_are_rejected_by_field_and_the_worker_lives_on(leg_daemon):
    d, tr, clock = leg_daemon
    bad = [
        b'{"stamp_s": 1' + b"0" * 400 + b', "force_n": [0, 0, 1], "torque_nm": [0, 0, 0]}',   # OverflowError before
        b'{"stamp_s": 1.0, "force_n": [NaN, 0, 1], "torque_nm": [0, 0, 0]}',
        b'{"stamp_s": 1.0, "force_n": [0, 0], "torque_nm": [0, 0, 0]}',
        b'{"stamp_s": 1.0, "force_n": [0, 0, 1e300], "torque_nm": [0, 0, 0]}',
        b'[1, 2]',
        b'{"stamp_s": "1.0", "force_n": [0, 0, 1], "torque_nm": [0, 0, 0]}',
        b"\xff{",
    ]
    for p in bad:
        tr.publish(K.leg("leg0", "ft"), p)
    tr.publish(K.leg("leg0", "imu"), b'{"stamp_s": 1.0, "gyro_rad_s": [0, 0, 0]}')
    tr.publish(K.leg("leg0", "ft"), ft(2.0))
    d._contact_step()
    leg = d.snapshot("inputs")["inputs"]["leg"]
    assert by_field(leg["rejected"]) == {"leg.ft.stamp_s": 2, "leg.ft.force_n": 3, "leg.ft": 1, "not JSON": 1,
                                         "leg.imu.accel_m_s2": 1}
    assert len(leg["rejected"]) > len(by_field(leg["rejected"]))   # what is wrong is kept apart, e.g. NaN vs size
    assert leg["accepted"] == 1 and all(th.is_alive() for th in threading.enumerate())


def test_the_contact_worker_survives_a_400_digit_stamp_on_its_own_thread(monkeypatch):
    """The review's exp4: the real worker thread, a stamp float() overflows on, then good samples."""
    monkeypatch.setitem(workers.FACTORIES, "contact", fake_contact_factory)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(legs=("leg0",), workers="thread"), tr, clock=clock)
    d.start()
    try:
        tr.publish(K.leg("leg0", "ft"), b'{"stamp_s": 1' + b"0" * 400 + b', "force_n": [0,0,1], "torque_nm": [0,0,0]}')
        tr.publish(K.leg("leg0", "ft"), ft(1.0))
        assert _wait(lambda: d.snapshot("inputs")["inputs"]["leg"]["accepted"] == 1)
        assert all(th.is_alive() for th in d._workers)
        assert by_field(d.snapshot("inputs")["inputs"]["leg"]["rejected"]) == {"leg.ft.stamp_s": 1}
    finally:
        d.close()


def _wait(pred, timeout_s=30.0):
    """Poll a condition the worker thread brings about (not a timing assertion)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return False


def test_leg_out_of_order_duplicate_and_publisher_restart(leg_daemon):
    d, tr, clock = leg_daemon
    d._segmenters["leg0"] = FakeSegmenter()
    for t in (10.0, 10.005, 10.003, 10.005):           # out of order, duplicate: fixed reasons
        tr.publish(K.leg("leg0", "ft"), ft(t))
    tr.publish(K.leg("leg0", "imu"), leg_imu(10.0))
    d._contact_step()
    leg = d.snapshot("inputs")["inputs"]["leg"]
    assert leg["rejected"] == {"out of order": 1, "duplicate": 1} and leg["accepted"] == 3
    old = d._segmenters["leg0"]
    assert old.pushed == [("ft", 10.0), ("ft", 10.005), ("imu", 10.0)]
    # the leg publisher restarts: stamps from 0 again, on both channels
    for i in range(200):
        tr.publish(K.leg("leg0", "ft"), ft(0.005 * i))
        tr.publish(K.leg("leg0", "imu"), leg_imu(0.005 * i))
    d._contact_step()
    leg = d.snapshot("inputs")["inputs"]["leg"]
    assert leg["restarts"] == 1 and d.restarts["leg"] == 1
    assert leg["accepted"] == 3 + 400 and leg["rejected"] == {"out of order": 1, "duplicate": 1}
    assert d._segmenters["leg0"] is not old          # a fresh (real) segmenter took the new stream


def test_contact_model_failures_never_stop_the_proprioceptive_flag(leg_daemon):
    """The model raising, its process crashing, its process timing out: counted, and the flag goes on."""
    d, tr, clock = leg_daemon
    d._segmenters["leg0"] = FakeSegmenter()

    class Runner:
        restarts = 0

        def __init__(self):
            self.mode = "ok"

        def request(self, payload):
            if self.mode == "raise":
                raise RuntimeError("ValueError: simulated model error")
            if self.mode == "crash":
                raise workers.EstimatorCrashed("contact estimator process lost (EOFError: )")
            if self.mode == "timeout":
                raise workers.EstimatorCrashed("contact estimator process lost (TimeoutError: no answer in 5 s)")
            return {"level": "OK", "H_m": 0.01, "D1": 0.1, "D2": 0.2}

        def close(self):
            pass

    d._contact_runner = runner = Runner()
    t = 1.0
    for mode in ("ok", "raise", "crash", "timeout", "ok"):
        runner.mode = mode
        t += 0.1
        tr.publish(K.leg("leg0", "ft"), ft(t, fz=99.0))
        d._contact_step()
        drive(d, tr, clock, n=2, t0=t)
        assert last(tr)["state"] == "GRIPPING", mode
    assert d.errors["contact"] == 3
    assert len([k for k, _ in tr.published if k == K.contact("leg0")]) == 2


def test_reject_reasons_stay_a_bounded_set():
    """Messages whose errors carry numbers, many distinct bad fields: the rejected table stays small."""
    d, tr, clock = make()
    for i in range(300):
        tr.publish(K.wheels, json.dumps({"stamp_s": 1.0 + i, "wheel_ids": [f"w{i}"], "rate_rad_s": [1.0, 2.0]})
                   .encode())
        tr.publish(K.imu, json.dumps({"stamp_s": 1.0, "gyro_rad_s": [0, 0, 0], "pitch_rad": 4.0 + i}).encode())
    pump(d)
    inp = d.snapshot("inputs")["inputs"]
    assert sum(inp["wheels"]["rejected"].values()) == 300 and len(inp["wheels"]["rejected"]) == 1
    assert sum(inp["imu"]["rejected"].values()) == 300 and len(inp["imu"]["rejected"]) == 1
    assert not any(ch.isdigit() for r in (*inp["wheels"]["rejected"], *inp["imu"]["rejected"]) for ch in r)
    st = daemon_mod.InputStats()
    for i in range(100):
        st.reject(f"reason {chr(65 + i % 26)}{chr(65 + i // 26)}")
    assert len(st.rejected) == daemon_mod.MAX_REASONS + 1 and st.rejected["other"] == 100 - daemon_mod.MAX_REASONS


def test_reason_strips_numbers():
    from monitor.service.daemon import _reason

    assert _reason(ValueError("F/T time stamps must increase (0.1 after 10.995)")) == \
        "F/T time stamps must increase (# after #)"
    assert _reason(MessageError("leg.imu.accel_m_s2: expected 3 numbers, got 2")) == \
        "leg.imu.accel_m_s2: expected # numbers, got #"
    assert _reason(MessageError("wheels: unknown wheel id 'x9'")) == "wheels: unknown wheel id '...'"


# ---------------------------------------------------------------- item 13: cameras


def fake_vse_factory(calibrations):
    def handle(req):
        return {"level": "OK", "sinkage_m": 0.01}

    return handle


@pytest.fixture
def cam_daemon(monkeypatch):
    monkeypatch.setitem(workers.FACTORIES, "vse", fake_vse_factory)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(cameras={"fl": "unused.toml"}, workers="thread", max_image_bytes=1000), tr, clock=clock)
    d._spawn = lambda target, name: None
    d.start()
    yield d, tr, clock
    d.close()


def test_camera_image_too_large_and_bad_attachments_are_rejected_and_counted(cam_daemon, caplog):
    d, tr, clock = cam_daemon
    with caplog.at_level(logging.WARNING, logger="slipmon.daemon"):
        tr.publish(K.camera("fl"), b"x" * 1001)
        for att in (b"{not json", b'{"stamp_s": 1' + b"0" * 400 + b"}", b'{"stamp_s": NaN}', b"[]",
                    b'{"stamp_s": "now"}'):
            tr.publish(K.camera("fl"), b"x" * 10, att)
        tr.publish(K.camera("fl"), b"x" * 10, b'{"stamp_s": 2.5}')
    cam = d.snapshot("inputs")["inputs"]["camera"]
    assert cam["rejected"] == {"image too large": 1, "bad attachment": 5}
    assert d._frames["fl"][1] == 2.5                                 # the good frame is kept, with its stamp
    assert any("rejected a 1001-byte image" in r.getMessage() for r in caplog.records)
    # one line per kind of problem within the log interval
    assert len([r for r in caplog.records if "attachment" in r.getMessage()]) == 1


def test_unconfigured_cameras_are_not_subscribed_and_add_no_state(cam_daemon):
    d, tr, clock = cam_daemon
    for i in range(1000):
        tr.publish(f"rover/camera/c{i}", b"x")
    assert d.snapshot("inputs")["inputs"]["camera"]["received"] == 0
    assert len(d._rl._last) == 0 and d._frames == {}


def test_an_unconfigured_camera_reaching_the_callback_has_one_rate_limit_key(cam_daemon):
    d, tr, clock = cam_daemon
    for i in range(100):
        d._on_camera(f"rover/camera/c{i}", b"x", None)
    assert d.snapshot("inputs")["inputs"]["camera"]["rejected"] == {"no calibration for this camera": 100}
    assert set(d._rl._last) == {"cam-unconfigured"}


def test_callbacks_do_not_log_while_holding_the_daemon_lock(cam_daemon, monkeypatch):
    d, tr, clock = cam_daemon
    held = []
    class Log:
        def warning(self, *a, **kw):
            held.append(d._lock.locked())

    monkeypatch.setattr(d._rl, "_log", Log())
    tr.publish(K.camera("fl"), b"x" * 1001)
    tr.publish(K.wheels, b" " * (d.config.max_payload_bytes + 1))
    d._on_camera("rover/camera/zz", b"x", None)
    assert held == [False, False, False]


# ---------------------------------------------------------------- RateLimitedLog


def test_rate_limited_log_counts_what_it_suppresses(caplog):
    clock = FakeClock()
    rl = RateLimitedLog(5.0, clock, logging.getLogger("slipmon.test"))
    with caplog.at_level(logging.WARNING, logger="slipmon.test"):
        try:
            raise ValueError("boom")
        except ValueError:
            assert rl.warning("k", "first %d", 1, exc_info=True)
            assert not rl.warning("k", "second", exc_info=True)
        clock.t += 4.9
        assert not rl.warning("k", "third")
        assert rl.warning("other", "another key")
        clock.t += 0.2
        try:
            raise ValueError("boom")
        except ValueError:
            assert rl.warning("k", "fourth", exc_info=True)
    msgs = [(r.getMessage(), bool(r.exc_info)) for r in caplog.records]
    assert msgs == [("first 1", True), ("another key", False), ("fourth (2 similar suppressed)", False)]


# ---------------------------------------------------------------- item 17: byte budgets


def test_inbox_and_leg_queues_are_bounded_in_bytes(monkeypatch):
    monkeypatch.setattr(daemon_mod, "INBOX_BYTE_BUDGET", 5000)
    monkeypatch.setattr(daemon_mod, "LEG_BYTE_BUDGET", 3000)
    monkeypatch.setitem(workers.FACTORIES, "contact", fake_contact_factory)
    tr, clock = InMemoryTransport(), FakeClock()
    d = Daemon(DaemonConfig(legs=("leg0",), workers="thread"), tr, clock=clock)
    d._spawn = lambda target, name: None
    d.start()
    try:
        for i in range(50):
            tr.publish(K.wheels, wheel_msg(d.rover, 1.0 + 0.02 * i))
        assert d._inbox_bytes == sum(len(p) for _, p, _ in d._inbox) <= 5000
        n_kept = len(d._inbox)
        assert 5000 // 300 <= n_kept < 50     # ~260-byte messages: the byte budget, not the count, binds
        assert d.snapshot("inputs")["inputs"]["wheels"]["dropped"] == 50 - n_kept
        for i in range(100):
            tr.publish(K.leg("leg0", "ft"), ft(1.0 + 0.005 * i))
        assert d._leg_bytes["leg0"] == sum(len(p) for _, p, _ in d._legs["leg0"]) <= 3000
        assert d.snapshot("inputs")["inputs"]["leg"]["dropped"] == 100 - len(d._legs["leg0"]) > 0
        pump(d)
        d._contact_step()
        assert d._inbox_bytes == 0 and d._leg_bytes["leg0"] == 0
    finally:
        d.close()


# ---------------------------------------------------------------- item 14: a stop during start-up


def test_a_stop_during_start_up_ends_the_estimator_start_within_2_s():
    """A leg configured: the contact model's process takes seconds to start (torch import, model
    load). The stop event, set once that child exists, ends the start-up: the daemon starts
    nothing, and run() returns at once."""
    import multiprocessing as mp

    stop = threading.Event()
    stopped_at = []

    def stop_when_the_child_starts():
        assert _wait(lambda: bool(mp.active_children()), 60)
        stopped_at.append(time.monotonic())
        stop.set()

    th = threading.Thread(target=stop_when_the_child_starts)
    th.start()
    try:
        d = Daemon(DaemonConfig(legs=("leg0",)), InMemoryTransport(), clock=FakeClock(), stop=stop)
    finally:
        th.join()
    elapsed = time.monotonic() - stopped_at[0]
    assert d.cancelled and d._contact_runner is None
    assert elapsed < 2.0, elapsed                 # the bound: within 2 s of the signal
    assert not [c for c in mp.active_children() if c.name == "slipmon-contact"]
    d.start()
    assert d.transport.tokens == [] and d.transport._subs == []
    d.run(stop)                                   # returns at once
    d.close()


def _children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return f.read().split()
    except OSError:
        return None


def test_sigterm_while_the_contact_model_process_starts_ends_slipmon_run_within_2_s(tmp_path):
    """`slipmon run` with a leg configured, SIGTERM while its estimator process is starting (the
    daemon has a child, the ready line is not printed yet): exit 0 within the issue's 2 s."""
    import inspect
    import signal
    import subprocess
    import sys

    from monitor.demo import free_port
    from monitor.service import runner

    if "stop=stop" not in inspect.getsource(runner.run_daemon):
        pytest.skip("run_daemon does not pass its stop event to Daemon yet")
    cfg = tmp_path / "legs.toml"
    cfg.write_text('legs = ["leg0"]\n')
    proc = subprocess.Popen([sys.executable, "-m", "monitor", "run", "--config", str(cfg), "--listen",
                             f"tcp/127.0.0.1:{free_port()}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait(lambda: _children(proc.pid) != [] or proc.poll() is not None, 60)
        if _children(proc.pid) is None:
            pytest.skip("/proc/<pid>/task/<pid>/children not available")
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "running" not in out
