"""Scoring of contact-parameter predictions (2024 paper, Tables III, IV, V). Pure functions.

* within-threshold accuracy (Table III): fraction of impacts whose prediction is within
  1 mm of the ground truth, per motion mode and parameter;
* Dist (Table V): mean Euclidean distance between prediction and truth per parameter
  (for a scalar parameter, the mean absolute error) [m];
* mean contact parameters per mode (Table IV);
* the dataset-level summary of Table III (the mean of its mode x parameter cells, the paper's
  "average accuracy", the worst cell and the pooled fraction) against the issue's targets.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "PARAMS",
    "within_threshold",
    "mean_distance",
    "score",
    "mean_parameters",
    "PAPER_TABLE_III",
    "PAPER_TABLE_IV",
    "PAPER_TABLE_V",
    "TABLE_III_TARGETS",
    "table_iii_summary",
]

PARAMS: tuple[str, ...] = ("H", "D1", "D2")

# Paper values (Sec. 5), for the docs and the evaluator's side-by-side output.
PAPER_TABLE_III: Mapping[str, Mapping[str, Mapping[str, float]]] = {
    "planar_foot": {
        "nm": {"D1": 0.986, "D2": 0.992, "H": 0.997},
        "em": {"D1": 0.982, "D2": 0.979, "H": 0.992},
        "mixture": {"D1": 0.973, "D2": 0.971, "H": 0.984},
    },
    "locked_wheel": {
        "nm": {"D1": 0.975, "D2": 0.984, "H": 0.982},
        "em": {"D1": 0.967, "D2": 0.971, "H": 0.982},
        "mixture": {"D1": 0.968, "D2": 0.964, "H": 0.978},
    },
    "driving_wheel": {
        "nm": {"D1": 0.972, "D2": 0.995, "H": 0.993},
        "em": {"D1": 0.962, "D2": 0.963, "H": 0.971},
        "mixture": {"D1": 0.963, "D2": 0.980, "H": 0.989},
    },
}
PAPER_TABLE_IV: Mapping[str, Mapping[str, float]] = {
    "planar_foot": {"D1": 0.021, "D2": 0.012, "H": 0.007},
    "locked_wheel": {"D1": 0.043, "D2": 0.032, "H": 0.027},
    "driving_wheel": {"D1": 0.051, "D2": 0.043, "H": 0.034},
}
PAPER_TABLE_V: Mapping[str, Mapping[str, float]] = {
    "ref27": {"D1": 0.000962, "D2": 0.000813, "H": 0.0000773},
    "cnn": {"D1": 0.000526, "D2": 0.000679, "H": 0.000517},
}


# Issue 5's targets for the fraction within 1 mm, per dataset. The paper's own averages over its
# nine cells are 0.986 (Nm) and 0.974 (mixture); its cells range 0.96-0.997.
TABLE_III_TARGETS: Mapping[str, float] = {"nm": 0.98, "mixture": 0.97}


def _pair(pred_m: ArrayLike, true_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred_m, dtype=float)
    t = np.asarray(true_m, dtype=float)
    if p.shape != t.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"pred and true must both be (n, 3); got {p.shape}, {t.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise ValueError("pred/true contain NaN or inf")
    return p, t


def within_threshold(pred_m: ArrayLike, true_m: ArrayLike, threshold_m: float = 1e-3) -> np.ndarray:
    """Per parameter (H, D1, D2): fraction with ``|pred - true| <= threshold_m``; NaN if empty."""
    p, t = _pair(pred_m, true_m)
    if p.shape[0] == 0:
        return np.full(3, np.nan)
    return np.asarray(np.mean(np.abs(p - t) <= threshold_m, axis=0), dtype=float)


def mean_distance(pred_m: ArrayLike, true_m: ArrayLike) -> np.ndarray:
    """Per parameter: mean Euclidean distance |pred - true| [m] (the paper's Dist)."""
    p, t = _pair(pred_m, true_m)
    if p.shape[0] == 0:
        return np.full(3, np.nan)
    return np.asarray(np.mean(np.abs(p - t), axis=0), dtype=float)


def score(pred_m: ArrayLike, true_m: ArrayLike, modes: Sequence[str], threshold_m: float = 1e-3) -> dict[str, Any]:
    """Within-threshold fraction and Dist per mode and overall, as a JSON-ready dict."""
    p, t = _pair(pred_m, true_m)
    m = np.asarray(modes)
    if m.shape != (p.shape[0],):
        raise ValueError("modes must have one entry per prediction")
    out: dict[str, Any] = {}
    for mode in sorted(set(m.tolist())) + ["all"]:
        sel = np.ones(m.size, bool) if mode == "all" else m == mode
        acc = within_threshold(p[sel], t[sel], threshold_m)
        dist = mean_distance(p[sel], t[sel])
        out[mode] = {
            "n": int(sel.sum()),
            "within": {k: float(acc[j]) for j, k in enumerate(PARAMS)},
            "dist_m": {k: float(dist[j]) for j, k in enumerate(PARAMS)},
            "mean_true_m": {k: float(np.mean(t[sel, j])) if sel.any() else float("nan") for j, k in enumerate(PARAMS)},
            "mean_pred_m": {k: float(np.mean(p[sel, j])) if sel.any() else float("nan") for j, k in enumerate(PARAMS)},
        }
    return out


def mean_parameters(values_m: ArrayLike, modes: Sequence[str]) -> dict[str, dict[str, float]]:
    """Mean (H, D1, D2) per mode [m] (Table IV)."""
    v = np.asarray(values_m, dtype=float)
    m = np.asarray(modes)
    return {
        mode: {k: float(np.mean(v[m == mode, j])) for j, k in enumerate(PARAMS)} for mode in sorted(set(m.tolist()))
    }


def table_iii_summary(
    scores: Mapping[str, Any],
    paper: Mapping[str, Mapping[str, float]] | None = None,
    target: float | None = None,
) -> dict[str, Any]:
    """Dataset-level figures of one Table III column, from :func:`score`'s output.

    ``scores``: per mode ``{"n", "within": {param: fraction}}`` (an ``"all"`` entry, if present,
    is not a cell); ``paper``: the paper's cells of the same column, ``{mode: {param:
    fraction}}``; ``target``: the fraction to compare with. Returns the mean of the cells
    (``cell_mean``: what the paper calls its average accuracy), the worst cell (``cell_min``,
    ``cell_min_at`` "mode/param"), the fraction of all (impact, parameter) predictions within the
    threshold (``pooled``: the cells weighted by their impact counts), the number of cells
    (``cells``), the paper's cell mean over the same cells (``paper_cell_mean``, None without
    ``paper``), and with ``target`` the cells below it (``cells_below_target``, "mode/param") and
    whether the cell mean and the worst cell reach it. Cells without impacts are skipped; raises
    ValueError when none is left or a fraction lies outside [0, 1].
    """
    cells: list[tuple[str, float, int]] = []
    for mode, s in scores.items():
        if mode == "all" or int(s.get("n", 0)) <= 0:
            continue
        for k in PARAMS:
            v = float(s["within"][k])
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"scores[{mode!r}].within[{k!r}] = {v}: a fraction lies in [0, 1]")
            cells.append((f"{mode}/{k}", v, int(s["n"])))
    if not cells:
        raise ValueError("scores: no mode with impacts")
    vals = np.array([c[1] for c in cells])
    w = np.array([c[2] for c in cells], dtype=float)
    worst = int(np.argmin(vals))
    out: dict[str, Any] = {
        "cells": len(cells),
        "cell_mean": float(vals.mean()),
        "cell_min": float(vals[worst]),
        "cell_min_at": cells[worst][0],
        "pooled": float(np.sum(vals * w) / np.sum(w)),
        "paper_cell_mean": None,
    }
    if paper is not None:
        pv = [float(paper[c[0].split("/")[0]][c[0].split("/")[1]]) for c in cells]
        out["paper_cell_mean"] = float(np.mean(pv))
    if target is not None:
        out["target"] = float(target)
        out["cells_below_target"] = [c[0] for c in cells if c[1] < target]
        out["cell_mean_meets_target"] = bool(out["cell_mean"] >= target)
        out["every_cell_meets_target"] = bool(out["cell_min"] >= target)
    return out
