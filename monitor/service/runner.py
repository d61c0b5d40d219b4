"""Run the daemon as a process: signals, clean shutdown, and the client-side tools.

* :func:`run_daemon` opens one Zenoh session, starts the :class:`~monitor.service.daemon.Daemon`
  and runs it until SIGINT/SIGTERM (the handlers only set an event; the main loop notices
  within one tick and closes everything, so the process ends in well under 2 s).
* :func:`query_status`, :func:`record`, :func:`replay`: ``slipmon status``, ``record``, ``replay``.
"""

from __future__ import annotations

import gc
import heapq
import json
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from monitor.logs.schemas import sensor_channel
from monitor.service.config import DaemonConfig, Keys, ZenohSettings, check_prefix
from monitor.service.daemon import Daemon
from monitor.service.transport import (
    ZenohTransport,
    listen_endpoints,
    matched,
    open_session,
    tls_mismatch,
    zenoh_error_message,
)

__all__ = ["run_daemon", "query_status", "record", "replay", "client_settings", "install_signal_handlers",
           "StatusQueryError", "STATUS_PARTS", "check_key_exprs"]

log = logging.getLogger("slipmon.service")

REORDER_S = 0.5  # how long ``record`` holds messages to put them in stamp order
SWITCH_INTERVAL_S = 0.0005  # GIL switch interval in the daemon process
CLOCK_JUMP_S = 30.0  # ``record``: a stamp this far from the recording's clock is on another clock
DEFAULT_CLIENT_CONNECT = "tcp/127.0.0.1:7447"
# the parts of the status snapshot (Daemon.snapshot; docs/interface.md)
STATUS_PARTS = ("aws", "indicators", "inputs", "sinkage", "contact", "counters")


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (nothing else happens inside a signal handler)."""
    def handler(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run_daemon(config: DaemonConfig, stop: threading.Event | None = None,
               ready: Callable[[Daemon], None] | None = None, freeze_gc: bool = False) -> int:
    """Run until ``stop`` is set (by a signal when run from the CLI). Returns an exit code.

    ``freeze_gc`` (the ``slipmon run`` process, which owns its interpreter): after start-up,
    move every object alive then (modules, configs, compiled systems: ~10^5 objects) into the
    garbage collector's permanent generation. A full collection otherwise walks all of them,
    a 50-90 ms pause of the main loop every few seconds, which was the daemon's p99 latency;
    the steady state allocates short-lived, acyclic objects that reference counting frees.
    """
    stop = stop or threading.Event()
    # Zenoh calls our callbacks from its own threads, which must take the GIL from the main
    # loop: a short switch interval (default 5 ms) keeps the put -> flag latency sub-millisecond.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    warning = tls_mismatch(config.zenoh)
    if warning:
        log.warning("%s", warning)
    transport = ZenohTransport(config.zenoh)
    daemon: Daemon | None = None
    try:
        daemon = Daemon(config, transport, stop=stop)
        daemon.start()
        if daemon.cancelled:        # stopped (SIGINT/SIGTERM) while an estimator process started
            log.info("slipmon daemon: stopped during start-up")
            return 0
        if freeze_gc:
            gc.collect()
            gc.freeze()
        log.info("slipmon daemon up: prefix %s, rover %s, listening on %s", config.prefix, daemon.rover.name,
                 ", ".join(listen_endpoints(config.zenoh)) or "(nothing)")
        if ready is not None:
            ready(daemon)
        daemon.run(stop)
        return 0
    finally:
        if daemon is not None:
            daemon.close()
        else:
            transport.close()


def client_settings(connect: Sequence[str] | None, config_file: str | None = None,
                    mode: str | None = None) -> ZenohSettings:
    """Settings for a short-lived tool session: connect to the daemon, listen on nothing.

    Without a zenoh config file: **client** mode, connecting to ``connect`` (default
    ``tcp/127.0.0.1:7447``): the daemon's session routes between its clients, so `slipmon
    replay` and `slipmon record` attached to the same daemon see each other's traffic (two
    peers that listen on nothing, with gossip scouting off, do not). With a config file, its
    mode and connect endpoints are used unless ``mode`` / ``connect`` are given (see
    :func:`monitor.service.transport.zenoh_config`).
    """
    if config_file is None:
        return ZenohSettings(mode=mode or "client", listen=(), connect=tuple(connect or (DEFAULT_CLIENT_CONNECT,)),
                             multicast_scouting=False)
    return ZenohSettings(mode=mode, listen=(), connect=tuple(connect) if connect else None, config_file=config_file)


class StatusQueryError(RuntimeError):
    """The daemon answered the status query with an error (e.g. an unknown ``part``)."""


def _positive_seconds(v: float | None, name: str) -> None:
    if v is not None and not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: must be a finite number of seconds > 0, got {v!r}")


def query_status(settings: ZenohSettings, prefix: str = "rover", part: str | None = None,
                 timeout_s: float = 3.0) -> dict[str, Any]:
    """Ask the daemon's status queryable; retries until ``timeout_s`` (the route may take a moment).

    Raises ValueError for a bad ``prefix``, ``part`` or ``timeout_s``, :class:`TimeoutError`
    when nothing answers, :class:`StatusQueryError` when the daemon answers with an error.
    """
    check_prefix(prefix, "--prefix")
    _positive_seconds(timeout_s, "--timeout")
    if part is not None and part not in STATUS_PARTS:
        raise ValueError(f"--part: unknown part {part!r}; one of {', '.join(STATUS_PARTS)}")
    selector = Keys(prefix).status + (f"?part={part}" if part else "")
    deadline = time.monotonic() + timeout_s
    with open_session(settings) as session:
        while True:
            remaining = deadline - time.monotonic()
            for reply in session.get(selector, timeout=max(0.2, min(1.0, remaining))):
                if reply.ok is not None:
                    return dict(json.loads(reply.ok.payload.to_bytes()))
                err = reply.err
                if err is not None:
                    raise StatusQueryError(f"status query failed: {err.payload.to_string()}")
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no answer on {selector} within {timeout_s:g} s (is the daemon running?)")
            time.sleep(0.05)


def check_key_exprs(keys: Iterable[str]) -> list[str]:
    """Each key expression validated by zenoh (ValueError naming the bad one)."""
    import zenoh

    out = []
    for k in keys:
        try:
            zenoh.KeyExpr(k)
        except zenoh.ZError as e:
            raise ValueError(f"key expression {k!r}: {zenoh_error_message(e)}") from None
        out.append(k)
    if not out:
        raise ValueError("no key expression to record")
    return out


class _LogClock:
    """Chooses each recorded message's MCAP log time.

    A message's log time is its ``stamp_s`` while that stamp agrees with the recording's
    clock: the offset ``stamp_s - receive wall time`` of the messages seen so far, within
    :data:`CLOCK_JUMP_S`. A message on another clock (Unix time among rover-clock stamps, a
    publisher restarted at 0) is still recorded, at its receive time mapped onto the
    recording's clock, so it cannot pin the log times of the messages after it; its payload
    (and stamp) is unchanged. When no message agrees for :data:`CLOCK_JUMP_S` of wall time
    (every source restarted), the clock re-anchors on the next stamped message.
    """

    def __init__(self) -> None:
        self.offset_s: float | None = None      # stamp - receive wall time
        self.last_agree_wall = -math.inf

    def log_time(self, stamp_s: float | None, recv_wall_s: float) -> tuple[float, bool]:
        """(log time, the stamp was on the recording's clock)."""
        if stamp_s is not None:
            off = stamp_s - recv_wall_s
            if self.offset_s is None or recv_wall_s - self.last_agree_wall > CLOCK_JUMP_S:
                self.offset_s = off
            if abs(off - self.offset_s) <= CLOCK_JUMP_S:
                self.offset_s = off
                self.last_agree_wall = recv_wall_s
                return stamp_s, True
        if self.offset_s is None:
            return 0.0, stamp_s is None
        return max(0.0, recv_wall_s + self.offset_s), stamp_s is None


def record(settings: ZenohSettings, keys: Iterable[str], out: str | Path, stop: threading.Event,
           duration_s: float | None = None, metadata: dict[str, str] | None = None,
           on_ready: Callable[[], None] | None = None,
           on_message: Callable[[str, Any], None] | None = None) -> dict[str, int]:
    """Record Zenoh traffic on ``keys`` to an MCAP log until ``stop`` (or ``duration_s``).

    ``on_ready`` is called once the subscribers are declared; ``on_message(key, decoded)``
    on the writing thread after each received JSON message (tests use it to know when to
    stop without sleeping).

    Subscriber callbacks only queue the samples; this thread writes them. Returns counts:
    ``recorded``; ``not_json`` (skipped); ``bad_stamp`` (skipped: ``stamp_s`` not a finite
    number in 0..:data:`~monitor.logs.io.MAX_STAMP_S`); ``off_clock`` (recorded, at their
    receive time on the log's clock: see :class:`_LogClock`).
    """
    import queue

    from monitor.logs.io import MAX_STAMP_S, LogError, LogWriter

    _positive_seconds(duration_s, "--duration")
    keys = check_key_exprs(keys)
    q: queue.Queue[tuple[str, bytes, float]] = queue.Queue()
    counts = {"recorded": 0, "not_json": 0, "bad_stamp": 0, "off_clock": 0}
    clock = _LogClock()
    with open_session(settings) as session:
        subs = [session.declare_subscriber(k, lambda s: q.put((str(s.key_expr), s.payload.to_bytes(),
                                                               time.time()))) for k in keys]
        if on_ready is not None:
            on_ready()
        end = None if duration_s is None else time.monotonic() + duration_s
        # Messages from different sources arrive slightly out of stamp order: hold them for
        # REORDER_S in a heap, then write in order (the log's time must not go backwards).
        heap: list[tuple[float, int, str, Any]] = []
        seq = 0
        last_written = 0.0
        newest = 0.0
        try:
            with LogWriter(out, metadata=metadata) as w:
                def flush(upto: float) -> None:
                    nonlocal last_written
                    while heap and heap[0][0] <= upto:
                        t_log, _, key, d = heapq.heappop(heap)
                        t_log = max(t_log, last_written)
                        try:
                            w.write(key, t_log, d)
                        except LogError:
                            counts["bad_stamp"] += 1
                            continue
                        last_written = t_log
                        counts["recorded"] += 1

                while True:
                    if stop.is_set() or (end is not None and time.monotonic() >= end):
                        if q.empty():
                            break
                    try:
                        key, payload, t = q.get(timeout=0.05)
                    except queue.Empty:
                        continue
                    try:
                        d = json.loads(payload)
                    except (ValueError, TypeError):
                        counts["not_json"] += 1
                        continue
                    stamp: float | None = None
                    if isinstance(d, dict) and "stamp_s" in d:
                        raw = d["stamp_s"]
                        try:
                            stamp = float(raw) if not isinstance(raw, bool) else math.nan
                        except (ValueError, TypeError, OverflowError):
                            stamp = math.nan
                        if not (math.isfinite(stamp) and 0 <= stamp < MAX_STAMP_S):
                            counts["bad_stamp"] += 1
                            continue
                    t_log, on_clock = clock.log_time(stamp, t)
                    if stamp is not None and not on_clock:
                        counts["off_clock"] += 1
                    heapq.heappush(heap, (t_log, seq, key, d))
                    seq += 1
                    newest = max(newest, t_log)
                    flush(newest - REORDER_S)
                    if on_message is not None:
                        on_message(key, d)
                flush(math.inf)
        finally:
            for s in subs:
                s.undeclare()
    return counts


def _sensor_channel(topic: str) -> tuple[str, str] | None:
    """``(log prefix, channel under the prefix)`` of a sensor topic, else None
    (:func:`monitor.logs.schemas.sensor_channel`: exact channels, never a leg IMU as the body's)."""
    return sensor_channel(topic)


def replay(settings: ZenohSettings, log_path: str | Path, prefix: str = "rover", rate: float = 1.0,
           stop: threading.Event | None = None, wait_for_subscribers_s: float = 5.0,
           log_prefix: str | None = None, counts: dict[str, int] | None = None) -> int:
    """Publish a log's sensor channels over Zenoh at ``rate`` x real time (inf: as fast as possible).

    Each sensor channel of the log (``<log prefix>/wheels``, ``imu``, ``cmd``,
    ``leg/<leg>/ft``, ``leg/<leg>/imu``: exact topics) is published on the same channel under
    ``prefix``. ``log_prefix``: the log's own prefix (default: that of the first sensor
    channel in the log, e.g. ``rover``); channels under another prefix, ground truth
    (``truth/...``) and recorded daemon outputs are not published. Waits (up to
    ``wait_for_subscribers_s``) until the wheel-state, IMU and command publishers each
    match a subscriber (the daemon) before sending, and up to 1 s when a wheel-leg channel
    first appears. Returns the number of messages published; ``counts`` (if given) receives the
    count per output key.
    """
    import zenoh

    from monitor.logs.io import LogReader

    if not rate > 0:
        raise ValueError("--rate: must be > 0")
    check_prefix(prefix, "--prefix")
    if log_prefix is not None:
        check_prefix(log_prefix, "--log-prefix")
    stop = stop or threading.Event()
    reader = LogReader(log_path)
    keys = Keys(prefix)
    counts = counts if counts is not None else {}
    n = 0
    with open_session(settings) as session:
        def declare(key: str) -> Any:
            # BLOCK: a replay must not lose messages to congestion (live sensors would rather drop)
            return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

        def wait_matched(pub: Any, timeout_s: float) -> None:
            # a zenoh session sends nothing on a key before it has learnt of a subscriber to it:
            # without this wait the first samples of each channel could be lost
            deadline = time.monotonic() + timeout_s
            while not matched(pub) and time.monotonic() < deadline and not stop.is_set():
                time.sleep(0.01)

        pubs: dict[str, Any] = {name: declare(f"{keys.prefix}/{name}") for name in ("wheels", "imu", "cmd")}
        try:
            deadline = time.monotonic() + wait_for_subscribers_s
            for p in pubs.values():     # the daemon subscribes to all three
                wait_matched(p, max(deadline - time.monotonic(), 0.0))
            t0_wall = time.monotonic()
            t0_log: float | None = None
            for topic, stamp, payload in reader.raw_messages(include_unknown=True):
                if stop.is_set():
                    break
                ch = _sensor_channel(topic)
                if ch is None:
                    continue
                src, name = ch
                if log_prefix is None:
                    log_prefix = src
                if src != log_prefix:
                    continue
                pub = pubs.get(name)
                if pub is None:
                    pub = pubs[name] = declare(f"{keys.prefix}/{name}")
                    wait_matched(pub, min(wait_for_subscribers_s, 1.0))   # a leg the daemon may not have
                if t0_log is None:
                    t0_log = stamp
                if rate != float("inf"):
                    wait = (stamp - t0_log) / rate - (time.monotonic() - t0_wall)
                    if wait > 0:
                        stop.wait(wait)
                pub.put(payload)
                key = f"{keys.prefix}/{name}"
                counts[key] = counts.get(key, 0) + 1
                n += 1
        finally:
            for p in pubs.values():
                p.undeclare()
    return n
