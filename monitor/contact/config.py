"""Wheel-leg module and terrain configuration (``configs/contact/*.toml``) -> frozen dataclasses.

Validated once on load; every error names the offending field. See the TOML files for
the sources of each value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from monitor.config import ConfigError, config_dir, number, read_toml

__all__ = [
    "WheelLegConfig",
    "TerrainConfig",
    "load_wheel_leg",
    "load_terrains",
    "contact_config_dir",
]


def contact_config_dir() -> Path:
    """``configs/contact`` (``$SLIPMON_CONFIG_DIR/contact`` when set)."""
    return config_dir() / "contact"


def _read(path: Path) -> dict[str, Any]:
    return read_toml(path)


def _number(d: Mapping[str, Any], key: str, where: str, minimum: float | None = None, strict: bool = False) -> float:
    return number(d, key, where, minimum=minimum, strict_min=strict)


def _triple(d: Mapping[str, Any], key: str, where: str) -> tuple[float, float, float]:
    v = d.get(key)
    if not isinstance(v, list) or len(v) != 3:
        raise ConfigError(f"{where}.{key}: expected a list of 3 numbers, got {v!r}")
    out = tuple(_number({"x": x}, "x", f"{where}.{key}", minimum=0.0) for x in v)
    return (out[0], out[1], out[2])


@dataclass(frozen=True)
class WheelLegConfig:
    """The wheel-leg module, its controller (Algorithm 1), testbed and sensors. SI units."""

    wheel_radius_m: float
    wheel_width_m: float
    foot_length_m: float
    foot_width_m: float
    foot_mass_kg: float
    ft_height_m: float
    initial_height_m: float
    max_reach_m: float
    controller_rate_hz: float
    descent_speed_m_s: float
    lift_speed_m_s: float
    support_time_s: float
    stroke_max_m: float
    kp_m_per_n: float
    ki_m_per_n_s: float
    kd_m_s_per_n: float
    leg_stiffness_n_m: float
    leg_damping_ratio: float
    leg_stiffness_x_n_m: float
    period_factor: float
    commanded_slip: float
    settle_time_s: float
    ft_rate_hz: float
    imu_rate_hz: float
    force_noise_n: tuple[float, float, float]
    torque_noise_n_m: tuple[float, float, float]
    force_bias_n: float
    gyro_noise_rad_s: float
    accel_noise_m_s2: float
    name: str = "wheel_leg"


_POSITIVE = {
    "wheel_radius_m",
    "wheel_width_m",
    "foot_length_m",
    "foot_width_m",
    "foot_mass_kg",
    "initial_height_m",
    "max_reach_m",
    "rate_hz",
    "descent_speed_m_s",
    "lift_speed_m_s",
    "support_time_s",
    "stroke_max_m",
    "leg_stiffness_n_m",
    "leg_damping_ratio",
    "leg_stiffness_x_n_m",
    "ft_rate_hz",
    "imu_rate_hz",
}


def wheel_leg_from_dict(d: Mapping[str, Any], source: str = "<wheel_leg>") -> WheelLegConfig:
    """Validate a parsed ``wheel_leg.toml``."""
    out: dict[str, Any] = {}
    for section in ("geometry", "controller", "testbed", "sensors"):
        if not isinstance(d.get(section), Mapping):
            raise ConfigError(f"{source}: [{section}] missing")
    for section, keys in (
        (
            "geometry",
            (
                "wheel_radius_m",
                "wheel_width_m",
                "foot_length_m",
                "foot_width_m",
                "foot_mass_kg",
                "ft_height_m",
                "initial_height_m",
                "max_reach_m",
            ),
        ),
        (
            "controller",
            (
                "rate_hz",
                "descent_speed_m_s",
                "lift_speed_m_s",
                "support_time_s",
                "stroke_max_m",
                "kp_m_per_n",
                "ki_m_per_n_s",
                "kd_m_s_per_n",
                "leg_stiffness_n_m",
                "leg_damping_ratio",
                "leg_stiffness_x_n_m",
                "period_factor",
            ),
        ),
        ("testbed", ("commanded_slip", "settle_time_s")),
        ("sensors", ("ft_rate_hz", "imu_rate_hz", "force_bias_n", "gyro_noise_rad_s", "accel_noise_m_s2")),
    ):
        for k in keys:
            name = "controller_rate_hz" if k == "rate_hz" else k
            out[name] = _number(d[section], k, f"{source}:{section}", minimum=0.0, strict=k in _POSITIVE)
    out["force_noise_n"] = _triple(d["sensors"], "force_noise_n", f"{source}:sensors")
    out["torque_noise_n_m"] = _triple(d["sensors"], "torque_noise_n_m", f"{source}:sensors")
    if out["period_factor"] <= 4.0:
        raise ConfigError(
            f"{source}:controller.period_factor: T = k pi / omega needs k > 4 "
            f"(T > T_min = 4 pi / omega), got {out['period_factor']}"
        )
    if not out["commanded_slip"] < 0.5:
        raise ConfigError(f"{source}:testbed.commanded_slip: must be in [0, 0.5), got {out['commanded_slip']}")
    if out["max_reach_m"] <= out["initial_height_m"]:
        raise ConfigError(f"{source}:geometry.max_reach_m: must exceed initial_height_m (reach below the surface)")
    if abs(out["imu_rate_hz"] / out["ft_rate_hz"] - round(out["imu_rate_hz"] / out["ft_rate_hz"])) > 1e-9:
        raise ConfigError(f"{source}:sensors.imu_rate_hz: must be an integer multiple of ft_rate_hz")
    return WheelLegConfig(name=str(d.get("name", "wheel_leg")), **out)


def load_wheel_leg(path: str | Path | None = None) -> WheelLegConfig:
    """Load ``configs/contact/wheel_leg.toml`` (or the given file)."""
    p = Path(path) if path is not None else contact_config_dir() / "wheel_leg.toml"
    return wheel_leg_from_dict(_read(p), str(p))


@dataclass(frozen=True)
class TerrainConfig:
    """One granular medium's contact-physics parameters (SI; angles in radians)."""

    name: str
    cohesion_pa: float
    friction_angle_cv_rad: float
    shear_modulus_m: float
    sinkage_exponent: float
    slip_sinkage_exponent: float
    k_c: float
    k_phi: float
    theta_m_a0: float
    theta_m_a1: float
    relative_density: float
    bolton_q: float
    rebound_fraction: float


def terrain_from_dict(name: str, d: Mapping[str, Any], source: str = "<terrains>") -> TerrainConfig:
    where = f"{source}:{name}"
    allowed = {f.name for f in fields(TerrainConfig)} - {"name", "friction_angle_cv_rad"} | {"friction_angle_cv_deg"}
    extra = set(d) - allowed
    if extra:
        raise ConfigError(f"{where}: unknown keys {sorted(extra)}")
    phi = _number(d, "friction_angle_cv_deg", where, minimum=0.0, strict=True)
    if phi >= 60.0:
        raise ConfigError(f"{where}.friction_angle_cv_deg: must be < 60, got {phi}")
    vals = {
        k: _number(d, k, where, minimum=0.0, strict=k in {"shear_modulus_m", "sinkage_exponent", "k_phi", "bolton_q"})
        for k in allowed - {"friction_angle_cv_deg"}
    }
    if vals["relative_density"] > 1.0:
        raise ConfigError(f"{where}.relative_density: must be in [0, 1], got {vals['relative_density']}")
    if not 0.0 < vals["rebound_fraction"] < 1.0:
        raise ConfigError(f"{where}.rebound_fraction: must be in (0, 1), got {vals['rebound_fraction']}")
    return TerrainConfig(name=name, friction_angle_cv_rad=math.radians(phi), **vals)


def load_terrains(path: str | Path | None = None) -> dict[str, TerrainConfig]:
    """Load every terrain of ``configs/contact/terrains.toml``, by name."""
    p = Path(path) if path is not None else contact_config_dir() / "terrains.toml"
    d = _read(p)
    out = {}
    for name, table in d.items():
        if not isinstance(table, Mapping):
            raise ConfigError(f"{p}: top-level key {name!r} must be a table")
        out[name] = terrain_from_dict(name, table, str(p))
    if not out:
        raise ConfigError(f"{p}: no terrains")
    return out
