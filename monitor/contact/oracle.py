"""Information-limit experiments for the contact model (docs/accuracy.md).

How much of (H, D1, D2) is predictable at all from a given set of per-impact inputs? A small
multilayer perceptron (two hidden layers of 64 SiLU units, full-batch Adam with a cosine
schedule) is fitted on the 80 % training split and scored on the 20 % test split (the same
seeded, mode-stratified split as ``slipmon contact train``) for:

* ``control``: the *oracle* inputs, the testbed's control variables that the sensors do not
  measure directly: motion mode, terrain (one-hot), slope, heading, forward speed V, load F_g;
* ``control_no_speed``: the same without V;
* ``stats``: the segment statistics the network sees (:func:`monitor.contact.features.segment_stats`).

If even the oracle misses a parameter, the miss is in the simulated testbed (the parameter
depends on the sensor and controller noise draws, not on the conditions); if the oracle hits
it and the sensors' statistics do not, the sensors do not carry the control variable well.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["INPUT_SETS", "fit_mlp", "oracle_inputs", "run_oracle"]

INPUT_SETS: tuple[str, ...] = ("control", "control_no_speed", "stats")


def fit_mlp(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    train: NDArray[np.int64],
    *,
    epochs: int = 1500,
    hidden: int = 64,
    lr: float = 3e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
) -> NDArray[np.float64]:
    """Fit an MLP on ``x[train] -> y[train]`` (inputs and targets standardised); predictions for all rows."""
    import torch

    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"x (n, k) and y (n, m) needed, got {x.shape}, {y.shape}")
    mu, sd = x[train].mean(0), x[train].std(0) + 1e-9
    ym, ys = y[train].mean(0), y[train].std(0) + 1e-12
    xs = torch.tensor((x - mu) / sd, dtype=torch.float32)
    yt = torch.tensor((y - ym) / ys, dtype=torch.float32)
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], hidden),
        torch.nn.SiLU(),
        torch.nn.Linear(hidden, hidden),
        torch.nn.SiLU(),
        torch.nn.Linear(hidden, y.shape[1]),
    )
    opt = torch.optim.Adam(net.parameters(), lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    tr = torch.from_numpy(np.asarray(train, dtype=np.int64))
    for _ in range(epochs):
        opt.zero_grad()
        loss = ((net(xs[tr]) - yt[tr]) ** 2).mean()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        out: NDArray[np.float64] = net(xs).numpy().astype(np.float64) * ys + ym
    return out


def oracle_inputs(ds: Any, which: str, stats: NDArray[np.float32] | None = None) -> NDArray[np.float64]:
    """Per-impact inputs of one of :data:`INPUT_SETS` for an impact dataset, shape (n, k)."""
    if which not in INPUT_SETS:
        raise ValueError(f"which must be one of {INPUT_SETS}, got {which!r}")
    if which == "stats":
        if stats is None:
            raise ValueError("the 'stats' input set needs the segment statistics")
        return np.asarray(stats, dtype=float).reshape(len(stats), -1)
    modes = sorted(set(ds.mode.tolist()))
    terrains = sorted(set(ds.terrain.tolist()))
    cols = [(ds.mode == m).astype(float) for m in modes] + [(ds.terrain == t).astype(float) for t in terrains]
    cols += [ds.meta["slope_rad"], ds.meta["heading_rad"], ds.meta["load_n"]]
    if which == "control":
        cols.append(ds.meta["speed_m_s"])
    return np.stack(cols, axis=1)


def run_oracle(ds: Any, seed: int = 0, epochs: int = 1500) -> dict[str, Any]:
    """Fit and score every input set on ``ds``; within-1 mm fractions and Dist per mode on the test split."""
    from monitor.contact.evaluation import score
    from monitor.contact.features import SegmentError, segment_impact, segment_stats
    from monitor.contact.training import split_indices

    rows, stats = [], []
    for i in range(len(ds)):
        try:
            sig, _ = segment_impact(ds.ft_of(i), ds.imu_of(i), ft_rate_hz=ds.ft_rate_hz, imu_rate_hz=ds.imu_rate_hz)
        except SegmentError:
            continue
        rows.append(i)
        stats.append(segment_stats(sig, ds.ft_rate_hz))
    idx = np.array(rows, dtype=np.int64)
    sub = ds.subset(idx)
    tr, te = split_indices(list(sub.mode), 0.2, seed)
    y_mm = sub.targets_m() * 1000.0
    out: dict[str, Any] = {"impacts": len(sub), "test_rows": int(te.size), "inputs": {}}
    for which in INPUT_SETS:
        x = oracle_inputs(sub, which, np.stack(stats))
        pred = fit_mlp(x, y_mm, tr, epochs=epochs, seed=seed) / 1000.0
        out["inputs"][which] = score(pred[te], sub.targets_m()[te], list(sub.mode[te]))
    return out
