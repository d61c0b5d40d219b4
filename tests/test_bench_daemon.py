"""The daemon benchmark runs end to end on a short load (no timing is asserted: counts only)."""

from __future__ import annotations

import json

import pytest

from monitor.bench.daemon import main


def test_bench_daemon_short_run_delivers_every_flag_and_both_baselines(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--duration", "1.5", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    # every wheel state sent got its AWS status, and the two baselines were measured in the run
    assert res["wheel_states_sent"] > 50
    assert res["aws_received"] == res["wheel_states_sent"]
    assert res["relay_ms"]["received"] == res["relay_ms"]["sent"] > 50
    for path in ("aws_latency_ms", "bare_hop_ms", "relay_ms"):
        assert 0.0 < res[path]["p50"] <= res[path]["p99"] <= res[path]["max"]
    assert res["daemon_processing_cpu_ms"]["n"] > 0
    assert "main" in res["daemon_threads_cpu_percent"]
    assert all(v == 0 for v in res["dropped"].values())
    assert all(v == 0 for v in res["rejected"].values())
