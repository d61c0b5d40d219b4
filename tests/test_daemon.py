"""The daemon's logic over the in-memory transport (no network): flags, rejections, staleness."""

import json
import math

import numpy as np
import pytest

from monitor.indicators import CurrentIndicator
from monitor.messages import ImuSample, WheelStates
from monitor.service.config import DaemonConfig, Keys, daemon_config_from_dict
from monitor.service.daemon import Daemon
from monitor.service.transport import InMemoryTransport


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def make(**kw):
    clock = FakeClock()
    tr = InMemoryTransport()
    d = Daemon(DaemonConfig(**kw), tr, clock=clock)
    d.start()
    return d, tr, clock


def wheel_msg(rover, t, rate=1.2, currents=None):
    n = len(rover.wheels)
    return json.dumps(WheelStates(stamp_s=t, wheel_ids=rover.wheel_ids, steer_rad=np.zeros(n),
                                  rate_rad_s=np.full(n, rate), motor_ids=rover.motor_ids,
                                  current_a=np.full(len(rover.motors), 0.05) if currents is None else currents)
                      .to_dict()).encode()


def imu_msg(t, yaw=0.0):
    return json.dumps(ImuSample(stamp_s=t, gyro_rad_s=np.array([0, 0, yaw]), pitch_rad=0.0, roll_rad=0.0)
                      .to_dict()).encode()


def pump(d):
    """Run the main loop body once (what run() does each tick)."""
    batch = d._take_inbox()
    if batch:
        d._process_batch(batch)
    d._watchdog()


def aws(tr, keys):
    return [json.loads(p) for k, p in tr.published if k == keys.aws]


def drive(d, tr, clock, n=5, t0=1.0, **kw):
    k = Keys(d.config.prefix)
    for i in range(n):
        t = t0 + i * d.rover.sample_period_s
        clock.t += d.rover.sample_period_s
        tr.publish(k.imu, imu_msg(t, kw.get("yaw", 0.0)))
        tr.publish(k.wheels, wheel_msg(d.rover, t, currents=kw.get("currents")))
        pump(d)


def test_publishes_fused_flag_and_indicators_per_wheel_update():
    d, tr, clock = make()
    drive(d, tr, clock, n=5)
    k = Keys("rover")
    out = aws(tr, k)
    assert len(out) == 5 and out[-1]["state"] == "GRIPPING"
    assert sum(1 for key, _ in tr.published if key == k.indicator("current")) == 5
    assert tr.tokens == [k.alive]


def test_slipping_when_motors_at_imax():
    d, tr, clock = make()
    ci = CurrentIndicator(d.rover, d.soil)
    currents = np.full(len(d.rover.motors), 0.05)     # motors outside the CI (Fluffy's front ones): nominal
    currents[[d.rover.motor_ids.index(m) for m in ci.motor_ids]] = ci.max_traction_current_a(0.0).ravel()
    drive(d, tr, clock, n=3, currents=currents)
    assert aws(tr, Keys("rover"))[-1]["state"] == "SLIPPING"


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\xff\xfe not json", "not JSON"),
        (b'{"stamp_s": 1.0}', "wheels.wheel_ids"),
        (b'{"stamp_s": 1.0, "wheel_ids": ["fl"], "rate_rad_s": [NaN]}', "wheels.rate_rad_s"),
        (json.dumps({"stamp_s": 1.0, "wheel_ids": ["fl", "cl"], "rate_rad_s": [1.0]}).encode(), "wheels.rate_rad_s"),
        (b" " * 300_000 + b"{}", "payload too large"),
        (b"[" * 50000 + b"]" * 50000, "not JSON"),
    ],
)
def test_malformed_payloads_are_rejected_and_counted(payload, reason):
    d, tr, clock = make()
    tr.publish("rover/wheels", payload)
    pump(d)
    rej = d.snapshot("inputs")["inputs"]["wheels"]["rejected"]
    # counted under the field (and what is wrong with it, without the values)
    assert sum(n for r, n in rej.items() if r == reason or r.startswith(reason + ":")) == 1, rej
    assert not any(ch.isdigit() for r in rej for ch in r.replace("#", "")), rej
    drive(d, tr, clock, n=3)  # and it keeps running
    assert aws(tr, Keys("rover"))[-1]["state"] == "GRIPPING"


def test_unknown_wheel_ids_counted():
    d, tr, clock = make()
    bad = json.loads(wheel_msg(d.rover, 1.0))
    bad["wheel_ids"][0] = "zz"
    tr.publish("rover/wheels", json.dumps(bad).encode())
    pump(d)
    assert d.snapshot("inputs")["inputs"]["wheels"]["rejected"] == {"ids do not match the rover": 1}


def test_out_of_order_and_duplicates_counted():
    d, tr, clock = make()
    for t in (1.0, 1.02, 1.01, 1.02):
        tr.publish("rover/wheels", wheel_msg(d.rover, t))
    pump(d)
    inp = d.snapshot("inputs")["inputs"]["wheels"]
    assert inp["accepted"] == 2 and inp["out_of_order"] == 1 and inp["duplicate"] == 1


def test_silent_input_goes_stale_within_two_periods_then_recovers():
    d, tr, clock = make()
    k = Keys("rover")
    drive(d, tr, clock, n=5)
    n_before = len(aws(tr, k))
    clock.t += 2.5 * d.rover.sample_period_s   # wheel states stop
    pump(d)
    out = aws(tr, k)
    assert len(out) == n_before + 1
    assert out[-1]["state"] == "UNKNOWN" and out[-1]["flag"] is None
    assert all(i["level"] == "STALE" for i in out[-1]["indicators"].values())
    drive(d, tr, clock, n=3, t0=2.0)
    assert aws(tr, k)[-1]["state"] == "GRIPPING"


def test_a_main_loop_behind_its_inbox_is_not_a_silent_input():
    """Overload: wheel states wait in the inbox while the loop is busy; the watchdog must not
    report them STALE (they are not silent), and once taken they give their normal statuses."""
    d, tr, clock = make()
    k = Keys("rover")
    drive(d, tr, clock, n=5)
    n_before = len(aws(tr, k))
    for i in range(3):   # arrive while the loop is busy: queued, not processed
        clock.t += 2.5 * d.rover.sample_period_s
        t = 1.1 + i * d.rover.sample_period_s
        tr.publish(k.imu, imu_msg(t))
        tr.publish(k.wheels, wheel_msg(d.rover, t))
    d._watchdog()
    assert len(aws(tr, k)) == n_before              # no UNKNOWN/STALE false alarm
    pump(d)
    out = aws(tr, k)[n_before:]
    assert [o["state"] for o in out] == ["GRIPPING"] * 3
    # and once the inbox is empty, silence is detected again
    clock.t += 2.5 * d.rover.sample_period_s
    pump(d)
    assert aws(tr, k)[-1]["state"] == "UNKNOWN"


def test_imu_silent_makes_gyro_stale_and_state_unknown():
    d, tr, clock = make()
    k = Keys("rover")
    drive(d, tr, clock, n=3)
    for i in range(3):
        tr.publish(k.wheels, wheel_msg(d.rover, 2.0 + 0.02 * i))
    pump(d)
    last = aws(tr, k)[-1]
    assert last["state"] == "UNKNOWN" and last["indicators"]["gyro"]["level"] == "STALE"


def test_publisher_restart_with_a_new_clock_is_picked_up():
    d, tr, clock = make()
    k = Keys("rover")
    drive(d, tr, clock, n=5, t0=50.0)
    drive(d, tr, clock, n=8, t0=0.0)      # the rover process restarted: stamps from 0 again
    assert d.restarts["imu"] + d.restarts["wheels"] >= 1
    assert aws(tr, k)[-1]["state"] == "GRIPPING"


def test_status_snapshot_parts():
    d, tr, clock = make()
    drive(d, tr, clock, n=2)
    full = json.loads(tr.query("rover/slipmon/status"))
    assert {"version", "uptime_s", "aws", "indicators", "inputs", "counters"} <= set(full)
    assert full["inputs"]["wheels"]["accepted"] == 2 and full["aws"]["state"] == "GRIPPING"
    # the daemon's own share of the latency: one duration per wheel state (a fake clock: zero)
    assert full["counters"]["processing_ms"] == {"n": 2, "p50": 0.0, "p99": 0.0, "max": 0.0}
    part = json.loads(tr.query("rover/slipmon/status", {"part": "indicators"}))
    assert set(part) == {"version", "uptime_s", "indicators"}
    with pytest.raises(ValueError, match="unknown part"):
        tr.query("rover/slipmon/status", {"part": "nope"})


def test_queue_is_bounded_and_drops_are_counted():
    d, tr, clock = make(queue_depth=10)
    for i in range(25):
        tr.publish("rover/wheels", wheel_msg(d.rover, 1.0 + 0.02 * i))
    assert len(d._inbox) == 10
    assert d.snapshot("inputs")["inputs"]["wheels"]["dropped"] == 15


def test_daemon_config_validation(tmp_path):
    from monitor.config import ConfigError

    with pytest.raises(ConfigError, match="zenoh.mode"):
        daemon_config_from_dict({"zenoh": {"mode": "satellite"}})
    with pytest.raises(ConfigError, match="prefix"):
        daemon_config_from_dict({"prefix": "rover/**"})
    cfg = daemon_config_from_dict({"prefix": "r2", "zenoh": {"listen": ["tcp/127.0.0.1:9000"]}})
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:9000",) and not cfg.zenoh.multicast_scouting


def test_shipped_daemon_config_is_loopback_only():
    from conftest import REPO

    from monitor.service.config import load_daemon_config

    cfg = load_daemon_config(REPO / "configs" / "daemon.toml")
    assert all("127.0.0.1" in e for e in cfg.zenoh.listen + cfg.zenoh.connect)
    assert cfg.zenoh.multicast_scouting is False and cfg.zenoh.mode == "peer"
    assert math.isclose(cfg.restart_backwards_s, 1.0)
