"""Integration over real Zenoh sessions on 127.0.0.1 (multicast scouting off), in separate processes.

Every test picks free loopback ports, so nothing collides with a daemon on 7447. Tests wait
for a handshake (the status queryable answering, a publisher matching) instead of sleeping.
"""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from monitor.demo import free_port
from monitor.messages import ImuSample, WheelStates
from monitor.service.config import Keys, ZenohSettings
from monitor.service.runner import client_settings, query_status, record
from monitor.service.transport import zenoh_config

zenoh = pytest.importorskip("zenoh")
SLIPMON = [sys.executable, "-m", "monitor"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def start_daemon(port, *extra):
    proc = subprocess.Popen([*SLIPMON, "run", "--listen", f"tcp/127.0.0.1:{port}", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    line = proc.stdout.readline()
    if "slipmon daemon running" not in line:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"daemon did not start: {line!r} {err[-2000:]}")
    return proc


def stop_daemon(proc, sig=signal.SIGTERM, timeout=10.0):
    """Signal, wait at most ``timeout`` s, close the pipes; returns (rc, stderr)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    return proc.returncode, err


@pytest.fixture()
def daemon():
    port = free_port()
    proc = start_daemon(port)
    yield port, proc
    stop_daemon(proc)


def wheels(rover_ids, motor_ids, t, rate=1.2):
    n = len(rover_ids)
    return json.dumps(WheelStates(stamp_s=t, wheel_ids=rover_ids, steer_rad=np.zeros(n), rate_rad_s=np.full(n, rate),
                                  motor_ids=motor_ids, current_a=np.full(len(motor_ids), 0.05)).to_dict())


def imu(t):
    return json.dumps(ImuSample(stamp_s=t, gyro_rad_s=np.zeros(3), pitch_rad=0.0, roll_rad=0.0).to_dict())


class Rover:
    """A publisher process stand-in: its own session publishing wheel states and IMU."""

    def __init__(self, port):
        self.session = zenoh.open(zenoh_config(client_settings([f"tcp/127.0.0.1:{port}"])))
        k = Keys("rover")
        self.wheels = self.session.declare_publisher(k.wheels)
        self.imu = self.session.declare_publisher(k.imu)
        self.got: queue.Queue = queue.Queue()
        self.sub = self.session.declare_subscriber(k.aws, lambda s: self.got.put(json.loads(s.payload.to_bytes())))
        deadline = time.monotonic() + 10
        while not self.wheels.matching_status.matching:
            assert time.monotonic() < deadline, "daemon never subscribed"
            time.sleep(0.01)

    def drive_until(self, state, t0=1.0, max_steps=500, period=0.02):
        from monitor.config import load_rover

        r = load_rover("fluffy")
        for i in range(max_steps):
            t = t0 + i * period
            self.imu.put(imu(t))
            self.wheels.put(wheels(list(r.wheel_ids), list(r.motor_ids), t))
            time.sleep(period / 4)
            try:
                while True:
                    st = self.got.get_nowait()
                    # only statuses computed from this drive's own stamps count
                    if st["state"] == state and t0 <= st["stamp_s"] <= t0 + max_steps * period:
                        return st
            except queue.Empty:
                pass
        raise AssertionError(f"never saw state {state}")

    def close(self):
        self.session.close()


def test_status_query_and_live_flags(daemon):
    port, _ = daemon
    settings = client_settings([f"tcp/127.0.0.1:{port}"])
    st = query_status(settings, timeout_s=10)
    assert st["rover"] == "fluffy" and st["aws"]["state"] == "UNKNOWN"  # no data yet: never "gripping"
    rover = Rover(port)
    try:
        got = rover.drive_until("GRIPPING")
        assert got["indicators"]["encoder"]["level"] == "OK"
        part = query_status(settings, part="inputs", timeout_s=5)
        assert part["inputs"]["wheels"]["accepted"] > 0 and set(part) == {"version", "uptime_s", "inputs"}
    finally:
        rover.close()


def test_status_answers_a_client_we_did_not_write(daemon):
    """zenoh-cli (PyPI) queries the status queryable."""
    port, _ = daemon
    query_status(client_settings([f"tcp/127.0.0.1:{port}"]), timeout_s=10)   # the daemon is up
    cmd = [os.path.join(os.path.dirname(sys.executable), "zenoh"), "--mode", "peer",
           "--connect", f"tcp/127.0.0.1:{port}", "--cfg", "listen/endpoints:[]",
           "--cfg", "scouting/multicast/enabled:false", "get", "-s", "rover/slipmon/status?part=aws",
           "--decoder", "text"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    reply = json.loads(out.stdout.strip().splitlines()[-1])
    assert reply["aws"]["state"] in ("UNKNOWN", "GRIPPING", "SLIPPING") and "version" in reply


def test_publisher_that_dies_and_restarts_is_picked_up(daemon):
    port, _ = daemon
    a = Rover(port)
    a.drive_until("GRIPPING", t0=30.0)
    a.close()                                  # the rover process dies
    b = Rover(port)                            # and restarts, with its clock back at 0
    try:
        assert b.drive_until("GRIPPING", t0=0.0)["stamp_s"] < 30.0
        st = query_status(client_settings([f"tcp/127.0.0.1:{port}"]), part="inputs", timeout_s=5)
        assert st["inputs"]["wheels"]["restarts"] + st["inputs"]["imu"]["restarts"] >= 1
    finally:
        b.close()


def test_sigint_and_sigterm_stop_the_daemon_within_2_s_twenty_times():
    for i in range(20):
        proc = start_daemon(free_port())
        try:
            rc, err = stop_daemon(proc, signal.SIGTERM if i % 2 == 0 else signal.SIGINT, timeout=2.0)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"run {i}: the daemon did not stop within 2 s") from None
        assert rc == 0, err[-2000:]


def test_record_loses_nothing_at_nominal_rate(tmp_path):
    """A publisher at 100 Hz for 2 s; every message ends up in the log."""
    from monitor.logs.io import LogReader

    port = free_port()
    listen = ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
    out = tmp_path / "rec.mcap"
    stop, ready = threading.Event(), threading.Event()
    counts: dict = {}
    n = 200
    last = 1.0 + 0.01 * (n - 1)

    def on_message(key, d):   # the recorder stops once it has received the last one
        if d.get("stamp_s") == last:
            stop.set()

    th = threading.Thread(target=lambda: counts.update(record(listen, ["rover/**"], out, stop,
                                                              on_ready=ready.set, on_message=on_message)))
    th.start()
    assert ready.wait(10)
    try:
        with zenoh.open(zenoh_config(client_settings([f"tcp/127.0.0.1:{port}"]))) as s:
            pub = s.declare_publisher("rover/wheels")
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            for i in range(n):
                pub.put(wheels(["a", "b"], ["a", "b"], 1.0 + 0.01 * i))
                time.sleep(0.01)   # the nominal rate (100 Hz), not a wait for a result
            assert stop.wait(20), "the recorder never received the last message"
            pub.undeclare()
    finally:
        stop.set()
        th.join(20)
    assert counts["recorded"] == n
    topics = [t for t, _, _ in LogReader(out).raw_messages()]
    assert topics.count("rover/wheels") == n


def test_daemon_with_estimator_processes_stops_within_2_s(tmp_path):
    """With a camera (the VSE in a child process), a signal still ends everything within 2 s,
    and no estimator process is left behind."""
    from monitor.sim.wheel_camera import random_scene, scene_calibration
    from monitor.sinkage import calibration_to_toml

    scene = random_scene(np.random.default_rng(3), lighting=1.0, rocks="none", blur="none", geometry="paper")
    calib = tmp_path / "fl.toml"
    calib.write_text(calibration_to_toml(scene_calibration(scene)))
    cfg = tmp_path / "daemon.toml"
    cfg.write_text(f'[cameras]\nfl = "{calib}"\n')
    for i in range(3):
        proc = start_daemon(free_port(), "--config", str(cfg))
        children = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True,
                                  text=True).stdout.split()
        assert children, "the VSE child process is missing"
        try:
            rc, err = stop_daemon(proc, signal.SIGTERM if i % 2 == 0 else signal.SIGINT, timeout=2.0)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"run {i}: the daemon did not stop within 2 s") from None
        assert rc == 0, err[-2000:]
        for pid in children:
            assert _gone(int(pid)), f"run {i}: estimator process {pid} outlived the daemon"


def _gone(pid, timeout_s=2.0):
    """The process has exited (or is a zombie waiting for its new parent to reap it)."""
    from pathlib import Path

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            state = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("State:"))
        except (OSError, StopIteration):
            return True
        if "Z" in state.split()[1]:
            return True
        time.sleep(0.05)
    return False


def test_record_skips_out_of_range_stamps_and_a_foreign_clock_does_not_pin_log_times(tmp_path):
    """One message stamped 1e12 s (beyond an MCAP log time) is skipped and counted; one on Unix
    time among rover-clock stamps is kept but logged at its receive time on the rover clock,
    so the wheel states after it keep their own stamps as log times."""
    from monitor.logs.io import LogReader

    port = free_port()
    listen = ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
    out = tmp_path / "rec.mcap"
    stop, ready = threading.Event(), threading.Event()
    counts: dict = {}
    errors: list = []

    seen: set = set()

    def on_message(key, d):   # the end marker, the last wheel state and the Unix-time message (keys may
        if key == "rover/end" or d.get("stamp_s") == 1.29 or (key == "rover/mode" and d["stamp_s"] > 1e9):
            seen.add(key)     # arrive out of their send order)
        if seen == {"rover/end", "rover/wheels", "rover/mode"}:
            stop.set()

    def go():
        try:
            counts.update(record(listen, ["rover/**"], out, stop, on_ready=ready.set, on_message=on_message))
        except BaseException as e:   # surfaced by the assertions below
            errors.append(e)
            stop.set()

    th = threading.Thread(target=go)
    th.start()
    assert ready.wait(10)
    try:
        with zenoh.open(zenoh_config(client_settings([f"tcp/127.0.0.1:{port}"]))) as s:
            pub, other, end = (s.declare_publisher(k) for k in ("rover/wheels", "rover/mode", "rover/end"))
            deadline = time.monotonic() + 10
            while not (pub.matching_status.matching and end.matching_status.matching):
                assert time.monotonic() < deadline
                time.sleep(0.01)
            for i in range(10):
                pub.put(wheels(["a", "b"], ["a", "b"], 1.0 + 0.01 * i))
            other.put(json.dumps({"stamp_s": 1e12, "mode": "drive"}))           # beyond uint64 ns
            other.put(json.dumps({"stamp_s": "x"}))                               # not a number
            other.put(json.dumps({"stamp_s": time.time(), "mode": "drive"}))    # Unix clock
            for i in range(10):
                pub.put(wheels(["a", "b"], ["a", "b"], 1.2 + 0.01 * i))
            end.put(json.dumps({"stamp_s": 1.4}))
            assert stop.wait(20), "the recorder never saw the last message"
    finally:
        stop.set()
        th.join(20)
    assert not errors, errors
    assert counts["bad_stamp"] == 2 and counts["off_clock"] == 1 and counts["recorded"] == 22, counts
    msgs = list(LogReader(out).raw_messages(include_unknown=True))
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)
    wheel_times = [t for k, t, _ in msgs if k == "rover/wheels"]
    stamps = [json.loads(p)["stamp_s"] for k, _, p in msgs if k == "rover/wheels"]
    np.testing.assert_allclose(wheel_times, stamps, atol=1e-9)   # not pinned to the Unix-time message
    np.testing.assert_allclose(stamps, [1.0 + 0.01 * i for i in range(10)] + [1.2 + 0.01 * i for i in range(10)])
    mode = [(t, json.loads(p)) for k, t, p in msgs if k == "rover/mode"]
    assert len(mode) == 1 and mode[0][1]["stamp_s"] > 1e9 and mode[0][0] < 100.0


def test_record_and_replay_attached_to_a_running_daemon_round_trip(tmp_path):
    """`slipmon replay` and `slipmon record`, both connected to the daemon with the tools' default
    settings (client mode), see each other through the daemon's session: every wheel state, IMU
    sample and command replayed is recorded (two listen-less peers with gossip off did not)."""
    from monitor.config import load_rover
    from monitor.logs.io import LogReader, LogWriter
    from monitor.service.runner import replay

    r = load_rover("fluffy")
    src = tmp_path / "drive.mcap"
    n = 100
    with LogWriter(src) as w:
        for i in range(n):
            t = 1.0 + i * r.sample_period_s
            w.write("rover/imu", t, json.loads(imu(t)))
            w.write("rover/wheels", t, json.loads(wheels(list(r.wheel_ids), list(r.motor_ids), t)))
            if i % 5 == 0:
                w.write("rover/cmd", t, {"stamp_s": t, "speed_m_s": 0.05})
    last = 1.0 + (n - 1) * r.sample_period_s
    port = free_port()
    proc = start_daemon(port)
    out = tmp_path / "rec.mcap"
    stop, ready = threading.Event(), threading.Event()
    counts: dict = {}

    probes_seen: set = set()

    # the last message of each key: messages on different keys may arrive out of their send order,
    # so stopping at the last wheel state alone could leave the last IMU sample unrecorded
    lasts = {"rover/imu": last, "rover/wheels": last, "rover/cmd": 1.0 + (n - 1) // 5 * 5 * r.sample_period_s}
    lasts_seen: set = set()

    def on_message(key, d):
        if d.get("stamp_s") == 0.5:
            probes_seen.add(key)
        if d.get("stamp_s") == lasts.get(key):
            lasts_seen.add(key)
            if lasts_seen == set(lasts):
                stop.set()

    tool = client_settings([f"tcp/127.0.0.1:{port}"])
    th = threading.Thread(target=lambda: counts.update(record(tool, ["rover/wheels", "rover/imu", "rover/cmd"], out,
                                                              stop, on_ready=ready.set, on_message=on_message)))
    th.start()
    try:
        assert ready.wait(10)
        # handshake: the recorder's subscriptions have reached the daemon once a probe on every key,
        # sent through the daemon by another client, has arrived (declarations travel asynchronously)
        probe = {"rover/imu": imu(0.5), "rover/wheels": wheels(list(r.wheel_ids), list(r.motor_ids), 0.5),
                 "rover/cmd": json.dumps({"stamp_s": 0.5, "speed_m_s": 0.05})}
        with zenoh.open(zenoh_config(tool)) as s:
            deadline = time.monotonic() + 10
            while probes_seen != set(probe):
                assert time.monotonic() < deadline, f"the recorder never saw the probes: {probes_seen}"
                for k, payload in probe.items():
                    if k not in probes_seen:
                        s.put(k, payload)
                time.sleep(0.05)
        sent: dict = {}
        replay(tool, src, rate=5.0, counts=sent)
        assert sent == {"rover/imu": n, "rover/wheels": n, "rover/cmd": n // 5}
        assert stop.wait(20), f"the recorder never received the last message of each key: {lasts_seen}"
    finally:
        stop.set()
        th.join(20)
        stop_daemon(proc)
    got: dict = {}
    for t, _, payload in LogReader(out).raw_messages():
        if json.loads(payload)["stamp_s"] >= 1.0:        # the replayed drive, not the probes
            got[t] = got.get(t, 0) + 1
    assert got == sent
