"""``slipmon bench live`` on a short simulated log: the daemon path agrees with the batch path
(no timing is asserted)."""

from __future__ import annotations

import json

import pytest

from monitor.bench.live import main
from monitor.logs.io import write_log
from monitor.sim.scenario import scenario_from_dict
from monitor.sim.world import run_metadata, simulate


def slope_log(path, name, seed, duration_s, speed_m_s, length_m, slope_deg):
    """A short simulated drive of Fluffy on the CMU sand, written as a log."""
    sc = scenario_from_dict({"name": name, "rover": "fluffy", "soil": "cmu_sandbox", "seed": seed,
                             "duration_s": duration_s, "drive": {"speed_m_s": speed_m_s},
                             "terrain": {"profile": "slope", "approach_m": 0.1, "length_m": length_m,
                                         "slope_deg": slope_deg, "layer_depth_m": 0.02}})
    run = simulate(sc)
    write_log(path, run.messages(), run_metadata(run))
    return path


def test_bench_live_runs_and_the_daemon_path_equals_the_batch_path(tmp_path, capsys):
    log = slope_log(tmp_path / "climb.mcap", "climb", seed=3, duration_s=6.0, speed_m_s=0.06, length_m=2.0,
                    slope_deg=8.0)
    assert main(["--log", str(log), "--samples", "60", "--repeat", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["wheel_states"] == 60 and res["messages"] > 60
    assert res["daemon_flags_equal_batch_flags"] is True
    assert res["partial_slip_applicable"] is True           # the CMU sand is calibrated for Fluffy
    assert all(v > 0 for v in res["cpu_us_per_wheel_state"].values())


def test_bench_live_refuses_a_missing_log(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        main(["--log", str(tmp_path / "none.mcap")])


def test_bench_live_gap_variants_time_the_work_and_agree(tmp_path, capsys):
    log = slope_log(tmp_path / "flat.mcap", "flat", seed=5, duration_s=3.0, speed_m_s=0.05, length_m=1.0,
                    slope_deg=0.0)
    assert main(["--log", str(log), "--samples", "40", "--repeat", "1", "--gap-ms", "1",
                 "--gap-samples", "15", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["gap_wheel_states"] == 15 and res["gap_ms"] == 1.0
    assert res["daemon_flags_equal_batch_flags"] is True
    names = [k for k in res["cpu_us_per_wheel_state"] if "between" in k]
    assert len(names) == 2 and all(res["cpu_us_per_wheel_state"][k] > 0 for k in names)
    assert res["ratio_sleep_gap_vs_back_to_back"] > 0 and res["ratio_busy_gap_vs_back_to_back"] > 0


@pytest.mark.parametrize("args", [["--gap-ms", "-1"], ["--gap-ms", "nan"], ["--gap-samples", "3"]])
def test_bench_live_refuses_bad_gap_options(tmp_path, args):
    with pytest.raises(ValueError, match="--gap"):
        main(["--log", str(tmp_path / "none.mcap"), *args])
