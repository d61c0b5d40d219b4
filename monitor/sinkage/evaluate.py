"""Scoring the VSE on a directory of images with ground truth (pure scoring + table rendering).

A test set is a directory of ``NAME.png`` (or .jpg) images, each with ``NAME.toml``
(calibration) and ``NAME.json`` (ground truth: ``sinkage_m``, ``entry_angle_rad``,
``exit_angle_rad``, ``radius_m`` and optionally ``conditions``), as written by
``slipmon sim wheel-images``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FrameResult",
    "GroupScore",
    "score_frames",
    "score_by_confidence",
    "evaluate_directory",
    "format_table",
    "format_confidence_table",
    "TARGET_WORST_PCT_R",
]

TARGET_WORST_PCT_R = 8.0
"""Issue 4 target for the worst error, % of R; a frame "passes" when usable and within it."""


@dataclass(frozen=True)
class FrameResult:
    """One frame: truth, estimate and the conditions it was made under."""

    name: str
    radius_m: float
    true_sinkage_m: float
    level: str
    sinkage_m: float | None
    paper_sinkage_m: float | None
    true_exit_angle_rad: float | None = None
    exit_angle_rad: float | None = None
    conditions: dict[str, Any] = field(default_factory=dict)
    confidence: float = 0.0
    reason: str = ""

    @property
    def usable(self) -> bool:
        return self.level in ("OK", "WARN") and self.sinkage_m is not None

    @property
    def error_pct_r(self) -> float | None:
        """|estimated - true| sinkage as a percentage of R (None unless usable)."""
        if not self.usable or self.sinkage_m is None:
            return None
        return 100.0 * abs(self.sinkage_m - self.true_sinkage_m) / self.radius_m

    @property
    def paper_error_pct_r(self) -> float | None:
        if self.paper_sinkage_m is None:
            return None
        return 100.0 * abs(self.paper_sinkage_m - self.true_sinkage_m) / self.radius_m


@dataclass(frozen=True)
class GroupScore:
    """Errors over a group of frames, in % of R (NaN where no frame was usable)."""

    group: str
    n: int
    n_usable: int
    n_ok: int
    mean_pct_r: float
    worst_pct_r: float
    mean_ok_pct_r: float
    worst_ok_pct_r: float
    paper_n: int
    paper_mean_pct_r: float
    paper_worst_pct_r: float
    exit_mean_deg: float
    n_refused: int = 0
    n_pass: int = 0

    @property
    def pass_fraction(self) -> float:
        """Frames usable and within the 8 % R target, as a fraction of all frames (refusals fail)."""
        return self.n_pass / self.n if self.n else float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["pass_fraction"] = self.pass_fraction
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _stats(v: Sequence[float]) -> tuple[float, float]:
    if not v:
        return float("nan"), float("nan")
    a = np.asarray(v, dtype=float)
    return float(a.mean()), float(a.max())


def _score(group: str, frames: Sequence[FrameResult]) -> GroupScore:
    errs = [e for f in frames if (e := f.error_pct_r) is not None]
    ok = [e for f in frames if f.level == "OK" and (e := f.error_pct_r) is not None]
    paper = [e for f in frames if (e := f.paper_error_pct_r) is not None]
    exits = [
        abs(math.degrees(f.exit_angle_rad - f.true_exit_angle_rad))
        for f in frames
        if f.usable and f.exit_angle_rad is not None and f.true_exit_angle_rad is not None
    ]
    m, w = _stats(errs)
    mo, wo = _stats(ok)
    pm, pw = _stats(paper)
    return GroupScore(
        group,
        len(frames),
        len(errs),
        len(ok),
        m,
        w,
        mo,
        wo,
        len(paper),
        pm,
        pw,
        float(np.mean(exits)) if exits else float("nan"),
        n_refused=sum(1 for f in frames if not f.usable),
        n_pass=sum(1 for e in errs if e <= TARGET_WORST_PCT_R),
    )


def score_frames(
    frames: Sequence[FrameResult], by: Iterable[str] = ("lighting", "rocks", "blur", "geometry")
) -> list[GroupScore]:
    """Overall score, then one per value of each condition in ``by``."""
    out = [_score("all", frames)]
    for key in by:
        values = sorted(
            {str(f.conditions.get(key)) for f in frames if key in f.conditions},
            key=lambda s: (-float(s), s) if _isnum(s) else (0.0, s),
        )
        for val in values:
            out.append(_score(f"{key}={val}", [f for f in frames if str(f.conditions.get(key)) == val]))
    return out


def score_by_confidence(
    frames: Sequence[FrameResult], edges: Sequence[float] = (0.0, 0.25, 0.4, 0.6, 0.8, 1.01)
) -> list[GroupScore]:
    """Scores of the usable frames binned by the estimator's confidence (does it predict the error?)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = [f for f in frames if f.usable and lo <= f.confidence < hi]
        out.append(_score(f"confidence [{lo:.2f}, {min(hi, 1.0):.2f}{')' if hi <= 1.0 else ']'}", sel))
    return out


def _isnum(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def evaluate_directory(directory: str | Path, method: str | None = None) -> list[FrameResult]:
    """Run the estimator on every image of a test-set directory; returns per-frame results.

    Raises
    ------
    OSError / ValueError
        If the directory holds no scorable image, or a calibration or truth file is invalid.
    """
    import cv2

    from monitor.sinkage.calibration import load_calibration
    from monitor.sinkage.estimator import VisualSinkageEstimator

    d = Path(directory)
    if not d.is_dir():
        raise OSError(f"not a directory: {d}")
    images = sorted(p for p in d.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    results = []
    for img_path in images:
        truth_path, calib_path = img_path.with_suffix(".json"), img_path.with_suffix(".toml")
        if not truth_path.is_file() or not calib_path.is_file():
            continue
        try:
            truth = json.loads(truth_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{truth_path}: invalid JSON: {e}") from e
        for key in ("sinkage_m", "radius_m"):
            if not isinstance(truth.get(key), (int, float)):
                raise ValueError(f"{truth_path}: {key}: missing or not a number")
        calib = load_calibration(calib_path)
        if method is not None:
            calib = calib.with_settings(method=method)
        est = VisualSinkageEstimator(calib)
        img = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        res = est.analyse(img, compare_paper=True)[0] if img is not None else None
        paper = res.values.get("paper_sinkage_m") if res is not None else None
        results.append(
            FrameResult(
                name=img_path.name,
                radius_m=float(truth["radius_m"]),
                true_sinkage_m=float(truth["sinkage_m"]),
                level=res.level.name if res is not None else "ERROR",
                sinkage_m=res.sinkage_m if res is not None else None,
                paper_sinkage_m=paper,
                true_exit_angle_rad=truth.get("exit_angle_rad"),
                exit_angle_rad=res.exit_angle_rad if res is not None else None,
                conditions=dict(truth.get("conditions", {})),
                confidence=float(res.confidence) if res is not None else 0.0,
                reason=res.reason if res is not None else "cannot read image",
            )
        )
    if not results:
        raise OSError(f"{d}: no image with a .toml calibration and a .json ground truth next to it")
    return results


def format_table(scores: Sequence[GroupScore]) -> str:
    """Markdown table of the scores (errors in % of R)."""

    def f(x: float) -> str:
        return "-" if not math.isfinite(x) else f"{x:.2f}"

    lines = [
        "| group | frames | usable (OK+WARN) | OK | refused (ERROR) | mean err %R (usable) | worst %R (usable) "
        "| mean %R (OK) | worst %R (OK) | pass: usable and <= 8 %R, of all | paper method mean %R "
        "| paper worst %R | exit angle err deg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in scores:
        pf = "-" if not math.isfinite(s.pass_fraction) else f"{100 * s.pass_fraction:.0f} %"
        lines.append(
            f"| {s.group} | {s.n} | {s.n_usable} | {s.n_ok} | {s.n_refused} | {f(s.mean_pct_r)} "
            f"| {f(s.worst_pct_r)} | {f(s.mean_ok_pct_r)} | {f(s.worst_ok_pct_r)} | {pf} "
            f"| {f(s.paper_mean_pct_r)} | {f(s.paper_worst_pct_r)} | {f(s.exit_mean_deg)} |"
        )
    return "\n".join(lines)


def format_confidence_table(scores: Sequence[GroupScore]) -> str:
    """Markdown table of :func:`score_by_confidence` (usable frames per confidence bin)."""

    def f(x: float) -> str:
        return "-" if not math.isfinite(x) else f"{x:.2f}"

    lines = ["| confidence | usable frames | mean err %R | worst %R |", "|---|---|---|---|"]
    for s in scores:
        lines.append(f"| {s.group.removeprefix('confidence ')} | {s.n} | {f(s.mean_pct_r)} | {f(s.worst_pct_r)} |")
    return "\n".join(lines)
