"""Per-sample cost of the AWS indicators on the daemon's path, next to the evaluator's batch path.

    slipmon bench live --log LOG [--samples 3000] [--repeat 5] [--gap-ms 10 --gap-samples 500] [--json]

One process, the first ``--samples`` wheel-state messages of a log (with the IMU and command
messages between them), decoded once; then, interleaved, best of ``--repeat`` rounds each:

* **daemon path**: a fresh :class:`~monitor.indicators.AwsMonitor` fed one message at a time
  through ``replay([msg])``, as the daemon's main loop does when it keeps up (one status per
  wheel state, built with every indicator's values);
* **daemon path, Eq. 3-4 only**: the same with the current indicator's partial-slip part
  switched off (``partial_applicable = False``): what that part costs per sample;
* **batch path** (the baseline): ``replay_columns`` over the whole sequence, what ``slipmon
  evaluate`` runs;
* with ``--gap-ms G``, two more: the daemon path with the thread **sleeping** G ms after each
  wheel state (as the daemon's main loop does between samples), and the same with a **busy
  wait** of G ms instead (the thread never leaves the core): the CPU the same work costs when it
  runs periodically rather than back to back. Only the work is timed, never the gap.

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
    p.add_argument("--gap-ms", type=float, default=0.0,
                   help="also time the daemon path with this gap after each wheel state, sleeping and "
                        "busy-waiting (default 0: off; the daemon's is 10 ms at 100 Hz)")
    p.add_argument("--gap-samples", type=int, default=500,
                   help="wheel states per round of the gap variants (default 500: 5 s a round at 10 ms)")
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
    if not (math.isfinite(args.gap_ms) and 0.0 <= args.gap_ms <= 1000.0) or args.gap_samples < 10:
        raise ValueError("--gap-ms must be within 0..1000 and --gap-samples >= 10")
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

    def gapped_path(busy: bool) -> tuple[float, list[bool | None]]:
        """The daemon path on the first --gap-samples wheel states, a gap after each; only the work is timed."""
        m = AwsMonitor(rover, soil)
        gap_s = args.gap_ms / 1e3
        cpu = 0.0
        seen = 0
        flags: list[bool | None] = []
        for msg in msgs:
            t0 = time.thread_time()
            for st in m.replay([msg]):
                flags.append(st.flag)
            cpu += time.thread_time() - t0
            if isinstance(msg, WheelStates):
                seen += 1
                if seen >= n_gap:
                    break
                if busy:
                    end = time.perf_counter() + gap_s
                    while time.perf_counter() < end:
                        pass
                else:
                    time.sleep(gap_s)
        return cpu, flags

    def batch_path() -> tuple[float, list[bool | None]]:
        m = AwsMonitor(rover, soil)
        t0 = time.process_time()
        cols = m.replay_columns(msgs)
        dt = time.process_time() - t0
        return dt, [None if math.isnan(f) else bool(f) for f in np.asarray(cols.flags["fused"], dtype=float)]

    n_gap = min(args.gap_samples, n_w)
    variants = {"daemon path": lambda: daemon_path(True), "daemon path, Eq. 3-4 only": lambda: daemon_path(False),
                "batch path (replay_columns)": batch_path}
    gap_names: tuple[str, ...] = ()
    if args.gap_ms > 0:
        gap_names = (f"daemon path, {args.gap_ms:g} ms sleep between",
                     f"daemon path, {args.gap_ms:g} ms busy wait between")
        variants[gap_names[0]] = lambda: gapped_path(False)
        variants[gap_names[1]] = lambda: gapped_path(True)
    best = {k: math.inf for k in variants}
    flags: dict[str, list[bool | None]] = {}
    for _ in range(args.repeat):
        for name, fn in variants.items():
            dt, fl = fn()
            best[name] = min(best[name], dt)
            flags[name] = fl
    same = flags["daemon path"] == flags["batch path (replay_columns)"]
    same = same and all(flags[g] == flags["daemon path"][:len(flags[g])] for g in gap_names)
    per = {k: 1e6 * v / (n_gap if k in gap_names else n_w) for k, v in best.items()}
    res = {
        "log": str(path), "rover": rover.name, "soil": soil.name, "wheel_states": n_w, "messages": len(msgs),
        "partial_slip_applicable": partial_applicable,
        "cpu_us_per_wheel_state": {k: round(v, 1) for k, v in per.items()},
        "ratio_daemon_vs_batch": round(per["daemon path"] / per["batch path (replay_columns)"], 2),
        "ratio_partial_slip_part": round(per["daemon path"] / per["daemon path, Eq. 3-4 only"], 3),
        "daemon_flags_equal_batch_flags": same, "load": load_average(),
    }
    if gap_names:
        res["gap_ms"] = args.gap_ms
        res["gap_wheel_states"] = n_gap
        res["ratio_sleep_gap_vs_back_to_back"] = round(per[gap_names[0]] / per["daemon path"], 2)
        res["ratio_busy_gap_vs_back_to_back"] = round(per[gap_names[1]] / per["daemon path"], 2)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{path.name}: {n_w} wheel states ({len(msgs)} messages), rover {rover.name} on {soil.name}; "
              f"{res['load']}")
        for k, v in per.items():
            print(f"  {k:42s} {v:8.1f} us CPU per wheel state")
        print(f"  daemon / batch path: {res['ratio_daemon_vs_batch']}x; with / without the partial-slip part: "
              f"{res['ratio_partial_slip_part']}x (applicable here: {res['partial_slip_applicable']})")
        if gap_names:
            print(f"  periodic / back to back ({n_gap} wheel states, {args.gap_ms:g} ms apart): sleeping "
                  f"{res['ratio_sleep_gap_vs_back_to_back']}x, busy-waiting {res['ratio_busy_gap_vs_back_to_back']}x")
        print(f"  daemon path's flags equal the batch path's: {same}")
    return 0 if same else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.bench.live", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
