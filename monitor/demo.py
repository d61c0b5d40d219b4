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
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["DEFAULT_SCENARIO", "register", "run_demo", "free_port"]

#: What ``slipmon demo`` drives with no arguments: the world simulator (terramechanics, rocker-bogie
#: loads, the sensors' noise) on the paper's 12 deg tilt-platform experiment, on the calibrated sand
DEFAULT_SCENARIO = "slope_12deg"


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="daemon + simulated rover over Zenoh on loopback, printing live AWS flags")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"a world-simulator scenario from configs/scenarios (default: {DEFAULT_SCENARIO}, the paper's "
                        "tilt platform: 2 m flat, then a 12 deg sandy slope; others e.g. slope_06deg, mounds, "
                        "gi_turn_strings), or 'builtin': a compact kinematic drive set by --rover, --soil, "
                        "--slope-deg and --speed")
    p.add_argument("--rover", default="fluffy", help="rover config name or path, builtin drive (default: fluffy)")
    p.add_argument("--soil", default="dry_sand", help="soil config name or path, builtin drive (default: dry_sand)")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default: 60)")
    p.add_argument("--slope-deg", type=float, default=12.0,
                   help="slope after the flat approach, builtin drive (default: 12)")
    p.add_argument("--speed", type=float, default=0.06, help="commanded speed in m/s, builtin drive (default: 0.06)")
    p.add_argument("--speedup", type=float, default=10.0, help="x real time (default: 10)")
    p.add_argument("--seed", type=int, default=1,
                   help="noise seed of the builtin drive (default: 1; a world scenario uses its own seed)")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError("--duration: must be > 0")
    if not 0 <= args.slope_deg < 45:
        raise ValueError("--slope-deg: must be in [0, 45)")
    if not args.speedup > 0:
        raise ValueError("--speedup: must be > 0")
    return run_demo(rover=args.rover, soil=args.soil, duration_s=args.duration, slope_deg=args.slope_deg,
                    speed_m_s=args.speed, seed=args.seed, speedup=args.speedup, scenario=args.scenario)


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


@dataclass(frozen=True)
class _Truth:
    aws: bool
    slope_rad: float
    slip: float


def _builtin_drive(rover: str, soil: str, duration_s: float, slope_deg: float, speed_m_s: float,
                   seed: int) -> tuple[str, str, str, list[tuple[str, float, dict[str, Any]]], dict[float, _Truth]]:
    from monitor.config import load_rover, load_soil
    from monitor.sim.simple_drive import SimpleDrive, simulate_simple_drive

    rc, sc = load_rover(rover), load_soil(soil)
    samples = simulate_simple_drive(rc, sc, SimpleDrive(speed_m_s=speed_m_s, slope_rad=math.radians(slope_deg),
                                                        duration_s=duration_s, seed=seed))
    msgs: list[tuple[str, float, dict[str, Any]]] = []
    truth: dict[float, _Truth] = {}
    for smp in samples:
        msgs.extend(("imu", m.stamp_s, m.to_dict()) for m in smp.imu)
        if smp.cmd is not None:
            msgs.append(("cmd", smp.cmd.stamp_s, smp.cmd.to_dict()))
        msgs.append(("wheels", smp.stamp_s, smp.wheels.to_dict()))
        truth[round(smp.stamp_s, 6)] = _Truth(smp.truth_aws, smp.slope_rad, smp.true_slip)
    desc = (f"built-in drive: {rc.name} on {sc.name} at {speed_m_s * 100:.0f} cm/s, 2 m flat then a "
            f"{slope_deg:g} deg slope, {duration_s:g} s")
    return desc, str(rover), str(soil), msgs, truth


_Messages = list[tuple[str, float, dict[str, Any]]]


def _world_drive(name: str, duration_s: float,
                 seed: int | None) -> tuple[str, str, str, _Messages, dict[float, _Truth]]:
    import dataclasses

    from monitor.sim.scenario import load_scenario
    from monitor.sim.world import simulate

    sc = load_scenario(name)
    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    if duration_s < sc.duration_s:
        sc = dataclasses.replace(sc, duration_s=max(duration_s, 1.0))   # simulate only what is shown
    run = simulate(sc)
    msgs: list[tuple[str, float, dict[str, Any]]] = []
    truth: dict[float, _Truth] = {}
    pending: dict[float, dict[str, Any]] = {}
    for topic, stamp, d in run.messages():
        if stamp > duration_s:
            break
        tail = topic.rsplit("/", 1)[-1]
        if topic.startswith("truth/"):
            pending.setdefault(round(stamp, 6), {})[tail] = d
            continue
        msgs.append((tail, stamp, d))
    for t, parts in pending.items():
        slips = parts.get("wheels", {}).get("slip", [0.0])
        truth[t] = _Truth(bool(parts.get("aws", {}).get("aws", False)),
                          float(parts.get("pose", {}).get("pitch_rad", 0.0)),
                          float(sum(slips) / max(len(slips), 1)))
    rover_toml, soil_toml = _config_files(sc)
    return f"world scenario {sc.name}: {sc.description}", rover_toml, soil_toml, msgs, truth


def _config_files(sc: Any) -> tuple[str, str]:
    """Paths of the scenario's rover and soil configs (shipped names resolve as usual)."""
    return sc.rover.name, sc.soil.name


def run_demo(rover: str = "fluffy", soil: str = "dry_sand", duration_s: float = 60.0, slope_deg: float = 12.0,
             speed_m_s: float = 0.06, seed: int = 1, speedup: float = 10.0, out: TextIO = sys.stdout,
             min_gap_s: float = 0.5, heartbeat_s: float = 5.0, scenario: str = DEFAULT_SCENARIO) -> int:

    from monitor.service.config import DaemonConfig, Keys, ZenohSettings
    from monitor.service.runner import client_settings, query_status, run_daemon
    from monitor.service.transport import matched, open_session

    if scenario == "builtin":
        desc, rover, soil, msgs, truth = _builtin_drive(rover, soil, duration_s, slope_deg, speed_m_s, seed)
    else:
        desc, rover, soil, msgs, truth = _world_drive(scenario, duration_s, None)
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
    print(f"slipmon demo: daemon on {endpoint}; {desc}; {speedup:g}x real time", file=out)
    print("  (* = indicator flags AWS; state = OR of the flags; truth from the simulator)", file=out, flush=True)
    received: queue.Queue[bytes] = queue.Queue()
    hits = truth_n = fp = neg_n = 0
    try:
        if not ready.wait(30.0) or failure:
            raise RuntimeError(f"daemon did not start: {failure[0] if failure else 'timeout'}")
        client = client_settings([endpoint])
        with open_session(client) as session:
            sub = session.declare_subscriber(keys.aws, lambda s: received.put(s.payload.to_bytes()))
            pubs = {"wheels": session.declare_publisher(keys.wheels), "imu": session.declare_publisher(keys.imu),
                    "cmd": session.declare_publisher(keys.cmd)}
            query_status(client, cfg.prefix, timeout_s=10.0)          # handshake: the daemon answers us
            deadline = time.monotonic() + 10.0
            while not matched(pubs["wheels"]) and time.monotonic() < deadline:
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
                    key = (st["state"], tuple(i["flag"] for i in st["indicators"].values()), sample.aws)
                    changed = key != last_key and st["stamp_s"] - last_print >= min_gap_s
                    if changed or st["stamp_s"] - last_print >= heartbeat_s:
                        print(f"t={st['stamp_s']:6.2f} s  slope {math.degrees(sample.slope_rad):4.1f} deg  "
                              f"slip {sample.slip:4.2f}  truth {'AWS ' if sample.aws else 'grip'}  | "
                              f"{_fmt(st)}", file=out, flush=True)
                        last_key, last_print = key, st["stamp_s"]
                    if st["flag"] is not None:
                        if sample.aws:
                            truth_n += 1
                            hits += bool(st["flag"])
                        else:
                            neg_n += 1
                            fp += bool(st["flag"])

            t_first = msgs[0][1] if msgs else 0.0
            for kind, stamp, d in msgs:
                wait = (stamp - t_first) / speedup - (time.monotonic() - t0)
                if wait > 0:
                    time.sleep(wait)
                pubs[kind].put(json.dumps(d))
                if kind == "wheels":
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
