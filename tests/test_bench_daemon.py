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


def test_bench_leg_stream_is_whole_impacts_in_step() -> None:
    """The bench's wheel-leg load is simulated impacts (the CNN runs per impact), F/T and IMU in step."""
    import json

    from monitor.bench.daemon import _leg_cycle
    from monitor.contact.features import StreamingSegmenter

    ft, imu = _leg_cycle()
    assert len(imu) == 2 * len(ft)             # 400 Hz against 200 Hz: the two loops wrap together
    seg = StreamingSegmenter()
    found = 0
    for i, body in enumerate(ft):
        d = json.loads(f'{{"stamp_s": {i / 200.0!r}, {body}')
        seg.push_ft(d["stamp_s"], d["force_n"] + d["torque_nm"])
        for j in (2 * i, 2 * i + 1):
            e = json.loads(f'{{"stamp_s": {j / 400.0!r}, {imu[j]}')
            seg.push_imu(e["stamp_s"], e["gyro_rad_s"] + e["accel_m_s2"])
        found += len(list(seg.pop()))
    assert found == 4                          # the four simulated impacts, each closed by its idle tail
