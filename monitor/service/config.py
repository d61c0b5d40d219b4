"""Daemon configuration (``configs/daemon.toml``) -> a validated frozen dataclass.

Defaults expose nothing beyond loopback: peer mode, listening on tcp/127.0.0.1:7447,
multicast scouting off.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from monitor.config import ConfigError, read_toml

__all__ = ["ZenohSettings", "DaemonConfig", "load_daemon_config", "daemon_config_from_dict", "Keys", "check_prefix",
           "DEFAULT_MODE", "DEFAULT_LISTEN", "DEFAULT_CONNECT", "DEFAULT_MULTICAST_SCOUTING"]

MODES = ("peer", "client", "router")
WORKER_MODES = ("process", "thread")


# The project's defaults, used for whatever neither the TOML, the command line nor a zenoh
# config file sets: loopback only, peer, no multicast scouting (and no gossip).
DEFAULT_MODE = "peer"
DEFAULT_LISTEN: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
DEFAULT_CONNECT: tuple[str, ...] = ()
DEFAULT_MULTICAST_SCOUTING = False


@dataclass(frozen=True)
class ZenohSettings:
    """Zenoh session settings; ``None`` = not set here.

    What is set (from the TOML or the command line) is applied on top of ``config_file``;
    what is not set comes from the file, and where the file does not set it either (it is
    at zenoh's own default), from the project defaults above (see
    :func:`monitor.service.transport.zenoh_config`). With no file, every unset field takes
    the project default.
    """

    mode: str | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    multicast_scouting: bool | None = None
    config_file: str | None = None     # a zenoh JSON5 config; the fields set above are applied on top

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise ConfigError(f"zenoh.mode: must be one of {', '.join(MODES)}, got {self.mode!r}")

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


_PREFIX_FORBIDDEN = "*$?#"


def check_prefix(prefix: Any, where: str = "prefix") -> str:
    """A key-expression prefix like ``rover`` or ``fleet/r2``: no wildcards, no empty chunks
    (leading, trailing or double ``/``), no whitespace. Raises :class:`ConfigError` naming ``where``."""
    if (not isinstance(prefix, str) or not prefix or any(c in prefix for c in _PREFIX_FORBIDDEN)
            or "" in prefix.split("/") or any(c.isspace() for c in prefix)):
        raise ConfigError(f"{where}: expected a plain key expression like 'rover' (no wildcards, empty chunks, "
                          f"leading/trailing '/' or spaces), got {prefix!r}")
    return prefix


def _chunk(v: Any, where: str) -> str:
    """An id that becomes one key chunk (a wheel or leg id)."""
    if not isinstance(v, str) or not v or "/" in v or any(c in v for c in _PREFIX_FORBIDDEN) \
            or any(c.isspace() for c in v):
        raise ConfigError(f"{where}: expected a plain id (one key chunk, no '/', wildcards or spaces), got {v!r}")
    return v


def _str_list(v: Any, where: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise ConfigError(f"{where}: expected a list of strings, got {v!r}")
    return tuple(v)


def _table(d: Mapping[str, Any], key: str, allowed: set[str], source: str) -> dict[str, Any]:
    t = d.get(key, {})
    if not isinstance(t, dict):
        raise ConfigError(f"{source}.{key}: expected a table, got {t!r}")
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ConfigError(f"{source}.{key}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    return t


def _positive(v: Any, where: str) -> float:
    """A finite number > 0 (NaN, inf, booleans and strings rejected)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0:
        raise ConfigError(f"{where}: expected a finite positive number, got {v!r}")
    return float(v)


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{where}: expected true or false, got {v!r}")
    return v


def _relative(path: str, source: str) -> str:
    """A path in the config file, resolved relative to that file (absolute paths unchanged)."""
    if Path(path).is_absolute() or source == "<daemon>":
        return path
    return str(Path(source).parent / path)


def daemon_config_from_dict(d: Mapping[str, Any], source: str = "<daemon>") -> DaemonConfig:
    """Validate a parsed daemon TOML (``source``: the file, for messages and relative paths).

    Every field is type-checked, numbers must be finite and positive, and an unknown key
    anywhere is an error naming it.
    """
    allowed = {"prefix", "rover", "soil", "zenoh", "limits", "publish", "cameras", "legs", "contact_model",
               "log_interval_s", "restart_backwards_s", "workers"}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)}")
    base = DaemonConfig()
    prefix = check_prefix(d.get("prefix", base.prefix), f"{source}.prefix")
    names: dict[str, str] = {}
    for key in ("rover", "soil"):
        v = d.get(key, getattr(base, key))
        if not isinstance(v, str) or not v:
            raise ConfigError(f"{source}.{key}: expected a config name or a path, got {v!r}")
        names[key] = v
    z = _table(d, "zenoh", {"mode", "listen", "connect", "multicast_scouting", "config_file"}, source)
    mode = z.get("mode")
    if mode is not None and mode not in MODES:
        raise ConfigError(f"{source}.zenoh.mode: must be one of {', '.join(MODES)}, got {mode!r}")
    multicast = z.get("multicast_scouting")
    if multicast is not None:
        _bool(multicast, f"{source}.zenoh.multicast_scouting")
    cfg_file = z.get("config_file")
    if cfg_file is not None:
        if not isinstance(cfg_file, str) or not cfg_file:
            raise ConfigError(f"{source}.zenoh.config_file: expected a path, got {cfg_file!r}")
        cfg_file = _relative(cfg_file, source)
    zs = ZenohSettings(mode=mode,
                       listen=_str_list(z["listen"], f"{source}.zenoh.listen") if "listen" in z else None,
                       connect=_str_list(z["connect"], f"{source}.zenoh.connect") if "connect" in z else None,
                       multicast_scouting=multicast, config_file=cfg_file)
    limits = _table(d, "limits", {"max_payload_bytes", "max_image_bytes", "queue_depth"}, source)

    def _int(key: str, default: int) -> int:
        v = limits.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ConfigError(f"{source}.limits.{key}: expected a positive integer, got {v!r}")
        return v

    publish = _table(d, "publish", {"indicators"}, source)
    publish_indicators = _bool(publish.get("indicators", base.publish_indicators), f"{source}.publish.indicators")
    cams = d.get("cameras", {})
    if not isinstance(cams, dict) or not all(isinstance(v, str) and v for v in cams.values()):
        misplaced = sorted(set(cams) & allowed) if isinstance(cams, dict) else []
        hint = (f" ({', '.join(misplaced)} belong(s) above the first [table] header: TOML puts a key written "
                "below [cameras] into that table)") if misplaced else ""
        raise ConfigError(f"{source}.cameras: expected a table wheel_id = \"calibration.toml\", got {cams!r}{hint}")
    cams = {_chunk(k, f"{source}.cameras"): _relative(v, source) for k, v in cams.items()}
    legs = tuple(_chunk(x, f"{source}.legs") for x in _str_list(d.get("legs", []), f"{source}.legs"))
    if len(set(legs)) != len(legs):
        raise ConfigError(f"{source}.legs: duplicate leg id in {list(legs)}")
    contact_model = d.get("contact_model")
    if contact_model is not None:
        if not isinstance(contact_model, str) or not contact_model:
            raise ConfigError(f"{source}.contact_model: expected a checkpoint directory, got {contact_model!r}")
        contact_model = _relative(contact_model, source)
    numbers = {key: _positive(d.get(key, getattr(base, key)), f"{source}.{key}")
               for key in ("log_interval_s", "restart_backwards_s")}
    w = _table(d, "workers", {"mode", "timeout_s"}, source)
    workers = w.get("mode", base.workers)
    if workers not in WORKER_MODES:
        raise ConfigError(f"{source}.workers.mode: must be one of {', '.join(WORKER_MODES)}, got {workers!r}")
    worker_timeout = _positive(w.get("timeout_s", base.worker_timeout_s), f"{source}.workers.timeout_s")
    return DaemonConfig(
        workers=workers,
        worker_timeout_s=worker_timeout,
        prefix=prefix,
        rover=names["rover"],
        soil=names["soil"],
        zenoh=zs,
        max_payload_bytes=_int("max_payload_bytes", base.max_payload_bytes),
        max_image_bytes=_int("max_image_bytes", base.max_image_bytes),
        queue_depth=_int("queue_depth", base.queue_depth),
        publish_indicators=publish_indicators,
        restart_backwards_s=numbers["restart_backwards_s"],
        cameras=cams,
        legs=legs,
        contact_model=contact_model,
        log_interval_s=numbers["log_interval_s"],
    )


def load_daemon_config(path: str | os.PathLike[str] | None) -> DaemonConfig:
    """Load ``configs/daemon.toml`` (or the built-in defaults when ``path`` is None)."""
    if path is None:
        return DaemonConfig()
    p = Path(path)
    d = read_toml(p)
    return daemon_config_from_dict(d, str(p))
