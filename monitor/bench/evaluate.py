"""Benchmark: ``slipmon evaluate`` on a one-hour simulated log vs real time and vs just decoding it.

    python -m monitor.bench.evaluate [--log PATH] [--scenario bench_one_hour]

Simulates the scenario into ``--log`` unless that file exists, then times, in one process on
one core: (a) reading + decoding every message into the daemon's message types (the floor
any evaluator pays), (b) the full evaluation (replay through ``AwsMonitor`` + scoring).
Prints the real-time factor (log duration / evaluation time) and the ratio to (a).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["main", "decode_only", "breakdown"]


def decode_only(path: Path) -> tuple[int, float]:
    """Read and decode every message as the evaluator does; returns (count, log span in s)."""
    from monitor.logs.io import LogReader
    from monitor.messages import DriveCommand, ImuSample, WheelStates

    dec = {"wheels": WheelStates.from_dict, "imu": ImuSample.from_dict, "cmd": DriveCommand.from_dict}
    n = 0
    t0 = t1 = None
    for topic, stamp, d in LogReader(path).messages():
        n += 1
        f = dec.get(topic.rsplit("/", 1)[-1]) if not topic.startswith("truth/") else None
        if f is not None:
            f(d)
        t0 = stamp if t0 is None else t0
        t1 = stamp
    return n, float((t1 or 0.0) - (t0 or 0.0))


def breakdown(path: Path) -> dict[str, float]:
    """Seconds spent per stage of the evaluation, each stage timed on its own (same process)."""
    import json

    from monitor.indicators import AwsMonitor
    from monitor.logs.io import LogReader
    from monitor.messages import DriveCommand, ImuSample, WheelStates

    out: dict[str, float] = {}
    reader = LogReader(path)
    t = time.perf_counter()
    raw = list(reader.raw_messages())
    out["mcap_read"] = time.perf_counter() - t
    sensors = [(tp, b) for tp, _, b in raw if not tp.startswith("truth/")]
    t = time.perf_counter()
    dec = [(tp, json.loads(b)) for tp, b in sensors]
    out["json_sensors"] = time.perf_counter() - t
    t = time.perf_counter()
    for tp, _, b in raw:
        if tp == "truth/aws":
            json.loads(b)
    out["json_truth_aws"] = time.perf_counter() - t
    f: dict[str, Callable[[Any], WheelStates | ImuSample | DriveCommand]] = {
        "wheels": WheelStates.from_dict,
        "imu": ImuSample.from_dict,
        "cmd": DriveCommand.from_dict,
    }
    t = time.perf_counter()
    msgs = [f[tp.rsplit("/", 1)[-1]](d) for tp, d in dec]
    out["from_dict"] = time.perf_counter() - t
    mon = AwsMonitor(reader.rover_config(), reader.soil_config())
    t = time.perf_counter()
    for i in range(0, len(msgs), 20000):
        mon.replay(msgs[i : i + 20000])
    out["aws_monitor_replay"] = time.perf_counter() - t
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default="runs/bench_one_hour.mcap", help="log to evaluate (simulated if missing)")
    ap.add_argument("--scenario", default="bench_one_hour")
    ap.add_argument("--breakdown", action="store_true", help="also time each stage on its own")
    args = ap.parse_args(argv)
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
    from monitor.evaluate.core import evaluate_log

    t = time.perf_counter()
    n, span = decode_only(path)
    t_dec = time.perf_counter() - t
    t = time.perf_counter()
    ev = evaluate_log(path)
    t_ev = time.perf_counter() - t
    print(f"log {path}: {span:.0f} s, {n} messages, {path.stat().st_size / 1e6:.1f} MB")
    print(f"read+decode only : {t_dec:7.2f} s  = {span / t_dec:7.1f} x real time")
    print(
        f"slipmon evaluate : {t_ev:7.2f} s  = {span / t_ev:7.1f} x real time "
        f"({t_ev / t_dec:.2f} x the read+decode time)"
    )
    print(
        f"target >= 100 x real time: {'met' if span / t_ev >= 100 else 'NOT met'}; "
        f"fused correct {ev.scores['fused'].correct_pct}"
    )
    if args.breakdown:
        parts = breakdown(path)
        tot = sum(parts.values())
        print("breakdown (stages timed separately):")
        for k, v in parts.items():
            print(f"  {k:<20} {v:7.2f} s  {100 * v / tot:5.1f} %  ({span / v:8.1f} x real time alone)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
