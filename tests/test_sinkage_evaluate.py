"""VSE scoring (pure): errors in % of R, refusals, the 8 % R pass fraction, confidence bins."""

from __future__ import annotations

import math

import pytest

from monitor.sinkage.evaluate import (
    FrameResult,
    format_confidence_table,
    format_table,
    score_by_confidence,
    score_frames,
)


def _f(name, true_z, z, level="OK", conf=0.9, light=1.0):
    return FrameResult(
        name=name,
        radius_m=0.08,
        true_sinkage_m=true_z,
        level=level,
        sinkage_m=z,
        paper_sinkage_m=None,
        conditions={"lighting": light},
        confidence=conf,
    )


def test_scores_refusals_and_pass_fraction_closed_form():
    frames = [
        _f("a", 0.010, 0.0108, conf=0.9),  # 1 % R
        _f("b", 0.010, 0.0148, "WARN", 0.3),  # 6 % R
        _f("c", 0.010, 0.0180, "WARN", 0.3, light=0.1),  # 10 % R: usable, fails the target
        _f("d", 0.010, None, "ERROR", 0.0, light=0.1),  # refused: counted, not scored
    ]
    s = score_frames(frames, by=("lighting",))
    assert s[0].group == "all"
    assert (s[0].n, s[0].n_usable, s[0].n_ok, s[0].n_refused, s[0].n_pass) == (4, 3, 1, 1, 2)
    assert s[0].mean_pct_r == pytest.approx((1 + 6 + 10) / 3)
    assert s[0].worst_pct_r == pytest.approx(10.0)
    assert s[0].worst_ok_pct_r == pytest.approx(1.0)
    assert s[0].pass_fraction == pytest.approx(0.5)
    low = next(g for g in s if g.group == "lighting=0.1")
    assert (low.n, low.n_refused, low.n_pass) == (2, 1, 0)
    d = s[0].to_dict()
    assert d["pass_fraction"] == pytest.approx(0.5) and d["n_refused"] == 1
    assert "| all | 4 | 3 | 1 | 1 |" in format_table(s)
    assert "50 %" in format_table(s)


def test_confidence_bins_hold_each_usable_frame_once():
    frames = [_f(str(i), 0.01, 0.01 + 0.0008 * i, conf=c) for i, c in enumerate((0.1, 0.3, 0.5, 0.7, 0.95, 1.0))]
    frames.append(_f("x", 0.01, None, "ERROR", 0.0))
    bins = score_by_confidence(frames)
    assert sum(b.n for b in bins) == 6
    assert [b.n for b in bins] == [1, 1, 1, 1, 2]
    assert bins[-1].worst_pct_r == pytest.approx(5.0)
    assert math.isfinite(bins[0].mean_pct_r)
    assert format_confidence_table(bins).count("\n") == 6
