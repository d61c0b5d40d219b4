"""Scoring (closed forms, invariants) and the evaluator end to end on a short simulated log."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.evaluate.scoring import error_stats, flag_rate, hold_last, sample_weights, score_flags
from monitor.logs import LogError, write_log


def test_score_closed_form():
    truth = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0], dtype=bool)
    flag = np.array([1, 1, 0, np.nan, 1, 0, 0, 0, np.nan, 0], dtype=float)
    s = score_flags("x", flag, truth, np.ones(10))
    assert s.correct_pct == pytest.approx(50.0)
    assert s.false_positive_pct == pytest.approx(100 / 6)
    assert s.false_positive_of_all_pct == pytest.approx(10.0)
    assert s.unknown_pct == pytest.approx(20.0)
    assert s.aws_time_s == 4 and s.no_aws_time_s == 6
    # weights are time: a long sample counts more
    s2 = score_flags("x", np.array([1.0, 0.0]), np.array([True, True]), np.array([3.0, 1.0]))
    assert s2.correct_pct == pytest.approx(75.0) and s2.false_positive_pct is None


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=60), st.floats(0.01, 1.0))
def test_perfect_and_silent_predictors(truth, dt):
    g = np.array(truth)
    w = np.full(g.size, dt)
    perfect = score_flags("p", g.astype(float), g, w)
    silent = score_flags("s", np.zeros(g.size), g, w)
    if g.any():
        assert perfect.correct_pct == pytest.approx(100.0) and silent.correct_pct == 0.0
    if (~g).any():
        assert perfect.false_positive_pct == 0.0 and silent.false_positive_pct == 0.0
    unknown = score_flags("u", np.full(g.size, np.nan), g, w)
    assert unknown.unknown_pct == pytest.approx(100.0) and unknown.flagged_pct == 0.0


def test_weights_errors_hold():
    assert_allclose(sample_weights([0.0, 0.1, 0.3, 0.4]), [0.1, 0.2, 0.1, 0.1])
    assert_allclose(sample_weights([0.0, 0.1, 5.0, 5.1]), [0.1, 0.1, 0.1, 0.1])  # dropout capped
    with pytest.raises(ValueError, match="non-decreasing"):
        sample_weights([0.0, -1.0])
    e = error_stats("s", [0.1, 0.3, np.nan], [0.0, 0.0, 1.0])
    assert e.mean_abs == pytest.approx(0.2) and e.worst_abs == pytest.approx(0.3) and e.samples == 2
    v, ok = hold_last([0.0, 0.15, 0.5, 2.0], [0.1, 0.2], np.array([1, 2]), 0.5)
    assert ok.tolist() == [False, True, True, False] and v[1:3].tolist() == [1, 2]
    assert flag_rate([1.0, 0.0, np.nan, 1.0], [1, 1, 1, 1]) == (50.0, 25.0)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from monitor.sim.scenario import scenario_from_dict
    from monitor.sim.world import run_metadata, simulate

    sc = scenario_from_dict(
        {
            "name": "held",
            "rover": "fluffy",
            "soil": "cmu_sandbox",
            "seed": 5,
            "duration_s": 16.0,
            "drive": {"speed_m_s": 0.06},
            "forces": [{"start_s": 6.0, "end_s": 14.0, "force_n": 12.0}],
        }
    )
    run = simulate(sc)
    p = tmp_path_factory.mktemp("ev") / "held.mcap"
    write_log(p, run.messages(), run_metadata(run))
    return p, run


def test_evaluate_simulated_log(sim_log):
    from monitor.evaluate.core import evaluate_log

    path, run = sim_log
    ev = evaluate_log(path, keep_values=True)
    assert ev.has_truth and set(ev.scores) == {"encoder", "gyro", "current", "fused"}
    fused = ev.scores["fused"]
    # the evaluator's AWS time is the simulator's (same truth, time-weighted)
    assert fused.aws_time_s == pytest.approx(float(run.aws.sum()) * run.scenario.rover.sample_period_s, abs=0.1)
    # OR fusion: the fused flag is raised at least as often as any single indicator
    for name in ("encoder", "gyro", "current"):
        assert ev.scores["fused"].flagged_pct >= ev.scores[name].flagged_pct - 1e-9
    assert ev.replay is not None and ev.replay.t_s.size == run.t_s.size
    d = json.loads(json.dumps(ev.to_dict()))
    assert d["scores"]["fused"]["samples"] == run.t_s.size


def test_missing_truth_is_an_error_unless_declared(sim_log, tmp_path):
    from monitor.evaluate.core import evaluate_log
    from monitor.logs import LogReader

    path, _ = sim_log
    reader = LogReader(path)
    msgs = [m for m in reader.messages() if not m[0].startswith("truth/")]
    meta = dict(reader.metadata)
    p = tmp_path / "notruth.mcap"
    write_log(p, msgs, meta)
    with pytest.raises(LogError, match="no ground truth"):
        evaluate_log(p)
    meta["ground_truth"] = "none"
    write_log(p, msgs, meta)
    ev = evaluate_log(p)
    assert not ev.has_truth and ev.scores == {} and "fused" in ev.rates


def test_cli_simulate_and_evaluate(tmp_path, capsys):
    from monitor.cli import main

    scen = tmp_path / "s.toml"
    scen.write_text(
        'name = "s"\nrover = "fluffy"\nsoil = "high_traction"\nseed = 1\nduration_s = 5.0\n[drive]\nspeed_m_s = 0.06\n'
    )
    log = tmp_path / "s.mcap"
    assert main(["simulate", str(scen), "-o", str(log)]) == 0
    assert main(["evaluate", str(log), "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()[-1]
    d = json.loads(out)
    assert d["scores"]["fused"]["false_positive_pct"] is not None
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    assert main(["evaluate", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.mcap" in err[0]
    assert main(["simulate", "no_such_scenario", "-o", str(log)]) == 2


def test_bad_messages_are_counted_not_scored(sim_log, tmp_path):
    """A wheel message that fails validation and one with foreign wheel ids: skipped and counted."""
    from monitor.evaluate.core import evaluate_log
    from monitor.logs import LogReader

    path, run = sim_log
    reader = LogReader(path)
    msgs = list(reader.messages())
    out, n_wheels = [], 0
    for topic, stamp, d in msgs:
        if topic == "rover/wheels":
            n_wheels += 1
            if n_wheels == 100:
                d = dict(d, steer_rad=[0.0])  # wrong length
            elif n_wheels == 200:
                d = dict(d, wheel_ids=["a", "b", "c", "d", "e", "f"])  # not this rover's wheels
        out.append((topic, stamp, d))
    p = tmp_path / "bad.mcap"
    write_log(p, out, reader.metadata)
    ev = evaluate_log(p)
    assert ev.read_stats.skipped == {"rover/wheels": 1}
    assert "steer_rad" in ev.read_stats.first_error["rover/wheels"]
    assert ev.monitor_counters["rejected"]["wheels"] == 1
    assert ev.scores["fused"].samples == run.t_s.size - 2
    assert any("rejected" in n for n in ev.notes) and any("skipped 1 bad" in n for n in ev.notes)


def test_benchmark_baseline_and_ablations_give_the_same_scores(sim_log, capsys):
    """The benchmark's previous-path baseline and every reverted part score exactly as shipped."""
    from monitor.bench.evaluate import ablations, reference_evaluate
    from monitor.evaluate.core import evaluate_log

    path, _ = sim_log
    ev = evaluate_log(path)
    assert reference_evaluate(path)["fused"] == ev.scores["fused"].to_dict()
    rows = ablations(path)
    assert len(rows) >= 6 and all(same for _, _, same in rows)
    out = capsys.readouterr().out
    assert "same scores and errors: yes" in out and "NO" not in out


def test_report_writes_markdown_plots_and_json(sim_log, tmp_path, capsys):
    """``--report DIR``: report.md with the score table, the Fig. 12/14-like PNG, evaluation.json."""
    import cv2

    from monitor.cli import main
    from monitor.logs import LogReader

    path, _ = sim_log
    out = tmp_path / "rep"
    assert main(["evaluate", str(path), "--json", "--no-progress", "--report", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    md = (out / "report.md").read_text()
    saved = json.loads((out / "evaluation.json").read_text())
    assert saved["scores"] == printed["scores"]
    for name in ("encoder", "gyro", "current", "fused"):
        s = printed["scores"][name]
        pct = "-" if s["correct_pct"] is None else f"{s['correct_pct']:.1f}"
        fp = "-" if s["false_positive_pct"] is None else f"{s['false_positive_pct']:.1f}"
        assert f"| {name} | {pct} | {fp} |" in md
    assert "![indicators](indicators.png)" in md
    img = cv2.imread(str(out / "indicators.png"), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.shape[0] > img.shape[1] > 400   # five stacked panels, 10 x 13 in at 80 dpi
    assert float(img[..., :3].std()) > 5.0   # something was drawn

    # without ground truth the report holds flag rates instead of scores
    reader = LogReader(path)
    meta = dict(reader.metadata)
    meta["ground_truth"] = "none"
    p = tmp_path / "notruth.mcap"
    write_log(p, [m for m in reader.messages() if not m[0].startswith("truth/")], meta)
    out2 = tmp_path / "rep2"
    assert main(["evaluate", str(p), "--no-progress", "--report", str(out2)]) == 0
    md2 = (out2 / "report.md").read_text()
    assert "No ground truth: flag rates only." in md2 and "| fused |" in md2
    assert (out2 / "indicators.png").stat().st_size > 1000
