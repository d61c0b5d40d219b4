"""``slipmon demo``: the daemon and a simulated rover talking over Zenoh on loopback.

Three Zenoh sessions in one process, connected over TCP on 127.0.0.1 (a free port,
multicast scouting off): the monitor daemon (its own thread), a simulated rover that
publishes wheel states, IMU and drive commands at ``--speedup`` x real time, and a
console that subscribes to ``<prefix>/slipmon/aws`` and prints the live fused flag and
the indicator confidences whenever they change. At the end it scores the flags it
received against the simulator's ground truth and shuts everything down cleanly.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import socket
import sys
import threading
import time
from typing import Any, TextIO

__all__ = ["register", "run_demo", "free_port"]


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="daemon + simulated rover over Zenoh on loopback, printing live AWS flags")
    p.add_argument("--scenario", default="slope", choices=["slope"],
                   help="simulated drive (default: slope: 2 m flat, then a sandy slope)")
    p.add_argument("--rover", default="fluffy", help="rover config name or path (default: fluffy)")
    p.add_argument("--soil", default="dry_sand", help="soil config name or path (default: dry_sand)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default: 60)")
    p.add_argument("--slope-deg", type=float, default=12.0, help="slope after the flat approach (default: 12)")
    p.add_argument("--speed", type=float, default=0.06, help="commanded speed in m/s (default: 0.06)")
    p.add_argument("--speedup", type=float, default=10.0, help="x real time (default: 10)")
    p.add_argument("--seed", type=int, default=1)
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError("--duration: must be > 0")
    if not 0 <= args.slope_deg < 45:
        raise ValueError("--slope-deg: must be in [0, 45)")
    if not args.speedup > 0:
        raise ValueError("--speedup: must be > 0")
    return run_demo(rover=args.rover, soil=args.soil, duration_s=args.duration, slope_deg=args.slope_deg,
                    speed_m_s=args.speed, seed=args.seed, speedup=args.speedup)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fmt(status: dict[str, Any]) -> str:
    parts = []
    for name, ind in status["indicators"].items():
        if ind["confidence"] is not None:
            parts.append(f"{name[:3].upper()} {ind['confidence']:4.2f}{'*' if ind['flag'] else ' '}")
        else:
            parts.append(f"{name[:3].upper()} {ind['level'][:5]:>5}")
    c = status["smoothed_confidence"]
    return f"{status['state']:<8} conf {'  -  ' if c is None else f'{c:4.2f}'}  " + "  ".join(parts)


def run_demo(rover: str = "fluffy", soil: str = "dry_sand", duration_s: float = 60.0, slope_deg: float = 12.0,
             speed_m_s: float = 0.06, seed: int = 1, speedup: float = 10.0, out: TextIO = sys.stdout,
             min_gap_s: float = 0.5, heartbeat_s: float = 5.0) -> int:
    import zenoh

    from monitor.config import load_rover, load_soil
    from monitor.service.config import DaemonConfig, Keys, ZenohSettings
    from monitor.service.runner import client_settings, query_status, run_daemon
    from monitor.service.transport import zenoh_config
    from monitor.sim.simple_drive import SimpleDrive, simulate_simple_drive

    rc, sc = load_rover(rover), load_soil(soil)
    samples = simulate_simple_drive(rc, sc, SimpleDrive(speed_m_s=speed_m_s, slope_rad=math.radians(slope_deg),
                                                        duration_s=duration_s, seed=seed))
    truth = {round(s.stamp_s, 6): s for s in samples}
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = DaemonConfig(rover=rover, soil=soil,
                       zenoh=ZenohSettings(mode="peer", listen=(endpoint,), multicast_scouting=False))
    keys = Keys(cfg.prefix)
    stop = threading.Event()
    ready = threading.Event()
    failure: list[BaseException] = []

    def daemon_thread() -> None:
        try:
            run_daemon(cfg, stop, lambda d: ready.set())
        except BaseException as e:  # reported by the main thread
            failure.append(e)
            ready.set()

    th = threading.Thread(target=daemon_thread, name="slipmon-daemon")
    th.start()
    print(f"slipmon demo: daemon on {endpoint}; simulated {rc.name} on {sc.name} at {speed_m_s * 100:.0f} cm/s, "
          f"2 m flat then a {slope_deg:g} deg slope, {duration_s:g} s at {speedup:g}x real time", file=out)
    print("  (* = indicator flags AWS; state = OR of the flags; truth from the simulator)", file=out, flush=True)
    received: queue.Queue[bytes] = queue.Queue()
    hits = truth_n = fp = neg_n = 0
    try:
        if not ready.wait(30.0) or failure:
            raise RuntimeError(f"daemon did not start: {failure[0] if failure else 'timeout'}")
        client = client_settings([endpoint])
        with zenoh.open(zenoh_config(client)) as session:
            sub = session.declare_subscriber(keys.aws, lambda s: received.put(s.payload.to_bytes()))
            pubs = {"wheels": session.declare_publisher(keys.wheels), "imu": session.declare_publisher(keys.imu),
                    "cmd": session.declare_publisher(keys.cmd)}
            query_status(client, cfg.prefix, timeout_s=10.0)          # handshake: the daemon answers us
            deadline = time.monotonic() + 10.0
            while not pubs["wheels"].matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            t0 = time.monotonic()
            last_key: tuple[Any, ...] | None = None
            last_print = -math.inf

            def drain() -> None:
                nonlocal last_key, last_print, hits, truth_n, fp, neg_n
                while True:
                    try:
                        st = json.loads(received.get_nowait())
                    except queue.Empty:
                        return
                    sample = truth.get(round(st["stamp_s"], 6))
                    if sample is None:
                        continue
                    key = (st["state"], tuple(i["flag"] for i in st["indicators"].values()), sample.truth_aws)
                    changed = key != last_key and st["stamp_s"] - last_print >= min_gap_s
                    if changed or st["stamp_s"] - last_print >= heartbeat_s:
                        print(f"t={st['stamp_s']:6.2f} s  slope {math.degrees(sample.slope_rad):4.1f} deg  "
                              f"slip {sample.true_slip:4.2f}  truth {'AWS ' if sample.truth_aws else 'grip'}  | "
                              f"{_fmt(st)}", file=out, flush=True)
                        last_key, last_print = key, st["stamp_s"]
                    if st["flag"] is not None:
                        if sample.truth_aws:
                            truth_n += 1
                            hits += bool(st["flag"])
                        else:
                            neg_n += 1
                            fp += bool(st["flag"])

            for s in samples:
                wait = s.stamp_s / speedup - (time.monotonic() - t0)
                if wait > 0:
                    time.sleep(wait)
                for imu in s.imu:
                    pubs["imu"].put(json.dumps(imu.to_dict()))
                if s.cmd is not None:
                    pubs["cmd"].put(json.dumps(s.cmd.to_dict()))
                pubs["wheels"].put(json.dumps(s.wheels.to_dict()))
                drain()
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                drain()
                time.sleep(0.02)
            status = query_status(client, cfg.prefix, part="inputs", timeout_s=5.0)
            sub.undeclare()
            for p in pubs.values():
                p.undeclare()
        inputs = status["inputs"]
        print(f"daemon counters: wheels accepted {inputs['wheels']['accepted']}, imu {inputs['imu']['accepted']}, "
              f"cmd {inputs['cmd']['accepted']}; rejected "
              f"{sum(sum(v['rejected'].values()) for v in inputs.values())}", file=out)
        if truth_n:
            print(f"summary: AWS correctly flagged {100.0 * hits / truth_n:.0f}% of ground-truth AWS time; "
                  f"false positives {100.0 * fp / max(neg_n, 1):.0f}% of non-AWS time "
                  "(simulated drive, this seed)", file=out)
        else:
            print(f"summary: no ground-truth AWS; false positives {100.0 * fp / max(neg_n, 1):.0f}%", file=out)
    finally:
        stop.set()
        th.join(timeout=10.0)
    return 0
