"""Daemon configuration (``configs/daemon.toml``) -> a validated frozen dataclass.

Defaults expose nothing beyond loopback: peer mode, listening on tcp/127.0.0.1:7447,
multicast scouting off.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from monitor.config import ConfigError, read_toml

__all__ = ["ZenohSettings", "DaemonConfig", "load_daemon_config", "daemon_config_from_dict", "Keys"]

MODES = ("peer", "client", "router")
WORKER_MODES = ("process", "thread")


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None     # a zenoh JSON5 config; the fields above are applied on top

    def with_overrides(self, mode: str | None = None, listen: Sequence[str] | None = None,
                       connect: Sequence[str] | None = None, config_file: str | None = None) -> ZenohSettings:
        z = self
        if mode is not None:
            if mode not in MODES:
                raise ConfigError(f"zenoh.mode: must be one of {', '.join(MODES)}, got {mode!r}")
            z = replace(z, mode=mode)
        if listen is not None:
            z = replace(z, listen=tuple(listen))
        if connect is not None:
            z = replace(z, connect=tuple(connect))
        if config_file is not None:
            z = replace(z, config_file=config_file)
        return z


@dataclass(frozen=True)
class DaemonConfig:
    prefix: str = "rover"
    rover: str = "fluffy"
    soil: str = "dry_sand"
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    max_payload_bytes: int = 256 * 1024          # JSON sensor messages
    max_image_bytes: int = 8 * 1024 * 1024       # camera frames
    queue_depth: int = 4096                      # proprioceptive messages waiting for the main loop
    publish_indicators: bool = True
    restart_backwards_s: float = 1.0             # a stamp this far back = the source restarted
    cameras: Mapping[str, str] = field(default_factory=dict)   # wheel id -> VSE calibration file
    legs: tuple[str, ...] = ()                   # wheel-leg ids with F/T + IMU for the contact model
    contact_model: str | None = None             # checkpoint dir; None: the shipped one
    log_interval_s: float = 5.0                  # rate limit of repeated warnings
    workers: str = "process"                     # VSE / CNN: "process" (child processes) or "thread"
    worker_timeout_s: float = 5.0                # longest wait for one estimate before a restart


@dataclass(frozen=True)
class Keys:
    """Every key expression the daemon uses, under one prefix (docs/interface.md)."""

    prefix: str

    @property
    def proprio(self) -> str:
        """wheels, imu and cmd: the single-level keys under the prefix."""
        return f"{self.prefix}/*"

    @property
    def wheels(self) -> str:
        return f"{self.prefix}/wheels"

    @property
    def imu(self) -> str:
        return f"{self.prefix}/imu"

    @property
    def cmd(self) -> str:
        return f"{self.prefix}/cmd"

    @property
    def cameras(self) -> str:
        return f"{self.prefix}/camera/*"

    def camera(self, wheel: str) -> str:
        return f"{self.prefix}/camera/{wheel}"

    @property
    def legs(self) -> str:
        return f"{self.prefix}/leg/*/*"

    def leg(self, leg: str, what: str) -> str:
        return f"{self.prefix}/leg/{leg}/{what}"

    @property
    def aws(self) -> str:
        return f"{self.prefix}/slipmon/aws"

    def indicator(self, name: str) -> str:
        return f"{self.prefix}/slipmon/indicator/{name}"

    def sinkage(self, wheel: str) -> str:
        return f"{self.prefix}/slipmon/sinkage/{wheel}"

    def contact(self, leg: str) -> str:
        return f"{self.prefix}/slipmon/contact/{leg}"

    @property
    def status(self) -> str:
        return f"{self.prefix}/slipmon/status"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/slipmon/alive"


def _str_list(v: Any, where: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise ConfigError(f"{where}: expected a list of strings")
    return tuple(v)


def daemon_config_from_dict(d: Mapping[str, Any], source: str = "<daemon>") -> DaemonConfig:
    allowed = {"prefix", "rover", "soil", "zenoh", "limits", "publish", "cameras", "legs", "contact_model",
               "log_interval_s", "restart_backwards_s", "workers"}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)}")
    base = DaemonConfig()
    prefix = d.get("prefix", base.prefix)
    if not isinstance(prefix, str) or not prefix or any(c in prefix for c in "*$?#") or prefix.endswith("/"):
        raise ConfigError(f"{source}.prefix: expected a plain key expression like 'rover', got {prefix!r}")
    z = d.get("zenoh", {})
    if not isinstance(z, dict):
        raise ConfigError(f"{source}.zenoh: expected a table")
    zunknown = sorted(set(z) - {"mode", "listen", "connect", "multicast_scouting", "config_file"})
    if zunknown:
        raise ConfigError(f"{source}.zenoh: unknown key(s) {', '.join(zunknown)}")
    mode = z.get("mode", "peer")
    if mode not in MODES:
        raise ConfigError(f"{source}.zenoh.mode: must be one of {', '.join(MODES)}, got {mode!r}")
    multicast = z.get("multicast_scouting", False)
    if not isinstance(multicast, bool):
        raise ConfigError(f"{source}.zenoh.multicast_scouting: expected true/false")
    cfg_file = z.get("config_file")
    if cfg_file is not None:
        cfg_path = Path(cfg_file)
        if not cfg_path.is_absolute() and source not in ("<daemon>",):
            cfg_path = Path(source).parent / cfg_path
        cfg_file = str(cfg_path)
    zs = ZenohSettings(mode=mode, listen=_str_list(z.get("listen", list(base.zenoh.listen)), f"{source}.zenoh.listen"),
                       connect=_str_list(z.get("connect", []), f"{source}.zenoh.connect"),
                       multicast_scouting=multicast, config_file=cfg_file)
    limits = d.get("limits", {})
    if not isinstance(limits, dict):
        raise ConfigError(f"{source}.limits: expected a table")

    def _int(key: str, default: int) -> int:
        v = limits.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ConfigError(f"{source}.limits.{key}: expected a positive integer, got {v!r}")
        return v

    publish = d.get("publish", {})
    cams = d.get("cameras", {})
    if not isinstance(cams, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in cams.items()):
        raise ConfigError(f"{source}.cameras: expected a table wheel_id = \"calibration.toml\"")
    cams = {k: (v if Path(v).is_absolute() or source == "<daemon>" else str(Path(source).parent / v))
            for k, v in cams.items()}
    legs = _str_list(d.get("legs", []), f"{source}.legs") if d.get("legs") else ()
    for key in ("log_interval_s", "restart_backwards_s"):
        v = d.get(key, getattr(base, key))
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0:
            raise ConfigError(f"{source}.{key}: expected a positive number, got {v!r}")
    w = d.get("workers", {})
    if not isinstance(w, dict) or set(w) - {"mode", "timeout_s"}:
        raise ConfigError(f"{source}.workers: expected a table with mode and timeout_s")
    workers = w.get("mode", base.workers)
    if workers not in WORKER_MODES:
        raise ConfigError(f"{source}.workers.mode: must be one of {', '.join(WORKER_MODES)}, got {workers!r}")
    worker_timeout = w.get("timeout_s", base.worker_timeout_s)
    if isinstance(worker_timeout, bool) or not isinstance(worker_timeout, (int, float)) or not worker_timeout > 0:
        raise ConfigError(f"{source}.workers.timeout_s: expected a positive number, got {worker_timeout!r}")
    return DaemonConfig(
        workers=workers,
        worker_timeout_s=float(worker_timeout),
        prefix=prefix,
        rover=str(d.get("rover", base.rover)),
        soil=str(d.get("soil", base.soil)),
        zenoh=zs,
        max_payload_bytes=_int("max_payload_bytes", base.max_payload_bytes),
        max_image_bytes=_int("max_image_bytes", base.max_image_bytes),
        queue_depth=_int("queue_depth", base.queue_depth),
        publish_indicators=bool(publish.get("indicators", True)) if isinstance(publish, dict) else True,
        restart_backwards_s=float(d.get("restart_backwards_s", base.restart_backwards_s)),
        cameras=cams,
        legs=legs,
        contact_model=d.get("contact_model"),
        log_interval_s=float(d.get("log_interval_s", base.log_interval_s)),
    )


def load_daemon_config(path: str | os.PathLike[str] | None) -> DaemonConfig:
    """Load ``configs/daemon.toml`` (or the built-in defaults when ``path`` is None)."""
    if path is None:
        return DaemonConfig()
    p = Path(path)
    d = read_toml(p)
    return daemon_config_from_dict(d, str(p))
