"""Shared test helpers. Tests never touch the network beyond 127.0.0.1 and never sleep blindly."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SHARED_DATASETS = REPO.parent / "shared" / "datasets"


@pytest.fixture(scope="session")
def fluffy():
    from monitor.config import load_rover

    return load_rover("fluffy")


@pytest.fixture(scope="session")
def husky():
    from monitor.config import load_rover

    return load_rover("husky")


@pytest.fixture(scope="session")
def dry_sand():
    from monitor.config import load_soil

    return load_soil("dry_sand")
