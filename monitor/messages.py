"""Sensor and command messages: the one set of types shared by estimators, logs and the daemon.

Each message is a frozen dataclass with ``to_dict()`` / ``from_dict()``; the dict
form is what travels as JSON over Zenoh and what the MCAP log stores. ``from_dict``
validates everything (types, finiteness, array lengths) and raises
:class:`MessageError` naming the field, so a bad payload is rejected, never half-used.

Units: SI, angles in radians, times in seconds (``stamp_s``: sensor time, a float on
the rover clock).

Besides being finite, every number must lie within a physically plausible magnitude
(:data:`LIMITS`): generous enough for any rover, tight enough that a sentinel such as
``1e308`` (DBL_MAX) or ``1e300`` is a rejected message, not an overflow to ``inf`` inside
an estimator.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "LIMITS",
    "MessageError",
    "WheelStates",
    "ImuSample",
    "DriveCommand",
    "leg_sample_from_dict",
]

FloatArray = npt.NDArray[np.float64]


class MessageError(ValueError):
    """A message is malformed: the text names the field."""


# Largest plausible magnitude of each field (SI units). Far above any rover's sensors (an
# IMU gyro saturates near 35 rad/s, a 2000 g accelerometer at 2e4 m/s^2 is the extreme), far
# below the magnitudes whose products overflow a float64.
LIMITS: dict[str, float] = {
    "stamp_s": 1e10,          # s: Unix time (1.7e9 now) or time since boot; ns fit in uint64
    "rate_rad_s": 1e3,        # wheel rate: ~9500 rpm
    "counts": 2.0 ** 53,      # cumulative encoder counts: integers exact in a float64
    "steer_rad": 1e3,  # steering angle: unwrapped multi-turn encoders allowed (only cos/sin are used)
    "current_a": 1e4,         # motor current
    "gyro_rad_s": 1e3,        # body rates
    "accel_m_s2": 1e5,        # specific force (~10^4 g)
    "speed_m_s": 1e2,         # commanded speed
    "turn_rate_rad_s": 1e3,   # commanded turn rate
    "force_n": 1e6,           # wheel-leg F/T sensor
    "torque_nm": 1e5,
}


def _too_large(name: str) -> MessageError:
    key = name.rsplit(".", 1)[-1]
    return MessageError(f"{name}: magnitude above the plausible limit {LIMITS[key]:g}")


def _stamp(d: Mapping[str, Any], what: str) -> float:
    v = d.get("stamp_s")
    try:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise OverflowError
    except OverflowError:  # also an int too large for a float
        raise MessageError(f"{what}.stamp_s: expected a finite time >= 0 s, got {v!r}") from None
    if v > LIMITS["stamp_s"]:
        raise _too_large(f"{what}.stamp_s")
    return float(v)


def _ids(d: Mapping[str, Any], key: str, what: str) -> tuple[str, ...]:
    v = d.get(key)
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise MessageError(f"{what}.{key}: expected a non-empty list of strings")
    if len(set(v)) != len(v):
        raise MessageError(f"{what}.{key}: duplicate ids")
    return tuple(v)


def _vector(d: Mapping[str, Any], key: str, what: str, n: int, *, optional: bool = False) -> FloatArray | None:
    v = d.get(key)
    if v is None:
        if optional:
            return None
        raise MessageError(f"{what}.{key}: missing")
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise MessageError(f"{what}.{key}: expected {n} numbers, got {v if not isinstance(v, list) else len(v)!r}")
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise MessageError(f"{what}.{key}: expected numbers")
    try:
        a = np.asarray(v, dtype=np.float64)
    except OverflowError:
        raise MessageError(f"{what}.{key}: number out of range") from None
    if not np.all(np.isfinite(a)):
        raise MessageError(f"{what}.{key}: non-finite value (NaN or inf)")
    _bounded(a, f"{what}.{key}")
    return a


def _scalar(d: Mapping[str, Any], key: str, what: str, *, optional: bool = False) -> float | None:
    v = d.get(key)
    if v is None:
        if optional:
            return None
        raise MessageError(f"{what}.{key}: missing")
    try:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise OverflowError
    except OverflowError:  # also an int too large for a float
        raise MessageError(f"{what}.{key}: expected a finite number, got {v!r}") from None
    if key in LIMITS and abs(v) > LIMITS[key]:
        raise _too_large(f"{what}.{key}")
    return float(v)


def _finite(a: FloatArray | None, name: str) -> None:
    if a is not None and not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: non-finite value (NaN or inf)")
    if a is not None:
        _bounded(a, name)


def _bounded(a: FloatArray, name: str) -> None:
    """Raise unless every |value| is within the field's plausible limit (``a`` is finite)."""
    if a.size and float(np.max(np.abs(a))) > LIMITS[name.rsplit(".", 1)[-1]]:
        raise _too_large(name)


# ---------------------------------------------------------------- fast decoding
#
# ``from_dict`` runs on every message the daemon receives and the evaluator replays. The
# common case (JSON floats, the same id lists message after message) is checked here in
# one pass, without per-element Python calls; anything this fast path is not sure of goes
# to the field-by-field validation above, which decides and words the error. Both give
# identical objects (tests/test_messages.py holds them equal on random and bad inputs).

_FMAX = sys.float_info.max
_ABSENT = object()
_VALID_IDS: dict[tuple[Any, ...], tuple[str, ...]] = {}  # id lists already found valid
_FLOAT_ONLY = frozenset({float})


def _fast_ids(v: Any) -> tuple[str, ...] | None:
    """The id tuple if ``v`` is a list already validated once, else None."""
    if type(v) is not list:
        return None
    try:
        return _VALID_IDS.get(tuple(v))
    except TypeError:  # unhashable elements
        return None


def _remember_ids(ids: tuple[str, ...]) -> None:
    if len(_VALID_IDS) > 256:
        _VALID_IDS.clear()
    _VALID_IDS[ids] = ids


def _fast_vector(v: Any, n: int, limit: float) -> Any:
    """ndarray for a list of ``n`` finite floats within +-``limit``; ``_ABSENT`` for None;
    None when not sure."""
    if v is None:
        return _ABSENT
    if type(v) is not list or len(v) != n or not frozenset(map(type, v)) <= _FLOAT_ONLY:
        return None
    if not -_FMAX <= sum(v) <= _FMAX:  # NaN or inf inside (or an overflowing sum: checked slowly)
        return None
    if n and not (-limit <= min(v) and max(v) <= limit):  # (no NaN left: the sum is finite)
        return None
    return np.array(v, dtype=np.float64)


def _fast_scalar(v: Any, limit: float) -> Any:
    """float for a finite float within +-``limit``; ``_ABSENT`` for None; None when not sure."""
    if v is None:
        return _ABSENT
    if type(v) is not float or not -limit <= v <= limit:
        return None
    return v


def _fast_stamp(d: dict[str, Any]) -> float | None:
    v = d.get("stamp_s")
    if type(v) is not float or not 0.0 <= v <= LIMITS["stamp_s"]:
        return None
    return v


@dataclass(frozen=True, eq=False)
class WheelStates:
    """One synchronous sample of all wheels and drive motors.

    Attributes
    ----------
    wheel_ids : ids of the wheels, in the order of the arrays below.
    rate_rad_s : ndarray, shape (n_wheels,), wheel angular rate, or None.
    counts : ndarray, shape (n_wheels,), cumulative encoder counts, or None.
        At least one of ``rate_rad_s`` and ``counts`` is given; counts are turned
        into rates by a constant-velocity Kalman filter per wheel.
    steer_rad : ndarray, shape (n_wheels,), steering angle from body x, CCW positive.
    motor_ids : ids of the drive motors, in the order of ``current_a``.
    current_a : ndarray, shape (n_motors,), motor current magnitude, or None.
    """

    stamp_s: float
    wheel_ids: tuple[str, ...]
    steer_rad: FloatArray
    rate_rad_s: FloatArray | None = None
    counts: FloatArray | None = None
    motor_ids: tuple[str, ...] = ()
    current_a: FloatArray | None = None

    def __post_init__(self) -> None:
        n = len(self.wheel_ids)
        if not math.isfinite(self.stamp_s) or self.stamp_s < 0:
            raise MessageError(f"wheels.stamp_s: expected a finite time >= 0 s, got {self.stamp_s}")
        if self.stamp_s > LIMITS["stamp_s"]:
            raise _too_large("wheels.stamp_s")
        if self.rate_rad_s is None and self.counts is None:
            raise MessageError("wheels: needs rate_rad_s or counts")
        for name in ("steer_rad", "rate_rad_s", "counts"):
            a = getattr(self, name)
            if a is not None:
                if np.shape(a) != (n,):
                    raise MessageError(f"wheels.{name}: expected {n} values (one per wheel), got shape {np.shape(a)}")
                _finite(a, f"wheels.{name}")
        if self.current_a is not None:
            if np.shape(self.current_a) != (len(self.motor_ids),):
                raise MessageError(f"wheels.current_a: expected {len(self.motor_ids)} values (one per motor), "
                                   f"got shape {np.shape(self.current_a)}")
            _finite(self.current_a, "wheels.current_a")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"stamp_s": self.stamp_s, "wheel_ids": list(self.wheel_ids),
                             "steer_rad": self.steer_rad.tolist()}
        if self.rate_rad_s is not None:
            d["rate_rad_s"] = self.rate_rad_s.tolist()
        if self.counts is not None:
            d["counts"] = self.counts.tolist()
        if self.motor_ids:
            d["motor_ids"] = list(self.motor_ids)
        if self.current_a is not None:
            d["current_a"] = self.current_a.tolist()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> WheelStates:
        """Validate and convert the dict form; :class:`MessageError` names the bad field."""
        if cls is WheelStates and type(d) is dict:
            msg = _fast_wheels(d)
            if msg is not None:
                return msg
        msg = cls._from_dict_checked(d)
        if type(d.get("wheel_ids")) is list:
            _remember_ids(msg.wheel_ids)
        if msg.motor_ids:
            _remember_ids(msg.motor_ids)
        return msg

    @classmethod
    def _from_dict_checked(cls, d: Mapping[str, Any]) -> WheelStates:
        if not isinstance(d, Mapping):
            raise MessageError("wheels: expected a JSON object")
        stamp = _stamp(d, "wheels")
        ids = _ids(d, "wheel_ids", "wheels")
        n = len(ids)
        motor_ids: tuple[str, ...] = _ids(d, "motor_ids", "wheels") if d.get("motor_ids") is not None else ()
        steer = _vector(d, "steer_rad", "wheels", n, optional=True)
        current = _vector(d, "current_a", "wheels", len(motor_ids), optional=True) if motor_ids else None
        if d.get("current_a") is not None and not motor_ids:
            raise MessageError("wheels.current_a: given without motor_ids")
        return cls(
            stamp_s=stamp,
            wheel_ids=ids,
            steer_rad=steer if steer is not None else np.zeros(n),
            rate_rad_s=_vector(d, "rate_rad_s", "wheels", n, optional=True),
            counts=_vector(d, "counts", "wheels", n, optional=True),
            motor_ids=motor_ids,
            current_a=current,
        )


@dataclass(frozen=True, eq=False)
class ImuSample:
    """Body IMU: gyro (rad/s), specific force (m/s^2, gravity included), attitude (rad).

    Frame x forward, y left, z up: ``gyro_rad_s[2]`` is the yaw rate, CCW positive;
    ``pitch_rad`` is positive nose-up (climbing), ``roll_rad`` positive left side up.
    """

    stamp_s: float
    gyro_rad_s: FloatArray
    accel_m_s2: FloatArray | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.stamp_s) or self.stamp_s < 0:
            raise MessageError(f"imu.stamp_s: expected a finite time >= 0 s, got {self.stamp_s}")
        if self.stamp_s > LIMITS["stamp_s"]:
            raise _too_large("imu.stamp_s")
        if np.shape(self.gyro_rad_s) != (3,):
            raise MessageError(f"imu.gyro_rad_s: expected 3 values, got shape {np.shape(self.gyro_rad_s)}")
        _finite(self.gyro_rad_s, "imu.gyro_rad_s")
        if self.accel_m_s2 is not None:
            if np.shape(self.accel_m_s2) != (3,):
                raise MessageError(f"imu.accel_m_s2: expected 3 values, got shape {np.shape(self.accel_m_s2)}")
            _finite(self.accel_m_s2, "imu.accel_m_s2")
        for name in ("roll_rad", "pitch_rad"):
            v = getattr(self, name)
            if v is not None and (not math.isfinite(v) or abs(v) > math.pi):
                raise MessageError(f"imu.{name}: expected a finite angle within +-pi rad, got {v}")

    @property
    def yaw_rate_rad_s(self) -> float:
        return float(self.gyro_rad_s[2])

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"stamp_s": self.stamp_s, "gyro_rad_s": self.gyro_rad_s.tolist()}
        if self.accel_m_s2 is not None:
            d["accel_m_s2"] = self.accel_m_s2.tolist()
        if self.roll_rad is not None:
            d["roll_rad"] = self.roll_rad
        if self.pitch_rad is not None:
            d["pitch_rad"] = self.pitch_rad
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ImuSample:
        """Validate and convert the dict form; :class:`MessageError` names the bad field."""
        if cls is ImuSample and type(d) is dict:
            msg = _fast_imu(d)
            if msg is not None:
                return msg
        return cls._from_dict_checked(d)

    @classmethod
    def _from_dict_checked(cls, d: Mapping[str, Any]) -> ImuSample:
        if not isinstance(d, Mapping):
            raise MessageError("imu: expected a JSON object")
        gyro = _vector(d, "gyro_rad_s", "imu", 3)
        assert gyro is not None
        return cls(stamp_s=_stamp(d, "imu"), gyro_rad_s=gyro,
                   accel_m_s2=_vector(d, "accel_m_s2", "imu", 3, optional=True),
                   roll_rad=_scalar(d, "roll_rad", "imu", optional=True),
                   pitch_rad=_scalar(d, "pitch_rad", "imu", optional=True))


@dataclass(frozen=True)
class DriveCommand:
    """The drive command the rover's controller is executing (body frame)."""

    stamp_s: float
    speed_m_s: float
    turn_rate_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("stamp_s", "speed_m_s", "turn_rate_rad_s"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise MessageError(f"cmd.{name}: must be finite, got {v}")
        if self.stamp_s < 0:
            raise MessageError(f"cmd.stamp_s: expected a time >= 0 s, got {self.stamp_s}")
        for name in ("stamp_s", "speed_m_s", "turn_rate_rad_s"):
            if abs(getattr(self, name)) > LIMITS[name]:
                raise _too_large(f"cmd.{name}")

    def to_dict(self) -> dict[str, Any]:
        return {"stamp_s": self.stamp_s, "speed_m_s": self.speed_m_s, "turn_rate_rad_s": self.turn_rate_rad_s}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DriveCommand:
        """Validate and convert the dict form; :class:`MessageError` names the bad field."""
        if cls is DriveCommand and type(d) is dict:
            msg = _fast_cmd(d)
            if msg is not None:
                return msg
        return cls._from_dict_checked(d)

    @classmethod
    def _from_dict_checked(cls, d: Mapping[str, Any]) -> DriveCommand:
        if not isinstance(d, Mapping):
            raise MessageError("cmd: expected a JSON object")
        speed = _scalar(d, "speed_m_s", "cmd")
        turn = _scalar(d, "turn_rate_rad_s", "cmd", optional=True)
        assert speed is not None
        return cls(stamp_s=_stamp(d, "cmd"), speed_m_s=speed, turn_rate_rad_s=turn or 0.0)


def _fast_wheels(d: dict[str, Any]) -> WheelStates | None:
    """The fast path of :meth:`WheelStates.from_dict` (None: let the checked path decide)."""
    stamp = _fast_stamp(d)
    ids = _fast_ids(d.get("wheel_ids"))
    if stamp is None or ids is None:
        return None
    n = len(ids)
    motor_v = d.get("motor_ids")
    motor_ids: tuple[str, ...] | None = () if motor_v is None else _fast_ids(motor_v)
    if motor_ids is None:
        return None
    steer = _fast_vector(d.get("steer_rad"), n, LIMITS["steer_rad"])
    rate = _fast_vector(d.get("rate_rad_s"), n, LIMITS["rate_rad_s"])
    counts = _fast_vector(d.get("counts"), n, LIMITS["counts"])
    current = _fast_vector(d.get("current_a"), len(motor_ids), LIMITS["current_a"])
    if steer is None or rate is None or counts is None or current is None:
        return None
    if rate is _ABSENT and counts is _ABSENT or current is not _ABSENT and not motor_ids:
        return None
    msg = object.__new__(WheelStates)
    msg.__dict__.update(stamp_s=stamp, wheel_ids=ids, steer_rad=np.zeros(n) if steer is _ABSENT else steer,
                        rate_rad_s=None if rate is _ABSENT else rate, counts=None if counts is _ABSENT else counts,
                        motor_ids=motor_ids, current_a=None if current is _ABSENT else current)
    return msg


def _fast_imu(d: dict[str, Any]) -> ImuSample | None:
    """The fast path of :meth:`ImuSample.from_dict` (None: let the checked path decide)."""
    stamp = _fast_stamp(d)
    gyro = _fast_vector(d.get("gyro_rad_s"), 3, LIMITS["gyro_rad_s"])
    accel = _fast_vector(d.get("accel_m_s2"), 3, LIMITS["accel_m_s2"])
    roll = _fast_scalar(d.get("roll_rad"), _FMAX)
    pitch = _fast_scalar(d.get("pitch_rad"), _FMAX)
    if stamp is None or gyro is None or gyro is _ABSENT or accel is None or roll is None or pitch is None:
        return None
    for angle in (roll, pitch):
        if angle is not _ABSENT and not -math.pi <= angle <= math.pi:
            return None
    msg = object.__new__(ImuSample)
    msg.__dict__.update(stamp_s=stamp, gyro_rad_s=gyro, accel_m_s2=None if accel is _ABSENT else accel,
                        roll_rad=None if roll is _ABSENT else roll, pitch_rad=None if pitch is _ABSENT else pitch)
    return msg


def _fast_cmd(d: dict[str, Any]) -> DriveCommand | None:
    """The fast path of :meth:`DriveCommand.from_dict` (None: let the checked path decide)."""
    stamp = _fast_stamp(d)
    speed = _fast_scalar(d.get("speed_m_s"), LIMITS["speed_m_s"])
    turn = _fast_scalar(d.get("turn_rate_rad_s"), LIMITS["turn_rate_rad_s"])
    if stamp is None or speed is None or speed is _ABSENT or turn is None:
        return None
    msg = object.__new__(DriveCommand)
    msg.__dict__.update(stamp_s=stamp, speed_m_s=speed, turn_rate_rad_s=0.0 if turn is _ABSENT else turn or 0.0)
    return msg


_LEG_FIELDS = {"ft": ("force_n", "torque_nm"), "imu": ("gyro_rad_s", "accel_m_s2")}


def leg_sample_from_dict(channel: str, d: Any) -> tuple[float, FloatArray]:
    """One wheel-leg sample (docs/interface.md): ``channel`` ``"ft"`` or ``"imu"``.

    Returns the stamp [s] and the row, shape (6,): force [N] + torque [N m] for ``ft``,
    gyro [rad/s] + specific force [m/s^2] for ``imu``. :class:`MessageError` names the field.
    """
    if channel not in _LEG_FIELDS:
        raise MessageError(f"leg: unknown channel {channel!r}")
    what = f"leg.{channel}"
    if not isinstance(d, Mapping):
        raise MessageError(f"{what}: expected a JSON object")
    stamp = _stamp(d, what)
    a, b = (_vector(d, key, what, 3) for key in _LEG_FIELDS[channel])
    assert a is not None and b is not None   # not optional: _vector raised
    return stamp, np.concatenate([a, b])


def as_float_array(values: Sequence[float] | FloatArray, name: str, n: int | None = None) -> FloatArray:
    """Validated 1-D float array (finite; length ``n`` if given) for the pure APIs."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name}: expected {n} values, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite value (NaN or inf)")
    return a
