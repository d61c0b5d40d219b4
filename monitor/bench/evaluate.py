"""Benchmark: ``slipmon evaluate`` on a one-hour simulated log, vs real time and vs the previous path.

    python -m monitor.bench.evaluate [--log PATH] [--scenario bench_one_hour] [--repeat 3] [--breakdown]

Simulates the scenario into ``--log`` unless that file exists, then, in one process on one
core, on the same log:

* ``slipmon evaluate`` (:func:`monitor.evaluate.core.evaluate_log`), ``--repeat`` times: the
  real-time factor (log duration / evaluation time), best and median;
* the baseline, once: the previous per-message path rebuilt from the reference forms kept in
  the code (:func:`reference_evaluate`: the mcap package's ``StreamReader``, ``json.loads``,
  the field-by-field ``from_dict`` checks, filterpy's Kalman filters, one status object per
  instant through :meth:`AwsMonitor.replay`), scored by the same functions; the ratio of the
  two and a check that both give the same fused flag score;
* with ``--breakdown``: each stage on its own, next to its reference form.

The machine's load average is printed with the figures (other jobs share it).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from monitor.argtypes import positive_int

__all__ = ["main", "reference_evaluate", "breakdown", "ablations", "load_average"]


def load_average() -> str:
    try:
        return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        return "load average n/a"


def _reference_monitor(rover: Any, soil: Any) -> Any:
    """An AwsMonitor whose Kalman filters are the filterpy reference forms."""
    from monitor.indicators.filters import ReferenceConfidenceSmoother, ReferenceWheelRateFilter
    from monitor.indicators.monitor import AwsMonitor

    class ReferenceMonitor(AwsMonitor):
        def reset(self) -> None:
            super().reset()
            self._use_reference_filters()

        def _use_reference_filters(self) -> None:
            sm = self.rover.smoothing
            self._rate_filter = ReferenceWheelRateFilter(  # type: ignore[assignment]
                len(self.rover.wheels), sm.encoder_angle_var_rad2, sm.encoder_accel_var_rad2_s4)
            self._smoother = ReferenceConfidenceSmoother(  # type: ignore[assignment]
                sm.confidence_process_var_per_s, sm.confidence_measurement_var)

    mon = ReferenceMonitor(rover, soil)
    mon._use_reference_filters()
    return mon


def _reference_records(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log_time_ns, bytes)`` read with the mcap package's StreamReader (CRCs checked)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    chans: dict[int, str] = {}
    with open(path, "rb") as f:
        for rec in StreamReader(f, validate_crcs=True).records:
            if isinstance(rec, Message):
                yield chans[rec.channel_id], rec.log_time, rec.data
            elif isinstance(rec, Channel):
                chans[rec.id] = rec.topic


def reference_evaluate(path: Path) -> dict[str, Any]:
    """The previous per-message evaluation path, for the baseline (see module docstring).

    Returns the seconds it took and the fused flag score, to compare with ``evaluate_log``.
    """
    from monitor.evaluate.core import ESTIMATE_PREFIXES, _collect_truth
    from monitor.evaluate.scoring import hold_last, sample_weights, score_flags
    from monitor.logs.io import LogReader
    from monitor.messages import DriveCommand, ImuSample, WheelStates

    t0 = time.perf_counter()
    reader = LogReader(path)
    rover, soil = reader.rover_config(), reader.soil_config()
    mon = _reference_monitor(rover, soil)
    decode: dict[str, Callable[[Any], Any]] = {
        "rover/wheels": WheelStates._from_dict_checked,
        "rover/imu": ImuSample._from_dict_checked,
        "rover/cmd": DriveCommand._from_dict_checked,
    }
    nan = float("nan")
    t_eval: list[float] = []
    fused: list[float] = []
    aws_t: list[float] = []
    aws: list[bool] = []
    lazy_wheels: list[bytes] = []

    estimates: dict[str, list[float]] = {}

    def consume(batch: list[Any]) -> None:
        for st in mon.replay(batch):
            t_eval.append(st.stamp_s)
            fused.append(nan if st.flag is None else float(st.flag))
            for ind in st.indicators.values():  # what the evaluator took from each status
                _ = (ind.flag, ind.confidence, ind.level.name)
                if ind.values and any(k.startswith(ESTIMATE_PREFIXES) for k in ind.values):
                    for k, v in ind.values.items():
                        if k.startswith(ESTIMATE_PREFIXES):
                            estimates.setdefault(f"{ind.name}.{k}", []).append(v)

    batch: list[Any] = []
    for topic, log_ns, data in _reference_records(path):
        if topic in ("truth/pose", "truth/wheels"):  # passed undecoded, as the evaluator did
            if topic == "truth/wheels":
                lazy_wheels.append(data)
            continue
        d = json.loads(data)
        if topic == "truth/aws":
            aws_t.append(float(d.get("stamp_s", log_ns / 1e9)))
            aws.append(bool(d["aws"]))
            continue
        f = decode.get(topic)
        if f is not None:
            batch.append(f(d))
            if len(batch) >= 20000:
                consume(batch)
                batch = []
    if batch:
        consume(batch)
    if estimates:  # the truth they are scored against, decoded as the evaluator did
        truth: dict[str, list[Any]] = {"wheels": []}
        for data in lazy_wheels:
            d = json.loads(data)
            _collect_truth("truth/wheels", float(d["stamp_s"]), d, truth)
    t = np.array(t_eval)
    w = sample_weights(t)
    g, ok = hold_last(t, np.array(aws_t), np.array(aws), 2.0 * rover.sample_period_s + 1e-6)
    score = score_flags("fused", np.array(fused)[ok], g[ok], w[ok])
    return {"seconds": time.perf_counter() - t0, "fused": score.to_dict(), "span_s": float(t[-1] - t[0])}


def breakdown(path: Path) -> list[tuple[str, float, float | None]]:
    """CPU seconds per stage of the evaluation, each timed on its own while streaming through the log.

    Rows: (stage, seconds now, seconds of the reference form or None). Stages: MCAP record
    reading, JSON decoding (sensor channels + ``truth/aws``), ``from_dict``, the monitor replay
    (columns, fast filters) vs per-instant status objects with filterpy's filters.
    """
    from monitor.evaluate.core import _gc_paused

    with _gc_paused():  # as in evaluate_log
        return _breakdown(path)


def _breakdown(path: Path) -> list[tuple[str, float, float | None]]:
    from monitor.evaluate.core import ESTIMATE_PREFIXES, LAZY_TRUTH, _collect_truth
    from monitor.indicators.monitor import AwsMonitor
    from monitor.logs.io import LogReader, ReadStats, _loads
    from monitor.messages import DriveCommand, ImuSample, WheelStates

    clock = time.process_time  # CPU seconds of this process: steadier than wall time on a shared machine
    reader = LogReader(path)
    rover, soil = reader.rover_config(), reader.soil_config()
    cls: dict[str, Any] = {"rover/wheels": WheelStates, "rover/imu": ImuSample, "rover/cmd": DriveCommand}
    acc = dict.fromkeys(("read", "read_ref", "json", "json_ref", "from_dict", "from_dict_ref", "replay",
                         "replay_ref", "truth_wheels"), 0.0)
    t = clock()
    for _ in _reference_records(path):
        pass
    acc["read_ref"] = clock() - t
    mon, ref = AwsMonitor(rover, soil), _reference_monitor(rover, soil)
    pending: list[Any] = []

    def replay(msgs: list[Any]) -> None:
        t = clock()
        mon.replay_columns(msgs, values=ESTIMATE_PREFIXES)  # as the evaluator: with the estimates it scores
        acc["replay"] += clock() - t
        t = clock()
        ref.replay(msgs)
        acc["replay_ref"] += clock() - t

    blocks = reader._message_blocks(ReadStats())
    while True:
        t = clock()
        block = next(blocks, None)
        acc["read"] += clock() - t
        if block is None:
            break
        wheels_truth = [(log_ns, data) for topic, log_ns, data in block if topic == "truth/wheels"]
        t = clock()
        rows: dict[str, list[Any]] = {"wheels": []}
        for log_ns, data in wheels_truth:
            d = _loads(data)
            _collect_truth("truth/wheels", float(d.get("stamp_s", log_ns / 1e9)), d, rows)
        acc["truth_wheels"] += clock() - t
        payloads = [(topic, data) for topic, _, data in block if topic not in LAZY_TRUTH]
        t = clock()
        decoded = [(topic, _loads(data)) for topic, data in payloads]
        acc["json"] += clock() - t
        t = clock()
        ref_decoded = [json.loads(data) for _, data in payloads]
        acc["json_ref"] += clock() - t
        del ref_decoded
        sensors = [(cls[topic], d) for topic, d in decoded if topic in cls]
        t = clock()
        msgs = [c.from_dict(d) for c, d in sensors]
        acc["from_dict"] += clock() - t
        t = clock()
        ref_msgs = [c._from_dict_checked(d) for c, d in sensors]
        acc["from_dict_ref"] += clock() - t
        del ref_msgs
        pending += msgs
        if len(pending) >= 20000:
            replay(pending)
            pending = []
    if pending:
        replay(pending)
    return [
        ("MCAP record reading", acc["read"], acc["read_ref"]),
        ("JSON decoding (sensors + truth/aws)", acc["json"], acc["json_ref"]),
        ("from_dict (WheelStates, ImuSample, DriveCommand)", acc["from_dict"], acc["from_dict_ref"]),
        ("AwsMonitor replay", acc["replay"], acc["replay_ref"]),
        ("truth/wheels decoding and rows (for the estimate errors)", acc["truth_wheels"], None),
    ]


def ablations(path: Path, repeat: int = 1) -> list[tuple[str, float, bool]]:
    """CPU seconds of ``evaluate_log`` with one part put back to its previous (reference) form.

    Each row: (what was reverted, least CPU seconds of ``repeat`` whole evaluations of the log in
    this process, whether all flag scores and estimate errors equal the shipped form's); the
    difference to the plain evaluation is what that part's fast form saves, measured where it runs.
    """
    import monitor.evaluate.core as core_mod
    import monitor.indicators.monitor as monitor_mod
    import monitor.logs.io as io_mod
    from monitor.indicators.filters import ReferenceConfidenceSmoother, ReferenceWheelRateFilter
    from monitor.messages import DriveCommand, ImuSample, WheelStates

    def json_loads(data: bytes) -> Any:
        try:
            return json.loads(data)
        except (ValueError, UnicodeDecodeError) as e:
            return io_mod._BadJson(str(e))

    def checked(cls: Any) -> Any:
        return classmethod(lambda c, d: c._from_dict_checked(d))

    swaps: list[tuple[str, list[tuple[Any, str, Any]]]] = [
        ("none (as shipped)", []),
        ("JSON by json.loads", [(io_mod, "_loads", json_loads)]),
        ("from_dict field by field", [(c, "from_dict", checked(c)) for c in (WheelStates, ImuSample, DriveCommand)]),
        ("Kalman filters from filterpy", [(monitor_mod, "WheelRateFilter", ReferenceWheelRateFilter),
                                          (monitor_mod, "ConfidenceSmoother", ReferenceConfidenceSmoother)]),
        ("a status object per instant (replay, not columns)",
         [(monitor_mod.AwsMonitor, "_columns_agree", lambda self, batch, n: False)]),
        ("estimate values from status objects, row by row",
         [(monitor_mod, "_estimate_columns", lambda b, prefixes, n: None)]),
        ("cyclic garbage collector left on", [(core_mod, "_gc_paused", contextlib.nullcontext)]),
    ]
    best: dict[str, float] = {}
    same: dict[str, bool] = {}
    shipped: dict[str, Any] | None = None
    for _ in range(repeat):  # interleaved, so that a change of the machine's load hits every row alike
        for name, patches in swaps:
            saved = [(obj, attr, obj.__dict__[attr]) for obj, attr, _ in patches]
            try:
                for obj, attr, new in patches:
                    setattr(obj, attr, new)
                _, cpu, ev = _evaluate_once(path)
            finally:
                for obj, attr, old in saved:
                    setattr(obj, attr, old)
            scores = {k: v.to_dict() for k, v in ev.scores.items()} or ev.rates
            errors = {k: v.to_dict() for k, v in ev.estimate_errors.items()}
            shipped = {"scores": scores, "errors": errors} if shipped is None else shipped
            ok = shipped == {"scores": scores, "errors": errors}
            best[name] = min(best.get(name, math.inf), cpu)
            same[name] = same.get(name, True) and ok
            print(f"  reverted: {name:<52} {cpu:7.2f} s CPU, same scores and errors: {'yes' if ok else 'NO'}  "
                  f"({load_average()})", flush=True)
    return [(name, best[name], same[name]) for name, _ in swaps]


def _evaluate_once(path: Path, progress: bool = False) -> tuple[float, float, Any]:
    """(wall seconds, CPU seconds of this process, evaluation) of one ``evaluate_log``."""
    from monitor.evaluate.core import evaluate_log

    t, c = time.perf_counter(), time.process_time()
    with contextlib.redirect_stderr(io.StringIO()):
        ev = evaluate_log(path, progress=progress)
    return time.perf_counter() - t, time.process_time() - c, ev


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--log", default="runs/bench_one_hour.mcap", help="log to evaluate (simulated if missing)")
    ap.add_argument("--scenario", default="bench_one_hour")
    ap.add_argument("--repeat", type=positive_int, default=3, help="evaluations to time (best and median reported)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the (slow) previous-path baseline")
    ap.add_argument("--breakdown", action="store_true", help="also time each stage on its own, vs its reference")
    ap.add_argument("--ablations", action="store_true",
                    help="also evaluate with each part reverted to its previous form, one at a time")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        raise ValueError("--repeat: must be >= 1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    path = Path(args.log)
    if not path.exists():
        from monitor.logs.io import write_log
        from monitor.sim.scenario import load_scenario
        from monitor.sim.world import run_metadata, simulate

        path.parent.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        run = simulate(load_scenario(args.scenario))
        n = write_log(path, run.messages(), run_metadata(run))
        print(f"simulated {args.scenario}: {run.duration_s:.0f} s, {n} messages in {time.perf_counter() - t:.1f} s")
    print(f"log {path}: {path.stat().st_size / 1e6:.1f} MB; {load_average()}")
    times, cpus, ev = [], [], None
    for k in range(args.repeat):
        dt, cpu, ev = _evaluate_once(path)
        times.append(dt)
        cpus.append(cpu)
        span = ev.duration_s
        print(f"slipmon evaluate #{k + 1}: {dt:7.2f} s wall = {span / dt:6.1f} x real time; {cpu:7.2f} s CPU = "
              f"{span / cpu:6.1f} x  ({load_average()})", flush=True)
    assert ev is not None
    span = ev.duration_s
    best, med = min(times), statistics.median(times)
    print(f"slipmon evaluate: wall best {best:.2f} s = {span / best:.1f} x real time, median {med:.2f} s = "
          f"{span / med:.1f} x; CPU median {statistics.median(cpus):.2f} s = {span / statistics.median(cpus):.1f} x "
          f"({ev.read_stats.messages} messages, {span:.0f} s of log)")
    dt, cpu, _ = _evaluate_once(path, progress=True)
    print(f"  with the progress bar: {dt:.2f} s wall = {span / dt:.1f} x real time; "
          f"{cpu:.2f} s CPU = {span / cpu:.1f} x")
    print(f"target >= 100 x real time: {'met' if span / med >= 100 else 'NOT met'} (median); "
          f"fused correct {ev.scores['fused'].correct_pct}, false positives {ev.scores['fused'].false_positive_pct}")
    if not args.no_baseline:
        c = time.process_time()
        ref = reference_evaluate(path)
        cpu = time.process_time() - c
        same = ref["fused"] == ev.scores["fused"].to_dict()
        print(f"baseline (previous per-message path, filterpy filters): {ref['seconds']:.2f} s wall = "
              f"{span / ref['seconds']:.1f} x real time, {cpu:.2f} s CPU = {span / cpu:.1f} x; speed-up "
              f"{ref['seconds'] / med:.2f} x wall, {cpu / statistics.median(cpus):.2f} x CPU (medians); "
              f"same fused score: {'yes' if same else 'NO'}  ({load_average()})")
        if not same:
            print(f"  baseline fused score {ref['fused']}\n  evaluate fused score {ev.scores['fused'].to_dict()}")
    if args.ablations:
        print(f"ablations (evaluate_log with one part reverted to its previous form; least CPU seconds of "
              f"{args.repeat}, interleaved):")
        rows_a = ablations(path, args.repeat)
        base = rows_a[0][1]
        for name, cpu, _ in rows_a[1:]:
            print(f"  {name:<52} {cpu:7.2f} s = {span / cpu:6.1f} x real time; costs {cpu - base:+6.2f} s "
                  f"({100 * (cpu - base) / base:+.0f} %)")
    if args.breakdown:
        rows = breakdown(path)
        cpu_med = statistics.median(cpus)
        rest = cpu_med - sum(r[1] for r in rows)
        rows.append(("rest (generators, time checks, truth/aws rows, scoring)", rest, None))
        print(f"breakdown, CPU seconds (stages timed separately; rest = evaluate's median CPU time minus the "
              f"stages; {load_average()}):")
        print(f"  {'stage':<56} {'now':>8} {'share':>6} {'x real':>8} {'reference':>10} {'speed-up':>8}")
        for name, now, refs in rows:
            if refs is None and name.startswith("rest"):  # a difference of two measurements
                note = "  (within the noise)" if abs(now) < 0.03 * cpu_med else ""
                print(f"  {name:<56} {now:7.2f}s {100 * now / cpu_med:5.1f}%{note}")
                continue
            ref_txt = f"{refs:9.2f}s {refs / now:7.1f}x" if refs is not None else ""
            print(f"  {name:<56} {now:7.2f}s {100 * now / cpu_med:5.1f}% {span / now:8.1f} {ref_txt}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
