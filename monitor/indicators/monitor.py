"""The AWS monitor: latest sensor state -> the three indicators -> the OR-fused AWS flag.

:class:`AwsMonitor` is the one object the daemon, the log replay and the evaluator
use. It keeps the latest wheel states, IMU sample and drive command, turns encoder
counts into wheel rates (:class:`~monitor.indicators.filters.WheelRateFilter`),
decides which inputs are fresh, runs the indicators and fuses their flags:

* an indicator whose inputs are missing or older than twice their period is STALE;
* the published flag is the logical OR of the usable indicators' flags (Reina et
  al. 2006): SLIPPING if any usable indicator flags; GRIPPING only when every
  applicable indicator is usable and none flags; otherwise UNKNOWN (never a
  "gripping" made of missing data);
* the fused confidence is the max of the usable confidences (fuzzy OR), smoothed by
  a Kalman filter.

Nothing here reads a clock: ``evaluate(now_s)`` takes the time. ``replay()`` runs
a whole message sequence with the fuzzy systems evaluated in one batch, and gives
exactly what the same sequence through ``update_*`` / ``evaluate`` gives.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
from monitor.indicators.current import CurrentIndicator
from monitor.indicators.encoder import EncoderIndicator
from monitor.indicators.filters import ConfidenceSmoother, WheelRateFilter
from monitor.indicators.gyro import GyroIndicator
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates
from monitor.status import IndicatorStatus, Level, worst_level

__all__ = ["AwsMonitor", "AwsStatus", "STATES", "STALE_FACTOR"]

FloatArray = npt.NDArray[np.float64]
STATES = ("SLIPPING", "GRIPPING", "UNKNOWN")
STALE_FACTOR = 2.0  # an input older than this many expected periods is stale
INDICATOR_NAMES = ("encoder", "gyro", "current")


@dataclass(frozen=True)
class AwsStatus:
    """The fused all-wheel-slippage verdict at one instant."""

    stamp_s: float
    state: str                                  # "SLIPPING" | "GRIPPING" | "UNKNOWN"
    flag: bool | None                           # OR of the usable indicators' flags; None when UNKNOWN
    confidence: float | None                    # max of the usable confidences; None when UNKNOWN
    smoothed_confidence: float | None
    level: Level                                # worst level of the applicable indicators
    indicators: Mapping[str, IndicatorStatus]
    reason: str = ""

    def to_dict(self, values: bool = True) -> dict[str, Any]:
        """JSON form; ``values=False`` leaves out each indicator's input values (the AWS topic)."""
        inds = {k: v.to_dict() for k, v in self.indicators.items()}
        if not values:
            for d in inds.values():
                d.pop("values")
        return {
            "stamp_s": self.stamp_s,
            "state": self.state,
            "flag": self.flag,
            "confidence": self.confidence,
            "smoothed_confidence": self.smoothed_confidence,
            "level": self.level.name,
            "reason": self.reason,
            "indicators": inds,
        }


@dataclass
class _Snapshot:
    """What the indicators see at one evaluation (one row of a batch)."""

    stamp_s: float
    rates: FloatArray | None = None       # (n_wheels,) or None if unusable
    steer: FloatArray | None = None
    rates_reason: str = ""
    rates_level: Level = Level.OK
    yaw: float | None = None
    gyro_reason: str = ""
    pitch: float | None = None
    roll: float = 0.0
    pitch_source: str = ""
    currents: FloatArray | None = None    # (n_motors,) in rover motor order
    currents_reason: str = ""
    cmd_speed: float = math.nan


@dataclass
class Counters:
    accepted: dict[str, int] = field(default_factory=lambda: {"wheels": 0, "imu": 0, "cmd": 0})
    rejected: dict[str, int] = field(default_factory=lambda: {"wheels": 0, "imu": 0, "cmd": 0})
    out_of_order: dict[str, int] = field(default_factory=lambda: {"wheels": 0, "imu": 0, "cmd": 0})
    duplicate: dict[str, int] = field(default_factory=lambda: {"wheels": 0, "imu": 0, "cmd": 0})

    def to_dict(self) -> dict[str, dict[str, int]]:
        return {"accepted": dict(self.accepted), "rejected": dict(self.rejected),
                "out_of_order": dict(self.out_of_order), "duplicate": dict(self.duplicate)}


class AwsMonitor:
    """Stateful AWS monitor for one rover on one soil (see module docstring)."""

    def __init__(self, rover: RoverConfig, soil: SoilConfig) -> None:
        self.rover = rover
        self.soil = soil
        self.encoder = EncoderIndicator(rover)
        self.gyro = GyroIndicator(rover)
        self.current = CurrentIndicator(rover, soil)
        self.counters = Counters()
        sm = rover.smoothing
        self._rate_filter = WheelRateFilter(len(rover.wheels), sm.encoder_angle_var_rad2, sm.encoder_accel_var_rad2_s4)
        self._smoother = ConfidenceSmoother(sm.confidence_process_var_per_s, sm.confidence_measurement_var)
        self._counts_to_rad = np.array([2.0 * math.pi / w.encoder_counts_per_rev for w in rover.wheels])
        self._wheel_order = rover.wheel_ids
        self._motor_order = rover.motor_ids
        self._wheels: WheelStates | None = None
        self._wheel_rates: FloatArray | None = None   # rover order
        self._wheel_steer: FloatArray | None = None
        self._wheel_currents: FloatArray | None = None
        self._rates_from_counts = False
        self._imu: ImuSample | None = None
        self._cmd: DriveCommand | None = None
        self._last_status: AwsStatus | None = None

    def reset(self) -> None:
        """Forget all inputs and filter state (a data source restarted); counters are kept."""
        sm = self.rover.smoothing
        self._rate_filter = WheelRateFilter(len(self.rover.wheels), sm.encoder_angle_var_rad2,
                                            sm.encoder_accel_var_rad2_s4)
        self._smoother = ConfidenceSmoother(sm.confidence_process_var_per_s, sm.confidence_measurement_var)
        self._wheels = None
        self._wheel_rates = self._wheel_steer = self._wheel_currents = None
        self._rates_from_counts = False
        self._imu = None
        self._cmd = None
        self._last_status = None

    # ------------------------------------------------------------------ inputs

    def _check_order(self, kind: str, stamp: float, last: float | None) -> bool:
        if last is not None and stamp <= last:
            if stamp == last:
                self.counters.duplicate[kind] += 1
            else:
                self.counters.out_of_order[kind] += 1
            return False
        return True

    def _permutation(self, ids: tuple[str, ...], expected: tuple[str, ...], what: str) -> npt.NDArray[np.intp]:
        if ids == expected:
            return np.arange(len(ids))
        unknown = [i for i in ids if i not in expected]
        if unknown:
            raise MessageError(f"wheels.{what}: unknown id(s) {', '.join(unknown)}; rover "
                               f"{self.rover.name!r} has {', '.join(expected)}")
        missing = [i for i in expected if i not in ids]
        if missing:
            raise MessageError(f"wheels.{what}: missing id(s) {', '.join(missing)}")
        return np.array([ids.index(i) for i in expected], dtype=np.intp)

    def update_wheels(self, msg: WheelStates) -> bool:
        """Take one wheel-state sample. Returns False (and counts) if it is older than the last one.

        Raises :class:`~monitor.messages.MessageError` (counted as rejected) when its
        wheel or motor ids do not match the rover config.
        """
        try:
            perm = self._permutation(msg.wheel_ids, self._wheel_order, "wheel_ids")
            currents = None
            if msg.current_a is not None:
                mperm = self._permutation(msg.motor_ids, self._motor_order, "motor_ids")
                currents = msg.current_a[mperm]
        except MessageError:
            self.counters.rejected["wheels"] += 1
            raise
        if not self._check_order("wheels", msg.stamp_s, self._wheels.stamp_s if self._wheels else None):
            return False
        steer = msg.steer_rad[perm]
        if msg.rate_rad_s is not None:
            rates = msg.rate_rad_s[perm]
            self._rates_from_counts = False
        else:
            assert msg.counts is not None  # WheelStates guarantees one of them
            self._rate_filter.update(msg.stamp_s, msg.counts[perm] * self._counts_to_rad)
            rates = self._rate_filter.rate_rad_s
            self._rates_from_counts = True
        self._wheels = msg
        self._wheel_rates, self._wheel_steer, self._wheel_currents = rates, steer, currents
        self.counters.accepted["wheels"] += 1
        return True

    def update_imu(self, msg: ImuSample) -> bool:
        if not self._check_order("imu", msg.stamp_s, self._imu.stamp_s if self._imu else None):
            return False
        self._imu = msg
        self.counters.accepted["imu"] += 1
        return True

    def update_command(self, msg: DriveCommand) -> bool:
        if not self._check_order("cmd", msg.stamp_s, self._cmd.stamp_s if self._cmd else None):
            return False
        self._cmd = msg
        self.counters.accepted["cmd"] += 1
        return True

    def update(self, msg: WheelStates | ImuSample | DriveCommand) -> bool:
        if isinstance(msg, WheelStates):
            return self.update_wheels(msg)
        if isinstance(msg, ImuSample):
            return self.update_imu(msg)
        if isinstance(msg, DriveCommand):
            return self.update_command(msg)
        raise TypeError(f"unsupported message type {type(msg).__name__}")

    # ------------------------------------------------------------------ evaluation

    def _snapshot(self, now_s: float) -> _Snapshot:
        snap = _Snapshot(stamp_s=now_s)
        wheel_max_age = STALE_FACTOR * self.rover.sample_period_s
        imu_max_age = STALE_FACTOR * self.rover.imu_sample_period_s
        w = self._wheels
        if w is None:
            snap.rates_reason = snap.currents_reason = "no wheel states received"
            snap.rates_level = Level.STALE
        elif now_s - w.stamp_s > wheel_max_age:
            snap.rates_reason = snap.currents_reason = (
                f"wheel states stale: {now_s - w.stamp_s:.3f} s old (limit {wheel_max_age:.3f} s)")
            snap.rates_level = Level.STALE
        else:
            if self._rates_from_counts and not self._rate_filter.ready:
                snap.rates_reason = "encoder rate filter settling after (re)start"
                snap.rates_level = Level.STALE
            else:
                snap.rates, snap.steer = self._wheel_rates, self._wheel_steer
            if self._wheel_currents is None:
                snap.currents_reason = "wheel states carry no motor currents"
            else:
                snap.currents = self._wheel_currents
        imu = self._imu
        if imu is None:
            snap.gyro_reason = "no IMU samples received"
        elif now_s - imu.stamp_s > imu_max_age:
            snap.gyro_reason = f"IMU stale: {now_s - imu.stamp_s:.3f} s old (limit {imu_max_age:.3f} s)"
        else:
            snap.yaw = imu.yaw_rate_rad_s
            if imu.pitch_rad is not None:
                snap.pitch, snap.roll, snap.pitch_source = imu.pitch_rad, imu.roll_rad or 0.0, "imu attitude"
            elif imu.accel_m_s2 is not None and np.linalg.norm(imu.accel_m_s2) > 0:
                ax, ay, az = imu.accel_m_s2
                snap.pitch = math.atan2(ax, math.hypot(ay, az))
                snap.roll = math.atan2(ay, az)
                snap.pitch_source = "accelerometer"
        if self._cmd is not None:
            snap.cmd_speed = self._cmd.speed_m_s
        return snap

    def _indicator_statuses(self, snaps: list[_Snapshot]) -> list[dict[str, IndicatorStatus]]:
        """All three indicators for a batch of snapshots, the fuzzy systems run once per batch."""
        out: list[dict[str, IndicatorStatus]] = [{} for _ in snaps]
        cmd = np.array([s.cmd_speed for s in snaps])
        n_w = len(self.rover.wheels)

        # Encoder indicator
        ei = self.encoder
        rows = [i for i, s in enumerate(snaps) if s.rates is not None]
        if not ei.applicable:
            for o, s in zip(out, snaps, strict=True):
                o["encoder"] = IndicatorStatus.unusable("encoder", Level.NOT_APPLICABLE, ei.not_applicable_reason,
                                                        s.stamp_s)
        else:
            if rows:
                rates = np.stack([snaps[i].rates for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                steer = np.stack([snaps[i].steer for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                conf, side, diffs = ei.confidences(rates, steer, cmd[rows])
                for j, i in enumerate(rows):
                    out[i]["encoder"] = ei.status_from(j, conf, side, diffs, snaps[i].stamp_s)
            for i, s in enumerate(snaps):
                if "encoder" not in out[i]:
                    out[i]["encoder"] = IndicatorStatus.unusable("encoder", s.rates_level, s.rates_reason, s.stamp_s)

        # Gyro indicator
        gi = self.gyro
        if not gi.applicable:
            for o, s in zip(out, snaps, strict=True):
                o["gyro"] = IndicatorStatus.unusable("gyro", Level.NOT_APPLICABLE, gi.not_applicable_reason, s.stamp_s)
        else:
            rows = [i for i, s in enumerate(snaps) if s.rates is not None and s.yaw is not None]
            if rows:
                rates = np.stack([snaps[i].rates for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                steer = np.stack([snaps[i].steer for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                yaw = np.array([snaps[i].yaw for i in rows], dtype=np.float64)
                conf, w_enc, v_ref = gi.confidences(rates, steer, yaw, cmd[rows])
                for j, i in enumerate(rows):
                    out[i]["gyro"] = gi.status_from(j, conf, w_enc, v_ref, yaw, snaps[i].stamp_s)
            for i, s in enumerate(snaps):
                if "gyro" not in out[i]:
                    reason = s.rates_reason if s.rates is None else s.gyro_reason
                    out[i]["gyro"] = IndicatorStatus.unusable("gyro", Level.STALE if s.rates is not None
                                                              else s.rates_level, reason, s.stamp_s)

        # Current indicator
        ci = self.current
        if not ci.applicable:
            for o, s in zip(out, snaps, strict=True):
                o["current"] = IndicatorStatus.unusable("current", Level.NOT_APPLICABLE, ci.not_applicable_reason,
                                                        s.stamp_s)
        else:
            rows = [i for i, s in enumerate(snaps) if s.currents is not None]
            if rows:
                cur = np.stack([snaps[i].currents for i in rows]).reshape(len(rows), -1)  # type: ignore[misc]
                pitch = np.array([snaps[i].pitch if snaps[i].pitch is not None else 0.0 for i in rows])
                roll = np.array([snaps[i].roll for i in rows])
                imax = ci.max_traction_current_a(pitch, roll).reshape(len(rows), -1)
                conf, flag, u = ci.confidences(cur, pitch, imax)
                for j, i in enumerate(rows):
                    s = snaps[i]
                    level, reason = Level.OK, ""
                    if s.pitch is None:
                        level, reason = Level.WARN, f"no pitch ({s.gyro_reason or 'IMU has no attitude'}); assumed level"
                    out[i]["current"] = ci.status_from(j, conf, flag, u, cur, imax, pitch, s.stamp_s, level, reason)
            for i, s in enumerate(snaps):
                if "current" not in out[i]:
                    out[i]["current"] = IndicatorStatus.unusable("current", Level.STALE, s.currents_reason, s.stamp_s)
        return out

    def _fuse(self, stamp_s: float, statuses: dict[str, IndicatorStatus], smooth: bool = True) -> AwsStatus:
        applicable = [s for s in statuses.values() if s.level is not Level.NOT_APPLICABLE]
        usable = [s for s in applicable if s.level.usable]
        level = worst_level(s.level for s in statuses.values())
        flagged = [s.name for s in usable if s.flag]
        if flagged:
            state, flag = "SLIPPING", True
            reason = f"flagged by {', '.join(flagged)}"
        elif usable and len(usable) == len(applicable):
            state, flag = "GRIPPING", False
            reason = ""
        else:
            state, flag = "UNKNOWN", None
            bad = [f"{s.name}: {s.level.name} ({s.reason})" for s in applicable if not s.level.usable]
            reason = "; ".join(bad) if bad else "no applicable indicator"
        if flag is None:
            confidence = smoothed = None
            if smooth:
                self._smoother.reset()
        else:
            confidence = max(float(s.confidence) for s in usable if s.confidence is not None)
            smoothed = self._smoother.update(stamp_s, confidence) if smooth else confidence
        return AwsStatus(stamp_s=stamp_s, state=state, flag=flag, confidence=confidence,
                         smoothed_confidence=smoothed, level=level, indicators=statuses, reason=reason)

    def evaluate(self, now_s: float) -> AwsStatus:
        """The fused status at time ``now_s`` (sensor clock) from the latest inputs."""
        if not math.isfinite(now_s):
            raise ValueError("now_s: must be finite")
        snap = self._snapshot(now_s)
        status = self._fuse(now_s, self._indicator_statuses([snap])[0])
        self._last_status = status
        return status

    def peek(self, now_s: float) -> AwsStatus:
        """The status at ``now_s`` without changing any state (no smoothing step).

        For a watchdog that reports between samples: the sequence of :meth:`evaluate`
        results stays exactly what a replay of the same messages gives.
        """
        if not math.isfinite(now_s):
            raise ValueError("now_s: must be finite")
        return self._fuse(now_s, self._indicator_statuses([self._snapshot(now_s)])[0], smooth=False)

    @property
    def last_status(self) -> AwsStatus | None:
        return self._last_status

    def replay(self, messages: Iterable[WheelStates | ImuSample | DriveCommand],
               on_error: str = "count") -> list[AwsStatus]:
        """Feed a time-ordered message sequence; evaluate after every accepted wheel-state message.

        Same result as calling ``update()`` then ``evaluate(msg.stamp_s)`` for each wheel
        message, with the fuzzy systems evaluated in one batch (fast on long logs).
        ``on_error="count"`` skips and counts messages that do not fit the rover;
        ``"raise"`` re-raises.
        """
        snaps: list[_Snapshot] = []
        for msg in messages:
            try:
                accepted = self.update(msg)
            except MessageError:
                if on_error == "raise":
                    raise
                continue
            if accepted and isinstance(msg, WheelStates):
                snaps.append(self._snapshot(msg.stamp_s))
        statuses: list[AwsStatus] = []
        for start in range(0, len(snaps), 8192):
            chunk = snaps[start:start + 8192]
            for snap, ind in zip(chunk, self._indicator_statuses(chunk), strict=True):
                statuses.append(self._fuse(snap.stamp_s, ind))
        if statuses:
            self._last_status = statuses[-1]
        return statuses
