"""Drive scenarios as config: ``configs/scenarios/*.toml`` -> a validated, frozen :class:`Scenario`.

A scenario names a rover and a soil config, a terrain profile along the path (flat, a
slope after a flat approach, mounds), a drive command (speed, turn rate), external forces
(the strings of the paper's GI test), sensor noise levels, the seed and the ground-truth
AWS threshold. The same scenario and seed give the same log bit for bit.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from monitor.config import ConfigError, RoverConfig, SoilConfig, config_dir, load_rover, load_soil, number

__all__ = [
    "Mound",
    "Terrain",
    "ExternalForce",
    "SensorNoise",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
    "shipped_scenarios",
]


@dataclass(frozen=True)
class Mound:
    """Raised-cosine sand mound: ``height_m`` high over a base ``length_m`` long, centred at ``center_m``."""

    center_m: float
    height_m: float
    length_m: float


@dataclass(frozen=True)
class Terrain:
    """Height profile along the path coordinate p (horizontal distance from the start) [m].

    ``profile``: ``flat``; ``slope`` (flat for ``approach_m``, then a plane rising at
    ``slope_rad`` for ``length_m``, then flat); ``mounds`` (flat plus :class:`Mound` s,
    repeating every ``period_m`` if > 0).
    """

    profile: str = "flat"
    approach_m: float = 0.0
    length_m: float = 0.0
    slope_rad: float = 0.0
    mounds: tuple[Mound, ...] = ()
    period_m: float = 0.0
    layer_depth_m: float = 0.0  # informative (sand layer on plywood); no rigid base is modelled


@dataclass(frozen=True)
class ExternalForce:
    """A force along -x of the body (a string holding the rover back) between ``start_s`` and ``end_s``."""

    start_s: float
    end_s: float
    force_n: float


@dataclass(frozen=True)
class SensorNoise:
    """Noise, bias and quantisation of the simulated sensors (1-sigma values unless stated)."""

    imu_rate_hz: float = 0.0  # 0: the rover config's IMU rate (1 / imu_sample_period_s)
    command_rate_hz: float = 10.0
    gyro_noise_rad_s: float = 0.0035  # white noise per sample (MEMS, ~0.2 deg/s)
    gyro_bias_rad_s: float = 0.002  # initial z bias (drawn once, this sigma)
    gyro_bias_walk_rad_s_per_sqrt_s: float = 2e-5  # bias random walk
    accel_noise_m_s2: float = 0.03
    attitude_noise_rad: float = 0.002  # roll/pitch from the IMU's filter
    current_noise_a: float = 0.004
    current_ripple_fraction: float = 0.03  # commutation ripple, fraction of the load current
    current_lsb_a: float = 0.001  # ADC resolution
    steer_noise_rad: float = 0.002
    steer_lsb_rad: float = 0.0017  # 0.1 deg potentiometer resolution
    wheel_speed_jitter: float = 0.01  # speed-loop tracking error, fraction of the setpoint (AR(1))
    wheel_speed_jitter_tau_s: float = 0.2


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    rover: RoverConfig
    soil: SoilConfig
    rover_source: str  # path of the rover TOML (its text goes into the log's metadata)
    soil_source: str
    seed: int
    duration_s: float  # the run ends here, or earlier when the path end is reached
    stop_at_m: float | None  # end of the path (horizontal distance), if any
    speed_m_s: float
    turn_rate_rad_s: float
    accel_m_s2: float  # command ramp at the start
    terrain: Terrain
    forces: tuple[ExternalForce, ...]
    noise: SensorNoise
    rear_ratio: float  # Wong-Reece rear contact angle ratio, calibrated on the single-wheel data
    strength_cov: float  # spatial variability of the soil's shear strength (coefficient of variation)
    strength_corr_length_m: float
    aws_threshold: float  # ground-truth AWS: speed deficit and every wheel's |slip| above this
    source: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)


def _num(
    d: Mapping[str, Any],
    key: str,
    where: str,
    default: float | None = None,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
) -> float:
    return number(d, key, where, default=default, minimum=minimum, maximum=maximum)


def _keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    bad = sorted(set(d) - allowed)
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(bad)}; allowed: {', '.join(sorted(allowed))}")


def _table(d: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{where}.{key}: expected a table")
    return v


def scenario_from_dict(d: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate parsed TOML into a :class:`Scenario` (errors name the field)."""
    _keys(
        d,
        {
            "name",
            "description",
            "rover",
            "soil",
            "seed",
            "duration_s",
            "drive",
            "terrain",
            "forces",
            "sensors",
            "terramechanics",
            "truth",
            "source",
        },
        source,
    )
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}.name: expected a non-empty string")
    for k in ("rover", "soil"):
        if not isinstance(d.get(k), str) or not d.get(k):
            raise ConfigError(f"{source}.{k}: expected a config name or path")
    from monitor.config import resolve_config_path

    rover_path = resolve_config_path(d["rover"], "rovers")
    soil_path = resolve_config_path(d["soil"], "soils")
    rover = load_rover(rover_path)
    soil = load_soil(soil_path)
    seed = d.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{source}.seed: expected an integer >= 0, got {seed!r}")
    duration = _num(d, "duration_s", source, minimum=1.0, maximum=86400.0)

    drive = _table(d, "drive", source)
    w = f"{source}.drive"
    _keys(drive, {"speed_m_s", "turn_rate_deg_s", "stop_at_m", "accel_m_s2"}, w)
    speed = _num(drive, "speed_m_s", w, minimum=-5.0, maximum=5.0)
    turn = math.radians(_num(drive, "turn_rate_deg_s", w, 0.0, minimum=-90.0, maximum=90.0))
    stop = _num(drive, "stop_at_m", w, minimum=0.0) if "stop_at_m" in drive else None
    accel = _num(drive, "accel_m_s2", w, 0.1, minimum=1e-3)

    ter = _table(d, "terrain", source)
    w = f"{source}.terrain"
    _keys(ter, {"profile", "approach_m", "length_m", "slope_deg", "mounds", "period_m", "layer_depth_m"}, w)
    profile = ter.get("profile", "flat")
    if profile not in ("flat", "slope", "mounds"):
        raise ConfigError(f"{w}.profile: must be flat, slope or mounds, got {profile!r}")
    mounds = []
    raw_mounds = ter.get("mounds", [])
    if not isinstance(raw_mounds, list):
        raise ConfigError(f"{w}.mounds: expected an array of tables")
    for i, m in enumerate(raw_mounds):
        wm = f"{w}.mounds[{i}]"
        if not isinstance(m, dict):
            raise ConfigError(f"{wm}: expected a table")
        _keys(m, {"center_m", "height_m", "length_m"}, wm)
        mounds.append(
            Mound(
                _num(m, "center_m", wm),
                _num(m, "height_m", wm, minimum=0.0, maximum=2.0),
                _num(m, "length_m", wm, minimum=0.05),
            )
        )
    if profile == "mounds" and not mounds:
        raise ConfigError(f"{w}.mounds: profile 'mounds' needs at least one mound")
    terrain = Terrain(
        profile=profile,
        approach_m=_num(ter, "approach_m", w, 0.0, minimum=0.0),
        length_m=_num(ter, "length_m", w, 0.0, minimum=0.0),
        slope_rad=math.radians(_num(ter, "slope_deg", w, 0.0, minimum=-35.0, maximum=35.0)),
        mounds=tuple(mounds),
        period_m=_num(ter, "period_m", w, 0.0, minimum=0.0),
        layer_depth_m=_num(ter, "layer_depth_m", w, 0.0, minimum=0.0),
    )
    if profile == "slope" and terrain.length_m <= 0:
        raise ConfigError(f"{w}.length_m: profile 'slope' needs length_m > 0")

    forces = []
    raw_f = d.get("forces", [])
    if not isinstance(raw_f, list):
        raise ConfigError(f"{source}.forces: expected an array of tables")
    for i, f in enumerate(raw_f):
        wf = f"{source}.forces[{i}]"
        if not isinstance(f, dict):
            raise ConfigError(f"{wf}: expected a table")
        _keys(f, {"start_s", "end_s", "force_n"}, wf)
        ef = ExternalForce(
            _num(f, "start_s", wf, minimum=0.0), _num(f, "end_s", wf, minimum=0.0), _num(f, "force_n", wf)
        )
        if ef.end_s <= ef.start_s:
            raise ConfigError(f"{wf}.end_s: must be > start_s")
        forces.append(ef)

    sen = _table(d, "sensors", source)
    w = f"{source}.sensors"
    base = SensorNoise()
    _keys(sen, set(base.__dataclass_fields__), w)
    noise = SensorNoise(**{k: _num(sen, k, w, getattr(base, k), minimum=0.0) for k in base.__dataclass_fields__})
    if noise.command_rate_hz <= 0:
        raise ConfigError(f"{w}.command_rate_hz: must be > 0")
    if noise.imu_rate_hz == 0:
        from dataclasses import replace

        noise = replace(noise, imu_rate_hz=1.0 / getattr(rover, "imu_sample_period_s", rover.sample_period_s))
    if 1.0 / noise.imu_rate_hz > rover.sample_period_s + 1e-12:
        raise ConfigError(
            f"{w}.imu_rate_hz: the IMU must be at least as fast as the wheel states "
            f"({1.0 / rover.sample_period_s:g} Hz)"
        )
    if noise.wheel_speed_jitter_tau_s <= 0:
        raise ConfigError(f"{w}.wheel_speed_jitter_tau_s: must be > 0")

    tm = _table(d, "terramechanics", source)
    _keys(tm, {"rear_ratio", "strength_cov", "strength_corr_length_m"}, f"{source}.terramechanics")
    rear = _num(tm, "rear_ratio", f"{source}.terramechanics", 0.6, minimum=0.0, maximum=0.9)
    cov = _num(tm, "strength_cov", f"{source}.terramechanics", 0.07, minimum=0.0, maximum=0.4)
    corr = _num(tm, "strength_corr_length_m", f"{source}.terramechanics", 0.3, minimum=0.01, maximum=100.0)
    tr = _table(d, "truth", source)
    _keys(tr, {"aws_threshold"}, f"{source}.truth")
    thr = _num(tr, "aws_threshold", f"{source}.truth", 0.2, minimum=0.0, maximum=1.0)
    return Scenario(
        name=name,
        description=str(d.get("description", "")),
        rover=rover,
        soil=soil,
        rover_source=str(rover_path),
        soil_source=str(soil_path),
        seed=seed,
        duration_s=duration,
        stop_at_m=stop,
        speed_m_s=speed,
        turn_rate_rad_s=turn,
        accel_m_s2=accel,
        terrain=terrain,
        forces=tuple(forces),
        noise=noise,
        rear_ratio=rear,
        strength_cov=cov,
        strength_corr_length_m=corr,
        aws_threshold=thr,
        source=str(d.get("source", "")),
    )


def load_scenario(name_or_path: str | os.PathLike[str]) -> Scenario:
    """Load ``configs/scenarios/<name>.toml`` or a path."""
    from monitor.config import resolve_config_path

    path = resolve_config_path(name_or_path, "scenarios")
    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from e
    return scenario_from_dict(d, str(path))


def shipped_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.toml"))


def scenario_dir() -> Path:
    return config_dir() / "scenarios"
