"""Explicit public API: every name in __all__ exists, and public modules declare __all__."""

import importlib

import pytest

MODULES = ["monitor.config", "monitor.messages", "monitor.status", "monitor.fuzzy", "monitor.indicators",
           "monitor.indicators.equations", "monitor.indicators.encoder", "monitor.indicators.gyro",
           "monitor.indicators.current", "monitor.indicators.filters", "monitor.indicators.monitor"]


@pytest.mark.parametrize("name", MODULES)
def test_all_names_exist(name):
    mod = importlib.import_module(name)
    assert hasattr(mod, "__all__"), f"{name} lacks __all__"
    for n in mod.__all__:
        assert hasattr(mod, n), f"{name}.__all__ lists missing {n}"
