"""Daemon latency and load: wheel-state put -> AWS flag received, next to the bare Zenoh hop.

Four processes on 127.0.0.1 (multicast scouting off, free ports):

* the daemon (``slipmon run``);
* a subscriber process that timestamps (CLOCK_MONOTONIC, shared by all processes) every
  ``<prefix>/slipmon/aws`` sample and every ``bench/hop`` sample;
* a relay process: the daemon's receive path with no work in it (the same transport class,
  callback -> bounded deque + condition -> a loop thread that publishes what it got);
* this process, the load generator: wheel states (6 wheels) at 100 Hz, IMU at 400 Hz,
  optionally camera JPEGs and wheel-leg F/T + IMU, at 100 Hz a ``bench/hop`` put that goes
  straight to the subscriber (the bare hop) and at 100 Hz a wheel-state-sized put through
  the relay to the subscriber (the floor of any daemon built this way): both baselines are
  measured in the same run.

Reported: p50/p99 of put -> receive for the three paths and the ratios, the daemon's CPU use
(from /proc, % of one core; per thread too) and memory, its main thread's CPU time per wheel
state, drops and rejections from its status. ``--load 10`` multiplies every rate (the stress
run).

    slipmon bench daemon --duration 20
    slipmon bench daemon --duration 60 --load 10
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from monitor.argtypes import nonneg_int, positive_float

__all__ = ["add_arguments", "run", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=positive_float, default=20.0, help="seconds of load (default 20)")
    p.add_argument("--load", type=positive_float, default=1.0, help="rate multiplier (default 1 = nominal)")
    p.add_argument("--cameras", type=nonneg_int, default=0, help="camera streams at 15 Hz (needs VSE calibrations)")
    p.add_argument("--legs", type=nonneg_int, default=0, help="wheel-leg F/T 200 Hz + IMU 400 Hz streams")
    p.add_argument("--no-indicators", action="store_true", help="daemon does not publish the indicator topics")
    p.add_argument("--json", action="store_true")


def _proc_stat(pid: int) -> tuple[float, float]:
    """(CPU seconds used, resident memory MiB) of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    rss = 0.0
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024.0
    return cpu, rss


def _thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread of a process ("main", the other Python threads as "python-<tid>",
    Zenoh's runtime threads by their names), from /proc/<pid>/task."""
    ticks = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/comm") as f:
                    comm = f.read().strip()
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            name = "main" if int(tid) == pid else (f"python-{tid}" if comm.startswith("python") else f"{comm}-{tid}")
            out[name] = (int(fields[11]) + int(fields[12])) / ticks
    except OSError:
        pass
    return out


def _children(pid: int) -> list[int]:
    """Direct child processes (the estimator processes of ``workers.mode = "process"``)."""
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _children_cpu(pid: int) -> dict[int, float]:
    cpu: dict[int, float] = {}
    for c in _children(pid):
        try:
            cpu[c] = _proc_stat(c)[0]
        except OSError:
            pass
    return cpu


SUBSCRIBER = r"""
import gc, json, sys, time, zenoh
from monitor.service.runner import client_settings
from monitor.service.transport import zenoh_config
port, prefix, hop_port = sys.argv[1], sys.argv[2], sys.argv[3]
aws, hop, relay = [], [], []
def on_aws(s):
    t = time.monotonic()
    aws.append((json.loads(s.payload.to_bytes())["stamp_s"], t))
def on_hop(s):
    hop.append((int(s.payload.to_bytes()), time.monotonic()))
def on_relay(s):
    t = time.monotonic()
    relay.append((int(s.payload.to_bytes()[:12]), t))
settings = client_settings([f"tcp/127.0.0.1:{port}"], mode="peer")
from dataclasses import replace
settings = replace(settings, listen=(f"tcp/127.0.0.1:{hop_port}",))   # the load generator connects here directly
with zenoh.open(zenoh_config(settings)) as z:
    a = z.declare_subscriber(f"{prefix}/slipmon/aws", on_aws)
    h = z.declare_subscriber("bench/hop", on_hop)
    r = z.declare_subscriber("bench/relay/out", on_relay)
    gc.collect(); gc.freeze(); gc.disable()   # the harness must not add pauses of its own
    print("ready", flush=True)
    sys.stdin.readline()
    gc.enable()
    a.undeclare(); h.undeclare(); r.undeclare()
print(json.dumps({"aws": aws, "hop": hop, "relay": relay}), flush=True)
"""


# The daemon's receive path with no work in it: the same transport class, callback -> bounded
# deque + condition -> a loop thread that publishes (what the daemon does before its own work).
RELAY = r"""
import collections, gc, sys, threading
from dataclasses import replace
from monitor.service.runner import client_settings, SWITCH_INTERVAL_S
from monitor.service.transport import ZenohTransport
listen_port, sub_port = sys.argv[1], sys.argv[2]
sys.setswitchinterval(SWITCH_INTERVAL_S)
settings = replace(client_settings([f"tcp/127.0.0.1:{sub_port}"], mode="peer"),
                   listen=(f"tcp/127.0.0.1:{listen_port}",))
t = ZenohTransport(settings)
cond, box, stop = threading.Condition(), collections.deque(maxlen=4096), threading.Event()
def cb(key, payload, attachment):
    with cond:
        box.append(payload)
        cond.notify()
try:
    put = t.publisher("bench/relay/out")
    t.subscribe("bench/relay/in", cb)
    def loop():
        while not stop.is_set():
            with cond:
                if not box:
                    cond.wait(0.05)
                items = list(box)
                box.clear()
            for p in items:
                put(p)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    gc.collect(); gc.freeze(); gc.disable()
    print("ready", flush=True)
    sys.stdin.readline()
    stop.set()
    th.join(1.0)
finally:
    t.close()
"""


def _leg_cycle(seed: int = 0) -> tuple[list[str], list[str]]:
    """One gait cycle of wheel-leg messages, to be streamed in a loop: simulated impacts
    (planar foot, locked wheel, two loads, quartz sand) from the impact simulator, each followed
    by the sensor's idle reading, F/T at 200 Hz and IMU at 400 Hz on one time base; returns the
    JSON payloads without their stamps (the generator adds ``stamp_s``), F/T and IMU lists whose
    lengths are in the ratio of the rates, so that the two streams stay in step when they wrap."""
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    specs = [ImpactSpec(mode=m, terrain="quartz_sand", slope_rad=0.0, heading_rad=0.0, speed_m_s=v, load_n=f)
             for m, v, f in (("planar_foot", 0.1, 30.0), ("locked_wheel", 0.05, 45.0),
                             ("planar_foot", 0.2, 55.0), ("locked_wheel", 0.15, 35.0))]
    ft_rows: list[list[float]] = []
    imu_rows: list[list[float]] = []
    for imp in simulate_impacts(specs, seed=seed):
        ft = imp.ft.astype(float).tolist()
        imu = imp.imu.astype(float).tolist()
        lead = max(0, round((imp.imu_t0_s - imp.ft_t0_s) * imp.imu_rate_hz))    # IMU rows before its first
        imu = [imu[0]] * lead + imu
        n_ft = max(len(ft), math.ceil(len(imu) / 2)) + 100                       # + 0.5 s idle: contact ends
        ft_rows += ft + [ft[0]] * (n_ft - len(ft))
        imu_rows += imu + [imu[0]] * (2 * n_ft - len(imu))
    ft_msgs = [json.dumps({"force_n": r[:3], "torque_nm": r[3:]})[1:] for r in ft_rows]
    imu_msgs = [json.dumps({"gyro_rad_s": r[:3], "accel_m_s2": r[3:]})[1:] for r in imu_rows]
    return ft_msgs, imu_msgs


def _camera_setup(n: int, tmpdir: Path) -> tuple[list[str], list[bytes]]:
    """Calibration files and 640x480 JPEG frames for ``n`` cameras, from the wheel-camera renderer."""
    import cv2

    from monitor.sim.wheel_camera import random_scene, render_wheel_image, scene_calibration
    from monitor.sinkage import calibration_to_toml

    rng = np.random.default_rng(0)
    paths, frames = [], []
    for i in range(n):
        scene = random_scene(rng, geometry="paper", width_px=640, height_px=480)
        path = tmpdir / f"slipmon-bench-cam{i}.toml"
        path.write_text(calibration_to_toml(scene_calibration(scene)))
        ok, buf = cv2.imencode(".jpg", render_wheel_image(scene), [cv2.IMWRITE_JPEG_QUALITY, 90])
        if not ok:
            raise SystemExit("cannot encode a camera frame")
        paths.append(str(path))
        frames.append(buf.tobytes())
    return paths, frames


def run(args: argparse.Namespace) -> int:

    from monitor.config import load_rover
    from monitor.demo import free_port
    from monitor.messages import ImuSample, WheelStates
    from monitor.service.runner import client_settings, query_status
    from monitor.service.transport import matched, open_session

    rover = load_rover("fluffy")
    port = free_port()
    prefix = "bench"
    daemon_cfg = Path(os.environ.get("TMPDIR", "/tmp")) / f"slipmon-bench-{port}.toml"
    cams, frames = _camera_setup(args.cameras, daemon_cfg.parent) if args.cameras else ([], [])
    leg_ft, leg_imu = _leg_cycle() if args.legs else ([], [])
    wheel_ids = list(rover.wheel_ids)
    lines = [f'prefix = "{prefix}"', 'rover = "fluffy"', 'soil = "dry_sand"', "[zenoh]",
             f'listen = ["tcp/127.0.0.1:{port}"]', "[limits]", "queue_depth = 65536",
             "[publish]", f"indicators = {'false' if args.no_indicators else 'true'}", "[cameras]"]
    lines += [f'{wheel_ids[i]} = "{c}"' for i, c in enumerate(cams)]
    if args.legs:
        lines.insert(3, "legs = [" + ", ".join(f'"leg{i}"' for i in range(args.legs)) + "]")
    daemon_cfg.write_text("\n".join(lines) + "\n")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # SLIPMON_BENCH_PROFILE=FILE: run the daemon under cProfile (main thread) for a look inside
    prof_out = os.environ.get("SLIPMON_BENCH_PROFILE")
    prof = ["-m", "cProfile", "-o", prof_out] if prof_out else []
    daemon = subprocess.Popen([sys.executable, *prof, "-m", "monitor", "run", "--config", str(daemon_cfg)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    sub = relay = None
    try:
        if "running" not in daemon.stdout.readline():  # type: ignore[union-attr]
            raise SystemExit(f"daemon did not start: {daemon.stderr.read()[-2000:]}")  # type: ignore[union-attr]
        hop_port = free_port()
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(port), prefix, str(hop_port)],
                               stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env=env)
        assert sub.stdout is not None and sub.stdin is not None
        if sub.stdout.readline().strip() != "ready":
            raise SystemExit("subscriber did not start")
        relay_port = free_port()
        relay = subprocess.Popen([sys.executable, "-c", RELAY, str(relay_port), str(hop_port)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        assert relay.stdout is not None and relay.stdin is not None
        if relay.stdout.readline().strip() != "ready":
            raise SystemExit("relay did not start")
        settings = client_settings([f"tcp/127.0.0.1:{port}"], mode="peer")
        query_status(settings, prefix, timeout_s=20)
        gen_settings = client_settings([f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{hop_port}",
                                        f"tcp/127.0.0.1:{relay_port}"], mode="peer")
        send_wheel: dict[float, float] = {}
        send_hop: dict[int, float] = {}
        send_relay: dict[int, float] = {}
        with open_session(gen_settings) as z:
            pw = z.declare_publisher(f"{prefix}/wheels")
            pi = z.declare_publisher(f"{prefix}/imu")
            ph = z.declare_publisher("bench/hop")
            pr = z.declare_publisher("bench/relay/in")
            pc = [z.declare_publisher(f"{prefix}/camera/{wheel_ids[i]}") for i in range(len(cams))]
            pf = [(z.declare_publisher(f"{prefix}/leg/leg{i}/ft"), z.declare_publisher(f"{prefix}/leg/leg{i}/imu"))
                  for i in range(args.legs)]
            deadline = time.monotonic() + 20
            while not (matched(pw) and matched(ph) and matched(pr)):
                if time.monotonic() > deadline:
                    raise SystemExit("publishers never matched")
                time.sleep(0.01)
            time.sleep(0.5)  # routes settle (the first samples after declaring may be lost)
            gc.collect()
            gc.disable()   # the load generator must not add pauses of its own (enabled again below)
            cpu0, _ = _proc_stat(daemon.pid)
            threads0 = _thread_cpu(daemon.pid)
            child0 = _children_cpu(daemon.pid)
            t_start = time.monotonic()
            # events: (period, kind); all rates scaled by --load
            rates = {"wheels": 100.0, "imu": 400.0, "hop": 100.0, "relay": 100.0, "camera": 15.0, "ft": 200.0,
                     "legimu": 400.0}
            nxt = {k: t_start for k in rates}
            k_w = k_i = k_h = k_r = k_f = k_l = 0
            rss_max = 0.0
            n = len(wheel_ids)
            rates_rad = np.full(n, 1.2)
            relay_pad = b" " * len(json.dumps(WheelStates(stamp_s=1.0, wheel_ids=rover.wheel_ids, steer_rad=np.zeros(n),
                                                          rate_rad_s=rates_rad, motor_ids=rover.motor_ids,
                                                          current_a=np.full(n, 0.05)).to_dict()))
            while True:
                now = time.monotonic()
                if now - t_start >= args.duration:
                    break
                due = min(nxt, key=lambda k: nxt[k])
                wait = nxt[due] - now
                if wait > 0:
                    time.sleep(min(wait, 0.01))
                    continue
                nxt[due] += 1.0 / (rates[due] * args.load)
                stamp_now = time.monotonic() - t_start + 1.0
                if due == "wheels":
                    stamp = round(1.0 + k_w / (100.0 * args.load), 6)
                    k_w += 1
                    msg = WheelStates(stamp_s=stamp, wheel_ids=rover.wheel_ids, steer_rad=np.zeros(n),
                                      rate_rad_s=rates_rad, motor_ids=rover.motor_ids,
                                      current_a=np.full(n, 0.05)).to_dict()
                    payload = json.dumps(msg)
                    send_wheel[stamp] = time.monotonic()
                    pw.put(payload)
                elif due == "imu":
                    stamp = 1.0 + k_i / (400.0 * args.load)
                    k_i += 1
                    pi.put(json.dumps(ImuSample(stamp_s=stamp, gyro_rad_s=np.zeros(3), pitch_rad=0.0,
                                                roll_rad=0.0).to_dict()))
                elif due == "relay":
                    # a wheel-state-sized payload whose first 12 bytes number it
                    send_relay[k_r] = time.monotonic()
                    pr.put(f"{k_r:12d}".encode() + relay_pad)
                    k_r += 1
                elif due == "hop":
                    send_hop[k_h] = time.monotonic()
                    ph.put(str(k_h))
                    k_h += 1
                elif due == "camera":
                    for p, fr in zip(pc, frames, strict=True):
                        p.put(fr, attachment=json.dumps({"stamp_s": stamp_now}))
                elif due in ("ft", "legimu") and pf:
                    # simulated impacts in a loop (one gait cycle, _leg_cycle): the CNN runs per impact
                    if due == "ft":
                        body = leg_ft[k_f % len(leg_ft)]
                        k_f += 1
                    else:
                        body = leg_imu[k_l % len(leg_imu)]
                        k_l += 1
                    for ft, li in pf:
                        (ft if due == "ft" else li).put(f'{{"stamp_s": {stamp_now!r}, {body}')
                if k_w % 100 == 0:
                    rss_max = max(rss_max, _proc_stat(daemon.pid)[1])
            elapsed = time.monotonic() - t_start
            gc.enable()
            time.sleep(1.0)
            cpu1, rss = _proc_stat(daemon.pid)
            threads1 = _thread_cpu(daemon.pid)
            child1 = _children_cpu(daemon.pid)
            status = query_status(settings, prefix, timeout_s=10)
        relay.stdin.write("\n")
        relay.stdin.flush()
        relay.wait(timeout=10)
        sub.stdin.write("\n")
        sub.stdin.flush()
        got = json.loads(sub.stdout.readline())
    finally:
        for proc in (sub, relay):
            if proc is not None:
                if proc.poll() is None:
                    proc.kill()
                proc.communicate(timeout=10)     # reaps it and closes its pipes
        daemon.terminate()
        daemon.communicate(timeout=10)
        daemon_cfg.unlink(missing_ok=True)
        for c in cams:
            Path(c).unlink(missing_ok=True)

    def pct(x: list[float], q: float) -> float:
        return float(np.percentile(np.array(x) * 1e3, q)) if x else math.nan

    lat_aws = [t - send_wheel[round(s, 6)] for s, t in got["aws"] if round(s, 6) in send_wheel]
    lat_hop = [t - send_hop[i] for i, t in got["hop"] if i in send_hop]
    lat_relay = [t - send_relay[i] for i, t in got["relay"] if i in send_relay]
    inputs = status["inputs"]
    res = {
        "duration_s": round(elapsed, 2), "load": args.load, "cameras": len(cams), "legs": args.legs,
        "wheel_states_sent": len(send_wheel), "aws_received": len(lat_aws),
        "aws_latency_ms": {"p50": pct(lat_aws, 50), "p99": pct(lat_aws, 99), "max": pct(lat_aws, 100)},
        "bare_hop_ms": {"p50": pct(lat_hop, 50), "p99": pct(lat_hop, 99), "max": pct(lat_hop, 100)},
        "relay_ms": {"p50": pct(lat_relay, 50), "p99": pct(lat_relay, 99), "max": pct(lat_relay, 100),
                     "received": len(lat_relay), "sent": len(send_relay)},
        "daemon_cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / elapsed, 1),
        "daemon_rss_mib": {"max_during": round(rss_max, 1), "end": round(rss, 1)},
        "estimator_processes_cpu_percent_of_one_core": round(
            100.0 * sum(c - child0.get(pid, 0.0) for pid, c in child1.items()) / elapsed, 1),
        "dropped": {k: v["dropped"] for k, v in inputs.items()},
        "rejected": {k: sum(v["rejected"].values()) for k, v in inputs.items()},
        "published": status["counters"]["published"], "errors": status["counters"]["errors"],
        "daemon_processing_ms": status["counters"].get("processing_ms"),
        "daemon_processing_cpu_ms": status["counters"].get("processing_cpu_ms"),
        # per thread, % of one core (threads below 0.5 % left out)
        "daemon_threads_cpu_percent": dict(sorted(
            ((k, round(100.0 * (v - threads0.get(k, 0.0)) / elapsed, 1)) for k, v in threads1.items()
             if 100.0 * (v - threads0.get(k, 0.0)) / elapsed >= 0.5), key=lambda kv: -kv[1])),
    }
    res["p50_ratio_vs_bare_hop"] = res["aws_latency_ms"]["p50"] / res["bare_hop_ms"]["p50"]
    res["p99_ratio_vs_bare_hop"] = res["aws_latency_ms"]["p99"] / res["bare_hop_ms"]["p99"]
    res["p50_ratio_vs_relay"] = res["aws_latency_ms"]["p50"] / res["relay_ms"]["p50"]
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        a, h = res["aws_latency_ms"], res["bare_hop_ms"]
        print(f"load x{args.load:g}, {res['duration_s']} s, cameras {len(cams)}, legs {args.legs}")
        print(f"  wheel put -> AWS received: p50 {a['p50']:.3f} ms  p99 {a['p99']:.3f} ms  max {a['max']:.2f} ms "
              f"({res['aws_received']}/{res['wheel_states_sent']} received)")
        pm = res["daemon_processing_ms"] or {}
        print(f"  inside the daemon (wheel state received -> AWS handed to Zenoh, last {pm.get('n')}): "
              f"p50 {pm.get('p50')} ms  p99 {pm.get('p99')} ms")
        pcpu = res["daemon_processing_cpu_ms"] or {}
        print(f"  main thread CPU per wheel-state batch: p50 {pcpu.get('p50')} ms  p99 {pcpu.get('p99')} ms")
        print(f"  bare Zenoh hop:            p50 {h['p50']:.3f} ms  p99 {h['p99']:.3f} ms  "
              f"(ratio p50 {res['p50_ratio_vs_bare_hop']:.1f}x, p99 {res['p99_ratio_vs_bare_hop']:.1f}x)")
        r = res["relay_ms"]
        print(f"  relay, no work (put -> relay process -> subscriber): p50 {r['p50']:.3f} ms  p99 {r['p99']:.3f} ms  "
              f"({r['received']}/{r['sent']}; ratio p50 {res['p50_ratio_vs_relay']:.1f}x)")
        print(f"  daemon CPU {res['daemon_cpu_percent_of_one_core']} % of one core, RSS max "
              f"{res['daemon_rss_mib']['max_during']} MiB; dropped {res['dropped']}; rejected {res['rejected']}")
        threads = res["daemon_threads_cpu_percent"]
        print("  daemon threads (% of one core): " + ", ".join(f"{k} {v}" for k, v in threads.items()))
        if cams or args.legs:
            print(f"  estimator processes CPU {res['estimator_processes_cpu_percent_of_one_core']} % of one core; "
                  f"published {res['published']}; errors {res['errors']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.bench.daemon", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
