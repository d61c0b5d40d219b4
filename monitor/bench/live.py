"""Per-sample cost of the AWS indicators on the daemon's path, next to the evaluator's batch path.

    slipmon bench live --log LOG [--samples 3000] [--repeat 5] [--json]

One process, the first ``--samples`` wheel-state messages of a log (with the IMU and command
messages between them), decoded once; then, interleaved, best of ``--repeat`` rounds each:

* **daemon path**: a fresh :class:`~monitor.indicators.AwsMonitor` fed one message at a time
  through ``replay([msg])``, as the daemon's main loop does when it keeps up (one status per
  wheel state, built with every indicator's values);
* **daemon path, Eq. 3-4 only**: the same with the current indicator's partial-slip part
  switched off (``partial_applicable = False``): what that part costs per sample;
* **batch path** (the baseline): ``replay_columns`` over the whole sequence, what ``slipmon
  evaluate`` runs.

Reported: microseconds of CPU per wheel state (``time.process_time``) and the ratios; the
daemon path's flags are checked against the batch path's (they must agree bit for bit). Make
a log with e.g. ``slipmon simulate slope_06deg -o runs/slope_06deg.mcap``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["add_arguments", "run", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log", required=True, help="an MCAP log (slipmon simulate SCENARIO -o LOG)")
    p.add_argument("--samples", type=int, default=3000, help="wheel-state messages to use (default 3000)")
    p.add_argument("--repeat", type=int, default=5, help="rounds per variant, best taken (default 5)")
    p.add_argument("--json", action="store_true")


def _messages(path: Path, n_wheels: int) -> tuple[Any, Any, list[Any]]:
    from monitor.logs.io import LogReader
    from monitor.messages import DriveCommand, ImuSample, MessageError, WheelStates

    reader = LogReader(path)
    decoders = {"wheels": WheelStates.from_dict, "imu": ImuSample.from_dict, "cmd": DriveCommand.from_dict}
    msgs: list[Any] = []
    seen = 0
    for topic, _stamp, d in reader.messages():
        if topic.startswith("truth/"):
            continue
        dec = decoders.get(topic.rsplit("/", 1)[-1])
        if dec is None:
            continue
        try:
            msg = dec(d)
        except MessageError:
            continue
        msgs.append(msg)
        if isinstance(msg, WheelStates):
            seen += 1
            if seen >= n_wheels:
                break
    return reader.rover_config(), reader.soil_config(), msgs


def run(args: argparse.Namespace) -> int:
    from monitor.bench.evaluate import load_average
    from monitor.indicators import AwsMonitor
    from monitor.messages import WheelStates

    if args.samples < 10 or args.repeat < 1:
        raise ValueError("--samples must be >= 10 and --repeat >= 1")
    path = Path(args.log)
    if not path.is_file():
        raise ValueError(f"--log: no such file {path} (make one: slipmon simulate slope_06deg -o {path})")
    rover, soil, msgs = _messages(path, args.samples)
    n_w = sum(isinstance(m, WheelStates) for m in msgs)
    if n_w == 0:
        raise ValueError(f"{path}: no wheel-state messages")

    partial_applicable = False

    def daemon_path(partial: bool) -> tuple[float, list[bool | None]]:
        nonlocal partial_applicable
        m = AwsMonitor(rover, soil)
        if partial:
            partial_applicable = bool(m.current.partial_applicable)
        else:
            m.current.partial_applicable = False
        flags: list[bool | None] = []
        t0 = time.process_time()
        for msg in msgs:
            for st in m.replay([msg]):
                flags.append(st.flag)
        return time.process_time() - t0, flags

    def batch_path() -> tuple[float, list[bool | None]]:
        m = AwsMonitor(rover, soil)
        t0 = time.process_time()
        cols = m.replay_columns(msgs)
        dt = time.process_time() - t0
        return dt, [None if math.isnan(f) else bool(f) for f in np.asarray(cols.flags["fused"], dtype=float)]

    variants = {"daemon path": lambda: daemon_path(True), "daemon path, Eq. 3-4 only": lambda: daemon_path(False),
                "batch path (replay_columns)": batch_path}
    best = {k: math.inf for k in variants}
    flags: dict[str, list[bool | None]] = {}
    for _ in range(args.repeat):
        for name, fn in variants.items():
            dt, fl = fn()
            best[name] = min(best[name], dt)
            flags[name] = fl
    same = flags["daemon path"] == flags["batch path (replay_columns)"]
    per = {k: 1e6 * v / n_w for k, v in best.items()}
    res = {
        "log": str(path), "rover": rover.name, "soil": soil.name, "wheel_states": n_w, "messages": len(msgs),
        "partial_slip_applicable": partial_applicable,
        "cpu_us_per_wheel_state": {k: round(v, 1) for k, v in per.items()},
        "ratio_daemon_vs_batch": round(per["daemon path"] / per["batch path (replay_columns)"], 2),
        "ratio_partial_slip_part": round(per["daemon path"] / per["daemon path, Eq. 3-4 only"], 3),
        "daemon_flags_equal_batch_flags": same, "load": load_average(),
    }
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{path.name}: {n_w} wheel states ({len(msgs)} messages), rover {rover.name} on {soil.name}; "
              f"{res['load']}")
        for k, v in per.items():
            print(f"  {k:30s} {v:8.1f} us CPU per wheel state")
        print(f"  daemon / batch path: {res['ratio_daemon_vs_batch']}x; with / without the partial-slip part: "
              f"{res['ratio_partial_slip_part']}x (applicable here: {res['partial_slip_applicable']})")
        print(f"  daemon path's flags equal the batch path's: {same}")
    return 0 if same else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.bench.live", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
