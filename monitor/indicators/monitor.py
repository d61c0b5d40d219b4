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
exactly what the same sequence through ``update_*`` / ``evaluate`` gives;
``replay_columns()`` gives the same verdicts as arrays (the evaluator's form: no
status object per instant), bit for bit.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
from monitor.indicators.current import CurrentIndicator
from monitor.indicators.encoder import FLAG_THRESHOLD, EncoderIndicator
from monitor.indicators.filters import ConfidenceSmoother, WheelRateFilter
from monitor.indicators.gyro import GyroIndicator
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates
from monitor.status import IndicatorStatus, Level, worst_level

__all__ = ["AwsMonitor", "AwsStatus", "ReplayColumns", "STATES", "STALE_FACTOR"]

FloatArray = npt.NDArray[np.float64]
STATES = ("SLIPPING", "GRIPPING", "UNKNOWN")
STALE_FACTOR = 2.0  # an input older than this many expected periods is stale
# An input stamped *ahead* of the wheel time (the newest IMU sample next to a wheel state whose
# driver has more latency, or computers a few ms apart) is normal up to this much; beyond it
# the clocks disagree (a publisher restarted with a new clock, an unsynchronised computer).
CLOCK_SKEW_S = 0.5
# The daemon's receive-time rule (an input not received for STALE_FACTOR periods is STALE
# whatever its stamps say) waits at least this long: delivery jitter of a few periods on a
# loaded computer is not silence. Stamps alone still make a silent input STALE after
# STALE_FACTOR periods of the wheel time (the watchdog's rule for silent wheel states).
SILENT_MIN_S = 0.25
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
class _IndicatorBatch:
    """One indicator over a batch of snapshots: columns, and the full status of any row."""

    level: npt.NDArray[np.int8]                  # (B,) Level values
    confidence: FloatArray                       # (B,) NaN unless usable
    flag: FloatArray                             # (B,) 1.0 raised, 0.0 lowered, NaN unless usable
    status: Callable[[int], IndicatorStatus]     # row i -> what the live path publishes
    # the status values that are per-wheel estimates (slip_<wheel>, sinkage_<wheel>_m) as (B,)
    # columns, computed for the whole batch at once; None if the indicator publishes none
    estimates: Callable[[], dict[str, FloatArray]] | None = None


@dataclass
class _State:
    """What :meth:`AwsMonitor.checkpoint` saves."""

    rate_filter: WheelRateFilter
    smoother: ConfidenceSmoother
    counters: Counters
    wheels: WheelStates | None
    wheel_rates: FloatArray | None
    wheel_steer: FloatArray | None
    wheel_currents: FloatArray | None
    rates_from_counts: bool
    imu: ImuSample | None
    cmd: DriveCommand | None
    last_status: AwsStatus | None


_T = TypeVar("_T")


def _copied(obj: _T) -> _T:
    """A copy of a filter object deep enough for its updates: arrays (updated in place) copied,
    lists and dicts copied one level (their items are replaced, never changed in place)."""
    c = copy.copy(obj)
    for k, v in vars(c).items():
        if isinstance(v, np.ndarray):
            setattr(c, k, v.copy())
        elif isinstance(v, (list, dict)):
            setattr(c, k, copy.copy(v))
    return c


def _copied_counters(c: Counters) -> Counters:
    return Counters(dict(c.accepted), dict(c.rejected), dict(c.out_of_order), dict(c.duplicate))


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

    def _permutation(self, ids: tuple[str, ...], expected: tuple[str, ...], what: str) -> npt.NDArray[np.intp] | None:
        """Index array putting ``ids`` in the rover's order; None when they already are."""
        if ids == expected:
            return None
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
        wheel or motor ids do not match the rover config. A message already in the rover's
        wheel order is kept as it is, not copied (messages are not modified once sent).
        """
        try:
            perm = self._permutation(msg.wheel_ids, self._wheel_order, "wheel_ids")
            currents = None
            if msg.current_a is not None:
                mperm = self._permutation(msg.motor_ids, self._motor_order, "motor_ids")
                currents = msg.current_a if mperm is None else msg.current_a[mperm]
        except MessageError:
            self.counters.rejected["wheels"] += 1
            raise
        if not self._check_order("wheels", msg.stamp_s, self._wheels.stamp_s if self._wheels else None):
            return False
        steer = msg.steer_rad if perm is None else msg.steer_rad[perm]
        if msg.rate_rad_s is not None:
            rates = msg.rate_rad_s if perm is None else msg.rate_rad_s[perm]
            self._rates_from_counts = False
        else:
            assert msg.counts is not None  # WheelStates guarantees one of them
            counts = msg.counts if perm is None else msg.counts[perm]
            self._rate_filter.update(msg.stamp_s, counts * self._counts_to_rad)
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

    def _snapshot(self, now_s: float, receive_age_s: Mapping[str, float] | None = None) -> _Snapshot:
        snap = _Snapshot(stamp_s=now_s)
        wheel_max_age = STALE_FACTOR * self.rover.sample_period_s
        imu_max_age = STALE_FACTOR * self.rover.imu_sample_period_s
        wheel_ahead_max = max(wheel_max_age, CLOCK_SKEW_S)
        imu_ahead_max = max(imu_max_age, CLOCK_SKEW_S)
        wheel_silent_max = max(wheel_max_age, SILENT_MIN_S)
        imu_silent_max = max(imu_max_age, SILENT_MIN_S)
        silent = receive_age_s or {}
        w = self._wheels
        wheel_silent_s = silent.get("wheels")
        if w is None:
            snap.rates_reason = snap.currents_reason = "no wheel states received"
            snap.rates_level = Level.STALE
        elif now_s - w.stamp_s > wheel_max_age:
            snap.rates_reason = snap.currents_reason = (
                f"wheel states stale: {now_s - w.stamp_s:.3f} s old (limit {wheel_max_age:.3f} s)")
            snap.rates_level = Level.STALE
        elif w.stamp_s - now_s > wheel_ahead_max:
            snap.rates_reason = snap.currents_reason = (
                f"clock disagreement: wheel states stamped {w.stamp_s - now_s:.3f} s after the evaluation "
                f"time (limit {wheel_ahead_max:.3f} s)")
            snap.rates_level = Level.STALE
        elif wheel_silent_s is not None and wheel_silent_s > wheel_silent_max:
            snap.rates_reason = snap.currents_reason = (
                f"wheel states silent: no valid one received for {wheel_silent_s:.3f} s "
                f"(limit {wheel_silent_max:.3f} s)")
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
        imu_silent_s = silent.get("imu")
        if imu is None:
            snap.gyro_reason = "no IMU samples received"
        elif imu_silent_s is not None and imu_silent_s > imu_silent_max:
            snap.gyro_reason = (f"IMU silent: no valid sample received for {imu_silent_s:.3f} s "
                                f"(limit {imu_silent_max:.3f} s)")
        elif imu.stamp_s - now_s > imu_ahead_max:
            # an IMU stamped in the future of the wheel clock is no evidence of a fresh IMU: the two
            # clocks disagree (one publisher restarted with a new clock, or computers out of sync)
            snap.gyro_reason = (f"IMU clock disagrees with the wheel clock: stamped {imu.stamp_s - now_s:.3f} s "
                                f"ahead (limit {imu_ahead_max:.3f} s)")
        elif now_s - imu.stamp_s > imu_max_age:
            if imu_silent_s is not None:   # (and not silent: checked above)
                snap.gyro_reason = (f"IMU clock disagrees with the wheel clock: stamped {now_s - imu.stamp_s:.3f} s "
                                    f"behind while its samples keep arriving (limit {imu_max_age:.3f} s)")
            else:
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

    def _indicator_batch(self, snaps: list[_Snapshot]) -> dict[str, _IndicatorBatch]:
        """All three indicators for a batch of snapshots, the fuzzy systems run once per batch."""
        cmd = np.array([s.cmd_speed for s in snaps])
        n_w = len(self.rover.wheels)
        B = len(snaps)
        stamps = [s.stamp_s for s in snaps]
        out: dict[str, _IndicatorBatch] = {}

        def not_applicable(name: str, reason: str) -> _IndicatorBatch:
            return _IndicatorBatch(np.full(B, int(Level.NOT_APPLICABLE), dtype=np.int8), np.full(B, math.nan),
                                   np.full(B, math.nan),
                                   lambda i: IndicatorStatus.unusable(name, Level.NOT_APPLICABLE, reason, stamps[i]))

        def rows_of(mask: list[bool]) -> tuple[list[int], npt.NDArray[np.intp]]:
            rows = [i for i, m in enumerate(mask) if m]
            pos = np.full(B, -1, dtype=np.intp)
            pos[rows] = np.arange(len(rows))
            return rows, pos

        # Encoder indicator
        ei = self.encoder
        if not ei.applicable:
            out["encoder"] = not_applicable("encoder", ei.not_applicable_reason)
        else:
            rows, pos = rows_of([s.rates is not None for s in snaps])
            level = np.array([int(s.rates_level) for s in snaps], dtype=np.int8)
            conf_b, flag_b = np.full(B, math.nan), np.full(B, math.nan)
            e_out: Any = None
            if rows:
                rates = np.stack([snaps[i].rates for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                steer = np.stack([snaps[i].steer for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                e_out = ei.confidences(rates, steer, cmd[rows])
                level[rows] = int(Level.OK)
                conf_b[rows] = e_out[0]
                flag_b[rows] = np.all(e_out[1] > FLAG_THRESHOLD, axis=-1)

            def encoder_status(i: int, pos: Any = pos, e_out: Any = e_out) -> IndicatorStatus:
                j, s = int(pos[i]), snaps[i]
                if j < 0:
                    return IndicatorStatus.unusable("encoder", s.rates_level, s.rates_reason, s.stamp_s)
                conf, side, diffs = e_out
                return ei.status_from(j, conf, side, diffs, s.stamp_s)

            out["encoder"] = _IndicatorBatch(level, conf_b, flag_b, encoder_status)

        # Gyro indicator
        gi = self.gyro
        if not gi.applicable:
            out["gyro"] = not_applicable("gyro", gi.not_applicable_reason)
        else:
            rows, pos = rows_of([s.rates is not None and s.yaw is not None for s in snaps])
            level = np.array([int(Level.STALE if s.rates is not None else s.rates_level) for s in snaps],
                             dtype=np.int8)
            conf_b, flag_b = np.full(B, math.nan), np.full(B, math.nan)
            g_out: Any = None
            if rows:
                rates = np.stack([snaps[i].rates for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                steer = np.stack([snaps[i].steer for i in rows]).reshape(len(rows), n_w)  # type: ignore[misc]
                yaw = np.array([snaps[i].yaw for i in rows], dtype=np.float64)
                conf, w_enc, v_ref = gi.confidences(rates, steer, yaw, cmd[rows])
                g_out = (conf, w_enc, v_ref, yaw)
                level[rows] = int(Level.OK)
                conf_b[rows] = conf
                flag_b[rows] = conf > FLAG_THRESHOLD

            def gyro_status(i: int, pos: Any = pos, g_out: Any = g_out) -> IndicatorStatus:
                j, s = int(pos[i]), snaps[i]
                if j < 0:
                    reason = s.rates_reason if s.rates is None else s.gyro_reason
                    return IndicatorStatus.unusable("gyro", Level.STALE if s.rates is not None else s.rates_level,
                                                    reason, s.stamp_s)
                conf, w_enc, v_ref, yaw = g_out
                return gi.status_from(j, conf, w_enc, v_ref, yaw, s.stamp_s)

            out["gyro"] = _IndicatorBatch(level, conf_b, flag_b, gyro_status)

        # Current indicator
        ci = self.current
        if not ci.applicable:
            out["current"] = not_applicable("current", ci.not_applicable_reason)
        else:
            rows, pos = rows_of([s.currents is not None for s in snaps])
            level = np.full(B, int(Level.STALE), dtype=np.int8)
            conf_b, flag_b = np.full(B, math.nan), np.full(B, math.nan)
            c_out: Any = None
            c_in: Any = None
            if rows:
                cur = np.stack([snaps[i].currents for i in rows]).reshape(len(rows), -1)  # type: ignore[misc]
                pitch = np.array([snaps[i].pitch if snaps[i].pitch is not None else 0.0 for i in rows])
                roll = np.array([snaps[i].roll for i in rows])
                imax = ci.max_traction_current_a(pitch, roll).reshape(len(rows), -1)
                conf, flag, u = ci.confidences(cur, pitch, imax)
                c_out = (conf, flag, u, cur, imax, pitch)
                c_in = (cur, pitch, roll)
                level[rows] = [int(Level.OK if snaps[i].pitch is not None else Level.WARN) for i in rows]
                conf_b[rows] = conf
                flag_b[rows] = flag

            def current_status(i: int, pos: Any = pos, c_out: Any = c_out) -> IndicatorStatus:
                j, s = int(pos[i]), snaps[i]
                if j < 0:
                    return IndicatorStatus.unusable("current", Level.STALE, s.currents_reason, s.stamp_s)
                lv, reason = Level.OK, ""
                if s.pitch is None:
                    lv, reason = Level.WARN, f"no pitch ({s.gyro_reason or 'IMU has no attitude'}); assumed level"
                conf, flag, u, cur, imax, pitch = c_out
                return ci.status_from(j, conf, flag, u, cur, imax, pitch, s.stamp_s, lv, reason)

            def current_estimates(rows: list[int] = rows, c_in: Any = c_in) -> dict[str, FloatArray]:
                """The CI's per-wheel slip and sinkage (its ``wheel_estimates``) as columns."""
                cols: dict[str, FloatArray] = {}
                if not rows:
                    return cols
                slip, sinkage = ci.wheel_estimates(*c_in)
                for k, wid in enumerate(self.rover.wheel_ids):
                    for key, src in ((f"slip_{wid}", slip), (f"sinkage_{wid}_m", sinkage)):
                        col = cols[key] = np.full(B, math.nan)
                        col[rows] = src[:, k]
                return cols

            out["current"] = _IndicatorBatch(level, conf_b, flag_b, current_status,
                                             current_estimates if hasattr(ci, "wheel_estimates") else None)
        return out

    def _indicator_statuses(self, snaps: list[_Snapshot]) -> list[dict[str, IndicatorStatus]]:
        """The indicators' status objects for a batch of snapshots (see :meth:`_indicator_batch`)."""
        batch = self._indicator_batch(snaps)
        return [{name: b.status(i) for name, b in batch.items()} for i in range(len(snaps))]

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

    def evaluate(self, now_s: float, receive_age_s: Mapping[str, float] | None = None) -> AwsStatus:
        """The fused status at time ``now_s`` (sensor clock) from the latest inputs.

        ``receive_age_s``: for a live caller, how long ago (its own clock) each input was last
        received, ``{"wheels": s, "imu": s}`` (either may be left out): an input silent for more
        than its stale limit is STALE whatever its stamps say. Left out, only stamps count.
        """
        if not math.isfinite(now_s):
            raise ValueError("now_s: must be finite")
        snap = self._snapshot(now_s, receive_age_s)
        status = self._fuse(now_s, self._indicator_statuses([snap])[0])
        self._last_status = status
        return status

    def peek(self, now_s: float, receive_age_s: Mapping[str, float] | None = None) -> AwsStatus:
        """The status at ``now_s`` without changing any state (no smoothing step).

        For a watchdog that reports between samples: the sequence of :meth:`evaluate`
        results stays exactly what a replay of the same messages gives. ``receive_age_s``
        as for :meth:`evaluate`.
        """
        if not math.isfinite(now_s):
            raise ValueError("now_s: must be finite")
        return self._fuse(now_s, self._indicator_statuses([self._snapshot(now_s, receive_age_s)])[0], smooth=False)

    def checkpoint(self) -> _State:
        """A copy of the monitor's state (inputs, filters, counters) for :meth:`restore`.

        For a caller that must undo a batch that failed half-way (the daemon's guard); a few
        microseconds (messages are immutable and shared; filter arrays are copied).
        """
        def cp(a: FloatArray | None) -> FloatArray | None:
            return None if a is None else a.copy()

        return _State(_copied(self._rate_filter), _copied(self._smoother), _copied_counters(self.counters),
                      self._wheels, cp(self._wheel_rates), cp(self._wheel_steer), cp(self._wheel_currents),
                      self._rates_from_counts, self._imu, self._cmd, self._last_status)

    def restore(self, state: _State) -> None:
        """Go back to a :meth:`checkpoint` (the checkpoint itself is left untouched: it can be
        restored again)."""
        st = state
        self._rate_filter, self._smoother = _copied(st.rate_filter), _copied(st.smoother)
        self.counters = _copied_counters(st.counters)
        self._wheels, self._rates_from_counts = st.wheels, st.rates_from_counts
        self._wheel_rates, self._wheel_steer, self._wheel_currents = (
            None if a is None else a.copy() for a in (st.wheel_rates, st.wheel_steer, st.wheel_currents))
        self._imu, self._cmd, self._last_status = st.imu, st.cmd, st.last_status

    def forget(self, kind: str) -> None:
        """Drop the latest ``"imu"`` or ``"cmd"`` input (as if none had been received)."""
        if kind == "imu":
            self._imu = None
        elif kind == "cmd":
            self._cmd = None
        else:
            raise ValueError(f"kind: expected 'imu' or 'cmd', got {kind!r}")

    @property
    def last_status(self) -> AwsStatus | None:
        return self._last_status

    def _feed(self, messages: Iterable[WheelStates | ImuSample | DriveCommand], on_error: str,
              receive_age_s: Sequence[Mapping[str, float] | None] | None = None) -> list[_Snapshot]:
        """``update()`` each message; the snapshot after every accepted wheel-state message."""
        snaps: list[_Snapshot] = []
        update_wheels, update_imu, update_command = self.update_wheels, self.update_imu, self.update_command
        ages: Iterable[Mapping[str, float] | None] = receive_age_s if receive_age_s is not None else repeat(None)
        for msg, age in zip(messages, ages, strict=False):
            try:
                if type(msg) is WheelStates:
                    if update_wheels(msg):
                        snaps.append(self._snapshot(msg.stamp_s, age))
                elif type(msg) is ImuSample:
                    update_imu(msg)
                elif type(msg) is DriveCommand:
                    update_command(msg)
                elif self.update(msg) and isinstance(msg, WheelStates):
                    snaps.append(self._snapshot(msg.stamp_s, age))
            except MessageError:
                if on_error == "raise":
                    raise
        return snaps

    def replay(self, messages: Iterable[WheelStates | ImuSample | DriveCommand],
               on_error: str = "count",
               receive_age_s: Sequence[Mapping[str, float] | None] | None = None) -> list[AwsStatus]:
        """Feed a time-ordered message sequence; evaluate after every accepted wheel-state message.

        Same result as calling ``update()`` then ``evaluate(msg.stamp_s)`` for each wheel
        message, with the fuzzy systems evaluated in one batch (fast on long logs).
        ``on_error="count"`` skips and counts messages that do not fit the rover;
        ``"raise"`` re-raises. ``receive_age_s`` (a live caller): one entry per message, the
        ``receive_age_s`` of :meth:`evaluate` for a wheel-state message (None: stamps only).
        """
        snaps = self._feed(messages, on_error, receive_age_s)
        statuses: list[AwsStatus] = []
        for start in range(0, len(snaps), _BATCH):
            chunk = snaps[start:start + _BATCH]
            for snap, ind in zip(chunk, self._indicator_statuses(chunk), strict=True):
                statuses.append(self._fuse(snap.stamp_s, ind))
        if statuses:
            self._last_status = statuses[-1]
        return statuses

    def replay_columns(self, messages: Iterable[WheelStates | ImuSample | DriveCommand], on_error: str = "count",
                       values: bool | tuple[str, ...] = False) -> ReplayColumns:
        """:meth:`replay` as columns: the same verdicts, without a status object per instant.

        For the evaluator: row k of every array is what :meth:`replay` (and so the live
        ``update_*`` / ``evaluate``) gives for the k-th accepted wheel-state message, bit for
        bit: the same snapshots, indicator batches and smoother; only the fusion is written
        over arrays (tests hold the two forms equal). ``values``: the indicators' input values
        too: ``True`` all of them, a tuple of prefixes those whose key starts with one (found on
        a sample row per batch), ``False`` none.
        """
        snaps = self._feed(messages, on_error)
        parts: list[ReplayColumns] = []
        for start in range(0, len(snaps), _BATCH):
            parts.append(self._columns(snaps[start:start + _BATCH], values))
        cols = ReplayColumns.concatenate(parts, INDICATOR_NAMES)
        if snaps:
            last = self._fuse(snaps[-1].stamp_s, self._indicator_statuses([snaps[-1]])[0], smooth=False)
            sm = float(cols.smoothed_confidence[-1])
            self._last_status = dataclasses.replace(last, smoothed_confidence=None if math.isnan(sm) else sm)
        return cols

    def _columns(self, snaps: list[_Snapshot], values: bool | tuple[str, ...]) -> ReplayColumns:
        batch = self._indicator_batch(snaps)
        B = len(snaps)
        if not self._columns_agree(batch, B):  # a guard, should an indicator change what its status says
            return self._columns_from_statuses(snaps, [{k: b.status(i) for k, b in batch.items()}
                                                       for i in range(B)], values)
        level = np.stack([batch[k].level for k in INDICATOR_NAMES])
        flag = np.stack([batch[k].flag for k in INDICATOR_NAMES])
        conf = np.stack([batch[k].confidence for k in INDICATOR_NAMES])
        stamps = [s.stamp_s for s in snaps]
        fused_flag, fused_conf = _fuse_columns(level, flag, conf)
        smoothed = self._smooth_columns(stamps, fused_flag, fused_conf)
        vals: dict[str, dict[str, FloatArray]] = {k: {} for k in INDICATOR_NAMES}
        if values:
            for name, b in batch.items():
                fast = _estimate_columns(b, values, B) if isinstance(values, tuple) else None
                vals[name] = fast if fast is not None else _value_columns(b.status, b.level, B, values)
        return ReplayColumns(
            t_s=np.array(stamps, dtype=np.float64),
            flags={**{k: flag[j] for j, k in enumerate(INDICATOR_NAMES)}, "fused": fused_flag},
            confidence={**{k: conf[j] for j, k in enumerate(INDICATOR_NAMES)}, "fused": fused_conf},
            smoothed_confidence=smoothed,
            levels={k: level[j] for j, k in enumerate(INDICATOR_NAMES)},
            values=vals,
        )

    def _columns_agree(self, batch: dict[str, _IndicatorBatch], B: int) -> bool:
        """Spot check: a few rows' status objects carry the columns' level, flag and confidence."""
        for b in batch.values():
            for i in _sample_rows(b.level, B):
                st = b.status(i)
                if int(st.level) != int(b.level[i]):
                    return False
                want_flag = math.nan if st.flag is None else float(st.flag)
                want_conf = math.nan if st.confidence is None else float(st.confidence)
                if not (_same_float(float(b.flag[i]), want_flag) and _same_float(float(b.confidence[i]), want_conf)):
                    return False
        return True

    def _columns_from_statuses(self, snaps: list[_Snapshot], statuses: list[dict[str, IndicatorStatus]],
                               values: bool | tuple[str, ...]) -> ReplayColumns:
        """The columns built from status objects (the slow, always-correct form)."""
        fused = [self._fuse(s.stamp_s, ind) for s, ind in zip(snaps, statuses, strict=True)]

        def col(vals: Iterable[float | bool | None]) -> FloatArray:
            return np.array([math.nan if v is None else float(v) for v in vals], dtype=np.float64)

        vals: dict[str, dict[str, FloatArray]] = {k: {} for k in INDICATOR_NAMES}
        if values:
            for name in INDICATOR_NAMES:
                lv = np.array([int(ind[name].level) for ind in statuses], dtype=np.int8)


                def status(i: int, name: str = name) -> IndicatorStatus:
                    return statuses[i][name]

                vals[name] = _value_columns(status, lv, len(snaps), values)
        return ReplayColumns(
            t_s=np.array([s.stamp_s for s in snaps], dtype=np.float64),
            flags={**{k: col(x.indicators[k].flag for x in fused) for k in INDICATOR_NAMES},
                   "fused": col(x.flag for x in fused)},
            confidence={**{k: col(x.indicators[k].confidence for x in fused) for k in INDICATOR_NAMES},
                        "fused": col(x.confidence for x in fused)},
            smoothed_confidence=col(x.smoothed_confidence for x in fused),
            levels={k: np.array([int(x.indicators[k].level) for x in fused], dtype=np.int8) for k in INDICATOR_NAMES},
            values=vals,
        )

    def _smooth_columns(self, stamps: list[float], fused_flag: FloatArray, fused_conf: FloatArray) -> FloatArray:
        """The confidence smoother stepped as :meth:`_fuse` steps it, row by row."""
        sm = self._smoother
        update, reset = sm.update, sm.reset
        out = []
        nan = math.nan
        for t, f, c in zip(stamps, fused_flag.tolist(), fused_conf.tolist(), strict=True):
            if f != f:  # UNKNOWN
                reset()
                out.append(nan)
            else:
                out.append(update(t, c))
        return np.array(out, dtype=np.float64)


_BATCH = 8192  # snapshots per indicator batch


@dataclass
class ReplayColumns:
    """:meth:`AwsMonitor.replay` as arrays, one row per evaluation instant (accepted wheel-state message).

    ``flags[name]``: 1.0 raised, 0.0 lowered, NaN unknown/unusable, for the three indicators and
    ``"fused"``; ``confidence[name]`` likewise NaN when unusable; ``smoothed_confidence``: the
    fused one after the Kalman smoother (NaN when UNKNOWN); ``levels[name]``: the indicator's
    :class:`~monitor.status.Level` values (int8); ``values[name][key]``: its input values where
    asked for (NaN where it had none).
    """

    t_s: FloatArray
    flags: dict[str, FloatArray]
    confidence: dict[str, FloatArray]
    smoothed_confidence: FloatArray
    levels: dict[str, npt.NDArray[np.int8]]
    values: dict[str, dict[str, FloatArray]]

    @staticmethod
    def concatenate(parts: list[ReplayColumns], names: tuple[str, ...] = INDICATOR_NAMES) -> ReplayColumns:
        """Rows of several column sets, in order (value keys missing from a part are NaN there)."""
        def cat(arrays: list[Any], dtype: Any) -> Any:
            return np.concatenate(arrays) if arrays else np.zeros(0, dtype=dtype)

        flag_names = names + ("fused",)
        values: dict[str, dict[str, FloatArray]] = {k: {} for k in names}
        for name in names:
            keys = list(dict.fromkeys(key for p in parts for key in p.values.get(name, {})))
            for key in keys:
                values[name][key] = cat([p.values.get(name, {}).get(key, np.full(p.t_s.size, math.nan))
                                         for p in parts], np.float64)
        return ReplayColumns(
            t_s=cat([p.t_s for p in parts], np.float64),
            flags={k: cat([p.flags[k] for p in parts], np.float64) for k in flag_names},
            confidence={k: cat([p.confidence[k] for p in parts], np.float64) for k in flag_names},
            smoothed_confidence=cat([p.smoothed_confidence for p in parts], np.float64),
            levels={k: cat([p.levels[k] for p in parts], np.int8) for k in names},
            values=values,
        )


def _fuse_columns(level: npt.NDArray[np.int8], flag: FloatArray, conf: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:meth:`AwsMonitor._fuse` over arrays (n_indicators, B): fused flag (1/0/NaN) and confidence.

    SLIPPING (1.0) if a usable indicator flags; GRIPPING (0.0) if every applicable one is usable
    and none flags; else UNKNOWN (NaN). Confidence: max of the usable confidences, NaN when UNKNOWN.
    """
    applicable = level != int(Level.NOT_APPLICABLE)
    usable = level <= int(Level.WARN)
    raised = (usable & (flag == 1.0)).any(axis=0)
    n_usable = usable.sum(axis=0)
    gripping = ~raised & (n_usable > 0) & (n_usable == applicable.sum(axis=0))
    fused = np.where(raised, 1.0, np.where(gripping, 0.0, math.nan))
    best = np.where(usable, conf, -math.inf).max(axis=0)
    return fused, np.where(np.isnan(fused), math.nan, best)


def _sample_rows(level: npt.NDArray[np.int8], B: int) -> list[int]:
    """Rows to spot-check: the first and last of the batch, the first, middle and last usable one."""
    usable = np.nonzero(level <= int(Level.WARN))[0]
    rows = {0, B - 1}
    if usable.size:
        rows |= {int(usable[0]), int(usable[-1]), int(usable[len(usable) // 2])}
    return sorted(rows)


def _same_float(a: float, b: float) -> bool:
    return a == b or (a != a and b != b)


def _estimate_columns(b: _IndicatorBatch, prefixes: tuple[str, ...], B: int) -> dict[str, FloatArray] | None:
    """The indicator's estimate values as columns from its batch form, if that form agrees with its
    status objects on sample rows (same keys, same values bit for bit); None: use the status objects."""
    if b.estimates is None:
        return None
    try:
        cols = {k: v for k, v in b.estimates().items() if k.startswith(prefixes)}
    except (ValueError, TypeError, AttributeError, IndexError):
        return None
    nan = math.nan
    for i in _sample_rows(b.level, B):
        want = {k: v for k, v in b.status(i).values.items() if k.startswith(prefixes)}
        if not set(want) <= set(cols):
            return None
        if not all(_same_float(float(cols[k][i]), float(want.get(k, nan))) for k in cols):
            return None
    return cols


def _value_columns(status: Callable[[int], IndicatorStatus], level: npt.NDArray[np.int8], B: int,
                   values: bool | tuple[str, ...]) -> dict[str, FloatArray]:
    """An indicator's input values as columns (all keys, or those starting with a prefix), row by row
    from its status objects; NaN where a row's status has no such value."""
    every = values is True
    prefixes = values if isinstance(values, tuple) else ()
    usable = np.nonzero(level <= int(Level.WARN))[0]
    if not every:
        if not usable.size or not any(k.startswith(prefixes) for k in status(int(usable[0])).values):
            return {}
    cols: dict[str, list[float]] = {}
    nan = math.nan
    for i in range(B):
        for key, v in status(i).values.items():
            if every or key.startswith(prefixes):
                c = cols.get(key)
                if c is None:
                    c = cols[key] = [nan] * B
                c[i] = v
    return {k: np.array(v, dtype=np.float64) for k, v in cols.items()}
