"""Information-limit experiments for the contact model (docs/accuracy.md).

How much of (H, D1, D2) is predictable at all from a given set of per-impact inputs? A small
multilayer perceptron (two hidden layers of 64 SiLU units, full-batch Adam with a cosine
schedule) is fitted on the 80 % training split and scored on the 20 % test split (the same
seeded, mode-stratified split as ``slipmon contact train``) for:

* ``control``: the *oracle* inputs, the testbed's control variables that the sensors do not
  measure directly: motion mode, terrain (one-hot), slope, heading, forward speed V, load F_g;
* ``control_no_speed``: the same without V;
* ``stats``: the segment statistics of the 12 channels (:func:`monitor.contact.features.segment_stats`);
* ``stats_strapdown``: the same plus the strapdown velocity block
  (:func:`monitor.contact.features.strapdown_stats`): all the statistics the network sees.

If even the oracle misses a parameter, the miss is in the simulated testbed (the parameter
depends on the sensor and controller noise draws, not on the conditions); if the oracle hits
it and the sensors' statistics do not, the sensors do not carry the control variable well.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["INPUT_SETS", "fit_mlp", "oracle_inputs", "strapdown_speed", "run_oracle"]

INPUT_SETS: tuple[str, ...] = ("control", "control_no_speed", "stats", "stats_strapdown")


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
    """Per-impact inputs of one of :data:`INPUT_SETS` for an impact dataset, shape (n, k).

    ``stats`` (n, 12, STATS_COLS): the segment statistics and the strapdown block of each row.
    """
    if which not in INPUT_SETS:
        raise ValueError(f"which must be one of {INPUT_SETS}, got {which!r}")
    if which in ("stats", "stats_strapdown"):
        if stats is None:
            raise ValueError(f"the {which!r} input set needs the segment statistics")
        st = np.asarray(stats, dtype=float)
        if which == "stats":
            from monitor.contact.features import SEGMENT_STATS_COLS

            st = st[:, :, :SEGMENT_STATS_COLS]
        return st.reshape(len(st), -1)
    modes = sorted(set(ds.mode.tolist()))
    terrains = sorted(set(ds.terrain.tolist()))
    cols = [(ds.mode == m).astype(float) for m in modes] + [(ds.terrain == t).astype(float) for t in terrains]
    cols += [ds.meta["slope_rad"], ds.meta["heading_rad"], ds.meta["load_n"]]
    if which == "control":
        cols.append(ds.meta["speed_m_s"])
    return np.stack(cols, axis=1)


def strapdown_speed(
    ds: Any, stats: NDArray[np.float32], descent_speed_m_s: float = 0.08
) -> dict[str, dict[str, float]]:
    """How well the strapdown block sees the carriage's forward speed V, per mode (all rows of ``ds``).

    ``stats`` (n, 12, STATS_COLS) of the rows of ``ds``. With v_r the stance velocity change
    (:func:`monitor.contact.features.strapdown_stats`): V-hat = sqrt(|v_r|^2 - v_d^2) (the
    descent speed v_d of the leg's controller taken out), V-hat = -v_r,x, and a least-squares
    fit of V on the three components of v_r (in-sample, 4 coefficients per mode); and the
    strapdown travel to state 2, s1,x, against the simulator's true travel. Residual means and
    standard deviations in mm/s and mm.
    """
    from monitor.contact.features import SEGMENT_STATS_COLS

    st = np.asarray(stats, dtype=float)
    v_r = st[:, 3:6, SEGMENT_STATS_COLS]
    v_norm = st[:, 3, SEGMENT_STATS_COLS + 1]
    s1_x = st[:, 9, SEGMENT_STATS_COLS]
    v = np.asarray(ds.meta["speed_m_s"], dtype=float)
    travel = np.asarray(ds.meta["travel1_m"], dtype=float)
    out: dict[str, dict[str, float]] = {}
    for mode in sorted(set(ds.mode.tolist())):
        k = ds.mode == mode
        norm_res = np.sqrt(np.maximum(v_norm[k] ** 2 - descent_speed_m_s**2, 0.0)) - v[k]
        x_res = -v_r[k, 0] - v[k]
        a = np.column_stack([v_r[k], np.ones(int(k.sum()))])
        coef, *_ = np.linalg.lstsq(a, v[k], rcond=None)
        fit_res = a @ coef - v[k]
        tr_res = s1_x[k] - travel[k]
        out[mode] = {
            "n": float(k.sum()),
            "norm_mean_mm_s": 1e3 * float(norm_res.mean()),
            "norm_sd_mm_s": 1e3 * float(norm_res.std()),
            "neg_vr_x_mean_mm_s": 1e3 * float(x_res.mean()),
            "neg_vr_x_sd_mm_s": 1e3 * float(x_res.std()),
            "linear_fit_sd_mm_s": 1e3 * float(fit_res.std()),
            "s1_x_minus_travel1_mean_mm": 1e3 * float(tr_res.mean()),
            "s1_x_minus_travel1_sd_mm": 1e3 * float(tr_res.std()),
        }
    return out


def run_oracle(ds: Any, seed: int = 0, epochs: int = 1500, fit: bool = True, fold: int | None = None) -> dict[str, Any]:
    """Fit and score every input set on ``ds``; within-1 mm fractions and Dist per mode on the test split.

    ``fold`` (0-4): fit on that cross-validation fold's training rows of the 80 % split and score
    on its validation rows instead (the folds of ``slipmon contact train``), leaving the test
    split untouched. Also :func:`strapdown_speed` on all rows (``strapdown_speed``);
    ``fit=False`` gives only that.
    """
    from monitor.contact.config import load_wheel_leg
    from monitor.contact.evaluation import score
    from monitor.contact.features import (
        SegmentError,
        force_peak_index,
        segment_impact_pre,
        segment_stats,
        strapdown_stats,
    )
    from monitor.contact.training import kfold_indices, split_indices

    rows, stats = [], []
    for i in range(len(ds)):
        try:
            sig, pre, _ = segment_impact_pre(
                ds.ft_of(i), ds.imu_of(i), ft_rate_hz=ds.ft_rate_hz, imu_rate_hz=ds.imu_rate_hz
            )
            peak = min(max(force_peak_index(sig[:, 2]), 1), sig.shape[0] - 1)
            sd = strapdown_stats(pre, sig[:, 6:], peak, ds.ft_rate_hz)
        except SegmentError:
            continue
        rows.append(i)
        stats.append(np.concatenate([segment_stats(sig, ds.ft_rate_hz), sd], axis=1))
    idx = np.array(rows, dtype=np.int64)
    sub = ds.subset(idx)
    tr, te = split_indices(list(sub.mode), 0.2, seed)
    scored = "test (20 %)"
    if fold is not None:
        if not 0 <= fold < 5:
            raise ValueError(f"fold must be in 0..4, got {fold}")
        k_tr, k_va = kfold_indices(tr.size, 5, seed)[fold]
        tr, te = tr[k_tr], tr[k_va]
        scored = f"validation fold {fold} of the 80 %"
    y_mm = sub.targets_m() * 1000.0
    out: dict[str, Any] = {"impacts": len(sub), "test_rows": int(te.size), "scored": scored, "inputs": {}}
    out["strapdown_speed"] = strapdown_speed(sub, np.stack(stats), load_wheel_leg().descent_speed_m_s)
    for which in INPUT_SETS if fit else ():
        x = oracle_inputs(sub, which, np.stack(stats))
        pred = fit_mlp(x, y_mm, tr, epochs=epochs, seed=seed) / 1000.0
        out["inputs"][which] = score(pred[te], sub.targets_m()[te], list(sub.mode[te]))
    return out
