"""Pure scoring of indicator flags and estimates against ground truth (arrays in, dataclasses out).

Definitions (docs/accuracy.md, docs/logs.md):

* every evaluation instant k (one per wheel-state message) stands for the time until the
  next one, ``w_k = t_{k+1} - t_k`` (the last one gets the median step), so percentages are
  percentages of *time*, as in the paper, even when the sample rate is irregular;
* **correct %** (the paper's "correct" figure) = time with flag raised AND ground-truth AWS,
  over the ground-truth-AWS time;
* **false-positive %** = time with flag raised while there is no AWS, over the no-AWS time
  (also given over the whole time, ``false_positive_of_all_pct``, since the paper does not
  say which denominator it uses);
* an UNKNOWN verdict (flag ``None``, NaN here) is never counted as a raised flag; its share
  of the time is reported as ``unknown_pct``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "FlagScore",
    "ErrorStats",
    "sample_weights",
    "score_flags",
    "error_stats",
    "flag_rate",
    "hold_last",
]

FloatArray = npt.NDArray[np.float64]


def _nan_to_none(v: float) -> float | None:
    return None if not math.isfinite(v) else v


@dataclass(frozen=True)
class FlagScore:
    """One flag series scored against the ground-truth AWS flag (percentages of time)."""

    name: str
    correct_pct: float | None  # None when there is no AWS time at all
    false_positive_pct: float | None  # None when there is no non-AWS time
    false_positive_of_all_pct: float
    unknown_pct: float
    flagged_pct: float
    aws_time_s: float
    no_aws_time_s: float
    samples: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ErrorStats:
    """Errors of an estimate against truth (estimate - truth), over the finite pairs."""

    name: str
    mean_abs: float | None
    worst_abs: float | None
    rmse: float | None
    bias: float | None
    samples: int
    unit: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sample_weights(t_s: npt.ArrayLike) -> FloatArray:
    """Time each sample stands for [s]: the gap to the next sample; the last gets the median gap.

    Gaps longer than 10 x the median (dropouts) are capped at the median so that a pause in
    the log does not inflate one sample.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t_s: expected a 1-D array, got shape {t.shape}")
    if t.size == 0:
        return np.zeros(0)
    if t.size == 1:
        return np.ones(1)
    d = np.diff(t)
    if np.any(d < 0) or not np.all(np.isfinite(d)):
        raise ValueError("t_s: times must be finite and non-decreasing")
    med = float(np.median(d)) if np.any(d > 0) else 1.0
    d = np.where(d > 10 * med, med, d)
    return np.append(d, med)


def score_flags(name: str, flag: npt.ArrayLike, truth: npt.ArrayLike, weights: npt.ArrayLike) -> FlagScore:
    """Score one flag series.

    Parameters
    ----------
    flag : ndarray, shape (N,), 1.0 raised, 0.0 lowered, NaN unknown.
    truth : ndarray, shape (N,), bool, ground-truth AWS.
    weights : ndarray, shape (N,), seconds each sample stands for (:func:`sample_weights`).
    """
    f = np.asarray(flag, dtype=np.float64)
    g = np.asarray(truth, dtype=bool)
    w = np.asarray(weights, dtype=np.float64)
    if not (f.shape == g.shape == w.shape) or f.ndim != 1:
        raise ValueError(
            f"{name}: flag, truth and weights must be 1-D of one length, got {f.shape}, {g.shape}, {w.shape}"
        )
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"{name}: weights must be finite and >= 0")
    raised = f == 1.0
    unknown = np.isnan(f)
    t_all = float(w.sum())
    t_aws = float(w[g].sum())
    t_no = float(w[~g].sum())
    tp = float(w[raised & g].sum())
    fp = float(w[raised & ~g].sum())
    return FlagScore(
        name=name,
        correct_pct=100.0 * tp / t_aws if t_aws > 0 else None,
        false_positive_pct=100.0 * fp / t_no if t_no > 0 else None,
        false_positive_of_all_pct=100.0 * fp / t_all if t_all > 0 else 0.0,
        unknown_pct=100.0 * float(w[unknown].sum()) / t_all if t_all > 0 else 0.0,
        flagged_pct=100.0 * float(w[raised].sum()) / t_all if t_all > 0 else 0.0,
        aws_time_s=t_aws,
        no_aws_time_s=t_no,
        samples=int(f.size),
    )


def flag_rate(flag: npt.ArrayLike, weights: npt.ArrayLike) -> tuple[float, float]:
    """(raised %, unknown %) of the time, for logs without ground truth."""
    f = np.asarray(flag, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    tot = float(w.sum())
    if tot <= 0:
        return 0.0, 0.0
    return 100.0 * float(w[f == 1.0].sum()) / tot, 100.0 * float(w[np.isnan(f)].sum()) / tot


def error_stats(name: str, estimate: npt.ArrayLike, truth: npt.ArrayLike, unit: str = "") -> ErrorStats:
    """Mean/worst absolute error, RMSE and bias of ``estimate - truth`` over finite pairs (any shape)."""
    e = np.asarray(estimate, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    if e.shape != t.shape:
        raise ValueError(f"{name}: estimate and truth shapes differ: {e.shape} vs {t.shape}")
    ok = np.isfinite(e) & np.isfinite(t)
    n = int(ok.sum())
    if n == 0:
        return ErrorStats(name, None, None, None, None, 0, unit)
    d = (e - t)[ok]
    return ErrorStats(
        name,
        float(np.mean(np.abs(d))),
        float(np.max(np.abs(d))),
        float(np.sqrt(np.mean(d * d))),
        float(np.mean(d)),
        n,
        unit,
    )


def hold_last(
    t_query: npt.ArrayLike, t_src: npt.ArrayLike, values: npt.ArrayLike, max_age_s: float
) -> tuple[npt.NDArray[Any], npt.NDArray[np.bool_]]:
    """Zero-order hold: the latest source value at or before each query time.

    Returns ``(values_at_query, valid)``; ``valid`` is False where no source sample is at most
    ``max_age_s`` old (the value there is the first source value, to be ignored).
    """
    tq = np.asarray(t_query, dtype=np.float64)
    ts = np.asarray(t_src, dtype=np.float64)
    v = np.asarray(values)
    if ts.size == 0:
        return np.zeros((tq.size,) + v.shape[1:], dtype=v.dtype), np.zeros(tq.size, dtype=bool)
    i = np.searchsorted(ts, tq + 1e-9, side="right") - 1
    valid = i >= 0
    ic = np.clip(i, 0, ts.size - 1)
    valid &= (tq - ts[ic]) <= max_age_s
    return v[ic], valid
