"""Gyro indicator (GI): do the encoder pairs agree with the z gyro on the rate of turn?

Reina et al. 2006, Sec. II-B, Eq. 1 and Table II. Each left/right wheel pair gives a
rate of turn omega_Enc,i = (V'_r - V'_l) / b (Eq. 1 with d = V T); the gyro's yaw
rate is the reference. The errors |omega_Enc,i - omega_gyro| for the front, center
and rear pairs go through the Table II fuzzy system after normalisation by
v_ref / b, the yaw-rate error that a speed disagreement of v_ref between the two
sides would cause; so the same break points serve any speed and track width.

Rovers with two pairs (four-wheel skid-steer) or one pair use the reduced tables of
:mod:`monitor.indicators.systems`. Skid-steer rovers give ``effective_track_width_m``
(track inflation) in their config; b is then that width.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import AXLES, RoverConfig
from monitor.fuzzy import compile_system
from monitor.indicators.encoder import FLAG_THRESHOLD, _row
from monitor.indicators.systems import GYRO_RULES, GYRO_RULES_ONE_PAIR, GYRO_RULES_TWO_PAIRS, build_system
from monitor.status import IndicatorStatus, Level

__all__ = ["GyroIndicator"]

FloatArray = npt.NDArray[np.float64]
ERR_CAP = 1e6  # normalised yaw-rate error: far beyond the fuzzy sets' "large" break point


class GyroIndicator:
    """The GI for one rover config. Stateless."""

    name = "gyro"

    def __init__(self, rover: RoverConfig) -> None:
        self.rover = rover
        self.settings = rover.gyro
        pairs: list[tuple[str, int, int, float]] = []
        scale = rover.effective_track_width_m / rover.track_width_m
        for axle in AXLES:
            left, right = rover.wheel("left", axle), rover.wheel("right", axle)
            if left is not None and right is not None:
                b = (left.position_m[1] - right.position_m[1]) * scale
                pairs.append((axle, rover.wheel_index(left.id), rover.wheel_index(right.id), b))
        self.pairs = tuple(p[0] for p in pairs)
        self._left = np.array([p[1] for p in pairs], dtype=np.intp)
        self._right = np.array([p[2] for p in pairs], dtype=np.intp)
        self._b = np.array([p[3] for p in pairs])
        self._radius = np.array([w.radius_m for w in rover.wheels])
        self.applicable = bool(pairs)
        self.not_applicable_reason = "" if pairs else f"rover {rover.name!r} has no left/right wheel pair"
        self._evaluate: Any = None
        if self.applicable:
            rules = {3: GYRO_RULES, 2: GYRO_RULES_TWO_PAIRS, 1: GYRO_RULES_ONE_PAIR}[len(pairs)]
            self._evaluate = compile_system(build_system(self.pairs, rules, self.settings.small, self.settings.large))

    def pair_turn_rates(self, rate_rad_s: FloatArray, steer_rad: FloatArray) -> FloatArray:
        """Eq. 1 per pair from wheel rates: (B, n_wheels) -> (B, n_pairs) [rad/s], CCW positive."""
        v_long = rate_rad_s * self._radius * np.cos(steer_rad)
        return np.asarray((v_long[..., self._right] - v_long[..., self._left]) / self._b, dtype=np.float64)

    def confidences(self, rate_rad_s: FloatArray, steer_rad: FloatArray, yaw_rate_rad_s: FloatArray,
                    commanded_speed_m_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Batch evaluation: rates/steer (B, n_wheels), yaw (B,), command (B,) NaN if unknown.

        Returns confidence (B,), encoder turn rates (B, n_pairs) [rad/s], v_ref (B,) [m/s].
        """
        if not self.applicable:
            raise ValueError(self.not_applicable_reason)
        w_enc = self.pair_turn_rates(rate_rad_s, steer_rad)
        v_long = rate_rad_s * self._radius * np.cos(steer_rad)
        cmd = np.where(np.isnan(commanded_speed_m_s), 0.0, np.abs(commanded_speed_m_s))
        v_ref = np.maximum(np.maximum(cmd, np.mean(np.abs(v_long), axis=-1)), self.settings.min_reference_speed_m_s)
        with np.errstate(over="ignore", invalid="ignore"):
            err = np.abs(w_enc - yaw_rate_rad_s[:, None]) * self._b / v_ref[:, None]
        # a normalised error beyond ERR_CAP is "large" in every rule table; capping it keeps an
        # extreme but finite input (one that overflows the product above) finite for the fuzzy engine
        err = np.minimum(err, ERR_CAP)
        res = self._evaluate({p: err[:, i] for i, p in enumerate(self.pairs)})["confidence"]
        return np.clip(np.asarray(res, dtype=np.float64), 0.0, 1.0), w_enc, v_ref

    def status_from(self, i: int, conf: FloatArray, w_enc: FloatArray, v_ref: FloatArray, yaw: FloatArray,
                    stamp_s: float | None) -> IndicatorStatus:
        values = {f"w_enc_{p}_rad_s": float(w_enc[i, j]) for j, p in enumerate(self.pairs)}
        values["w_gyro_rad_s"] = float(yaw[i])
        values["v_ref_m_s"] = float(v_ref[i])
        c = float(conf[i])
        return IndicatorStatus(name=self.name, level=Level.OK, confidence=c, flag=c > FLAG_THRESHOLD,
                               stamp_s=stamp_s, values=values)

    def evaluate(self, rate_rad_s: FloatArray, steer_rad: FloatArray, yaw_rate_rad_s: float,
                 commanded_speed_m_s: float | None = None, stamp_s: float | None = None) -> IndicatorStatus:
        """GI status for one sample (wheel arrays in rover wheel order, gyro z in rad/s)."""
        if not self.applicable:
            return IndicatorStatus.unusable(self.name, Level.NOT_APPLICABLE, self.not_applicable_reason, stamp_s)
        n = len(self.rover.wheels)
        rate, steer = _row(rate_rad_s, "rate_rad_s", n), _row(steer_rad, "steer_rad", n)
        yaw = np.array([float(yaw_rate_rad_s)])
        if not np.isfinite(yaw[0]):
            raise ValueError("yaw_rate_rad_s: non-finite value (NaN or inf)")
        cmd = np.array([np.nan if commanded_speed_m_s is None else float(commanded_speed_m_s)])
        conf, w_enc, v_ref = self.confidences(rate, steer, yaw, cmd)
        return self.status_from(0, conf, w_enc, v_ref, yaw, stamp_s)
