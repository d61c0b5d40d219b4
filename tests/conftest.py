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


def unit_norm():
    """Identity normalisation buffers of a contact checkpoint (12 channels, 3 targets)."""
    import torch

    return dict(input_scale=torch.ones(12), input_mean=torch.zeros(12), target_mean=torch.zeros(3),
                target_std=torch.ones(3))


def readout_meta(n_features, n_stats_cols, modes, **extra):
    """Checkpoint metadata of a small two-branch CNN with a readout (hidden 4, max segment 320)."""
    return {"n_features": n_features, "hidden": 4, "max_segment": 320, "n_stats_cols": n_stats_cols,
            "readout_modes": list(modes), **extra}
