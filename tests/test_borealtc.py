"""BorealTC import: faithful conversion, and the indicators run over every real run without error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from monitor.logs import LogReader
from monitor.logs.borealtc import TERRAIN_SOILS, find_runs, import_run, read_run

BOREAL = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "borealtc"


@pytest.fixture(scope="module")
def runs():
    if not BOREAL.is_dir():
        raise FileNotFoundError(f"shared dataset missing: {BOREAL} (CI must provide shared/ beside the clone)")
    return find_runs(BOREAL)


def test_finds_all_runs(runs):
    assert len(runs) == 16
    assert {r.terrain for r in runs} == set(TERRAIN_SOILS)
    assert all(r.pro_time_csv is not None and r.imu_time_csv is not None for r in runs)


def test_conversion_is_faithful(runs, tmp_path, husky):
    run = next(r for r in runs if r.terrain == "FLOORING" and r.run == "01")
    out = tmp_path / "f01.mcap"
    n = import_run(run, out)
    raw = read_run(run)
    assert n == 2 * raw["pro"]["time"].size + raw["imu"]["time"].size
    reader = LogReader(out)
    wheels = [d for t, _, d in reader.messages() if t == "rover/wheels"]
    imu = [d for t, _, d in reader.messages() if t == "rover/imu"]
    k = 17
    r = husky.wheels[husky.wheel_index("fl")].radius_m
    assert wheels[k]["rate_rad_s"][husky.wheel_index("fl")] * r == pytest.approx(raw["pro"]["velL"][k])
    assert wheels[k]["rate_rad_s"][husky.wheel_index("rr")] * r == pytest.approx(raw["pro"]["velR"][k])
    assert wheels[k]["current_a"] == [raw["pro"]["curL"][k], raw["pro"]["curR"][k]]
    assert wheels[k]["stamp_s"] == pytest.approx(raw["t_pro"][k])  # original (real) timestamps
    assert_allclose(imu[5]["gyro_rad_s"], [raw["imu"][c][5] for c in ("wx", "wy", "wz")])
    assert reader.declares_no_ground_truth and reader.metadata["terrain"] == "FLOORING"
    assert np.all(np.diff([w["stamp_s"] for w in wheels]) > 0)


def test_indicators_run_over_every_run(runs, tmp_path):
    from monitor.evaluate.core import evaluate_log

    rates = {}
    for run in runs:
        out = tmp_path / f"{run.terrain}_{run.run}.mcap"
        import_run(run, out)
        ev = evaluate_log(out)
        assert ev.read_stats.total_skipped == 0
        assert sum(ev.monitor_counters["rejected"].values()) == 0
        rates[(run.terrain, run.run)] = ev.rates
        for name in ("gyro", "current"):
            assert 0.0 <= ev.rates[name]["flagged_pct"] <= 100.0
            assert ev.rates[name]["unknown_pct"] < 5.0, (run, name, ev.rates[name])
    assert len(rates) == 16
