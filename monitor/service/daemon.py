"""The monitor daemon: sensor messages in over a transport, AWS flags and estimates out.

Threads and queues (all bounded):

* transport callbacks only copy payloads (and never log while holding the daemon's lock):
  proprioceptive messages (wheels, IMU, command) into one FIFO bounded by count and bytes
  (the oldest is dropped and counted when full), camera frames into a one-slot-per-camera
  "latest frame" table, wheel-leg samples into a FIFO per leg (bounded the same way); only
  the configured cameras and legs are subscribed to;
* the **main loop** decodes the proprioceptive messages, feeds the
  :class:`~monitor.indicators.AwsMonitor` and publishes the fused AWS status (and each
  indicator) after every wheel-state update; a watchdog publishes STALE/UNKNOWN when
  wheel states stop. The monitor is told, per wheel state, how long the IMU had been
  silent by the daemon's clock (an IMU silent for over twice its period is STALE, whatever
  its stamps say). A monitor that raises on a batch never stops the loop: the batch is
  undone and fed one message at a time, the offending message rejected ("estimator error");
* a **VSE worker** runs the visual sinkage estimator on the latest frame of each camera
  (OpenCV releases the GIL), a **contact worker** segments the wheel-leg streams and runs
  the CNN per impact (torch releases the GIL). Neither can delay or stop the
  proprioceptive flag: their failures are caught, logged (rate-limited) and counted.

The status queryable answers a JSON snapshot built from counters the threads update.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from monitor import __version__
from monitor.config import ConfigError, load_rover, load_soil
from monitor.indicators import AwsMonitor, AwsStatus
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates, leg_sample_from_dict
from monitor.service.config import WORKER_MODES, DaemonConfig, Keys
from monitor.service.transport import Transport

__all__ = ["Daemon", "InputStats", "RateLimitedLog", "INBOX_BYTE_BUDGET", "LEG_BYTE_BUDGET", "MAX_REASONS"]

log = logging.getLogger("slipmon.daemon")

INBOX_BYTE_BUDGET = 64 * 1024 * 1024   # payload bytes waiting for the main loop (oldest dropped beyond)
LEG_BYTE_BUDGET = 16 * 1024 * 1024     # payload bytes waiting per wheel-leg queue
MAX_REASONS = 32                       # distinct reject reasons counted per input; more go to "other"
ESTIMATOR_ERROR = "estimator error"    # a message the AWS monitor raised on (a bug or an unforeseen input)

_DECODERS: dict[str, Callable[[Mapping[str, Any]], Any]] = {
    "wheels": WheelStates.from_dict,
    "imu": ImuSample.from_dict,
    "cmd": DriveCommand.from_dict,
}


_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


def _dumps(obj: Any) -> bytes:
    """Compact JSON of a status (NaN refused: statuses carry None for undefined values)."""
    return _ENCODER.encode(obj).encode()


class RateLimitedLog:
    """At most one log line per key per interval; the lines in between are counted.

    Keys are a fixed set chosen by the caller (never built from message contents), so the
    tables stay small. ``exc_info=True`` attaches the current traceback to the first line
    of that key only (later lines say the same error again, without it).
    """

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic,
                 logger: logging.Logger | None = None) -> None:
        self.interval_s = interval_s
        self._clock = clock
        self._log = logger or log
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._traced: set[str] = set()
        self._lock = threading.Lock()

    def warning(self, key: str, msg: str, *args: Any, exc_info: bool = False) -> bool:
        """Log unless ``key`` logged less than ``interval_s`` ago; True if a line was written."""
        now = self._clock()
        with self._lock:
            if now - self._last.get(key, -math.inf) < self.interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            n = self._suppressed.pop(key, 0)
            self._last[key] = now
            trace = exc_info and key not in self._traced
            if trace:
                self._traced.add(key)
        self._log.warning(msg + (f" ({n} similar suppressed)" if n else ""), *args, exc_info=trace)
        return True


@dataclass
class InputStats:
    """Counters of one input (thread-safe through the daemon's lock)."""

    expected_period_s: float | None = None
    received: int = 0
    accepted: int = 0
    dropped: int = 0                       # queue overflow (oldest dropped)
    rejected: dict[str, int] = field(default_factory=dict)
    last_recv_wall: float | None = None
    rate_hz: float = 0.0                   # exponential moving average of the arrival rate

    def arrived(self, now: float) -> None:
        if self.last_recv_wall is not None:
            dt = now - self.last_recv_wall
            if dt > 0:
                inst = 1.0 / dt
                self.rate_hz = inst if self.rate_hz == 0 else 0.95 * self.rate_hz + 0.05 * inst
        self.last_recv_wall = now
        self.received += 1

    def reject(self, reason: str) -> None:
        if reason not in self.rejected and len(self.rejected) >= MAX_REASONS:
            reason = "other"
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def to_dict(self, now: float) -> dict[str, Any]:
        return {
            "expected_period_s": self.expected_period_s,
            "received": self.received,
            "accepted": self.accepted,
            "dropped": self.dropped,
            "rejected": dict(self.rejected),
            "rate_hz": round(self.rate_hz, 3),
            "age_s": None if self.last_recv_wall is None else round(now - self.last_recv_wall, 4),
        }


def _quantiles_ms(x: list[float]) -> dict[str, Any]:
    """p50/p99/max in ms of recent durations (the daemon's own share of the latency)."""
    if not x:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    q = np.percentile(np.asarray(x) * 1e3, [50, 99, 100])
    return {"n": len(x), "p50": round(float(q[0]), 4), "p99": round(float(q[1]), 4), "max": round(float(q[2]), 4)}


_NUMBER = re.compile(r"(?<![A-Za-z_])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_QUOTED = re.compile(r"'[^']*'|\"[^\"]*\"")


def _reason(e: BaseException) -> str:
    """A short category for counting (the full text goes to the log): the message with numbers
    replaced by ``#`` and quoted text by ``'...'``, at most 80 characters (for a
    :class:`MessageError`: the field and what is wrong with it, e.g. ``imu.gyro_rad_s: not a
    finite number``); so a reason never carries a message's values, and the set stays small."""
    text = _QUOTED.sub("'...'", _NUMBER.sub("#", str(e))).strip()[:80]
    return text or type(e).__name__


def _kind_of(msg: Any) -> str:
    return "wheels" if isinstance(msg, WheelStates) else "imu" if isinstance(msg, ImuSample) else "cmd"


class Daemon:
    """Wire a transport to the estimators. ``start()``, then ``run(stop_event)`` until stopped.

    Parameters
    ----------
    config : the daemon config.
    transport : a :class:`~monitor.service.transport.Transport` (Zenoh, or in-memory in tests).
    clock : wall clock for ages, rates and the watchdog (monotonic seconds).
    stop : the event that ends the daemon (set by SIGINT/SIGTERM). Given here, it is watched
        during start-up too: the estimator processes' start (imports, model load: seconds)
        gives up at once when it is set, and the daemon then starts nothing
        (:attr:`cancelled`); ``run()`` returns at once.
    """

    def __init__(self, config: DaemonConfig, transport: Transport,
                 clock: Callable[[], float] = time.monotonic, stop: threading.Event | None = None) -> None:
        self.config = config
        self.keys = Keys(config.prefix)
        self.transport = transport
        self.clock = clock
        self.rover = load_rover(config.rover)
        self.soil = load_soil(config.soil)
        self.monitor = AwsMonitor(self.rover, self.soil)
        self.started_wall = clock()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._inbox: deque[tuple[str, bytes, float]] = deque()
        self._inbox_bytes = 0
        self._inbox_budget = min(config.queue_depth * config.max_payload_bytes, INBOX_BYTE_BUDGET)
        self._wheels_queued = 0        # wheel-state messages in the inbox, not yet taken by the main loop
        self.stats: dict[str, InputStats] = {
            "wheels": InputStats(self.rover.sample_period_s),
            "imu": InputStats(self.rover.imu_sample_period_s),
            "cmd": InputStats(None),
            "camera": InputStats(None),
            "leg": InputStats(None),
        }
        self.restarts: dict[str, int] = {"wheels": 0, "imu": 0, "cmd": 0, "leg": 0}
        self.published = {"aws": 0, "indicator": 0, "sinkage": 0, "contact": 0}
        self.errors = {"vse": 0, "contact": 0, "publish": 0, "monitor": 0}
        self._rl = RateLimitedLog(config.log_interval_s, clock)
        # wheel state received (callback) -> its AWS status handed to the transport, last 2000
        self._processing_s: deque[float] = deque(maxlen=2000)
        # the main thread's CPU time for the same span (the rest of it is waiting for a core/the GIL)
        self._processing_cpu_s: deque[float] = deque(maxlen=2000)
        self._last_stamp: dict[str, float] = {}
        # receive time (daemon clock) of the latest decoded message of each kind, in the main
        # loop's order: what the monitor is told of an input's silence (receive_age_s)
        self._last_recv: dict[str, float] = {}
        self._clock_offset: float | None = None    # wall - sensor time, from the latest wheel state
        self._last_wheel_wall: float | None = None
        self._last_watchdog_wall = -math.inf
        self._last_status: AwsStatus | None = None
        self._sinkage: dict[str, dict[str, Any]] = {}
        self._contact: dict[str, dict[str, Any]] = {}
        self._frames: dict[str, tuple[bytes, float | None, float]] = {}
        self._frame_event = threading.Event()
        self._legs: dict[str, deque[tuple[str, bytes, float]]] = {leg: deque() for leg in config.legs}
        self._leg_bytes: dict[str, int] = {leg: 0 for leg in config.legs}
        self._leg_budget = min(config.queue_depth * config.max_payload_bytes, LEG_BYTE_BUDGET)
        self._leg_last: dict[str, dict[str, float]] = {leg: {} for leg in config.legs}
        self._leg_event = threading.Event()
        self._stop = stop if stop is not None else threading.Event()
        self.cancelled = False                     # stopped during start-up: nothing was started
        self._workers: list[threading.Thread] = []
        self._pub: dict[str, Callable[[bytes], None]] = {}
        self._vse: dict[str, str] = {}            # wheel -> calibration file
        self._vse_runner: Any = None              # monitor.service.workers.Estimator
        self._contact_runner: Any = None
        self._segmenters: dict[str, Any] = {}
        self._load_heavy_estimators()

    # ------------------------------------------------------------------ set-up

    def _load_heavy_estimators(self) -> None:
        from monitor.service.workers import EstimatorProcess, InlineEstimator, StartCancelled

        if self.config.workers not in WORKER_MODES:
            raise ConfigError(f"workers: must be one of {', '.join(WORKER_MODES)}, got {self.config.workers!r}")

        def runner(kind: str, args: tuple[Any, ...]) -> Any:
            if self.config.workers == "process":
                return EstimatorProcess(kind, args, timeout_s=self.config.worker_timeout_s, stop=self._stop)
            return InlineEstimator(kind, args)

        try:
            if self.config.cameras:
                for wheel in self.config.cameras:
                    self.rover.wheel_index(wheel)  # KeyError names an unknown wheel
                self._vse = dict(self.config.cameras)
                self._vse_runner = runner("vse", (dict(self.config.cameras),))
            if self.config.legs:
                from monitor.contact.features import StreamingSegmenter

                self._contact_runner = runner("contact", (self.config.contact_model,))
                self._segmenters = {leg: StreamingSegmenter() for leg in self.config.legs}
        except StartCancelled:
            # SIGINT/SIGTERM while an estimator process was starting: start nothing, exit now
            self._close_runners()
            self._vse_runner = self._contact_runner = None
            self._vse, self._segmenters = {}, {}
            self.cancelled = True
            log.info("stop requested during start-up")
        except BaseException:
            self._close_runners()
            raise

    def _close_runners(self) -> None:
        for r in (self._vse_runner, self._contact_runner):
            if r is not None:
                r.close()

    def start(self) -> None:
        """Declare the publishers, subscribers, queryable and token; start the workers.
        Does nothing when the daemon was stopped during start-up (:attr:`cancelled`)."""
        k, t = self.keys, self.transport
        self._last_status = self.monitor.peek(0.0)   # UNKNOWN until data arrives, never empty
        if self._stop.is_set():
            self.cancelled = True
            return
        self._pub["aws"] = t.publisher(k.aws)
        if self.config.publish_indicators:
            for name in ("encoder", "gyro", "current"):
                self._pub[f"indicator/{name}"] = t.publisher(k.indicator(name))
        for wheel in self._vse:
            self._pub[f"sinkage/{wheel}"] = t.publisher(k.sinkage(wheel))
        for leg in self._segmenters:
            self._pub[f"contact/{leg}"] = t.publisher(k.contact(leg))
        # One subscriber for the three proprioceptive channels: its callback sees them in the
        # order they arrive on the link (separate subscribers may be called from different
        # threads, which would reorder IMU and wheel samples published back to back).
        t.subscribe(k.proprio, self._on_proprio_any)
        # only the configured cameras and legs: frames nobody will process never reach the daemon
        for wheel in self._vse:
            t.subscribe(k.camera(wheel), self._on_camera)
        for leg in self._segmenters:
            for what in ("ft", "imu"):
                t.subscribe(k.leg(leg, what), self._on_leg)
        t.serve_queries(k.status, self._on_status_query)
        t.declare_token(k.alive)
        if self._vse:
            self._spawn(self._vse_worker, "vse")
        if self._segmenters:
            self._spawn(self._contact_worker, "contact")

    def _spawn(self, target: Callable[[], None], name: str) -> None:
        th = threading.Thread(target=target, name=f"slipmon-{name}", daemon=True)
        th.start()
        self._workers.append(th)

    # ------------------------------------------------------------------ callbacks (copy and return)

    def _on_proprio_any(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        kind = key.rsplit("/", 1)[-1]
        if kind in _DECODERS:
            self._on_proprio(kind, payload)

    def _on_proprio(self, kind: str, payload: bytes) -> None:
        now = self.clock()
        size = len(payload)
        with self._cond:
            st = self.stats[kind]
            st.arrived(now)
            too_large = size > self.config.max_payload_bytes
            if too_large:
                st.reject("payload too large")
            else:
                # bounded by count and by bytes: the oldest messages make room
                while self._inbox and (len(self._inbox) >= self.config.queue_depth
                                       or self._inbox_bytes + size > self._inbox_budget):
                    old_kind, old_payload, _ = self._inbox.popleft()
                    self._inbox_bytes -= len(old_payload)
                    self.stats[old_kind].dropped += 1
                    self._wheels_queued -= old_kind == "wheels"
                self._inbox.append((kind, payload, now))
                self._inbox_bytes += size
                self._wheels_queued += kind == "wheels"
                self._cond.notify()
        if too_large:   # logged outside the lock: a slow log handler never blocks the other callbacks
            self._rl.warning(f"{kind}-size", "%s: rejected a %d-byte payload (limit %d)", kind, size,
                             self.config.max_payload_bytes)

    def _on_camera(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        now = self.clock()
        wheel = key.rsplit("/", 1)[-1]
        problem = ""
        stamp = None
        if attachment:
            try:
                stamp = float(json.loads(attachment)["stamp_s"])
                if not math.isfinite(stamp):
                    raise ValueError("stamp_s not finite")
            except Exception:          # not JSON, no stamp_s, not a number, 400 digits: rejected
                problem = "bad attachment"
        with self._lock:
            st = self.stats["camera"]
            st.arrived(now)
            if wheel not in self._vse:
                st.reject("no calibration for this camera")
                problem = "unconfigured"
            elif len(payload) > self.config.max_image_bytes:
                st.reject("image too large")
                problem = "too large"
            elif problem:
                st.reject("bad attachment")
            else:
                if wheel in self._frames:
                    st.dropped += 1          # replaced before processing: only the latest frame counts
                self._frames[wheel] = (payload, stamp, now)
        if problem == "unconfigured":
            self._rl.warning("cam-unconfigured", "camera %s: no calibration configured; frame ignored", wheel[:40])
        elif problem == "too large":
            self._rl.warning("cam-size", "camera %s: rejected a %d-byte image (limit %d)", wheel, len(payload),
                             self.config.max_image_bytes)
        elif problem:
            self._rl.warning("cam-attachment", "camera %s: rejected a frame: attachment is not "
                             '{"stamp_s": <finite number>}', wheel)
        else:
            self._frame_event.set()

    def _on_leg(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        now = self.clock()
        parts = key.split("/")
        leg, what = parts[-2], parts[-1]
        size = len(payload)
        with self._lock:
            st = self.stats["leg"]
            st.arrived(now)
            q = self._legs.get(leg)
            if q is None or what not in ("ft", "imu"):
                st.reject("unknown leg or channel")
                return
            too_large = size > self.config.max_payload_bytes
            if too_large:
                st.reject("payload too large")
            else:
                while q and (len(q) >= self.config.queue_depth or self._leg_bytes[leg] + size > self._leg_budget):
                    self._leg_bytes[leg] -= len(q.popleft()[1])
                    st.dropped += 1
                q.append((what, payload, now))
                self._leg_bytes[leg] += size
        if too_large:
            self._rl.warning("leg-size", "leg %s: rejected a %d-byte %s payload (limit %d)", leg, size, what,
                             self.config.max_payload_bytes)
            return
        self._leg_event.set()

    # ------------------------------------------------------------------ main loop

    def run(self, stop: threading.Event | None = None) -> None:
        """Process until ``stop`` (or :meth:`stop`) is set; returns within one tick (<= 50 ms)."""
        stop = stop or self._stop
        tick = min(0.05, self.rover.sample_period_s / 2)
        while not stop.is_set() and not self._stop.is_set():
            batch = self._take_inbox(wait_s=tick)
            try:
                if batch:
                    cpu0 = time.thread_time()
                    self._process_batch(batch)
                    if batch[-1][0] == "wheels":
                        self._processing_cpu_s.append(time.thread_time() - cpu0)
                self._watchdog()
            except Exception as e:   # a bug outside the monitor's own guard: this batch is lost, not the daemon
                with self._lock:
                    self.errors["monitor"] += 1
                self._rl.warning("main-loop", "main loop error (batch of %d messages lost): %s: %s", len(batch),
                                 type(e).__name__, str(e)[:200], exc_info=True)

    def _take_inbox(self, wait_s: float = 0.0) -> list[tuple[str, bytes, float]]:
        """Everything queued for the main loop, in arrival order (the inbox is left empty);
        waits up to ``wait_s`` for a first message when the inbox is empty."""
        with self._cond:
            if not self._inbox and wait_s > 0:
                self._cond.wait(timeout=wait_s)
            batch = list(self._inbox)
            self._inbox.clear()
            self._inbox_bytes = 0
            self._wheels_queued = 0
        return batch

    def stop(self) -> None:
        self._stop.set()
        self._frame_event.set()
        self._leg_event.set()
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        """Stop the workers and close the transport (idempotent)."""
        self.stop()
        self._close_runners()          # kills the estimator processes: a worker waiting on one returns
        for th in self._workers:
            th.join(timeout=2.0)
        self.transport.close()

    def _decode(self, kind: str, payload: bytes) -> Any:
        st = self.stats[kind]
        try:
            return _DECODERS[kind](json.loads(payload))
        except (ValueError, TypeError, RecursionError) as e:   # JSONDecodeError and MessageError are ValueErrors
            with self._lock:
                st.reject(_reason(e) if isinstance(e, MessageError) else "not JSON")
            self._rl.warning(f"{kind}-bad", "%s: rejected message: %s", kind, str(e)[:200])
            return None

    def _process_batch(self, batch: list[tuple[str, bytes, float]]) -> None:
        """Decode, then run the monitor over the batch in one go (same result as one by one).

        When the loop keeps up, batches hold one message and latency is minimal; when it
        falls behind, larger batches cost less per message, so it catches up. Each wheel-state
        message carries how long the IMU had been silent when it arrived (receive times, in
        arrival order): an IMU silent for over twice its period is STALE whatever its stamps say.
        """
        pending: list[Any] = []
        ages: list[dict[str, float] | None] = []
        recv_of_wheels: list[float] = []
        last_recv = self._last_recv
        for kind, payload, recv in batch:
            msg = self._decode(kind, payload)
            if msg is None:
                continue
            last = self._last_stamp.get(kind)
            if last is not None and msg.stamp_s < last - self.config.restart_backwards_s:
                # the source restarted with a new clock: start over rather than reject it forever
                self._run_monitor(pending, ages, recv_of_wheels)
                pending, ages, recv_of_wheels = [], [], []
                self.restarts[kind] += 1
                self.monitor.reset()
                self._last_stamp.clear()
                log.warning("%s: time went back %.3f s -> source restarted; monitor state reset", kind,
                            last - msg.stamp_s)
            self._last_stamp[kind] = max(msg.stamp_s, self._last_stamp.get(kind, -math.inf))
            pending.append(msg)
            if kind == "wheels":
                recv_of_wheels.append(recv)
                imu_recv = last_recv.get("imu")
                ages.append(None if imu_recv is None else {"imu": recv - imu_recv})
            else:
                ages.append(None)
            last_recv[kind] = recv
        self._run_monitor(pending, ages, recv_of_wheels)

    def _run_monitor(self, msgs: list[Any], ages: list[dict[str, float] | None], recv_of_wheels: list[float]) -> None:
        if not msgs:
            return
        before = self.monitor.counters.to_dict()
        saved = self.monitor.checkpoint()
        try:
            statuses = self.monitor.replay(msgs, receive_age_s=ages)
        except Exception:
            # a bug, or an input no validation foresaw: never the end of the daemon. Undo the
            # batch, then feed it one message at a time, rejecting the ones the monitor raises on.
            self.monitor.restore(saved)
            statuses = self._replay_one_by_one(msgs, ages)
        after = self.monitor.counters.to_dict()
        with self._lock:
            for kind in ("wheels", "imu", "cmd"):
                self.stats[kind].accepted += after["accepted"][kind] - before["accepted"][kind]
                n_rej = after["rejected"][kind] - before["rejected"][kind]
                if n_rej:
                    rej = self.stats[kind].rejected
                    rej["ids do not match the rover"] = rej.get("ids do not match the rover", 0) + n_rej
        if after["rejected"]["wheels"] > before["rejected"]["wheels"]:
            self._rl.warning("wheels-fit", "wheels: message ids do not match rover %s", self.rover.name)
        if statuses:
            # statuses belong to the accepted wheel messages, the last of which set the clock
            self._clock_offset = recv_of_wheels[-1] - statuses[-1].stamp_s if recv_of_wheels else self._clock_offset
            self._last_wheel_wall = recv_of_wheels[-1] if recv_of_wheels else self._last_wheel_wall
            for status in statuses:
                self._publish_status(status)
            if recv_of_wheels and len(recv_of_wheels) == len(statuses):
                done = self.clock()
                self._processing_s.extend(done - r for r in recv_of_wheels)

    def _replay_one_by_one(self, msgs: list[Any], ages: list[dict[str, float] | None]) -> list[AwsStatus]:
        """The slow path of :meth:`_run_monitor` after the monitor raised on a batch.

        A wheel-state message the monitor raises on may be innocent: the fault can sit in the
        latest IMU sample or command it is evaluated with (an IMU message is only used at the next
        wheel state). So that message is tried again without the IMU, then without the command:
        the one whose removal makes it pass is the offender (dropped, counted); else the wheel
        message is. Offenders count as rejected, reason ``"estimator error"``.
        """
        statuses: list[AwsStatus] = []
        monitor = self.monitor
        for msg, age in zip(msgs, ages, strict=True):
            saved = monitor.checkpoint()
            try:
                statuses += monitor.replay([msg], receive_age_s=[age])
                continue
            except Exception as e:
                error: Exception = e
            offender = _kind_of(msg)
            if offender == "wheels":
                for drop in (("imu",), ("cmd",), ("imu", "cmd")):
                    monitor.restore(saved)
                    for kind in drop:
                        monitor.forget(kind)
                    try:
                        statuses += monitor.replay([msg], receive_age_s=[age])
                    except Exception:
                        continue
                    offender = drop[0] if len(drop) == 1 else "imu"
                    break
                else:
                    monitor.restore(saved)
            else:
                monitor.restore(saved)
            with self._lock:
                self.stats[offender].reject(ESTIMATOR_ERROR)
                self.errors["monitor"] += 1
            self._rl.warning("monitor-error", "the AWS monitor raised on a%s %s message (rejected): %s: %s",
                             "n" if offender == "imu" else "", offender, type(error).__name__, str(error)[:200],
                             exc_info=True)
        return statuses

    def _watchdog(self) -> None:
        """Wheel states overdue: publish what the monitor says now (STALE/UNKNOWN), once a period."""
        if self._wheels_queued:
            # wheel states are waiting in the inbox: the main loop is behind (overload), the input
            # is not silent; a STALE/UNKNOWN status now would be a false alarm
            return
        period = self.rover.sample_period_s
        now = self.clock()
        due = self._last_wheel_wall is None or now - self._last_wheel_wall > 2.0 * period
        if not due or now - self._last_watchdog_wall < period:
            return
        self._last_watchdog_wall = now
        # peek: report STALE/UNKNOWN without touching the monitor's state, so that the stream of
        # per-sample statuses stays exactly what `slipmon evaluate` computes from the same data
        ages = {kind: now - t for kind, t in self._last_recv.items() if kind in ("wheels", "imu")}
        try:
            if self._clock_offset is None:
                status = self.monitor.peek(0.0, ages)
            else:
                status = self.monitor.peek(max(now - self._clock_offset, 0.0), ages)
        except Exception as e:   # the latest inputs make the monitor raise: its next message decides
            with self._lock:
                self.errors["monitor"] += 1
            self._rl.warning("monitor-error", "the AWS monitor raised in the watchdog: %s: %s", type(e).__name__,
                             str(e)[:200], exc_info=True)
            return
        self._publish_status(status)

    def _publish_status(self, status: AwsStatus) -> None:
        self._last_status = status
        try:
            # the AWS topic carries each indicator's confidence, flag and level; the input values
            # travel once, on <prefix>/slipmon/indicator/<name> (each indicator dict built once)
            aws = status.to_dict(values=True)
            inds = aws["indicators"]
            values = {name: d.pop("values") for name, d in inds.items()}
            self._pub["aws"](_dumps(aws))
            self.published["aws"] += 1
            if self.config.publish_indicators:
                for name, d in inds.items():
                    d["values"] = values[name]
                    self._pub[f"indicator/{name}"](_dumps(d))
                    self.published["indicator"] += 1
        except Exception as e:  # the transport closing under us at shutdown, or a bug
            self.errors["publish"] += 1
            self._rl.warning("publish", "publishing the AWS status failed: %s", e)

    # ------------------------------------------------------------------ heavy workers

    def _vse_worker(self) -> None:
        while not self._stop.is_set():
            try:
                self._vse_step()
            except Exception as e:     # a bug in the worker itself: counted, logged, the worker lives on
                if self._stop.is_set():
                    return
                with self._lock:
                    self.errors["vse"] += 1
                self._rl.warning("vse-worker", "VSE worker error: %s: %s", type(e).__name__, str(e)[:200],
                                 exc_info=True)

    def _vse_step(self) -> None:
        """Wait for frames, then estimate the latest frame of each camera (each guarded on its own)."""
        self._frame_event.wait(timeout=0.5)
        self._frame_event.clear()
        with self._lock:
            frames, self._frames = self._frames, {}
        for wheel, (payload, stamp, _recv) in frames.items():
            try:
                d = {"wheel": wheel, "stamp_s": stamp, **self._vse_runner.request((wheel, payload))}
                text = json.dumps(d, allow_nan=False, default=float)
                with self._lock:
                    self._sinkage[wheel] = d
                    self.stats["camera"].accepted += 1
                self._pub[f"sinkage/{wheel}"](text.encode())
                self.published["sinkage"] += 1
            except Exception as e:
                if self._stop.is_set():
                    return
                with self._lock:
                    self.errors["vse"] += 1
                self._rl.warning("vse", "VSE failed on camera %s: %s", wheel, e)

    def _contact_worker(self) -> None:
        while not self._stop.is_set():
            try:
                self._contact_step()
            except Exception as e:     # a bug in the worker itself: counted, logged, the worker lives on
                if self._stop.is_set():
                    return
                with self._lock:
                    self.errors["contact"] += 1
                self._rl.warning("contact-worker", "contact worker error: %s: %s", type(e).__name__, str(e)[:200],
                                 exc_info=True)

    def _contact_step(self) -> None:
        """Wait for wheel-leg samples, then take every queued one (each guarded on its own)."""
        self._leg_event.wait(timeout=0.5)
        self._leg_event.clear()
        for leg, q in self._legs.items():
            while q and not self._stop.is_set():
                with self._lock:
                    if not q:
                        break
                    what, payload, _recv = q.popleft()
                    self._leg_bytes[leg] -= len(payload)
                try:
                    self._leg_sample(leg, what, payload)
                except Exception as e:   # the segmenter or the estimate failing on one sample
                    with self._lock:
                        self.stats["leg"].reject(ESTIMATOR_ERROR)
                        self.errors["contact"] += 1
                    self._rl.warning("leg-error", "leg %s: %s sample failed: %s: %s", leg, what, type(e).__name__,
                                     str(e)[:200], exc_info=True)

    def _leg_sample(self, leg: str, what: str, payload: bytes) -> None:
        """One wheel-leg sample: validate, check its order, segment, estimate any closed impact."""
        try:
            t, row = leg_sample_from_dict(what, json.loads(payload))
        except (ValueError, TypeError, RecursionError) as e:   # JSONDecodeError, MessageError, bad UTF-8
            why = _reason(e) if isinstance(e, MessageError) else "not JSON"
            with self._lock:
                self.stats["leg"].reject(why)
            self._rl.warning(f"leg-{what}-bad", "leg %s: rejected %s sample: %s", leg, what, str(e)[:200])
            return
        last = self._leg_last[leg]
        prev = last.get(what)
        if prev is not None and t < prev - self.config.restart_backwards_s:
            # the leg's publisher restarted with a new clock: a fresh segmenter, both channels anew
            from monitor.contact.features import StreamingSegmenter

            self._segmenters[leg] = StreamingSegmenter()
            last.clear()
            with self._lock:
                self.restarts["leg"] += 1
            self._rl.warning(f"leg-restart-{leg}", "leg %s: %s time went back %.3f s -> publisher restarted; "
                             "segmenter reset", leg, what, prev - t)
        elif prev is not None and t <= prev:
            with self._lock:
                self.stats["leg"].reject("duplicate" if t == prev else "out of order")
            return
        last[what] = t
        seg = self._segmenters[leg]
        try:
            if what == "ft":
                seg.push_ft(t, row)
            else:
                seg.push_imu(t, row)
        except ValueError as e:
            with self._lock:
                self.stats["leg"].reject(_reason(e))
            self._rl.warning(f"leg-{what}-bad", "leg %s: rejected %s sample: %s", leg, what, str(e)[:200])
            return
        with self._lock:
            self.stats["leg"].accepted += 1
        for impact in seg.pop():
            self._estimate_impact(leg, impact)

    def _estimate_impact(self, leg: str, impact: Any) -> None:
        try:
            est = self._contact_runner.request((impact.ft, impact.imu, impact.ft_t_s, impact.imu_t_s))
            d = {"leg": leg, "stamp_s": float(impact.ft_t_s[-1]), **est}
            with self._lock:
                self._contact[leg] = d
            self._pub[f"contact/{leg}"](json.dumps(d, allow_nan=False, default=float).encode())
            self.published["contact"] += 1
        except Exception as e:
            if self._stop.is_set():
                return
            self.errors["contact"] += 1
            self._rl.warning("contact", "contact model failed on leg %s: %s", leg, e)

    # ------------------------------------------------------------------ status

    def snapshot(self, part: str | None = None) -> dict[str, Any]:
        """The JSON status (``part``: aws, indicators, inputs, sinkage, contact, counters)."""
        now = self.clock()
        st = self._last_status
        with self._lock:
            inputs = {k: v.to_dict(now) for k, v in self.stats.items()}
            sinkage = dict(self._sinkage)
            contact = dict(self._contact)
        m = self.monitor.counters.to_dict()
        for kind in ("wheels", "imu", "cmd"):
            inputs[kind]["out_of_order"] = m["out_of_order"][kind]
            inputs[kind]["duplicate"] = m["duplicate"][kind]
            inputs[kind]["restarts"] = self.restarts[kind]
            inputs[kind]["rejected_by_monitor"] = m["rejected"][kind]
        inputs["leg"]["restarts"] = self.restarts["leg"]
        full = {
            "version": __version__,
            "uptime_s": round(now - self.started_wall, 3),
            "rover": self.rover.name,
            "soil": self.soil.name,
            "prefix": self.config.prefix,
            "aws": None if st is None else {k: v for k, v in st.to_dict().items() if k != "indicators"},
            "indicators": None if st is None else {k: {kk: vv for kk, vv in v.to_dict().items() if kk != "values"}
                                                   for k, v in st.indicators.items()},
            "inputs": inputs,
            "sinkage": sinkage,
            "contact": contact,
            "counters": {"published": dict(self.published), "errors": dict(self.errors),
                         "processing_ms": _quantiles_ms(list(self._processing_s)),
                         "processing_cpu_ms": _quantiles_ms(list(self._processing_cpu_s)),
                         "estimator_restarts": {k: r.restarts for k, r in (("vse", self._vse_runner),
                                                                          ("contact", self._contact_runner))
                                                if r is not None}},
        }
        if part is None:
            return full
        if part not in full:
            raise ValueError(f"unknown part {part!r}; one of {', '.join(full)}")
        return {"version": full["version"], "uptime_s": full["uptime_s"], part: full[part]}

    def _on_status_query(self, key: str, params: Mapping[str, str]) -> bytes:
        return json.dumps(self.snapshot(params.get("part")), allow_nan=False, default=float).encode()
