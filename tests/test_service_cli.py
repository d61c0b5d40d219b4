"""`slipmon run | status | record | replay` turn bad arguments and zenoh's errors into one line on
stderr and exit status 2, never a traceback. Called in-process; the only sessions are on 127.0.0.1."""

import signal
import socket
import sys

import pytest

from monitor.cli import main
from monitor.demo import free_port

zenoh = pytest.importorskip("zenoh")


@pytest.fixture(autouse=True)
def _restore_process_state():
    """`slipmon run/record/replay` install SIGINT/SIGTERM handlers and set the switch interval."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    interval = sys.getswitchinterval()
    yield
    for s, h in handlers.items():
        signal.signal(s, h)
    sys.setswitchinterval(interval)


def one_line_error(capsys, argv, *expected):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and ".rs:" not in err, err
    assert lines[0].startswith(f"slipmon {argv[0]}: error: "), err
    for e in expected:
        assert e in lines[0], err
    return lines[0]


def test_run_on_a_port_already_in_use(capsys):
    port = free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen(1)
        one_line_error(capsys, ["run", "--listen", f"tcp/127.0.0.1:{port}"], "zenoh session", "in use")


@pytest.mark.parametrize("endpoint", ["garbage", "tcp/127.0.0.1:99999"])
def test_run_with_a_bad_listen_endpoint(capsys, endpoint):
    one_line_error(capsys, ["run", "--listen", endpoint], "zenoh")


def test_missing_or_bad_zenoh_config_file(capsys, tmp_path):
    missing = str(tmp_path / "none.json5")
    port = free_port()
    one_line_error(capsys, ["run", "--zenoh-config", missing, "--listen", f"tcp/127.0.0.1:{port}"], "none.json5")
    one_line_error(capsys, ["status", "--zenoh-config", missing, "--timeout", "0.5"], "none.json5")
    (tmp_path / "t.txt").write_text("hello")
    one_line_error(capsys, ["run", "--zenoh-config", str(tmp_path / "t.txt"), "--listen", f"tcp/127.0.0.1:{port}"],
                   "t.txt")


def test_client_mode_with_no_router(capsys):
    one_line_error(capsys, ["run", "--mode", "client", "--connect", f"tcp/127.0.0.1:{free_port()}"], "zenoh session")


@pytest.mark.parametrize("prefix", ["rover/", "a/*", "a b"])
def test_bad_prefix(capsys, prefix):
    one_line_error(capsys, ["run", "--prefix", prefix, "--listen", f"tcp/127.0.0.1:{free_port()}"], "--prefix")
    one_line_error(capsys, ["status", "--prefix", prefix, "--timeout", "0.5"], "--prefix")


def test_record_with_a_bad_key_expression(capsys, tmp_path):
    out = tmp_path / "r.mcap"
    one_line_error(capsys, ["record", "bad key//x", "-o", str(out), "--connect", f"tcp/127.0.0.1:{free_port()}",
                            "--duration", "1"], "bad key//x")
    assert not out.exists()


@pytest.mark.parametrize("duration", ["nan", "-1", "0", "inf"])
def test_record_duration_must_be_finite_positive(capsys, tmp_path, duration):
    out = tmp_path / "r.mcap"
    one_line_error(capsys, ["record", "rover/**", "-o", str(out), "--duration", duration], "--duration")
    assert not out.exists()


@pytest.mark.parametrize("timeout", ["nan", "0", "-1", "inf"])
def test_status_timeout_must_be_finite_positive(capsys, timeout):
    one_line_error(capsys, ["status", "--timeout", timeout], "--timeout")


def test_status_unknown_part_rejected_before_asking(capsys):
    line = one_line_error(capsys, ["status", "--part", "bogus", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          "bogus")
    assert "aws, indicators, inputs, sinkage, contact, counters" in line


def test_status_error_reply_is_one_line(capsys):
    """A daemon answering the query with an error (RuntimeError in the client) -> exit 2."""
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as s:
        q = s.declare_queryable("rover/slipmon/status", lambda query: query.reply_err('{"error": "broken"}'))
        try:
            one_line_error(capsys, ["status", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "5"],
                           "status query failed", "broken")
        finally:
            q.undeclare()


def test_replay_bad_prefix_and_rate(capsys, tmp_path):
    from monitor.logs.io import write_log

    log = tmp_path / "l.mcap"
    write_log(log, [("rover/cmd", 1.0, {"stamp_s": 1.0, "speed_m_s": 0.1, "turn_rate_rad_s": 0.0})])
    one_line_error(capsys, ["replay", str(log), "--prefix", "r/"], "--prefix")
    one_line_error(capsys, ["replay", str(log), "--rate", "nan"], "--rate")


def test_a_failure_of_the_running_daemon_is_a_logged_traceback_and_exit_1(monkeypatch, capsys, caplog):
    """A bug that escapes the running daemon is not reported as a user error (exit 2): the whole
    traceback is logged and `slipmon run` exits 1, after closing its session."""
    from monitor.service.daemon import Daemon

    def broken_run(self, stop=None):
        raise ValueError("a bug inside the running daemon")

    monkeypatch.setattr(Daemon, "run", broken_run)
    with caplog.at_level("ERROR", logger="monitor.service"):
        rc = main(["run", "--listen", f"tcp/127.0.0.1:{free_port()}"])
    assert rc == 1
    assert "slipmon daemon running" in capsys.readouterr().out
    rec = [r for r in caplog.records if "failed while running" in r.getMessage()]
    assert rec and rec[0].exc_info is not None and "a bug inside" in str(rec[0].exc_info[1])
