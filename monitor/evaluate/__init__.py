"""Scoring indicators against ground-truth logs: pure scoring, replay, report rendering, CLI."""

from monitor.evaluate.scoring import (
    ErrorStats,
    FlagScore,
    error_stats,
    flag_rate,
    sample_weights,
    score_flags,
)

__all__ = ["ErrorStats", "FlagScore", "error_stats", "flag_rate", "sample_weights", "score_flags"]
