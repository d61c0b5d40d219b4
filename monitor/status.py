"""The status model shared by every estimator, the daemon and the evaluator.

Modelled on ROS diagnostics: each estimate carries a :class:`Level`, a reason, and
the values it used. "No data" is visibly STALE, a bad input ERROR, a rover that
lacks the sensors an estimator needs NOT_APPLICABLE; none of them is ever reported
as a confident "gripping".
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Level", "IndicatorStatus", "worst_level"]


class Level(enum.IntEnum):
    """Health of an estimate, ordered from best to worst (NOT_APPLICABLE sorts apart)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3
    NOT_APPLICABLE = 4

    @property
    def usable(self) -> bool:
        """True when the estimate may be acted upon (OK or WARN)."""
        return self in (Level.OK, Level.WARN)


def worst_level(levels: Iterable[Level]) -> Level:
    """Worst of the applicable levels (ERROR/STALE beat WARN beat OK); NOT_APPLICABLE if none apply."""
    applicable = [lv for lv in levels if lv is not Level.NOT_APPLICABLE]
    return max(applicable) if applicable else Level.NOT_APPLICABLE


@dataclass(frozen=True)
class IndicatorStatus:
    """One indicator's verdict at one instant.

    ``confidence`` (0-1, confidence that all-wheel slippage occurs) and ``flag``
    are ``None`` unless the level is usable; ``values`` holds the inputs the
    indicator used (SI units, names with units), for logs and plots.
    """

    name: str
    level: Level
    confidence: float | None
    flag: bool | None
    reason: str = ""
    stamp_s: float | None = None
    values: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.level.usable:
            if self.confidence is None or not math.isfinite(self.confidence) or not 0.0 <= self.confidence <= 1.0:
                raise ValueError(f"{self.name}: usable status needs a confidence in [0, 1], got {self.confidence}")
            if self.flag is None:
                raise ValueError(f"{self.name}: usable status needs a flag")
        elif self.confidence is not None or self.flag is not None:
            raise ValueError(f"{self.name}: a {self.level.name} status carries no confidence or flag")

    @classmethod
    def unusable(cls, name: str, level: Level, reason: str, stamp_s: float | None = None,
                 values: Mapping[str, float] | None = None) -> IndicatorStatus:
        return cls(name=name, level=level, confidence=None, flag=None, reason=reason, stamp_s=stamp_s,
                   values=dict(values or {}))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "level": self.level.name,
            "confidence": self.confidence,
            "flag": self.flag,
            "reason": self.reason,
            "stamp_s": self.stamp_s,
            "values": {k: (v if math.isfinite(v) else None) for k, v in self.values.items()},
        }
