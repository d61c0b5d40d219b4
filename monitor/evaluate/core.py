"""Replay a log through the daemon's own :class:`~monitor.indicators.AwsMonitor` and score it.

The log's messages are decoded with the same ``from_dict`` the daemon uses, fed in file
order to one ``AwsMonitor`` (its ``replay_columns`` method: ``update_*`` + ``evaluate`` after
every wheel-state message, batched, the verdicts as arrays rather than one status object per
instant; tests hold it equal to ``replay`` and to the live daemon), and the per-instant
verdicts are scored against the ``truth/`` channels with :mod:`monitor.evaluate.scoring`.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig
from monitor.evaluate.scoring import (
    ErrorStats,
    FlagScore,
    error_stats,
    flag_rate,
    hold_last,
    sample_weights,
    score_flags,
)
from monitor.logs.io import LogError, LogReader, ReadStats, decode_payload
from monitor.logs.schemas import sensor_channel
from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates
from monitor.status import Level

__all__ = [
    "INDICATORS",
    "ReplayResult",
    "TruthSeries",
    "Evaluation",
    "replay_log",
    "evaluate_log",
    "format_table",
]

FloatArray = npt.NDArray[np.float64]
INDICATORS = ("encoder", "gyro", "current")
FLAG_NAMES = INDICATORS + ("fused",)
_CHUNK = 20000  # messages per replay batch (bounds memory on long logs)
# truth channels the flag scores do not need: passed undecoded, decoded only if used
LAZY_TRUTH = ("truth/pose", "truth/wheels")
# indicator values that are estimates scored against truth/wheels: slip_<wheel>, sinkage_<wheel>_m
ESTIMATE_PREFIXES = ("slip_", "sinkage_")


@dataclass
class ReplayResult:
    """Per evaluation instant (one per accepted wheel-state message), arrays of shape (N,).

    ``flags[name]``: 1.0 raised, 0.0 lowered, NaN unknown/unusable; ``confidence[name]``
    likewise NaN when unusable; ``values[name][key]``: the indicator's inputs (for plots),
    only when replayed with ``keep_values``.
    """

    t_s: FloatArray
    flags: dict[str, FloatArray]
    confidence: dict[str, FloatArray]
    smoothed_confidence: FloatArray
    levels: dict[str, dict[str, int]]
    values: dict[str, dict[str, FloatArray]] = field(default_factory=dict)


@dataclass
class TruthSeries:
    t_aws_s: FloatArray
    aws: npt.NDArray[np.bool_]
    t_wheels_s: FloatArray
    slip: FloatArray  # (K, n_wheels)
    sinkage_m: FloatArray
    t_pose_s: FloatArray
    speed_m_s: FloatArray
    nominal_speed_m_s: FloatArray
    threshold: float | None


@dataclass
class Evaluation:
    log: str
    rover: str
    soil: str
    scenario: str
    duration_s: float
    has_truth: bool
    scores: dict[str, FlagScore]
    rates: dict[str, dict[str, float]]
    estimate_errors: dict[str, ErrorStats]
    read_stats: ReadStats
    monitor_counters: dict[str, Any]
    notes: list[str]
    replay: ReplayResult | None = None
    truth: TruthSeries | None = None
    truth_at_eval: npt.NDArray[np.bool_] | None = None

    def applicable(self, name: str) -> bool:
        """False when the indicator was NOT_APPLICABLE to the rover at every instant."""
        if self.replay is None or name not in self.replay.levels:
            return True
        lv = self.replay.levels[name]
        return not lv or set(lv) != {"NOT_APPLICABLE"}

    def to_dict(self) -> dict[str, Any]:
        return {
            "applicable": {k: self.applicable(k) for k in INDICATORS},
            "log": self.log,
            "rover": self.rover,
            "soil": self.soil,
            "scenario": self.scenario,
            "duration_s": self.duration_s,
            "has_ground_truth": self.has_truth,
            "scores": {k: v.to_dict() for k, v in self.scores.items()},
            "flag_rates_pct": self.rates,
            "estimate_errors": {k: v.to_dict() for k, v in self.estimate_errors.items()},
            "read": self.read_stats.to_dict(),
            "monitor": self.monitor_counters,
            "notes": list(self.notes),
        }


_WHEELS, _IMU, _CMD, _TRUTH, _LAZY, _OTHER = range(6)


def _topic_kind(topic: str) -> int:
    if topic in LAZY_TRUTH:
        return _LAZY
    if topic.startswith("truth/"):
        return _TRUTH
    ch = sensor_channel(topic)   # exact channels: a wheel-leg's IMU is not the body IMU
    if ch is None:
        return _OTHER
    return {"wheels": _WHEELS, "imu": _IMU, "cmd": _CMD}.get(ch[1], _OTHER)


def _decoded(
    reader: LogReader, stats: ReadStats, truth: dict[str, list[Any]], progress: Callable[[int], None] | None
) -> Iterator[WheelStates | ImuSample | DriveCommand]:
    """Sensor messages as the daemon's types; truth rows collected on the side; bad ones counted."""
    wheels_from, imu_from, cmd_from = WheelStates.from_dict, ImuSample.from_dict, DriveCommand.from_dict
    kinds: dict[str, int] = {}
    n = 0
    for topic, stamp, d in reader.messages(stats=stats, lazy_topics=LAZY_TRUTH):
        n += 1
        if progress is not None and n % 5000 == 0:
            progress(5000)
        kind = kinds.get(topic)
        if kind is None:
            kind = kinds[topic] = _topic_kind(topic)
        try:
            if kind == _WHEELS:
                yield wheels_from(d)
            elif kind == _IMU:
                yield imu_from(d)
            elif kind == _CMD:
                yield cmd_from(d)
            elif kind == _LAZY:
                truth["raw:" + topic].append((stamp, d))
            elif kind == _TRUTH:
                _collect_truth(topic, stamp, d, truth)
        except (MessageError, ValueError, TypeError, KeyError) as e:
            stats.skip(topic, f"t={stamp:.3f} s: {e}")


def _collect_truth(topic: str, stamp: float, d: dict[str, Any], truth: dict[str, list[Any]]) -> None:
    if topic == "truth/aws":
        a = d["aws"]
        if not isinstance(a, bool):
            raise ValueError("truth/aws.aws: expected true/false")
        truth["aws"].append((stamp, a, d.get("threshold")))
    elif topic == "truth/wheels":
        slip = [float(x) for x in d["slip"]]
        sink = [float(x) for x in d["sinkage_m"]]
        if len(slip) != len(d["wheel_ids"]) or len(sink) != len(slip):
            raise ValueError("truth/wheels: slip/sinkage_m length differs from wheel_ids")
        truth["wheels"].append((stamp, tuple(d["wheel_ids"]), slip, sink))
    elif topic == "truth/pose":
        truth["pose"].append((stamp, float(d["speed_m_s"]), float(d["nominal_speed_m_s"])))


def replay_log(
    reader: LogReader,
    rover: RoverConfig,
    soil: SoilConfig,
    *,
    keep_values: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[ReplayResult, dict[str, list[Any]], ReadStats, dict[str, Any]]:
    """Run every sensor message of the log through one :class:`AwsMonitor`."""
    from monitor.indicators.monitor import AwsMonitor, ReplayColumns

    mon = AwsMonitor(rover, soil)
    stats = ReadStats()
    truth: dict[str, list[Any]] = {
        "aws": [],
        "wheels": [],
        "pose": [],
        "raw:truth/pose": [],
        "raw:truth/wheels": [],
    }
    want_values: bool | tuple[str, ...] = True if keep_values else ESTIMATE_PREFIXES
    parts: list[ReplayColumns] = []
    batch: list[Any] = []
    for msg in _decoded(reader, stats, truth, progress):
        batch.append(msg)
        if len(batch) >= _CHUNK:
            parts.append(mon.replay_columns(batch, on_error="count", values=want_values))
            batch = []
    if batch:
        parts.append(mon.replay_columns(batch, on_error="count", values=want_values))
    cols = ReplayColumns.concatenate(parts)
    levels: dict[str, dict[str, int]] = {}
    for name in INDICATORS:
        counts = np.bincount(cols.levels[name].astype(np.intp), minlength=len(Level))
        levels[name] = {Level(v).name: int(c) for v, c in enumerate(counts) if c}
    res = ReplayResult(
        t_s=cols.t_s,
        flags=cols.flags,
        confidence=cols.confidence,
        smoothed_confidence=cols.smoothed_confidence,
        levels=levels,
        values={name: dict(cols.values.get(name, {})) for name in INDICATORS},
    )
    return res, truth, stats, mon.counters.to_dict()


def _decode_lazy(truth: dict[str, list[Any]], topic: str, stats: ReadStats) -> None:
    """Decode the undecoded rows of a lazy truth channel into ``truth`` (bad ones counted)."""
    for stamp, data in truth.pop("raw:" + topic, []):
        d = decode_payload(topic, stamp, data, stats)
        if d is None:
            continue
        try:
            _collect_truth(topic, float(d.get("stamp_s", stamp)), d, truth)
        except (ValueError, TypeError, KeyError) as e:
            stats.skip(topic, f"t={stamp:.3f} s: {e}")


def _truth_series(truth: dict[str, list[Any]], rover: RoverConfig, path: Path) -> TruthSeries:
    aws = truth["aws"]
    thr = aws[0][2] if aws and isinstance(aws[0][2], (int, float)) else None
    wheels = truth["wheels"]
    if wheels and any(w[1] != rover.wheel_ids for w in wheels):
        raise LogError(f"{path}: truth/wheels: wheel ids differ from the rover config's ({', '.join(rover.wheel_ids)})")
    n = len(rover.wheels)
    return TruthSeries(
        t_aws_s=np.array([a[0] for a in aws], dtype=np.float64),
        aws=np.array([a[1] for a in aws], dtype=bool),
        t_wheels_s=np.array([w[0] for w in wheels], dtype=np.float64),
        slip=np.array([w[2] for w in wheels], dtype=np.float64).reshape(-1, n),
        sinkage_m=np.array([w[3] for w in wheels], dtype=np.float64).reshape(-1, n),
        t_pose_s=np.array([p[0] for p in truth["pose"]], dtype=np.float64),
        speed_m_s=np.array([p[1] for p in truth["pose"]], dtype=np.float64),
        nominal_speed_m_s=np.array([p[2] for p in truth["pose"]], dtype=np.float64),
        threshold=float(thr) if thr is not None else None,
    )


def _estimates(res: ReplayResult, truth: TruthSeries, rover: RoverConfig, max_age_s: float) -> dict[str, ErrorStats]:
    """Slip-ratio / sinkage estimates the indicators publish (values ``slip_<wheel>``,
    ``sinkage_<wheel>_m``), scored against truth/wheels. Empty when none are published."""
    out: dict[str, ErrorStats] = {}
    if truth.t_wheels_s.size == 0:
        return out
    for name, vals in res.values.items():
        for j, wid in enumerate(rover.wheel_ids):
            for key, tcol, unit in (
                (f"slip_{wid}", truth.slip, ""),
                (f"sinkage_{wid}_m", truth.sinkage_m, "m"),
            ):
                if key in vals:
                    tv, ok = hold_last(res.t_s, truth.t_wheels_s, tcol[:, j], max_age_s)
                    est = np.where(ok, vals[key], np.nan)
                    out[f"{name}.{key}"] = error_stats(f"{name}.{key}", est, tv, unit)
    return out


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector around a replay.

    A replay allocates millions of short-lived, acyclic objects (decoded messages, snapshots);
    the collector's scans of the growing heap cost ~10 % of a one-hour evaluation and free
    nothing (reference counting frees these objects). Restored on exit, even on errors.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def evaluate_log(
    path: str | Path,
    rover: RoverConfig | None = None,
    soil: SoilConfig | None = None,
    *,
    keep_values: bool = False,
    progress: bool = False,
) -> Evaluation:
    """Replay and score one log (see module docstring); raises :class:`LogError` on unusable logs."""
    path = Path(path)
    reader = LogReader(path)
    rover = rover or reader.rover_config()
    soil = soil or reader.soil_config()
    bar = None
    cb: Callable[[int], None] | None = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=None, unit="msg", unit_scale=True, desc=path.name, leave=False)
        cb = bar.update
    try:
        with _gc_paused():
            res, truth_rows, stats, counters = replay_log(reader, rover, soil, keep_values=keep_values, progress=cb)
    finally:
        if bar is not None:
            bar.close()
    notes: list[str] = []
    if res.t_s.size == 0:
        raise LogError(
            f"{path}: no usable wheel-state messages (channel rover/wheels); skipped: {stats.skipped or 'none'}"
        )
    w = sample_weights(res.t_s)
    duration = float(res.t_s[-1] - res.t_s[0]) + float(w[-1])
    has_truth = bool(truth_rows["aws"])
    scores: dict[str, FlagScore] = {}
    rates: dict[str, dict[str, float]] = {}
    for name in FLAG_NAMES:
        raised, unknown = flag_rate(res.flags[name], w)
        rates[name] = {"flagged_pct": raised, "unknown_pct": unknown}
    errors: dict[str, ErrorStats] = {}
    wants_wheels = any(k.startswith(("slip_", "sinkage_")) for v in res.values.values() for k in v)
    for topic, needed in (("truth/wheels", wants_wheels), ("truth/pose", keep_values)):
        if needed:
            _decode_lazy(truth_rows, topic, stats)
    truth = _truth_series(truth_rows, rover, path)
    truth_at: npt.NDArray[np.bool_] | None = None
    if has_truth:
        max_age = 2.0 * rover.sample_period_s + 1e-6
        g, ok = hold_last(res.t_s, truth.t_aws_s, truth.aws, max_age)
        if not np.any(ok):
            raise LogError(f"{path}: truth/aws has no sample within {max_age:.3f} s of any wheel-state time")
        n_missing = int((~ok).sum())
        if n_missing:
            notes.append(
                f"{n_missing} evaluation instants without ground truth within {max_age:.3f} s "
                "were left out of the scores"
            )
        truth_at = g & ok
        for name in FLAG_NAMES:
            scores[name] = score_flags(name, res.flags[name][ok], g[ok], w[ok])
        errors = _estimates(res, truth, rover, max_age)
        if not errors:
            notes.append("no indicator publishes slip-ratio or sinkage estimates; none scored")
    elif reader.declares_no_ground_truth:
        notes.append("log has no ground truth (declared by its writer): flag rates only")
    else:
        raise LogError(
            f"{path}: no ground truth (channel truth/aws missing or all its messages skipped: "
            f"{stats.skipped.get('truth/aws', 0)} skipped); cannot score. A log without ground "
            "truth must declare it (metadata ground_truth = none)"
        )
    if stats.total_skipped:
        notes.append(
            f"skipped {stats.total_skipped} bad messages: "
            + "; ".join(f"{k}: {v} (first: {stats.first_error[k]})" for k, v in stats.skipped.items())
        )
    rej = sum(counters.get("rejected", {}).values()) + sum(counters.get("out_of_order", {}).values())
    if rej:
        notes.append(f"the monitor rejected or dropped {rej} messages: {counters}")
    return Evaluation(
        log=str(path),
        rover=rover.name,
        soil=soil.name,
        scenario=reader.metadata.get("scenario", reader.metadata.get("source", "")),
        duration_s=duration,
        has_truth=has_truth,
        scores=scores,
        rates=rates,
        estimate_errors=errors,
        read_stats=stats,
        monitor_counters=counters,
        notes=notes,
        replay=res,
        truth=truth,
        truth_at_eval=truth_at,
    )


def format_table(ev: Evaluation) -> str:
    """A plain-text summary table of an evaluation."""
    lines = [f"log {ev.log}: rover {ev.rover}, soil {ev.soil}, scenario {ev.scenario or '-'}, {ev.duration_s:.1f} s"]

    def pct(v: float | None) -> str:
        return "   -  " if v is None else f"{v:6.1f}"

    if ev.has_truth:
        s0 = ev.scores["fused"]
        lines.append(f"ground-truth AWS: {s0.aws_time_s:.1f} s of {s0.aws_time_s + s0.no_aws_time_s:.1f} s")
        lines.append("indicator   correct%  false-pos%  fp%(all)  flagged%  unknown%")
        for name in FLAG_NAMES:
            s = ev.scores[name]
            if not ev.applicable(name):
                lines.append(f"{name:<10}  not applicable to this rover")
                continue
            lines.append(
                f"{name:<10}  {pct(s.correct_pct)}    {pct(s.false_positive_pct)}    "
                f"{pct(s.false_positive_of_all_pct)}    {pct(s.flagged_pct)}    {pct(s.unknown_pct)}"
            )
    else:
        lines.append("indicator   flagged%  unknown%   (no ground truth)")
        for name in FLAG_NAMES:
            r = ev.rates[name]
            if not ev.applicable(name):
                lines.append(f"{name:<10}  not applicable to this rover")
                continue
            lines.append(f"{name:<10}  {pct(r['flagged_pct'])}    {pct(r['unknown_pct'])}")
    for e in ev.estimate_errors.values():
        if e.samples:
            lines.append(f"{e.name}: mean |err| {e.mean_abs:.4g} {e.unit}, worst {e.worst_abs:.4g} {e.unit}")
    lines.extend(f"note: {n}" for n in ev.notes)
    return "\n".join(lines)
