"""A simulated drive replayed through the live daemon gives exactly the flags `slipmon evaluate` computes."""

import json
import math
import queue
import signal
import subprocess
import sys
import time

import pytest
from conftest import REPO

from monitor.demo import free_port
from monitor.service.runner import client_settings, query_status, replay

zenoh = pytest.importorskip("zenoh")


def test_live_daemon_equals_evaluator(tmp_path):
    from monitor.evaluate.core import replay_log
    from monitor.logs.io import LogReader
    from monitor.service.transport import zenoh_config

    # a short version of the paper's 12 deg slope: 0.3 m approach, 25 s
    toml = (REPO / "configs" / "scenarios" / "slope_12deg.toml").read_text()
    toml = toml.replace("duration_s = 300.0", "duration_s = 25.0").replace("approach_m = 2.0", "approach_m = 0.3")
    (tmp_path / "short.toml").write_text(toml)
    log = tmp_path / "short.mcap"
    r = subprocess.run([sys.executable, "-m", "monitor", "simulate", str(tmp_path / "short.toml"), "-o", str(log)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr

    reader = LogReader(log)
    res, _, _, _ = replay_log(reader, reader.rover_config(), reader.soil_config())
    n = len(res.t_s)
    assert n > 1000

    port = free_port()
    cfg = tmp_path / "daemon.toml"
    rover_path, soil_path = tmp_path / "rover.toml", tmp_path / "soil.toml"
    rover_path.write_text(reader.metadata["rover_toml"])
    soil_path.write_text(reader.metadata["soil_toml"])
    cfg.write_text(f'rover = "{rover_path}"\nsoil = "{soil_path}"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    proc = subprocess.Popen([sys.executable, "-m", "monitor", "run", "--config", str(cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "running" in proc.stdout.readline()
        settings = client_settings([f"tcp/127.0.0.1:{port}"])
        query_status(settings, timeout_s=20)
        got: queue.Queue = queue.Queue()
        with zenoh.open(zenoh_config(settings)) as s:
            s.declare_subscriber("rover/slipmon/aws", lambda x: got.put(json.loads(x.payload.to_bytes())))
            query_status(settings, timeout_s=20)           # our subscriber's route is up too
            sent = replay(settings, log, rate=5.0)
            assert sent > n
            live = {}
            deadline = time.monotonic() + 120
            wanted = {float(t) for t in res.t_s}
            while len(live) < n and time.monotonic() < deadline:
                try:
                    st = got.get(timeout=0.5)
                except queue.Empty:
                    continue
                if st["stamp_s"] in wanted:
                    live[st["stamp_s"]] = st
        if len(live) != n:
            inputs = query_status(settings, part="inputs", timeout_s=5)["inputs"]
            raise AssertionError(f"received {len(live)} of {n} statuses; daemon inputs: {inputs['wheels']}")
        flagged = 0
        for i, t in enumerate(res.t_s):
            st = live[float(t)]
            ev_flag = res.flags["fused"][i]
            assert (st["flag"] is None) == math.isnan(ev_flag), t
            if st["flag"] is not None:
                assert float(st["flag"]) == ev_flag and st["confidence"] == res.confidence["fused"][i], t
                assert st["smoothed_confidence"] == res.smoothed_confidence[i], t
                flagged += st["flag"]
            for name in ("encoder", "gyro", "current"):
                f = res.flags[name][i]
                assert (st["indicators"][name]["flag"] is None) == math.isnan(f)
        status = query_status(settings, part="inputs", timeout_s=5)
        assert status["inputs"]["wheels"]["dropped"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)


def _write_leg_log(path):
    """A `slipmon record 'rover/**'` log of a rover with a wheel-leg: body and leg channels,
    ground truth and a recorded daemon output."""
    from monitor.logs.io import LogWriter

    msgs = []
    for i in range(20):
        t = 1.0 + 0.01 * i
        msgs += [("rover/wheels", t, {"stamp_s": t, "wheel_ids": ["a"], "steer_rad": [0.0], "rate_rad_s": [1.0],
                                      "motor_ids": ["a"], "current_a": [0.1]}),
                 ("rover/imu", t, {"stamp_s": t, "gyro_rad_s": [0.0, 0.0, 0.0], "roll_rad": 0.0, "pitch_rad": 0.0}),
                 ("rover/leg/leg0/imu", t + 0.001, {"stamp_s": t + 0.001, "gyro_rad_s": [0.0, 0.0, 5.0],
                                                    "accel_m_s2": [0.0, 0.0, 9.8]}),
                 ("rover/leg/leg0/ft", t + 0.002, {"stamp_s": t + 0.002, "force_n": [0.0, 0.0, 10.0],
                                                   "torque_nm": [0.0, 0.0, 0.0]}),
                 ("truth/pose", t + 0.003, {"stamp_s": t + 0.003, "position_m": [0.0, 0.0, 0.0], "yaw_rad": 0.0,
                                            "pitch_rad": 0.0, "speed_m_s": 0.0, "nominal_speed_m_s": 0.0,
                                            "yaw_rate_rad_s": 0.0}),
                 ("rover/slipmon/aws", t + 0.004, {"stamp_s": t, "state": "UNKNOWN"})]
    msgs.append(("rover/cmd", 2.0, {"stamp_s": 2.0, "speed_m_s": 0.1, "turn_rate_rad_s": 0.0}))
    with LogWriter(path, metadata={"source": "slipmon record", "ground_truth": "none"}) as w:
        for topic, t, d in msgs:
            w.write(topic, t, d)


@pytest.mark.parametrize("prefix", ["rover", "fleet/r2"])
def test_replay_publishes_each_channel_on_its_own_key(tmp_path, prefix):
    """Leg channels go to <prefix>/leg/<leg>/ft|imu (never the body IMU); truth and recorded
    outputs are not published."""
    from monitor.service.config import ZenohSettings
    from monitor.service.transport import zenoh_config

    log = tmp_path / "legs.mcap"
    _write_leg_log(log)
    port = free_port()
    server = ZenohSettings(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), connect=(), multicast_scouting=False)
    got: queue.Queue = queue.Queue()
    with zenoh.open(zenoh_config(server)) as s:
        sub = s.declare_subscriber("**", lambda x: got.put((str(x.key_expr), json.loads(x.payload.to_bytes()))))
        try:
            counts: dict = {}
            n = replay(client_settings([f"tcp/127.0.0.1:{port}"]), log, prefix=prefix, rate=float("inf"),
                       counts=counts)
            assert n == 81
            received = []
            deadline = time.monotonic() + 20
            while len(received) < n and time.monotonic() < deadline:
                try:
                    received.append(got.get(timeout=0.5))
                except queue.Empty:
                    pass
        finally:
            sub.undeclare()
    keys = {k for k, _ in received}
    want = {f"{prefix}/{c}" for c in ("wheels", "imu", "cmd", "leg/leg0/imu", "leg/leg0/ft")}
    assert keys == want and len(received) == n
    assert counts == {**{k: 20 for k in want}, f"{prefix}/cmd": 1}
    body_imu = [d for k, d in received if k == f"{prefix}/imu"]
    assert len(body_imu) == 20 and all(d["gyro_rad_s"][2] == 0.0 for d in body_imu)
    leg_imu = [d for k, d in received if k == f"{prefix}/leg/leg0/imu"]
    assert all(d["gyro_rad_s"][2] == 5.0 for d in leg_imu)
