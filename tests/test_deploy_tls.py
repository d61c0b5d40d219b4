"""The shipped deployment config: mutual TLS and access control (only the monitor publishes outputs).

Certificates come from deploy/make-certs.sh; the shipped configs/daemon-tls.toml and
configs/zenoh/tls-acl.json5 are used as they are, with only the certificate directory and
the port moved into the test's temporary directory.
"""

import json
import queue
import signal
import subprocess
import sys
import time

import pytest
from conftest import REPO

from monitor.demo import free_port

zenoh = pytest.importorskip("zenoh")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(d), "rover-stack", "intruder"], check=True,
                   capture_output=True, timeout=60)
    return d


def _daemon(certs, tmp_path, acl=True):
    port = free_port()
    z = (REPO / "configs" / "zenoh" / "tls-acl.json5").read_text().replace("/etc/slipmon/tls/", f"{certs}/")
    if not acl:
        z = z.replace("enabled: true", "enabled: false")
    (tmp_path / "tls-acl.json5").write_text(z)
    t = (REPO / "configs" / "daemon-tls.toml").read_text()
    t = t.replace('"tls/127.0.0.1:7448"', f'"tls/127.0.0.1:{port}"').replace('"zenoh/tls-acl.json5"',
                                                                               f'"{tmp_path / "tls-acl.json5"}"')
    (tmp_path / "daemon.toml").write_text(t)
    proc = subprocess.Popen([sys.executable, "-m", "monitor", "run", "--config", str(tmp_path / "daemon.toml")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "running" in line, proc.communicate(timeout=10)[1][-2000:]
    return port, proc


def _client(certs, port, cn=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    if cn:
        c.insert_json5("transport/link/tls/enable_mtls", "true")
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(certs / f"{cn}.key")))
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(certs / f"{cn}.pem")))
    else:
        c.insert_json5("connect/timeout_ms", "1500")
    return zenoh.open(c)


def _forgery_reaches_subscriber(certs, port):
    good, bad = _client(certs, port, "rover-stack"), _client(certs, port, "intruder")
    try:
        got: queue.Queue = queue.Queue()
        good.declare_subscriber("rover/slipmon/aws", lambda s: got.put(json.loads(s.payload.to_bytes())))
        fake = bad.declare_publisher("rover/slipmon/aws")
        # the daemon's watchdog publishes UNKNOWN every wheel period: wait for one (route up)
        first = got.get(timeout=20)
        assert first["state"] == "UNKNOWN"
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            fake.put(json.dumps({"state": "GRIPPING", "forged": True}))
            time.sleep(0.02)
        time.sleep(0.3)
        msgs = []
        while not got.empty():
            msgs.append(got.get())
        assert msgs, "the daemon's own statuses must still arrive"
        st = [r.ok for r in good.get("rover/slipmon/status?part=aws", timeout=5) if r.ok]
        assert st and json.loads(st[0].payload.to_bytes())["aws"]["state"] == "UNKNOWN"
        return any(m.get("forged") for m in msgs)
    finally:
        good.close()
        bad.close()


@pytest.mark.parametrize("acl", [True, False], ids=["acl-on", "acl-off-control"])
def test_only_the_monitor_publishes_outputs(certs, tmp_path, acl):
    port, proc = _daemon(certs, tmp_path, acl)
    try:
        forged = _forgery_reaches_subscriber(certs, port)
        # with the shipped ACL nothing forged gets through; without it, it does (the test can fail)
        assert forged is (not acl)
        if acl:
            with pytest.raises(zenoh.ZError):
                _client(certs, port, cn=None).close()   # no client certificate: refused
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
    assert proc.returncode == 0


def test_systemd_unit_runs_the_shipped_tls_config():
    unit = (REPO / "deploy" / "slipmon.service").read_text()
    exec_start = next(ln for ln in unit.splitlines() if ln.startswith("ExecStart="))
    assert exec_start.endswith("slipmon run --config /etc/slipmon/configs/daemon-tls.toml")
    assert "KillSignal=SIGTERM" in unit and "Restart=on-failure" in unit
    from monitor.service.config import load_daemon_config

    cfg = load_daemon_config(REPO / "configs" / "daemon-tls.toml")
    assert cfg.zenoh.mode == "router" and cfg.zenoh.listen[0].startswith("tls/127.0.0.1:")
    assert cfg.zenoh.config_file and cfg.zenoh.config_file.endswith("zenoh/tls-acl.json5")
