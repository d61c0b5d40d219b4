"""TOML configuration -> validated, frozen dataclasses.

Everything the estimators need about a rover (geometry, motors, load split, indicator
settings) and about a soil (Coulomb-Mohr and Bekker parameters) is read here once,
validated with exceptions that name the offending field, and passed down explicitly.

Frames and units: body frame x forward, y left, z up (REP-103); SI units; angles in
radians inside the code (TOML files may give ``*_deg`` fields, converted on load).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ConfigError",
    "MotorConfig",
    "WheelConfig",
    "EncoderIndicatorConfig",
    "GyroIndicatorConfig",
    "CurrentIndicatorConfig",
    "TerrainTractionConfig",
    "SmoothingConfig",
    "RoverConfig",
    "SoilConfig",
    "config_dir",
    "load_rover",
    "load_soil",
    "rover_from_dict",
    "soil_from_dict",
    "resolve_config_path",
    "read_toml",
    "number",
]

GRAVITY_M_S2 = 9.80665
SIDES = ("left", "right")
AXLES = ("front", "center", "rear")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the field."""


# ----------------------------------------------------------------------------- helpers


def config_dir() -> Path:
    """Directory holding the shipped configs (``$SLIPMON_CONFIG_DIR`` overrides)."""
    env = os.environ.get("SLIPMON_CONFIG_DIR")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "configs", here / "data" / "configs"):
        if candidate.is_dir():
            return candidate
    raise ConfigError("cannot find the configs/ directory; set SLIPMON_CONFIG_DIR")


def resolve_config_path(name_or_path: str | os.PathLike[str], kind: str) -> Path:
    """A path as given, or a shipped config by name: ``fluffy`` -> ``configs/rovers/fluffy.toml``."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"{kind} config file not found: {p}")
        return p
    candidate = config_dir() / kind / f"{p.name}.toml"
    if not candidate.is_file():
        known = sorted(q.stem for q in (config_dir() / kind).glob("*.toml"))
        raise ConfigError(f"unknown {kind[:-1]} config {str(name_or_path)!r}; shipped: {', '.join(known)}")
    return candidate


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file; unreadable or invalid files raise :class:`ConfigError` naming the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from e
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e}") from e


def number(d: Mapping[str, Any], key: str, where: str, *, default: float | None = None,
         minimum: float | None = None, maximum: float | None = None, strict_min: bool = False) -> float:
    if key not in d:
        if default is None:
            raise ConfigError(f"{where}.{key}: missing")
        return float(default)
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}.{key}: expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{where}.{key}: must be finite, got {v}")
    if minimum is not None and (v < minimum or (strict_min and v == minimum)):
        op = ">" if strict_min else ">="
        raise ConfigError(f"{where}.{key}: must be {op} {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise ConfigError(f"{where}.{key}: must be <= {maximum}, got {v}")
    return v


def _angle(d: Mapping[str, Any], key: str, where: str, *, default_rad: float | None = None,
           minimum_rad: float | None = None, maximum_rad: float | None = None) -> float:
    """Read ``key_rad`` or ``key_deg`` (converted); returns radians."""
    rad_key, deg_key = f"{key}_rad", f"{key}_deg"
    if rad_key in d and deg_key in d:
        raise ConfigError(f"{where}: give {rad_key} or {deg_key}, not both")
    if deg_key in d:
        v = math.radians(number(d, deg_key, where))
    elif rad_key in d:
        v = number(d, rad_key, where)
    elif default_rad is not None:
        v = default_rad
    else:
        raise ConfigError(f"{where}.{rad_key}: missing (or {deg_key})")
    if minimum_rad is not None and v < minimum_rad:
        raise ConfigError(f"{where}.{key}: must be >= {math.degrees(minimum_rad):g} deg")
    if maximum_rad is not None and v > maximum_rad:
        raise ConfigError(f"{where}.{key}: must be <= {math.degrees(maximum_rad):g} deg")
    return v


def _str(d: Mapping[str, Any], key: str, where: str, *, default: str | None = None,
         choices: Sequence[str] | None = None) -> str:
    if key not in d:
        if default is None:
            raise ConfigError(f"{where}.{key}: missing")
        return default
    v = d[key]
    if not isinstance(v, str) or not v:
        raise ConfigError(f"{where}.{key}: expected a non-empty string, got {v!r}")
    if choices is not None and v not in choices:
        raise ConfigError(f"{where}.{key}: must be one of {', '.join(choices)}, got {v!r}")
    return v


def _bool(d: Mapping[str, Any], key: str, where: str, default: bool) -> bool:
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(f"{where}.{key}: expected true/false, got {v!r}")
    return v


def _points(d: Mapping[str, Any], key: str, where: str, default: Sequence[float], n: int) -> tuple[float, ...]:
    v = d.get(key, list(default))
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ConfigError(f"{where}.{key}: expected a list of {n} numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
            raise ConfigError(f"{where}.{key}[{i}]: expected a finite number, got {x!r}")
        out.append(float(x))
    if any(b < a for a, b in zip(out, out[1:], strict=False)):
        raise ConfigError(f"{where}.{key}: break points must be non-decreasing, got {out}")
    return tuple(out)


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")


# ----------------------------------------------------------------------------- rover


@dataclass(frozen=True)
class MotorConfig:
    """A drive motor and its gearbox: wheel torque = gear_ratio * efficiency * k_t * (I - I_0)."""

    id: str
    torque_constant_nm_a: float
    gear_ratio: float
    efficiency: float
    no_load_current_a: float


@dataclass(frozen=True)
class WheelConfig:
    """One wheel. ``position_m`` is the wheel-soil contact point in the body frame."""

    id: str
    side: str                      # "left" | "right"
    axle: str                      # "front" | "center" | "rear"
    position_m: tuple[float, float, float]
    radius_m: float
    width_m: float
    steerable: bool
    motor: str                     # id of the motor that drives it (several wheels may share one)
    load_fraction: float           # share of the rover's weight on this wheel on level ground
    current_indicator: bool        # False: excluded from the current indicator
    encoder_counts_per_rev: float  # encoder counts per wheel revolution (after the gearbox)


@dataclass(frozen=True)
class EncoderIndicatorConfig:
    """Memberships of the EI, on speed differences normalised by the reference speed.

    ``small`` and ``large`` are triangle break points (a, b, c) in units of the
    reference speed, i.e. the physical break point in m/s is ``x * v_ref``.
    """

    small: tuple[float, float, float] = (0.0, 0.0, 0.3)
    large: tuple[float, float, float] = (0.0, 0.3, 0.3)
    min_reference_speed_m_s: float = 0.01


@dataclass(frozen=True)
class GyroIndicatorConfig:
    """Memberships of the GI on |w_enc - w_gyro| * b / v_ref (dimensionless, see docs)."""

    small: tuple[float, float, float] = (0.0, 0.0, 0.3)
    large: tuple[float, float, float] = (0.0, 0.3, 0.3)
    min_reference_speed_m_s: float = 0.01


@dataclass(frozen=True)
class TerrainTractionConfig:
    """How the rover's wheels grip one terrain (a soil config by name), for the CI's I_max.

    ``rear_contact_ratio``: lambda = theta_2 / theta_1, the rear contact arc of the wheel on this
    soil as a share of the front arc (Wong-Reece; 0 = Bekker's front arc only).
    ``traction_factor``: measured I_max / modelled I_max, from a full-slip calibration run
    (``slipmon calibrate-current``; 1 = uncalibrated model). ``source``: where they come from.
    """

    rear_contact_ratio: float = 0.0
    traction_factor: float = 1.0
    source: str = ""


@dataclass(frozen=True)
class CurrentIndicatorConfig:
    """Eq. 4: |I_max - I_i| <= dI + C_theta * |pitch|, fuzzified on u = |I_max - I_i| / (dI + C_theta|pitch|).

    ``membership`` gives the u values (u_full, u_zero) between which the per-motor
    slip confidence falls linearly from 1 to 0; u = 1 (the crisp condition) must lie
    strictly between them so that confidence 0.5 is the crisp boundary. ``terrain`` maps a
    soil name to its :class:`TerrainTractionConfig` (soils not listed: the defaults), as pairs.
    """

    delta_fraction: float = 0.10                  # dI as a fraction of I_max (paper: 10 %)
    c_theta_a_rad: float = 0.0                    # C_theta [A/rad]
    membership: tuple[float, float] = (0.5, 1.5)
    max_traction_current_a: Mapping[str, float] | None = None  # measured I_max per motor, overrides the model
    min_sinkage_m: float = 1e-4                   # floor of the static sinkage used for the contact patch
    full_slip_shear: bool = True                  # I_max from the thrust reachable at 100 % slip (see docs)
    load_transfer: bool = True                    # wheel loads from the suspension lever rule at the IMU pitch
    terrain: tuple[tuple[str, TerrainTractionConfig], ...] = ()  # (soil name, entry) pairs: hashable
    current_noise_a: float = 0.01                 # 1 sigma of a motor current reading (noise + ripple)
    slip_threshold: float = 0.25                  # partial-slip test: a wheel slips above this slip ratio

    def traction(self, soil_name: str) -> TerrainTractionConfig:
        """The terrain entry for ``soil_name`` (defaults where the soil is not listed)."""
        return dict(self.terrain).get(soil_name, TerrainTractionConfig())


@dataclass(frozen=True)
class SmoothingConfig:
    """Kalman smoothing of confidences (random-walk model) and encoder angle filtering."""

    confidence_process_var_per_s: float = 0.5     # q of the random walk [1/s]
    confidence_measurement_var: float = 0.05      # r of one raw confidence
    encoder_angle_var_rad2: float = 1e-6          # measurement variance of one encoder angle
    encoder_accel_var_rad2_s4: float = 50.0       # white-acceleration spectral density


@dataclass(frozen=True)
class RoverConfig:
    name: str
    description: str
    mass_kg: float
    sample_period_s: float               # wheel states (encoders, steering, currents)
    imu_sample_period_s: float           # IMU (defaults to sample_period_s)
    track_width_m: float                 # b: lateral distance between left and right wheels
    effective_track_width_m: float       # b used by Eq. 1 (skid-steer: larger than the geometric b)
    wheels: tuple[WheelConfig, ...]
    motors: tuple[MotorConfig, ...]
    encoder: EncoderIndicatorConfig = field(default_factory=EncoderIndicatorConfig)
    gyro: GyroIndicatorConfig = field(default_factory=GyroIndicatorConfig)
    current: CurrentIndicatorConfig = field(default_factory=CurrentIndicatorConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)

    @property
    def wheel_ids(self) -> tuple[str, ...]:
        return tuple(w.id for w in self.wheels)

    @property
    def motor_ids(self) -> tuple[str, ...]:
        return tuple(m.id for m in self.motors)

    def wheel_index(self, wheel_id: str) -> int:
        for i, w in enumerate(self.wheels):
            if w.id == wheel_id:
                return i
        raise KeyError(f"unknown wheel id {wheel_id!r}; rover {self.name!r} has {', '.join(self.wheel_ids)}")

    def wheel(self, side: str, axle: str) -> WheelConfig | None:
        for w in self.wheels:
            if w.side == side and w.axle == axle:
                return w
        return None

    def motor(self, motor_id: str) -> MotorConfig:
        for m in self.motors:
            if m.id == motor_id:
                return m
        raise KeyError(f"unknown motor id {motor_id!r}")

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2


_WHEEL_KEYS = {"id", "side", "axle", "position_m", "radius_m", "width_m", "steerable", "motor",
               "load_fraction", "current_indicator", "encoder_counts_per_rev"}
_MOTOR_KEYS = {"id", "torque_constant_nm_a", "gear_ratio", "efficiency", "no_load_current_a"}


def _motor(d: Mapping[str, Any], where: str, default: Mapping[str, Any] | None = None,
           motor_id: str | None = None) -> MotorConfig:
    merged = dict(default or {})
    merged.update(d)
    _check_keys(merged, _MOTOR_KEYS, where)
    return MotorConfig(
        id=motor_id if motor_id is not None else _str(merged, "id", where),
        torque_constant_nm_a=number(merged, "torque_constant_nm_a", where, minimum=0.0, strict_min=True),
        gear_ratio=number(merged, "gear_ratio", where, minimum=0.0, strict_min=True),
        efficiency=number(merged, "efficiency", where, minimum=0.0, maximum=1.0, strict_min=True),
        no_load_current_a=number(merged, "no_load_current_a", where, minimum=0.0),
    )


def rover_from_dict(d: Mapping[str, Any], source: str = "<rover>") -> RoverConfig:
    """Build and validate a :class:`RoverConfig` from parsed TOML."""
    _check_keys(d, {"name", "description", "mass_kg", "sample_period_s", "track_width_m",
                    "effective_track_width_m", "imu_sample_period_s", "motor", "motors", "wheels", "indicators",
                    "smoothing", "source"}, source)
    name = _str(d, "name", source)
    mass = number(d, "mass_kg", source, minimum=0.0, strict_min=True)
    period = number(d, "sample_period_s", source, minimum=0.0, strict_min=True)
    imu_period = number(d, "imu_sample_period_s", source, default=period, minimum=0.0, strict_min=True)
    b = number(d, "track_width_m", source, minimum=0.0, strict_min=True)
    b_eff = number(d, "effective_track_width_m", source, default=b, minimum=0.0, strict_min=True)

    raw_wheels = d.get("wheels")
    if not isinstance(raw_wheels, list) or not raw_wheels:
        raise ConfigError(f"{source}.wheels: expected a non-empty array of tables")
    default_motor = d.get("motor", {})
    if not isinstance(default_motor, dict):
        raise ConfigError(f"{source}.motor: expected a table")
    explicit_motors: dict[str, MotorConfig] = {}
    for i, m in enumerate(d.get("motors", [])):
        if not isinstance(m, dict):
            raise ConfigError(f"{source}.motors[{i}]: expected a table")
        mc = _motor(m, f"{source}.motors[{i}]", default_motor)
        if mc.id in explicit_motors:
            raise ConfigError(f"{source}.motors[{i}].id: duplicate motor id {mc.id!r}")
        explicit_motors[mc.id] = mc

    wheels: list[WheelConfig] = []
    seen: set[str] = set()
    for i, w in enumerate(raw_wheels):
        where = f"{source}.wheels[{i}]"
        if not isinstance(w, dict):
            raise ConfigError(f"{where}: expected a table")
        _check_keys(w, _WHEEL_KEYS, where)
        wid = _str(w, "id", where)
        if wid in seen:
            raise ConfigError(f"{where}.id: duplicate wheel id {wid!r}")
        seen.add(wid)
        pos = w.get("position_m")
        if (not isinstance(pos, list) or len(pos) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                           for x in pos)):
            raise ConfigError(f"{where}.position_m: expected [x, y, z] finite numbers, got {pos!r}")
        side = _str(w, "side", where, choices=SIDES)
        if side == "left" and pos[1] <= 0 or side == "right" and pos[1] >= 0:
            raise ConfigError(f"{where}.position_m: a {side} wheel must have y {'>' if side == 'left' else '<'} 0 "
                              "(body frame: x forward, y left, z up)")
        wheels.append(WheelConfig(
            id=wid,
            side=side,
            axle=_str(w, "axle", where, choices=AXLES),
            position_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            radius_m=number(w, "radius_m", where, minimum=0.0, strict_min=True),
            width_m=number(w, "width_m", where, minimum=0.0, strict_min=True),
            steerable=_bool(w, "steerable", where, False),
            motor=_str(w, "motor", where, default=wid),
            load_fraction=number(w, "load_fraction", where, minimum=0.0, maximum=1.0),
            current_indicator=_bool(w, "current_indicator", where, True),
            encoder_counts_per_rev=number(w, "encoder_counts_per_rev", where, default=4096.0,
                                        minimum=0.0, strict_min=True),
        ))
    total = sum(w.load_fraction for w in wheels)
    if abs(total - 1.0) > 1e-3:
        raise ConfigError(f"{source}.wheels: load_fraction must sum to 1, got {total:.4f}")
    pairs = {(w.side, w.axle) for w in wheels}
    if len(pairs) != len(wheels):
        raise ConfigError(f"{source}.wheels: two wheels share the same (side, axle)")

    motors: list[MotorConfig] = []
    for mid in dict.fromkeys(w.motor for w in wheels):
        if mid in explicit_motors:
            motors.append(explicit_motors.pop(mid))
        else:
            if not default_motor:
                raise ConfigError(f"{source}: motor {mid!r} is not in [[motors]] and there is no default [motor]")
            motors.append(_motor({}, f"{source}.motor", default_motor, motor_id=mid))
    if explicit_motors:
        raise ConfigError(f"{source}.motors: motor(s) {', '.join(explicit_motors)} drive no wheel")

    ind = d.get("indicators", {})
    if not isinstance(ind, dict):
        raise ConfigError(f"{source}.indicators: expected a table")
    _check_keys(ind, {"encoder", "gyro", "current"}, f"{source}.indicators")
    enc = _speed_memberships(ind.get("encoder", {}), f"{source}.indicators.encoder", EncoderIndicatorConfig)
    gyr = _speed_memberships(ind.get("gyro", {}), f"{source}.indicators.gyro", GyroIndicatorConfig)
    cur = _current_cfg(ind.get("current", {}), f"{source}.indicators.current", {m.id for m in motors})
    smo = _smoothing_cfg(d.get("smoothing", {}), f"{source}.smoothing")
    return RoverConfig(name=name, description=str(d.get("description", "")), mass_kg=mass,
                       sample_period_s=period, imu_sample_period_s=imu_period, track_width_m=b,
                       effective_track_width_m=b_eff,
                       wheels=tuple(wheels), motors=tuple(motors), encoder=enc, gyro=gyr, current=cur,
                       smoothing=smo)


def _speed_memberships(d: Any, where: str, cls: type[Any]) -> Any:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    _check_keys(d, {"small", "large", "min_reference_speed_m_s"}, where)
    base = cls()
    small = _points(d, "small", where, base.small, 3)
    large = _points(d, "large", where, base.large, 3)
    if small[0] < 0 or large[0] < 0:
        raise ConfigError(f"{where}: membership break points must be >= 0 (inputs are magnitudes)")
    if large[2] <= 0:
        raise ConfigError(f"{where}.large: upper break point must be > 0")
    return cls(small=small, large=large,
               min_reference_speed_m_s=number(d, "min_reference_speed_m_s", where,
                                            default=base.min_reference_speed_m_s, minimum=0.0,
                                            strict_min=True))


def _slip_threshold(d: Mapping[str, Any], where: str, default: float) -> float:
    v = number(d, "slip_threshold", where, default=default, minimum=0.0, strict_min=True, maximum=1.0)
    if v >= 1.0:
        raise ConfigError(f"{where}.slip_threshold: must be < 1, got {v}")
    return v


def _current_cfg(d: Any, where: str, motor_ids: set[str]) -> CurrentIndicatorConfig:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    _check_keys(d, {"delta_fraction", "c_theta_a_rad", "c_theta_a_deg", "membership", "max_traction_current_a",
                    "min_sinkage_m", "full_slip_shear", "load_transfer", "terrain", "current_noise_a",
                    "slip_threshold"}, where)
    base = CurrentIndicatorConfig()
    if "c_theta_a_deg" in d:
        c_theta = number(d, "c_theta_a_deg", where, minimum=0.0) * 180.0 / math.pi  # A/deg -> A/rad
    else:
        c_theta = number(d, "c_theta_a_rad", where, default=base.c_theta_a_rad, minimum=0.0)
    mem = _points(d, "membership", where, base.membership, 2)
    if not (mem[0] < 1.0 < mem[1]):
        raise ConfigError(f"{where}.membership: need u_full < 1 < u_zero, got {list(mem)}")
    imax = d.get("max_traction_current_a")
    imax_map: dict[str, float] | None = None
    if imax is not None:
        if not isinstance(imax, dict):
            raise ConfigError(f"{where}.max_traction_current_a: expected a table motor_id = amps")
        imax_map = {}
        for k in imax:
            if k not in motor_ids:
                raise ConfigError(f"{where}.max_traction_current_a: unknown motor id {k!r}")
            imax_map[k] = number(imax, k, f"{where}.max_traction_current_a", minimum=0.0, strict_min=True)
    terr = d.get("terrain")
    terr_map: dict[str, TerrainTractionConfig] = {}
    if terr is not None:
        if not isinstance(terr, dict):
            raise ConfigError(f"{where}.terrain: expected tables [{where}.terrain.<soil name>]")
        for soil_name, t in terr.items():
            wt = f"{where}.terrain.{soil_name}"
            if not isinstance(t, dict):
                raise ConfigError(f"{wt}: expected a table")
            _check_keys(t, {"rear_contact_ratio", "traction_factor", "source"}, wt)
            src = t.get("source", "")
            if not isinstance(src, str):
                raise ConfigError(f"{wt}.source: expected a string, got {src!r}")
            terr_map[soil_name] = TerrainTractionConfig(
                rear_contact_ratio=number(t, "rear_contact_ratio", wt, default=0.0, minimum=0.0, maximum=0.9),
                traction_factor=number(t, "traction_factor", wt, default=1.0, minimum=0.0, maximum=10.0,
                                       strict_min=True),
                source=src,
            )
    return CurrentIndicatorConfig(
        delta_fraction=number(d, "delta_fraction", where, default=base.delta_fraction, minimum=0.0,
                            strict_min=True),
        c_theta_a_rad=c_theta,
        membership=(mem[0], mem[1]),
        max_traction_current_a=imax_map,
        min_sinkage_m=number(d, "min_sinkage_m", where, default=base.min_sinkage_m, minimum=0.0, strict_min=True),
        full_slip_shear=_bool(d, "full_slip_shear", where, base.full_slip_shear),
        load_transfer=_bool(d, "load_transfer", where, base.load_transfer),
        terrain=tuple(sorted(terr_map.items())),
        current_noise_a=number(d, "current_noise_a", where, default=base.current_noise_a, minimum=0.0,
                               strict_min=True),
        slip_threshold=_slip_threshold(d, where, base.slip_threshold),
    )


def _smoothing_cfg(d: Any, where: str) -> SmoothingConfig:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    base = SmoothingConfig()
    _check_keys(d, set(base.__dataclass_fields__), where)
    return SmoothingConfig(**{k: number(d, k, where, default=getattr(base, k), minimum=0.0, strict_min=True)
                              for k in base.__dataclass_fields__})


def load_rover(name_or_path: str | os.PathLike[str]) -> RoverConfig:
    """Load a rover config by path or shipped name (``fluffy``, ``husky``)."""
    path = resolve_config_path(name_or_path, "rovers")
    return rover_from_dict(read_toml(path), str(path))


# ----------------------------------------------------------------------------- soil


@dataclass(frozen=True)
class SoilConfig:
    """Soil parameters: Coulomb-Mohr (c, phi), Janosi-Hanamoto shear modulus K, Bekker (n, k_c, k_phi).

    Bekker pressure-sinkage: p = (k_c / b + k_phi) z^n with b the smaller plate/wheel
    dimension; ``k_c`` in N/m^(n+1), ``k_phi`` in N/m^(n+2).
    """

    name: str
    description: str
    cohesion_pa: float
    friction_angle_rad: float
    shear_modulus_m: float
    sinkage_exponent: float
    k_c: float
    k_phi: float
    bulk_density_kg_m3: float
    source: str = ""


def soil_from_dict(d: Mapping[str, Any], source: str = "<soil>") -> SoilConfig:
    _check_keys(d, {"name", "description", "cohesion_pa", "friction_angle_deg", "friction_angle_rad",
                    "shear_modulus_m", "sinkage_exponent", "k_c", "k_phi", "bulk_density_kg_m3", "source"},
                source)
    return SoilConfig(
        name=_str(d, "name", source),
        description=str(d.get("description", "")),
        cohesion_pa=number(d, "cohesion_pa", source, minimum=0.0),
        friction_angle_rad=_angle(d, "friction_angle", source, minimum_rad=0.0, maximum_rad=math.radians(60)),
        shear_modulus_m=number(d, "shear_modulus_m", source, minimum=0.0, strict_min=True),
        sinkage_exponent=number(d, "sinkage_exponent", source, minimum=0.0, maximum=2.9, strict_min=True),
        k_c=number(d, "k_c", source),
        k_phi=number(d, "k_phi", source, minimum=0.0, strict_min=True),
        bulk_density_kg_m3=number(d, "bulk_density_kg_m3", source, minimum=0.0, strict_min=True),
        source=str(d.get("source", "")),
    )


def load_soil(name_or_path: str | os.PathLike[str]) -> SoilConfig:
    """Load a soil config by path or shipped name (``dry_sand``, ``loose_sand``, ...)."""
    path = resolve_config_path(name_or_path, "soils")
    return soil_from_dict(read_toml(path), str(path))
