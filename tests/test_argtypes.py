"""Numeric CLI options refuse what they cannot mean, with argparse's one-line error and exit 2."""

from __future__ import annotations

import argparse

import pytest

from monitor.argtypes import nonneg_float, nonneg_int, positive_float, positive_int
from monitor.cli import main


@pytest.mark.parametrize(("fn", "text", "value"), [
    (positive_int, "3", 3), (nonneg_int, "0", 0), (positive_float, "0.5", 0.5), (nonneg_float, "0", 0.0),
    (positive_float, "1e3", 1000.0),
])
def test_accepts(fn, text, value):
    assert fn(text) == value


@pytest.mark.parametrize(("fn", "text", "match"), [
    (positive_int, "0", ">= 1"), (positive_int, "-2", ">= 1"), (positive_int, "1.5", "integer"),
    (nonneg_int, "-1", ">= 0"), (nonneg_int, "x", "integer"),
    (positive_float, "0", "> 0"), (positive_float, "-1", "> 0"), (positive_float, "nan", "finite"),
    (positive_float, "inf", "finite"), (nonneg_float, "-0.1", ">= 0"), (nonneg_float, "abc", "number"),
])
def test_refuses(fn, text, match):
    with pytest.raises(argparse.ArgumentTypeError, match=match):
        fn(text)


@pytest.mark.parametrize("argv", [
    ["bench", "fuzzy", "--batch", "0"], ["bench", "fuzzy", "--repeat", "0"],
    ["bench", "daemon", "--duration", "-1"], ["bench", "daemon", "--load", "nan"],
    ["bench", "daemon", "--legs", "-1"], ["bench", "sinkage", "--frames", "0"],
    ["bench", "sinkage", "--seconds", "0"],
])
def test_bench_commands_refuse_bad_numbers_before_any_work(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("slipmon bench") and "error: argument --" in err[-1]
