"""``slipmon demo``: drive a simulated rover onto a sandy slope and print the live AWS flags.

Until the Zenoh daemon lands, the demo runs the rover simulator and the
:class:`~monitor.indicators.AwsMonitor` in one process, message by message in
sensor-time order, exactly as the daemon will; it prints a line whenever the fused
state or an indicator flag changes (and a heartbeat every few seconds), then a
summary scored against the simulator's ground truth.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, TextIO

__all__ = ["register", "run_demo"]


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="simulated rover drive with slippage, printing live AWS flags")
    p.add_argument("--rover", default="fluffy", help="rover config name or path (default: fluffy)")
    p.add_argument("--soil", default="dry_sand", help="soil config name or path (default: dry_sand)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default: 60)")
    p.add_argument("--slope-deg", type=float, default=12.0, help="slope after a 2 m flat approach (default: 12)")
    p.add_argument("--speed", type=float, default=0.06, help="commanded speed in m/s (default: 0.06)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--heartbeat", type=float, default=5.0, help="seconds between status lines (default: 5)")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError("--duration: must be > 0")
    if not 0 <= args.slope_deg < 45:
        raise ValueError("--slope-deg: must be in [0, 45)")
    return run_demo(rover=args.rover, soil=args.soil, duration_s=args.duration, slope_deg=args.slope_deg,
                    speed_m_s=args.speed, seed=args.seed, heartbeat_s=args.heartbeat)


def _fmt(status: Any) -> str:
    parts = []
    for name, ind in status.indicators.items():
        if ind.level.usable:
            parts.append(f"{name[:3].upper()} {ind.confidence:4.2f}{'*' if ind.flag else ' '}")
        else:
            parts.append(f"{name[:3].upper()} {ind.level.name[:5]:>5}")
    conf = "  -  " if status.smoothed_confidence is None else f"{status.smoothed_confidence:4.2f}"
    return f"{status.state:<8} conf {conf}  " + "  ".join(parts)


def run_demo(rover: str = "fluffy", soil: str = "dry_sand", duration_s: float = 60.0, slope_deg: float = 12.0,
             speed_m_s: float = 0.06, seed: int = 1, heartbeat_s: float = 5.0, out: TextIO = sys.stdout) -> int:
    from monitor.config import load_rover, load_soil
    from monitor.indicators import AwsMonitor
    from monitor.sim.simple_drive import SimpleDrive, simulate_simple_drive

    rc, sc = load_rover(rover), load_soil(soil)
    drive = SimpleDrive(speed_m_s=speed_m_s, slope_rad=math.radians(slope_deg), duration_s=duration_s, seed=seed)
    print(f"slipmon demo: rover {rc.name} on {sc.name}, {speed_m_s * 100:.0f} cm/s, 2 m flat then a "
          f"{slope_deg:g} deg slope, {duration_s:g} s simulated", file=out)
    print("  (* = indicator flags AWS; state = OR of the flags; truth from the simulator)", file=out)
    monitor = AwsMonitor(rc, sc)
    last_key: tuple[Any, ...] | None = None
    last_print = -math.inf
    min_gap_s = 0.5  # at most two change lines per second, so a flickering flag stays readable
    hits = truth_n = fp = neg_n = 0
    for sample in simulate_simple_drive(rc, sc, drive):
        for imu in sample.imu:
            monitor.update_imu(imu)
        if sample.cmd is not None:
            monitor.update_command(sample.cmd)
        monitor.update_wheels(sample.wheels)
        st = monitor.evaluate(sample.stamp_s)
        key = (st.state, tuple(i.flag for i in st.indicators.values()), sample.truth_aws)
        changed = key != last_key and sample.stamp_s - last_print >= min_gap_s
        if changed or sample.stamp_s - last_print >= heartbeat_s:
            print(f"t={sample.stamp_s:6.2f} s  slope {math.degrees(sample.slope_rad):4.1f} deg  "
                  f"slip {sample.true_slip:4.2f}  truth {'AWS ' if sample.truth_aws else 'grip'}  | {_fmt(st)}",
                  file=out)
            last_key, last_print = key, sample.stamp_s
        if st.flag is not None:
            if sample.truth_aws:
                truth_n += 1
                hits += bool(st.flag)
            else:
                neg_n += 1
                fp += bool(st.flag)
    if truth_n:
        print(f"summary: AWS correctly flagged {100.0 * hits / truth_n:.0f}% of ground-truth AWS time; "
              f"false positives {100.0 * fp / max(neg_n, 1):.0f}% of non-AWS time", file=out)
    else:
        print(f"summary: no ground-truth AWS in this drive; false positives {100.0 * fp / max(neg_n, 1):.0f}%",
              file=out)
    c = monitor.counters
    print(f"messages accepted: {c.accepted}, out of order: {c.out_of_order}", file=out)
    return 0
