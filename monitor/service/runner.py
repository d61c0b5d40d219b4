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

from monitor.service.config import DaemonConfig, Keys, ZenohSettings
from monitor.service.daemon import Daemon
from monitor.service.transport import ZenohTransport, matched, zenoh_config

__all__ = ["run_daemon", "query_status", "record", "replay", "client_settings", "install_signal_handlers"]

log = logging.getLogger("slipmon.service")

REORDER_S = 0.5  # how long ``record`` holds messages to put them in stamp order
SWITCH_INTERVAL_S = 0.0005  # GIL switch interval in the daemon process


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
    transport = ZenohTransport(config.zenoh)
    daemon: Daemon | None = None
    try:
        daemon = Daemon(config, transport)
        daemon.start()
        if freeze_gc:
            gc.collect()
            gc.freeze()
        log.info("slipmon daemon up: prefix %s, rover %s, listening on %s", config.prefix, daemon.rover.name,
                 ", ".join(config.zenoh.listen) or "(nothing)")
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
                    mode: str = "peer") -> ZenohSettings:
    """Settings for a short-lived tool session: connect to the daemon, listen on nothing."""
    return ZenohSettings(mode=mode, listen=(), connect=tuple(connect or ("tcp/127.0.0.1:7447",)),
                         multicast_scouting=False, config_file=config_file)


def query_status(settings: ZenohSettings, prefix: str = "rover", part: str | None = None,
                 timeout_s: float = 3.0) -> dict[str, Any]:
    """Ask the daemon's status queryable; retries until ``timeout_s`` (the route may take a moment)."""
    import zenoh

    selector = Keys(prefix).status + (f"?part={part}" if part else "")
    deadline = time.monotonic() + timeout_s
    with zenoh.open(zenoh_config(settings)) as session:
        while True:
            remaining = deadline - time.monotonic()
            for reply in session.get(selector, timeout=max(0.2, min(1.0, remaining))):
                if reply.ok is not None:
                    return dict(json.loads(reply.ok.payload.to_bytes()))
                err = reply.err
                if err is not None:
                    raise RuntimeError(f"status query failed: {err.payload.to_string()}")
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no answer on {selector} within {timeout_s:g} s (is the daemon running?)")
            time.sleep(0.05)


def record(settings: ZenohSettings, keys: Iterable[str], out: str | Path, stop: threading.Event,
           duration_s: float | None = None, metadata: dict[str, str] | None = None,
           on_ready: Callable[[], None] | None = None) -> dict[str, int]:
    """Record Zenoh traffic on ``keys`` to an MCAP log until ``stop`` (or ``duration_s``).

    Subscriber callbacks only queue the samples; this thread writes them. Returns counts
    per key expression (recorded, undecodable).
    """
    import queue

    import zenoh

    from monitor.logs.io import LogWriter

    q: queue.Queue[tuple[str, bytes, float]] = queue.Queue()
    counts = {"recorded": 0, "not_json": 0}
    with zenoh.open(zenoh_config(settings)) as session:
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
                        stamp, _, key, d = heapq.heappop(heap)
                        w.write(key, max(stamp, last_written), d)
                        last_written = max(stamp, last_written)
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
                        stamp = float(d["stamp_s"]) if isinstance(d, dict) and "stamp_s" in d else t
                        if not math.isfinite(stamp) or stamp < 0:
                            raise ValueError("bad stamp")
                    except (ValueError, TypeError):
                        counts["not_json"] += 1
                        continue
                    heapq.heappush(heap, (stamp, seq, key, d))
                    seq += 1
                    newest = max(newest, stamp)
                    flush(newest - REORDER_S)
                flush(math.inf)
        finally:
            for s in subs:
                s.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub: untyped
    return counts


def replay(settings: ZenohSettings, log_path: str | Path, prefix: str = "rover", rate: float = 1.0,
           stop: threading.Event | None = None, wait_for_subscribers_s: float = 5.0) -> int:
    """Publish a log's sensor channels over Zenoh at ``rate`` x real time (inf: as fast as possible).

    Channels are re-keyed to ``prefix``; ground truth (``truth/...``) is not published.
    Waits (up to ``wait_for_subscribers_s``) until the daemon subscribes before sending.
    Returns the number of messages published.
    """
    import zenoh

    from monitor.logs.io import LogReader

    if not rate > 0:
        raise ValueError("--rate: must be > 0")
    stop = stop or threading.Event()
    reader = LogReader(log_path)
    keys = Keys(prefix)
    topic_key = {"wheels": keys.wheels, "imu": keys.imu, "cmd": keys.cmd}
    n = 0
    with zenoh.open(zenoh_config(settings)) as session:
        # BLOCK: a replay must not lose messages to congestion (live sensors would rather drop)
        pubs = {name: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                for name, k in topic_key.items()}
        deadline = time.monotonic() + wait_for_subscribers_s
        while not matched(pubs["wheels"]) and time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.01)
        t0_wall = time.monotonic()
        t0_log: float | None = None
        for topic, stamp, payload in reader.raw_messages():
            if stop.is_set():
                break
            if topic.startswith("truth/"):
                continue
            name = topic.rsplit("/", 1)[-1]
            pub = pubs.get(name)
            if pub is None:
                continue
            if t0_log is None:
                t0_log = stamp
            if rate != float("inf"):
                wait = (stamp - t0_log) / rate - (time.monotonic() - t0_wall)
                if wait > 0:
                    stop.wait(wait)
            pub.put(payload)
            n += 1
        for p in pubs.values():
            p.undeclare()  # type: ignore[no-untyped-call]  # zenoh stub: untyped
    return n
