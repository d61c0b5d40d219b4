"""The one log format: MCAP files with JSON messages and one JSON Schema per channel (docs/logs.md).

Writing and reading go through this module only. A log carries the sensor/command channels
exactly as the daemon sees them over Zenoh (``rover/wheels``, ``rover/imu``, ``rover/cmd``),
ground truth under ``truth/``, and a ``slipmon`` metadata record holding the rover and soil
configs (TOML text) so that a log is self-contained.

Bad input never gives a traceback or a silently wrong result: an unreadable, truncated or
corrupt file or a channel with a wrong schema raises :class:`LogError` naming the file, the
channel and the time; a single undecodable message, or one whose time goes backwards on its
channel, is skipped and counted (:class:`ReadStats`).
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from monitor.config import RoverConfig, SoilConfig, rover_from_dict, soil_from_dict
from monitor.logs.schemas import GENERIC_SCHEMA, SCHEMA_VERSION, SCHEMAS, schema_for_topic

__all__ = [
    "LogError",
    "LogWriter",
    "LogReader",
    "ReadStats",
    "write_log",
    "decode_payload",
    "METADATA_NAME",
    "PROFILE",
    "MAX_STAMP_S",
]

METADATA_NAME = "slipmon"
PROFILE = "slipmon"
_NS = 1_000_000_000
# The latest stamp an MCAP log time (uint64 nanoseconds) can hold: ~1.8e10 s (year 2554).
MAX_STAMP_S = (2**64 - 1) / _NS
CHUNK_BYTES = 64 * 1024  # small chunks: a crash or truncation loses at most ~1 s of data


class LogError(ValueError):
    """A log file cannot be used as a whole: the message names file, channel and time."""


class LogWriter:
    """Write an MCAP log; use as a context manager.

    Parameters
    ----------
    path : output file (overwritten).
    metadata : str -> str, stored as the ``slipmon`` metadata record (rover_toml, soil_toml, ...).
    """

    def __init__(self, path: str | os.PathLike[str], metadata: Mapping[str, str] | None = None) -> None:
        from mcap.exceptions import UnsupportedCompressionError
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._f: IO[bytes] = open(self.path, "wb")
        # CRCs of every chunk and of the whole data section: a damaged file is an error, never a
        # silently shorter log (a flipped record opcode could otherwise hide a whole chunk)
        try:
            self._w = Writer(self._f, compression=CompressionType.ZSTD, chunk_size=CHUNK_BYTES, enable_data_crcs=True)
        except UnsupportedCompressionError:  # zstandard missing -> uncompressed chunks
            self._w = Writer(self._f, compression=CompressionType.NONE, chunk_size=CHUNK_BYTES, enable_data_crcs=True)
        self._w.start(profile=PROFILE, library="slipmon")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._last_ns = -1
        meta = {"format_version": str(SCHEMA_VERSION)}
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._w.add_metadata(METADATA_NAME, meta)
        self.count = 0

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            try:
                name = schema_for_topic(topic)
            except ValueError:
                name = GENERIC_SCHEMA  # e.g. the daemon's status output: recorded, ignored by readers
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._w.register_schema(name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode())
                self._schemas[name] = sid
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def write(self, topic: str, stamp_s: float, payload: Mapping[str, Any]) -> None:
        """Append one message; ``stamp_s`` becomes the MCAP log time (non-decreasing across the file)."""
        if not math.isfinite(stamp_s) or stamp_s < 0 or stamp_s * _NS >= 2**64 - 1:
            raise LogError(f"{self.path}: {topic}: bad stamp {stamp_s} (must be finite, 0 to {MAX_STAMP_S:.3g} s)")
        ns = int(round(stamp_s * _NS))
        if ns < self._last_ns:
            raise LogError(f"{self.path}: {topic}: time goes backwards at t={stamp_s:.6f} s")
        self._last_ns = ns
        cid = self._channel(topic)
        self._seq[topic] += 1
        self._w.add_message(
            channel_id=cid,
            log_time=ns,
            publish_time=ns,
            sequence=self._seq[topic],
            data=json.dumps(payload, separators=(",", ":")).encode(),
        )
        self.count += 1

    def close(self) -> None:
        if not self._f.closed:
            self._w.finish()  # type: ignore[no-untyped-call]
            self._f.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_log(
    path: str | os.PathLike[str],
    messages: Iterable[tuple[str, float, Mapping[str, Any]]],
    metadata: Mapping[str, str] | None = None,
) -> int:
    """Write ``(topic, stamp_s, dict)`` messages (time-ordered) to ``path``; returns the count."""
    with LogWriter(path, metadata) as w:
        for topic, stamp, payload in messages:
            w.write(topic, stamp, payload)
        return w.count


@dataclass
class ReadStats:
    """What a read skipped and why (per channel), for the evaluator's report."""

    messages: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    first_error: dict[str, str] = field(default_factory=dict)
    ignored_channels: dict[str, int] = field(default_factory=dict)

    def skip(self, topic: str, why: str) -> None:
        self.skipped[topic] = self.skipped.get(topic, 0) + 1
        self.first_error.setdefault(topic, why)

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())

    def to_dict(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "skipped": dict(self.skipped),
            "first_error": dict(self.first_error),
            "ignored_channels": dict(self.ignored_channels),
        }


_MAGIC = b"\x89MCAP0\r\n"
BLOCK_MESSAGES = 4096  # messages handed on per block (the consumers loop over blocks)


class LogReader:
    """Read a slipmon MCAP log in one sequential pass (works on unfinished files up to the damage).

    Opening checks the magic bytes and reads the ``slipmon`` metadata record; :meth:`messages`
    streams ``(topic, stamp_s, dict)`` in file order, checking each channel's schema as it
    appears. Records are read by the ``mcap`` package's ``StreamReader`` with CRC validation
    (each chunk's, and the data section's: the writer stores both), so flipped bytes are
    caught, not decoded.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(f"{self.path}: no such log file")
        with open(self.path, "rb") as f:
            magic = f.read(8)
        if magic != _MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (bad magic bytes)")
        self.metadata: dict[str, str] = {}
        self.channels: dict[str, str] = {}
        self._read_metadata()

    def _records(self, f: IO[bytes]) -> Iterator[Any]:
        from mcap.stream_reader import StreamReader

        return iter(StreamReader(f, validate_crcs=True).records)

    def _read_metadata(self) -> None:
        from mcap.records import Chunk, Message, Metadata

        try:
            with open(self.path, "rb") as f:
                for rec in self._records(f):
                    if isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                        self.metadata = dict(rec.metadata)
                        return
                    if isinstance(rec, (Message, Chunk)):
                        return
        except Exception as e:  # mcap raises several exception types for damaged files
            raise LogError(
                f"{self.path}: unreadable MCAP file before the first message ({type(e).__name__}: {e})"
            ) from e

    def _check_channel(
        self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes, message_encoding: str
    ) -> str | None:
        try:
            expected = schema_for_topic(topic)
        except ValueError:
            return None  # unknown channel: ignored (counted when read)
        if schema_name != expected or schema_encoding != "jsonschema" or message_encoding != "json":
            raise LogError(
                f"{self.path}: channel {topic!r} has schema {schema_name!r} "
                f"({schema_encoding}/{message_encoding}); expected {expected!r} (jsonschema/json)"
            )
        try:
            got = json.loads(schema_data)
        except (ValueError, UnicodeDecodeError) as e:
            raise LogError(f"{self.path}: channel {topic!r}: schema is not valid JSON") from e
        want = SCHEMAS[expected]
        if (
            not isinstance(got, dict)
            or got.get("required") != want.get("required")
            or set(got.get("properties", {})) - set(want["properties"])
        ):
            raise LogError(
                f"{self.path}: channel {topic!r}: schema {schema_name!r} differs from this "
                "version's (fields or required fields)"
            )
        return expected

    # -- configs
    def rover_config(self) -> RoverConfig:
        text = self.metadata.get("rover_toml")
        if not text:
            raise LogError(f"{self.path}: metadata has no rover config (rover_toml); pass --rover")
        return rover_from_dict(tomllib.loads(text), f"{self.path}:rover_toml")

    def soil_config(self) -> SoilConfig:
        text = self.metadata.get("soil_toml")
        if not text:
            raise LogError(f"{self.path}: metadata has no soil config (soil_toml); pass --soil")
        return soil_from_dict(tomllib.loads(text), f"{self.path}:soil_toml")

    @property
    def declares_no_ground_truth(self) -> bool:
        """The writer stated that this log has no ground truth (e.g. an imported real dataset)."""
        return self.metadata.get("ground_truth", "") == "none"

    # -- streaming
    def _message_blocks(self, stats: ReadStats,
                        include_unknown: bool = False) -> Iterator[list[tuple[str, int, bytes]]]:
        """Messages of known channels in blocks of up to :data:`BLOCK_MESSAGES`:
        ``(topic, log_time_ns, json bytes)``.

        Unknown channels are counted in ``stats.ignored_channels`` (with ``include_unknown``
        they are passed on too, unchecked); a damaged file raises
        :class:`LogError` naming the time and channel of the last good message.
        """
        from mcap.records import Channel, Message, Schema

        schemas: dict[int, Schema] = {}
        chans: dict[int, tuple[str, bool]] = {}   # channel id -> (topic, known to this version)
        ignored = stats.ignored_channels
        block: list[tuple[str, int, bytes]] = []
        last: tuple[str, int] | None = None
        with open(self.path, "rb") as f:
            it = self._records(f)
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    break
                except Exception as e:  # mcap raises several exception types for damaged files
                    if block:
                        last = block[-1][:2]
                        yield block           # the messages before the damage, then the error
                    t, topic = (last[1] / _NS, last[0]) if last else (0.0, "(none)")
                    raise LogError(
                        f"{self.path}: corrupt or truncated after t={t:.3f} s "
                        f"(last good message on {topic}): {type(e).__name__}: {e}"
                    ) from e
                if isinstance(rec, Message):
                    ch = chans.get(rec.channel_id)
                    if ch is None:
                        raise LogError(f"{self.path}: message at t={rec.log_time / _NS:.3f} s on an "
                                       f"undeclared channel id {rec.channel_id}")
                    topic, known = ch
                    if not known:
                        ignored[topic] = ignored.get(topic, 0) + 1
                        if not include_unknown:
                            continue
                    block.append((topic, rec.log_time, rec.data))
                    if len(block) >= BLOCK_MESSAGES:
                        last = block[-1][:2]
                        yield block
                        block = []
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    sc = schemas.get(rec.schema_id)
                    checked = self._check_channel(rec.topic, sc.name if sc else "", sc.encoding if sc else "",
                                                  sc.data if sc else b"", rec.message_encoding)
                    chans[rec.id] = (rec.topic, checked is not None)
                    if checked is not None:
                        self.channels[rec.topic] = checked
        if block:
            yield block

    def raw_messages(self, stats: ReadStats | None = None,
                     include_unknown: bool = False) -> Iterator[tuple[str, float, bytes]]:
        """``(topic, log_time_s, json bytes)`` in file order; a damaged file raises :class:`LogError`.

        ``include_unknown``: also the channels this version has no schema for (e.g. the
        wheel-leg ``<prefix>/leg/<leg>/ft`` that ``slipmon record`` stores), undecoded.
        """
        stats = stats if stats is not None else ReadStats()
        for block in self._message_blocks(stats, include_unknown):
            for topic, log_ns, data in block:
                yield topic, log_ns / _NS, data

    def messages(
        self,
        topics: Iterable[str] | None = None,
        stats: ReadStats | None = None,
        lazy_topics: Iterable[str] = (),
    ) -> Iterator[tuple[str, float, Any]]:
        """Decoded ``(topic, stamp_s, dict)``; bad JSON and backwards time are skipped and counted.

        Messages on ``lazy_topics`` are passed through undecoded as ``(topic, log_time_s, bytes)``
        (decode them later with :func:`decode_payload` if needed: saves time on long logs).
        """
        stats = stats if stats is not None else ReadStats()
        wanted = set(topics) if topics is not None else None
        lazy = set(lazy_topics)
        last: dict[str, float] = {}
        get_last = last.get

        def in_order(topic: str, t: float) -> bool:
            """Record ``t`` as the channel's latest time, or count the message as going backwards."""
            prev = get_last(topic)
            if prev is not None and t < prev:
                stats.skip(topic, f"t={t:.3f} s: time goes backwards (previous {prev:.3f} s)")
                return False
            last[topic] = t
            return True

        isfinite = math.isfinite
        for block in self._message_blocks(stats):
            stats.messages += len(block)
            for topic, log_ns, data in block:
                if wanted is not None and topic not in wanted:
                    continue
                t_log = log_ns / _NS
                if topic in lazy:
                    if not in_order(topic, t_log):
                        continue
                    yield topic, t_log, data
                    continue
                d = _loads(data)
                if type(d) is not dict:
                    stats.skip(topic, f"t={t_log:.3f} s: " + (
                        f"not valid JSON ({d})" if isinstance(d, _BadJson) else "not a JSON object"))
                    continue
                stamp = d.get("stamp_s", t_log)
                if type(stamp) is not float:
                    try:
                        if isinstance(stamp, bool) or not isinstance(stamp, (int, float)):
                            raise TypeError
                        stamp = float(stamp)
                    except (TypeError, OverflowError):
                        stamp = math.nan
                if not isfinite(stamp):
                    stats.skip(topic, f"t={t_log:.3f} s: bad stamp_s {d.get('stamp_s')!r}")
                    continue
                if not in_order(topic, stamp):
                    continue
                yield topic, stamp, d


class _BadJson(str):
    """Internal: the error text of a payload that is not JSON."""


_scan_once = json.JSONDecoder().scan_once  # type: ignore[attr-defined]


def _loads(data: bytes) -> Any:
    """``json.loads(data)``, or a :class:`_BadJson` with the error text; the common case without
    ``json.loads``' per-call encoding detection and regular-expression whitespace skipping."""
    try:
        s = data.decode()
        value, end = _scan_once(s, 0)
        if end == len(s):
            return value
    except (StopIteration, ValueError, RecursionError):
        pass
    try:  # the general path decides (other encodings, whitespace, the error message)
        return json.loads(data)
    except (ValueError, UnicodeDecodeError) as e:
        return _BadJson(str(e))
    except RecursionError:
        return _BadJson("nested too deeply")


def decode_payload(topic: str, t_s: float, data: bytes, stats: ReadStats) -> dict[str, Any] | None:
    """Decode one lazily passed message; a bad one is counted in ``stats`` and gives None."""
    d = _loads(data)
    if isinstance(d, _BadJson):
        stats.skip(topic, f"t={t_s:.3f} s: not valid JSON ({d})")
        return None
    if not isinstance(d, dict):
        stats.skip(topic, f"t={t_s:.3f} s: not a JSON object")
        return None
    return d
