"""The contact-model benchmark runs end to end with the shipped checkpoint (no timing asserted)."""

from __future__ import annotations

import json
import math

import pytest


def test_bench_contact_runs_every_mode_with_the_shipped_model(capsys: pytest.CaptureFixture[str]) -> None:
    from monitor.bench.contact import main

    assert main(["--repeats", "1", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert sorted({r["mode"] for r in d["impacts"]}) == ["driving_wheel", "locked_wheel", "planar_foot"]
    for r in d["impacts"]:
        for key in ("full_ms", "full_stamped_ms", "features_ms", "cnn_ms", "ref27_ms"):
            assert math.isfinite(r[key]) and r[key] > 0.0, (key, r)
    assert d["threads"] == 1 and math.isfinite(d["ratio_full_over_features"])
