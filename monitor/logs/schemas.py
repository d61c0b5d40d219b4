"""JSON Schemas of the log channels: the dict forms of :mod:`monitor.messages` plus ground truth.

One schema per channel; the sensor/command channels carry exactly ``WheelStates.to_dict()``,
``ImuSample.to_dict()`` and ``DriveCommand.to_dict()``, the same payloads the daemon uses
live over Zenoh. The schemas go into the MCAP file (encoding ``jsonschema``) so Foxglove
Studio and any JSON-Schema validator can read the log without this package.
"""

from __future__ import annotations

import re
from typing import Any

__all__ = [
    "SCHEMAS", "SCHEMA_NAMES", "TOPIC_SCHEMA", "GENERIC_SCHEMA", "schema_for_topic", "sensor_channel", "SCHEMA_VERSION",
]

SCHEMA_VERSION = 1

_NUM = {"type": "number"}
_STAMP = {"type": "number", "minimum": 0, "description": "sensor time on the rover clock [s]"}


def _vec(desc: str, n: int | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "array", "items": _NUM, "description": desc}
    if n is not None:
        d["minItems"] = n
        d["maxItems"] = n
    return d


_IDS = {"type": "array", "items": {"type": "string", "minLength": 1}, "minItems": 1, "uniqueItems": True}

SCHEMAS: dict[str, dict[str, Any]] = {
    "slipmon.WheelStates": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.WheelStates",
        "description": "One synchronous sample of all wheels and motors (monitor.messages.WheelStates).",
        "type": "object",
        "properties": {
            "stamp_s": _STAMP,
            "wheel_ids": _IDS,
            "steer_rad": _vec("steering angle from body x, CCW positive [rad], one per wheel"),
            "rate_rad_s": _vec("wheel angular rate [rad/s], one per wheel"),
            "counts": _vec("cumulative encoder counts, one per wheel"),
            "motor_ids": _IDS,
            "current_a": _vec("drive motor current magnitude [A], one per motor"),
        },
        "required": ["stamp_s", "wheel_ids"],
        "anyOf": [{"required": ["rate_rad_s"]}, {"required": ["counts"]}],
        "additionalProperties": False,
    },
    "slipmon.ImuSample": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.ImuSample",
        "description": "Body IMU sample (monitor.messages.ImuSample); frame x forward, y left, z up.",
        "type": "object",
        "properties": {
            "stamp_s": _STAMP,
            "gyro_rad_s": _vec("body angular rate [rad/s]; [2] is the yaw rate", 3),
            "accel_m_s2": _vec("specific force, gravity included [m/s^2]", 3),
            "roll_rad": {"type": "number", "minimum": -3.141593, "maximum": 3.141593},
            "pitch_rad": {
                "type": "number",
                "minimum": -3.141593,
                "maximum": 3.141593,
                "description": "positive nose up",
            },
        },
        "required": ["stamp_s", "gyro_rad_s"],
        "additionalProperties": False,
    },
    "slipmon.DriveCommand": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.DriveCommand",
        "description": "Drive command being executed (monitor.messages.DriveCommand), body frame.",
        "type": "object",
        "properties": {"stamp_s": _STAMP, "speed_m_s": _NUM, "turn_rate_rad_s": _NUM},
        "required": ["stamp_s", "speed_m_s"],
        "additionalProperties": False,
    },
    "slipmon.truth.Pose": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.truth.Pose",
        "description": "Ground-truth pose and speed (like the paper's ultrasonic absolute position system).",
        "type": "object",
        "properties": {
            "stamp_s": _STAMP,
            "position_m": _vec("world position x, y, z [m]", 3),
            "yaw_rad": _NUM,
            "pitch_rad": _NUM,
            "speed_m_s": {"type": "number", "description": "true body speed along body x [m/s]"},
            "nominal_speed_m_s": {"type": "number", "description": "commanded (nominal) speed [m/s]"},
            "yaw_rate_rad_s": _NUM,
        },
        "required": ["stamp_s", "speed_m_s", "nominal_speed_m_s"],
        "additionalProperties": False,
    },
    "slipmon.truth.Wheels": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.truth.Wheels",
        "description": "True per-wheel slip (Wong's convention, -1..1), sinkage [m] and normal load [N].",
        "type": "object",
        "properties": {
            "stamp_s": _STAMP,
            "wheel_ids": _IDS,
            "slip": _vec("slip ratio per wheel"),
            "sinkage_m": _vec("sinkage per wheel [m]"),
            "normal_load_n": _vec("normal load per wheel [N]"),
        },
        "required": ["stamp_s", "wheel_ids", "slip", "sinkage_m"],
        "additionalProperties": False,
    },
    "slipmon.truth.Aws": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "slipmon.truth.Aws",
        "description": "Ground-truth all-wheel-slippage flag (docs/logs.md gives the definition).",
        "type": "object",
        "properties": {
            "stamp_s": _STAMP,
            "aws": {"type": "boolean"},
            "threshold": {"type": "number", "minimum": 0},
            "stalled": {"type": "boolean"},
        },
        "required": ["stamp_s", "aws"],
        "additionalProperties": False,
    },
}

# Any other channel (e.g. the daemon's status output) is written with this permissive schema.
GENERIC_SCHEMA = "slipmon.Json"
SCHEMAS[GENERIC_SCHEMA] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": GENERIC_SCHEMA,
    "description": "A JSON object on a channel without a slipmon message schema (recorded as is).",
    "type": "object",
}

SCHEMA_NAMES = tuple(SCHEMAS)

# Default channel topics (the daemon's default key prefix is ``rover``).
TOPIC_SCHEMA: dict[str, str] = {
    "rover/wheels": "slipmon.WheelStates",
    "rover/imu": "slipmon.ImuSample",
    "rover/cmd": "slipmon.DriveCommand",
    "truth/pose": "slipmon.truth.Pose",
    "truth/wheels": "slipmon.truth.Wheels",
    "truth/aws": "slipmon.truth.Aws",
}


_LEG_TOPIC = re.compile(r"^(?P<prefix>.+)/leg/(?P<leg>[^/]+)/(?P<what>ft|imu)$")
_BODY_TOPIC = re.compile(r"^(?P<prefix>.+)/(?P<what>wheels|imu|cmd)$")


def sensor_channel(topic: str) -> tuple[str, str] | None:
    """``(prefix, channel under the prefix)`` of a sensor topic, else None.

    Channels: ``wheels``, ``imu``, ``cmd`` (the rover body's) and ``leg/<leg>/ft|imu`` (a
    wheel-leg's), matched exactly: a wheel-leg's IMU is never the body IMU. Ground truth
    (``truth/...``) and the daemon's own outputs (``.../slipmon/...``) are not sensor channels.

    >>> sensor_channel("fleet/r2/imu"), sensor_channel("rover/leg/leg0/imu"), sensor_channel("rover/slipmon/aws")
    (('fleet/r2', 'imu'), ('rover', 'leg/leg0/imu'), None)
    """
    if topic.startswith("truth/") or "/slipmon/" in f"/{topic}/":
        return None
    m = _LEG_TOPIC.match(topic)
    if m:
        return m["prefix"], f"leg/{m['leg']}/{m['what']}"
    m = _BODY_TOPIC.match(topic)
    if m and not re.search(r"(^|/)leg/[^/]+$", m["prefix"]):
        return m["prefix"], m["what"]
    return None


def schema_for_topic(topic: str) -> str:
    """Schema name of a channel: exact topic, else a body sensor channel under any prefix
    (``<prefix>/wheels``, ``imu``, ``cmd``: :func:`sensor_channel`); ValueError for the rest
    (a wheel-leg's channels, the daemon's outputs: written with :data:`GENERIC_SCHEMA`)."""
    if topic in TOPIC_SCHEMA:
        return TOPIC_SCHEMA[topic]
    ch = sensor_channel(topic)
    if ch is not None and "/" not in ch[1]:
        return TOPIC_SCHEMA["rover/" + ch[1]]
    raise ValueError(f"no schema for channel {topic!r}; known: {', '.join(TOPIC_SCHEMA)}")
