"""Table III scoring: within-threshold fractions, Dist, and the dataset-level summary."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.contact.evaluation import (
    PAPER_TABLE_III,
    TABLE_III_TARGETS,
    mean_distance,
    score,
    table_iii_summary,
    within_threshold,
)


def test_within_threshold_and_dist_closed_form() -> None:
    true = np.zeros((4, 3))
    pred = np.array([[0.0005, 0.001, 0.0], [0.002, -0.0009, 0.0], [0.0, 0.0, -0.003], [0.0, 0.0011, 0.0]])
    np.testing.assert_allclose(within_threshold(pred, true), [0.75, 0.75, 0.75])
    np.testing.assert_allclose(mean_distance(pred, true), [0.000625, 0.00075, 0.00075])
    with pytest.raises(ValueError, match="NaN"):
        within_threshold(np.full((1, 3), np.nan), np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        within_threshold(np.zeros((2, 2)), np.zeros((2, 2)))


def _scores() -> dict:
    # planar foot: 4 impacts, one D2 miss; driving wheel: 2 impacts, all within
    true = np.zeros((6, 3))
    pred = np.zeros((6, 3))
    pred[1, 2] = 0.004
    modes = ["planar_foot"] * 4 + ["driving_wheel"] * 2
    return score(pred, true, modes)


def test_summary_cell_mean_pooled_and_worst_cell() -> None:
    sc = _scores()
    assert sc["planar_foot"]["within"]["D2"] == pytest.approx(0.75)
    sm = table_iii_summary(sc)
    assert sm["cells"] == 6  # two modes x three parameters; "all" is not a cell
    assert sm["cell_mean"] == pytest.approx((5 * 1.0 + 0.75) / 6)
    # pooled: 17 of the 18 (impact, parameter) predictions within 1 mm (the cells weighted by n)
    assert sm["pooled"] == pytest.approx(17 / 18)
    assert sm["cell_min"] == pytest.approx(0.75)
    assert sm["cell_min_at"] == "planar_foot/D2"
    assert sm["paper_cell_mean"] is None and "target" not in sm


def test_summary_against_paper_and_target() -> None:
    paper = {m: v["nm"] for m, v in PAPER_TABLE_III.items()}
    sm = table_iii_summary(_scores(), paper, TABLE_III_TARGETS["nm"])
    expect = np.mean([paper[m][k] for m in ("planar_foot", "driving_wheel") for k in ("H", "D1", "D2")])
    assert sm["paper_cell_mean"] == pytest.approx(expect)
    assert sm["target"] == 0.98
    assert sm["cells_below_target"] == ["planar_foot/D2"]
    assert not sm["cell_mean_meets_target"]  # (5 + 0.75) / 6 = 0.958
    assert not sm["every_cell_meets_target"]
    good = table_iii_summary(score(np.zeros((3, 3)), np.zeros((3, 3)), ["locked_wheel"] * 3), paper, 0.98)
    assert good["cell_mean_meets_target"] and good["every_cell_meets_target"] and good["cells_below_target"] == []


def test_paper_targets_sit_below_the_papers_own_averages() -> None:
    """The issue's targets against the paper's nine-cell averages (0.986 Nm, 0.974 mixture)."""
    for key in ("nm", "mixture"):
        avg = np.mean([PAPER_TABLE_III[m][key][k] for m in PAPER_TABLE_III for k in ("H", "D1", "D2")])
        assert TABLE_III_TARGETS[key] <= avg < TABLE_III_TARGETS[key] + 0.01


def test_summary_rejects_bad_scores() -> None:
    with pytest.raises(ValueError, match="no mode"):
        table_iii_summary({"all": {"n": 3, "within": {"H": 1.0, "D1": 1.0, "D2": 1.0}}})
    with pytest.raises(ValueError, match=r"within\['D1'\]"):
        table_iii_summary({"planar_foot": {"n": 2, "within": {"H": 1.0, "D1": 1.5, "D2": 1.0}}})
