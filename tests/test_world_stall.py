"""The stall of Fluffy on steep CMU sand is the sand's physics: the testbed's measured pull coefficient."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from monitor.config import load_soil
from monitor.sim.scenario import scenario_from_dict
from monitor.sim.terramechanics_check import compare, default_dataset, load_summary
from monitor.sim.world import simulate


def test_pull_coefficient_and_holdable_slope_match_the_testbed():
    """DP/W at slip >= 0.85 of the real grousered K10-mini wheel vs the model: the steepest slope such
    wheels can hold, atan(DP/W), is ~12 deg in both (measured 11.7, model 12.2)."""
    folder = default_dataset()
    if not (folder / "trial_summary_upstream.csv").is_file():
        raise FileNotFoundError(f"shared dataset missing: {folder} (CI must provide shared/ beside the clone)")
    r = compare(load_summary(folder), load_soil("cmu_sandbox"), "grousered", 0.6)
    hi = r["slip"] >= 0.85
    c_meas = float(np.mean(r["drawbar_meas_n"][hi] / r["load_n"][hi]))
    c_model = float(np.mean(r["drawbar_model_n"][hi] / r["load_n"][hi]))
    assert c_model == pytest.approx(c_meas, rel=0.15)
    for c in (c_meas, c_model):
        assert 10.0 < math.degrees(math.atan(c)) < 14.0


@pytest.mark.parametrize("slope_deg, stalls", [(9.0, False), (15.0, True)])
def test_fluffy_stalls_beyond_the_holdable_slope(slope_deg, stalls):
    d = {
        "name": "t", "rover": "fluffy", "soil": "cmu_sandbox", "seed": 4, "duration_s": 30.0,
        "drive": {"speed_m_s": 0.06},
        "terrain": {"profile": "slope", "approach_m": 0.3, "length_m": 3.0, "slope_deg": slope_deg},
    }
    run = simulate(scenario_from_dict(copy.deepcopy(d)))
    on_slope = run.t_s > 20.0
    assert bool(run.stalled[on_slope].any()) is stalls
    if stalls:  # a stall is ground-truth AWS: every wheel at 100 % slip, no motion
        st = run.stalled
        assert np.all(run.aws[st]) and np.allclose(run.slip[st], 1.0) and np.allclose(run.body_speed_m_s[st], 0.0)
