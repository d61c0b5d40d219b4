"""The shipped deployment config: mutual TLS and access control (only the monitor writes under rover/slipmon/**).

Certificates come from deploy/make-certs.sh; the shipped configs/daemon-tls.toml and
configs/zenoh/tls-acl.json5 are used as they are, with only the certificate directory and
the port moved into the test's temporary directory. Every check also runs with
``access_control.enabled: false`` (the control case): there each forgery does get through,
so the checks can fail.

No blind sleeps: a check that something forged did NOT arrive puts a canary (a valid drive
command on ``rover/cmd``, a key the ACL lets every node publish) from the forging session
after the forgery, and waits for it: the forgery travels before it on the same link through
the router, so once the canary is in, a forgery that passed would be in too.
"""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import pytest
from conftest import REPO

from monitor.demo import free_port

zenoh = pytest.importorskip("zenoh")

# forged outputs: the exact keys and wildcard keys that intersect them (not included in
# rover/slipmon/**, so a deny rule on rover/slipmon/** alone does not catch them)
FORGED_PUT_KEYS = ("rover/slipmon/aws", "rover/*/aws", "*/slipmon/aws", "rover/**", "**")
FORGED_QUERYABLE_KEYS = ("rover/slipmon/status", "rover/slipmon/*", "rover/**")
FORGED_REPLY_KEYS = ("rover/slipmon/status", "rover/*/status")
FORGED_TOKEN_KEYS = ("rover/slipmon/*", "rover/*/alive", "rover/**")   # the exact key: test_forged_alive_token...
INPUT_KEYS = ("rover/wheels", "rover/imu", "rover/cmd", "rover/camera/front_left", "rover/leg/leg0/ft",
              "rover/leg/leg0/imu")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(d), "rover-stack", "intruder"], check=True,
                   capture_output=True, timeout=60)
    return d


def _write_configs(certs, d, acl: bool):
    """The shipped TOML and ACL file, with the certificate directory and a free port moved into ``d``."""
    port = free_port()
    z = (REPO / "configs" / "zenoh" / "tls-acl.json5").read_text().replace("/etc/slipmon/tls/", f"{certs}/")
    if not acl:
        assert "enabled: true" in z
        z = z.replace("enabled: true", "enabled: false")
    (d / "tls-acl.json5").write_text(z)
    t = (REPO / "configs" / "daemon-tls.toml").read_text()
    assert '"tls/127.0.0.1:7448"' in t and '"zenoh/tls-acl.json5"' in t
    t = t.replace('"tls/127.0.0.1:7448"', f'"tls/127.0.0.1:{port}"').replace('"zenoh/tls-acl.json5"',
                                                                               f'"{d / "tls-acl.json5"}"')
    (d / "daemon.toml").write_text(t)
    return port, d / "daemon.toml"


@pytest.fixture(scope="module", params=[True, False], ids=["acl-on", "acl-off-control"])
def deployment(request, certs, tmp_path_factory):
    """The daemon running the shipped TLS config: (port, acl enabled)."""
    acl = request.param
    d = tmp_path_factory.mktemp("acl-on" if acl else "acl-off")
    port, toml = _write_configs(certs, d, acl)
    with open(d / "daemon.err", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "monitor", "run", "--config", str(toml)],
                                stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        line = proc.stdout.readline()
        assert "running" in line, (d / "daemon.err").read_text()[-2000:]
        yield port, acl
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
    assert proc.returncode == 0, (d / "daemon.err").read_text()[-2000:]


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


@contextmanager
def _sessions(certs, port, *cns):
    opened = []
    try:
        for cn in cns:
            opened.append(_client(certs, port, cn))
        yield opened
    finally:
        for s in opened:
            s.close()


class _Inbox:
    """Everything ``session`` receives under rover/** (one subscriber: arrival order kept)."""

    def __init__(self, session):
        self.q: queue.Queue = queue.Queue()
        session.declare_subscriber("rover/**", self._on_sample)
        self._tag = 0

    def _on_sample(self, s):
        key = str(s.key_expr)
        if s.kind == zenoh.SampleKind.DELETE:
            self.q.put((key, json.dumps({"deleted": key}).encode()))
        else:
            self.q.put((key, s.payload.to_bytes()))

    def wait_for_daemon(self):
        # the daemon's watchdog publishes UNKNOWN every wheel period: its output route is up
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            key, payload = self.q.get(timeout=max(0.0, deadline - time.monotonic()))
            if key == "rover/slipmon/aws" and b"forged" not in payload:
                assert json.loads(payload)["state"] == "UNKNOWN"
                return
        raise AssertionError("no AWS status from the daemon within 20 s")

    def sync(self, sender):
        """Put a canary from ``sender`` and return what arrived before it: (key, decoded payload)."""
        self._tag += 1
        canary = {"stamp_s": float(self._tag), "speed_m_s": 0.0, "turn_rate_rad_s": 0.0}
        before = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            sender.put("rover/cmd", json.dumps(canary))   # repeated until the route is up (first call)
            step = time.monotonic() + 0.25
            while time.monotonic() < step:
                try:
                    key, payload = self.q.get(timeout=max(0.0, step - time.monotonic()))
                except queue.Empty:
                    break
                msg = json.loads(payload)
                if key == "rover/cmd" and msg.get("stamp_s") == canary["stamp_s"]:
                    return before
                if not (key == "rover/cmd" and set(msg) == set(canary)):    # not an older canary
                    before.append((key, msg))
        raise AssertionError("canary never arrived")


def _status_replies(session):
    """Every reply to a status query (all queryables, no consolidation): (genuine, forged keys)."""
    replies = [json.loads(r.ok.payload.to_bytes())
               for r in session.get("rover/slipmon/status?part=aws", target=zenoh.QueryTarget.ALL,
                                    consolidation=zenoh.ConsolidationMode.NONE, timeout=5) if r.ok]
    return [r for r in replies if "forged" not in r], {r["forged"] for r in replies if "forged" in r}


def test_forged_outputs_reach_no_subscriber(certs, deployment):
    port, acl = deployment
    with _sessions(certs, port, "rover-stack", "intruder") as (good, bad):
        inbox = _Inbox(good)
        inbox.wait_for_daemon()
        inbox.sync(bad)
        for k in FORGED_PUT_KEYS:
            bad.put(k, json.dumps({"forged": k}))
            bad.delete(k)
        before = inbox.sync(bad)
        forged = {m["forged"] for _, m in before if "forged" in m}
        deleted = {m["deleted"] for _, m in before if "deleted" in m}
        # with the shipped ACL nothing forged gets through (wildcard keys included); without it all does
        assert forged == (set() if acl else set(FORGED_PUT_KEYS))
        assert deleted == (set() if acl else set(FORGED_PUT_KEYS))
        genuine, _ = _status_replies(good)
        assert [g["aws"]["state"] for g in genuine] == ["UNKNOWN"]


def test_forged_status_queryable_answers_no_query(certs, deployment):
    port, acl = deployment
    with _sessions(certs, port, "rover-stack", "intruder") as (good, bad):
        inbox = _Inbox(good)
        inbox.wait_for_daemon()
        inbox.sync(bad)
        def forge(query, k):     # a reply on the exact key, and one on a wildcard key that matches the query
            for rk in FORGED_REPLY_KEYS:
                query.reply(rk, json.dumps({"forged": f"{k} -> {rk}"}))

        forgers = [bad.declare_queryable(k, lambda q, k=k: forge(q, k)) for k in FORGED_QUERYABLE_KEYS]
        inbox.sync(bad)          # the router has handled the declarations
        genuine, forged = _status_replies(good)
        assert [g["aws"]["state"] for g in genuine] == ["UNKNOWN"]    # the daemon's own answer
        assert forged == (set() if acl else {f"{k} -> {rk}" for k in FORGED_QUERYABLE_KEYS for rk in FORGED_REPLY_KEYS})
        for f in forgers:
            f.undeclare()


def test_forged_liveliness_tokens_are_not_seen(certs, deployment):
    port, acl = deployment
    with _sessions(certs, port, "rover-stack", "intruder") as (good, bad):
        inbox = _Inbox(good)
        inbox.wait_for_daemon()
        inbox.sync(bad)
        tokens = [bad.liveliness().declare_token(k) for k in FORGED_TOKEN_KEYS]
        inbox.sync(bad)
        alive = {str(r.ok.key_expr) for r in good.liveliness().get("rover/slipmon/alive", timeout=5) if r.ok}
        # the daemon's own token only; without the ACL the forged wildcard tokens answer too
        assert alive == ({"rover/slipmon/alive"} if acl else {"rover/slipmon/alive", *FORGED_TOKEN_KEYS})
        for t in tokens:
            t.undeclare()


@pytest.mark.parametrize("acl", [True, False], ids=["acl-on", "acl-off-control"])
def test_forged_alive_token_and_status_on_a_router_without_the_monitor(certs, tmp_path, acl):
    """The exact keys: with the daemon up its own token and reply hide a forged one, so here the
    router is a bare Zenoh session opened the way the daemon opens its own (same files, same
    code), with no monitor: whatever answers is forged (as when the monitor has died)."""
    from monitor.service.config import load_daemon_config
    from monitor.service.transport import zenoh_config

    port, toml = _write_configs(certs, tmp_path, acl)
    router = zenoh.open(zenoh_config(load_daemon_config(toml).zenoh))
    try:
        with _sessions(certs, port, "rover-stack", "intruder") as (good, bad):
            inbox = _Inbox(good)
            inbox.sync(bad)
            token = bad.liveliness().declare_token("rover/slipmon/alive")
            forger = bad.declare_queryable("rover/slipmon/status",
                                           lambda q: q.reply("rover/slipmon/status", json.dumps({"forged": "exact"})))
            inbox.sync(bad)
            alive = [str(r.ok.key_expr) for r in good.liveliness().get("rover/slipmon/alive", timeout=5) if r.ok]
            genuine, forged = _status_replies(good)
            assert genuine == []
            assert alive == ([] if acl else ["rover/slipmon/alive"])
            assert forged == (set() if acl else {"exact"})
            forger.undeclare()
            token.undeclare()
    finally:
        router.close()


def test_rover_stack_inputs_pass_the_acl(certs, deployment):
    """Default deny must not cut the daemon off its inputs, nor other clients (slipmon record) off them."""
    port, _ = deployment
    with _sessions(certs, port, "rover-stack", "rover-stack") as (stack, recorder):
        inbox = _Inbox(recorder)
        inbox.wait_for_daemon()
        inbox.sync(stack)
        for k in INPUT_KEYS:
            stack.put(k, json.dumps({"input": k}))
        before = inbox.sync(stack)
        assert {m["input"] for _, m in before if "input" in m} == set(INPUT_KEYS)
        deadline = time.monotonic() + 10
        while True:     # the daemon counts them (its inbox thread may be a moment behind)
            reply = next(r.ok for r in recorder.get("rover/slipmon/status?part=inputs", timeout=5) if r.ok)
            inputs = json.loads(reply.payload.to_bytes())["inputs"]
            if all(inputs[n]["received"] >= 1 for n in ("wheels", "imu", "cmd")) or time.monotonic() > deadline:
                break
        assert all(inputs[n]["received"] >= 1 for n in ("wheels", "imu", "cmd")), inputs


def test_a_client_without_certificate_cannot_connect(certs, deployment):
    port, _ = deployment
    with pytest.raises(zenoh.ZError):
        _client(certs, port, cn=None).close()


def test_slipmon_status_over_tls_with_the_shipped_client_config(certs, deployment, tmp_path):
    port, _ = deployment
    z = (REPO / "configs" / "zenoh" / "tls-client.json5").read_text()
    assert '"tls/127.0.0.1:7448"' in z and "/etc/slipmon/tls/" in z
    client = tmp_path / "tls-client.json5"
    z = z.replace("/etc/slipmon/tls/", f"{certs}/").replace("tls/127.0.0.1:7448", f"tls/127.0.0.1:{port}")
    client.write_text(z)
    r = subprocess.run([sys.executable, "-m", "monitor", "status", "--zenoh-config", str(client), "--part", "aws",
                        "--json", "--timeout", "10"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["aws"]["state"] == "UNKNOWN"
