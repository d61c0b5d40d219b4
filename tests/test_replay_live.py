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
