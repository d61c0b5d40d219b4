"""The monitor daemon: sensor messages in over a transport, AWS flags and estimates out.

Threads and queues (all bounded):

* transport callbacks only copy payloads: proprioceptive messages (wheels, IMU, command)
  into one FIFO (the oldest is dropped and counted when full), camera frames into a
  one-slot-per-camera "latest frame" table, wheel-leg samples into a FIFO per leg;
* the **main loop** decodes the proprioceptive messages, feeds the
  :class:`~monitor.indicators.AwsMonitor` and publishes the fused AWS status (and each
  indicator) after every wheel-state update; a watchdog publishes STALE/UNKNOWN when
  wheel states stop;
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
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates
from monitor.service.config import WORKER_MODES, DaemonConfig, Keys
from monitor.service.transport import Transport

__all__ = ["Daemon", "InputStats", "RateLimitedLog"]

log = logging.getLogger("slipmon.daemon")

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
    """At most one log line per key per interval; the lines in between are counted."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.interval_s = interval_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, msg: str, *args: Any) -> None:
        now = self._clock()
        with self._lock:
            if now - self._last.get(key, -math.inf) < self.interval_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            n = self._suppressed.pop(key, 0)
            self._last[key] = now
        log.warning(msg + (f" ({n} similar suppressed)" if n else ""), *args)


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


def _reason(e: Exception) -> str:
    """A short, bounded category for counting (the full text goes to the log)."""
    text = str(e)
    return text.split(":", 1)[0][:60] if text else type(e).__name__


class Daemon:
    """Wire a transport to the estimators. ``start()``, then ``run(stop_event)`` until stopped.

    Parameters
    ----------
    config : the daemon config.
    transport : a :class:`~monitor.service.transport.Transport` (Zenoh, or in-memory in tests).
    clock : wall clock for ages, rates and the watchdog (monotonic seconds).
    """

    def __init__(self, config: DaemonConfig, transport: Transport,
                 clock: Callable[[], float] = time.monotonic) -> None:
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
        self._wheels_queued = 0        # wheel-state messages in the inbox, not yet taken by the main loop
        self.stats: dict[str, InputStats] = {
            "wheels": InputStats(self.rover.sample_period_s),
            "imu": InputStats(self.rover.imu_sample_period_s),
            "cmd": InputStats(None),
            "camera": InputStats(None),
            "leg": InputStats(None),
        }
        self.restarts: dict[str, int] = {"wheels": 0, "imu": 0, "cmd": 0}
        self.published = {"aws": 0, "indicator": 0, "sinkage": 0, "contact": 0}
        self.errors = {"vse": 0, "contact": 0, "publish": 0}
        self._rl = RateLimitedLog(config.log_interval_s, clock)
        # wheel state received (callback) -> its AWS status handed to the transport, last 2000
        self._processing_s: deque[float] = deque(maxlen=2000)
        # the main thread's CPU time for the same span (the rest of it is waiting for a core/the GIL)
        self._processing_cpu_s: deque[float] = deque(maxlen=2000)
        self._last_stamp: dict[str, float] = {}
        self._clock_offset: float | None = None    # wall - sensor time, from the latest wheel state
        self._last_wheel_wall: float | None = None
        self._last_watchdog_wall = -math.inf
        self._last_status: AwsStatus | None = None
        self._sinkage: dict[str, dict[str, Any]] = {}
        self._contact: dict[str, dict[str, Any]] = {}
        self._frames: dict[str, tuple[bytes, float | None, float]] = {}
        self._frame_event = threading.Event()
        self._legs: dict[str, deque[tuple[str, bytes, float]]] = {leg: deque(maxlen=config.queue_depth)
                                                                 for leg in config.legs}
        self._leg_event = threading.Event()
        self._stop = threading.Event()
        self._workers: list[threading.Thread] = []
        self._pub: dict[str, Callable[[bytes], None]] = {}
        self._vse: dict[str, str] = {}            # wheel -> calibration file
        self._vse_runner: Any = None              # monitor.service.workers.Estimator
        self._contact_runner: Any = None
        self._segmenters: dict[str, Any] = {}
        self._load_heavy_estimators()

    # ------------------------------------------------------------------ set-up

    def _load_heavy_estimators(self) -> None:
        from monitor.service.workers import EstimatorProcess, InlineEstimator

        if self.config.workers not in WORKER_MODES:
            raise ConfigError(f"workers: must be one of {', '.join(WORKER_MODES)}, got {self.config.workers!r}")

        def runner(kind: str, args: tuple[Any, ...]) -> Any:
            if self.config.workers == "process":
                return EstimatorProcess(kind, args, timeout_s=self.config.worker_timeout_s)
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
        except BaseException:
            self._close_runners()
            raise

    def _close_runners(self) -> None:
        for r in (self._vse_runner, self._contact_runner):
            if r is not None:
                r.close()

    def start(self) -> None:
        k, t = self.keys, self.transport
        self._last_status = self.monitor.peek(0.0)   # UNKNOWN until data arrives, never empty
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
        t.subscribe(k.cameras, self._on_camera)
        if self._segmenters:
            t.subscribe(k.legs, self._on_leg)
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
        with self._cond:
            st = self.stats[kind]
            st.arrived(now)
            if len(payload) > self.config.max_payload_bytes:
                st.reject("payload too large")
                self._rl.warning(f"{kind}-size", "%s: rejected a %d-byte payload (limit %d)", kind, len(payload),
                                 self.config.max_payload_bytes)
                return
            if len(self._inbox) >= self.config.queue_depth:
                old_kind = self._inbox.popleft()[0]
                self.stats[old_kind].dropped += 1
                self._wheels_queued -= old_kind == "wheels"
            self._inbox.append((kind, payload, now))
            self._wheels_queued += kind == "wheels"
            self._cond.notify()

    def _on_camera(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        now = self.clock()
        wheel = key.rsplit("/", 1)[-1]
        with self._lock:
            st = self.stats["camera"]
            st.arrived(now)
            if wheel not in self._vse:
                st.reject("no calibration for this camera")
                self._rl.warning(f"cam-{wheel}", "camera %s: no calibration configured; frame ignored", wheel)
                return
            if len(payload) > self.config.max_image_bytes:
                st.reject("image too large")
                return
            if wheel in self._frames:
                st.dropped += 1          # replaced before processing: only the latest frame counts
            stamp = None
            if attachment:
                try:
                    stamp = float(json.loads(attachment).get("stamp_s"))
                except (ValueError, TypeError, AttributeError):
                    stamp = None
            self._frames[wheel] = (payload, stamp, now)
        self._frame_event.set()

    def _on_leg(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        now = self.clock()
        parts = key.split("/")
        leg, what = parts[-2], parts[-1]
        with self._lock:
            st = self.stats["leg"]
            st.arrived(now)
            q = self._legs.get(leg)
            if q is None or what not in ("ft", "imu"):
                st.reject("unknown leg or channel")
                return
            if len(payload) > self.config.max_payload_bytes:
                st.reject("payload too large")
                return
            if len(q) == q.maxlen:
                st.dropped += 1
            q.append((what, payload, now))
        self._leg_event.set()

    # ------------------------------------------------------------------ main loop

    def run(self, stop: threading.Event | None = None) -> None:
        """Process until ``stop`` (or :meth:`stop`) is set; returns within one tick (<= 50 ms)."""
        stop = stop or self._stop
        tick = min(0.05, self.rover.sample_period_s / 2)
        while not stop.is_set() and not self._stop.is_set():
            batch = self._take_inbox(wait_s=tick)
            if batch:
                cpu0 = time.thread_time()
                self._process_batch(batch)
                if batch[-1][0] == "wheels":
                    self._processing_cpu_s.append(time.thread_time() - cpu0)
            self._watchdog()

    def _take_inbox(self, wait_s: float = 0.0) -> list[tuple[str, bytes, float]]:
        """Everything queued for the main loop, in arrival order (the inbox is left empty);
        waits up to ``wait_s`` for a first message when the inbox is empty."""
        with self._cond:
            if not self._inbox and wait_s > 0:
                self._cond.wait(timeout=wait_s)
            batch = list(self._inbox)
            self._inbox.clear()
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
        falls behind, larger batches cost less per message, so it catches up.
        """
        pending: list[Any] = []
        recv_of_wheels: list[float] = []
        for kind, payload, recv in batch:
            msg = self._decode(kind, payload)
            if msg is None:
                continue
            last = self._last_stamp.get(kind)
            if last is not None and msg.stamp_s < last - self.config.restart_backwards_s:
                # the source restarted with a new clock: start over rather than reject it forever
                self._run_monitor(pending, recv_of_wheels)
                pending, recv_of_wheels = [], []
                self.restarts[kind] += 1
                self.monitor.reset()
                self._last_stamp.clear()
                log.warning("%s: time went back %.3f s -> source restarted; monitor state reset", kind,
                            last - msg.stamp_s)
            self._last_stamp[kind] = max(msg.stamp_s, self._last_stamp.get(kind, -math.inf))
            pending.append(msg)
            if kind == "wheels":
                recv_of_wheels.append(recv)
        self._run_monitor(pending, recv_of_wheels)

    def _run_monitor(self, msgs: list[Any], recv_of_wheels: list[float]) -> None:
        if not msgs:
            return
        before = self.monitor.counters.to_dict()
        statuses = self.monitor.replay(msgs)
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
        if self._clock_offset is None:
            status = self.monitor.peek(0.0)
        else:
            status = self.monitor.peek(max(now - self._clock_offset, 0.0))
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
                    self.errors["vse"] += 1
                    self._rl.warning("vse", "VSE failed on camera %s: %s", wheel, e)

    def _contact_worker(self) -> None:
        while not self._stop.is_set():
            self._leg_event.wait(timeout=0.5)
            self._leg_event.clear()
            for leg, q in self._legs.items():
                seg = self._segmenters[leg]
                while q:
                    with self._lock:
                        if not q:
                            break
                        what, payload, _recv = q.popleft()
                    try:
                        d = json.loads(payload)
                        t = float(d["stamp_s"])
                        if what == "ft":
                            sample = np.asarray(list(d["force_n"]) + list(d["torque_nm"]), dtype=float)
                            seg.push_ft(t, sample)
                        else:
                            sample = np.asarray(list(d["gyro_rad_s"]) + list(d["accel_m_s2"]), dtype=float)
                            seg.push_imu(t, sample)
                        with self._lock:
                            self.stats["leg"].accepted += 1
                    except (ValueError, KeyError, TypeError) as e:
                        why = ("not JSON" if isinstance(e, json.JSONDecodeError)
                               else f"missing {e}" if isinstance(e, KeyError) else _reason(e))
                        with self._lock:
                            self.stats["leg"].reject(why)
                        self._rl.warning(f"leg-{leg}", "leg %s: rejected %s sample: %s", leg, what, e)
                        continue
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
