"""Encoder indicator (EI): do the three wheels of a side agree on the longitudinal speed?

Reina et al. 2006, Sec. II-A and Table I. On a rigid body the longitudinal velocity
component V' = V cos(phi) is the same for every wheel of one side, whatever the
steering; unequal V' on a side means some wheels slip. Per side, the differences
front-center, front-rear and center-rear, normalised by the reference speed
(see :meth:`EncoderIndicator.reference_speed`), go through the Table I fuzzy
system; a side flags when its confidence exceeds 0.5, and the EI's AWS condition
holds when both sides flag (confidence = min of the two sides, the fuzzy AND).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import SIDES, RoverConfig
from monitor.fuzzy import compile_system
from monitor.indicators.systems import ENCODER_RULES, build_system
from monitor.status import IndicatorStatus, Level

__all__ = ["EncoderIndicator", "EI_INPUTS"]

FloatArray = npt.NDArray[np.float64]
EI_INPUTS = ("front_center", "front_rear", "center_rear")
FLAG_THRESHOLD = 0.5


class EncoderIndicator:
    """The EI for one rover config. Stateless: each call sees one sample (or a batch)."""

    name = "encoder"

    def __init__(self, rover: RoverConfig) -> None:
        self.rover = rover
        self.settings = rover.encoder
        self._side_idx: dict[str, tuple[int, int, int]] = {}
        missing = []
        for side in SIDES:
            idx = []
            for axle in ("front", "center", "rear"):
                w = rover.wheel(side, axle)
                if w is None:
                    missing.append(f"{side} {axle}")
                else:
                    idx.append(rover.wheel_index(w.id))
            if len(idx) == 3:
                self._side_idx[side] = (idx[0], idx[1], idx[2])
        self.applicable = not missing
        self.not_applicable_reason = (
            "" if self.applicable
            else f"needs front, center and rear wheels on both sides; rover {rover.name!r} lacks {', '.join(missing)}")
        self._radius = np.array([w.radius_m for w in rover.wheels])
        self._evaluate: Any = None
        if self.applicable:
            self._evaluate = compile_system(build_system(EI_INPUTS, ENCODER_RULES, self.settings.small,
                                                         self.settings.large))

    # ------------------------------------------------------------------ pure pieces

    def longitudinal_speeds(self, rate_rad_s: FloatArray, steer_rad: FloatArray) -> FloatArray:
        """V' = (omega R) cos(phi) per wheel; arrays (..., n_wheels) in, same shape out [m/s]."""
        return np.asarray(rate_rad_s * self._radius * np.cos(steer_rad), dtype=np.float64)

    def reference_speed(self, v_long: FloatArray, commanded_speed_m_s: FloatArray) -> FloatArray:
        """v_ref = max(|commanded speed|, mean |V'|, floor): the speed the break points scale with.

        Using the larger of command and measurement keeps the normalisation meaningful
        when no command is known (NaN) and when the wheels spin faster than commanded.
        """
        mean_v = np.mean(np.abs(v_long), axis=-1)
        cmd = np.where(np.isnan(commanded_speed_m_s), 0.0, np.abs(commanded_speed_m_s))
        return np.maximum(np.maximum(cmd, mean_v), self.settings.min_reference_speed_m_s)

    def side_differences(self, v_long: FloatArray) -> dict[str, FloatArray]:
        """|dV'| per side: arrays (..., 2) for (left, right), keyed by EI input name [m/s]."""
        out = {}
        for key, (a, b) in zip(EI_INPUTS, ((0, 1), (0, 2), (1, 2)), strict=True):
            cols = [np.abs(v_long[..., self._side_idx[s][a]] - v_long[..., self._side_idx[s][b]]) for s in SIDES]
            out[key] = np.stack(cols, axis=-1)
        return out

    def confidences(self, rate_rad_s: FloatArray, steer_rad: FloatArray,
                    commanded_speed_m_s: FloatArray) -> tuple[FloatArray, FloatArray, dict[str, FloatArray]]:
        """Batch evaluation.

        Parameters
        ----------
        rate_rad_s, steer_rad : ndarray, shape (B, n_wheels)
        commanded_speed_m_s : ndarray, shape (B,), NaN where unknown

        Returns
        -------
        confidence : (B,) min over sides; side_confidence : (B, 2) left, right;
        differences : |dV'| per input, each (B, 2) [m/s], plus ``v_ref_m_s`` (B,).
        """
        if not self.applicable:
            raise ValueError(self.not_applicable_reason)
        v_long = self.longitudinal_speeds(rate_rad_s, steer_rad)
        v_ref = self.reference_speed(v_long, commanded_speed_m_s)
        diffs = self.side_differences(v_long)
        res = self._evaluate({k: d / v_ref[:, None] for k, d in diffs.items()})["confidence"]
        side_conf = np.clip(np.asarray(res, dtype=np.float64), 0.0, 1.0)
        diffs["v_ref_m_s"] = v_ref
        return np.min(side_conf, axis=-1), side_conf, diffs

    # ------------------------------------------------------------------ one sample

    def status_from(self, i: int, conf: FloatArray, side_conf: FloatArray, diffs: dict[str, FloatArray],
                    stamp_s: float | None) -> IndicatorStatus:
        """The status of row ``i`` of a :meth:`confidences` result."""
        values: dict[str, float] = {"v_ref_m_s": float(diffs["v_ref_m_s"][i])}
        for k in EI_INPUTS:
            for j, side in enumerate(SIDES):
                values[f"dv_{k}_{side}_m_s"] = float(diffs[k][i, j])
        for j, side in enumerate(SIDES):
            values[f"confidence_{side}"] = float(side_conf[i, j])
        c = float(conf[i])
        flags = side_conf[i] > FLAG_THRESHOLD
        return IndicatorStatus(name=self.name, level=Level.OK, confidence=c, flag=bool(np.all(flags)),
                               reason="", stamp_s=stamp_s, values=values)

    def evaluate(self, rate_rad_s: FloatArray, steer_rad: FloatArray, commanded_speed_m_s: float | None = None,
                 stamp_s: float | None = None) -> IndicatorStatus:
        """EI status for one sample: wheel rates and steering angles in rover wheel order."""
        if not self.applicable:
            return IndicatorStatus.unusable(self.name, Level.NOT_APPLICABLE, self.not_applicable_reason, stamp_s)
        rate = _row(rate_rad_s, "rate_rad_s", len(self.rover.wheels))
        steer = _row(steer_rad, "steer_rad", len(self.rover.wheels))
        cmd = np.array([np.nan if commanded_speed_m_s is None else float(commanded_speed_m_s)])
        if not np.all(np.isfinite(cmd[~np.isnan(cmd)])):
            raise ValueError("commanded_speed_m_s: non-finite value")
        conf, side_conf, diffs = self.confidences(rate, steer, cmd)
        return self.status_from(0, conf, side_conf, diffs, stamp_s)


def _row(values: Any, name: str, n: int) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} values (one per wheel), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite value (NaN or inf)")
    return a[None, :]
