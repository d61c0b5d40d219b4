"""``slipmon run | status | record | replay``: the daemon and its client tools."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from monitor.cli import CliError

__all__ = ["register"]


def _zenoh_args(p: argparse.ArgumentParser, *, server: bool) -> None:
    g = p.add_argument_group("zenoh")
    if server:
        g.add_argument("--mode", choices=["peer", "client", "router"], help="zenoh mode (default from config: peer)")
        g.add_argument("--listen", action="append", metavar="ENDPOINT",
                       help="listen endpoint, repeatable (default tcp/127.0.0.1:7447)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="connect endpoint, repeatable" + ("" if server else " (default tcp/127.0.0.1:7447)"))
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config file (endpoints above override)")


@contextmanager
def _zenoh_errors() -> Iterator[None]:
    """zenoh's own errors (a bad endpoint, a port in use, no router in client mode, a bad key
    expression) and an error reply to the status query become one-line :class:`CliError`\\ s."""
    import zenoh

    from monitor.service.runner import StatusQueryError
    from monitor.service.transport import zenoh_error_message

    try:
        yield
    except zenoh.ZError as e:
        raise CliError(f"zenoh: {zenoh_error_message(e)}") from None
    except StatusQueryError as e:
        raise CliError(str(e)) from None


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="run the monitor daemon over Zenoh")
    p.add_argument("--config", default=None, help="daemon TOML (default: built-in defaults = configs/daemon.toml)")
    p.add_argument("--prefix", help="key expression prefix (default from config: rover)")
    _zenoh_args(p, server=True)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("status", help="query a running daemon's status")
    p.add_argument("--prefix", default="rover")
    p.add_argument("--part", help="only one part: aws, indicators, inputs, sinkage, contact, counters")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer (default 3)")
    p.add_argument("--json", action="store_true")
    _zenoh_args(p, server=False)
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser("record", help="record Zenoh traffic to an MCAP log")
    p.add_argument("keys", nargs="+", help="key expressions, e.g. 'rover/**'")
    p.add_argument("-o", "--output", required=True, help="output .mcap")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--rover", default="fluffy", help="rover config stored in the log (default fluffy)")
    p.add_argument("--soil", default="dry_sand", help="soil config stored in the log (default dry_sand)")
    _zenoh_args(p, server=False)
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("replay", help="publish a log's sensor channels over Zenoh")
    p.add_argument("log", help="an MCAP log")
    p.add_argument("--rate", type=float, default=1.0, help="x real time; 'inf' = as fast as possible (default 1)")
    p.add_argument("--prefix", default="rover", help="key prefix to publish under (default rover)")
    p.add_argument("--log-prefix", help="the log's own key prefix (default: that of its first sensor channel)")
    _zenoh_args(p, server=False)
    p.set_defaults(func=_cmd_replay)


def _cmd_run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from monitor.service.config import check_prefix, load_daemon_config
    from monitor.service.runner import install_signal_handlers, run_daemon
    from monitor.service.transport import listen_endpoints

    cfg = load_daemon_config(args.config)
    cfg = replace(cfg, zenoh=cfg.zenoh.with_overrides(args.mode, args.listen, args.connect, args.zenoh_config))
    if args.prefix is not None:
        cfg = replace(cfg, prefix=check_prefix(args.prefix, "--prefix"))
    stop = threading.Event()
    install_signal_handlers(stop)

    started = threading.Event()

    def ready(d: Any) -> None:
        started.set()
        print(f"slipmon daemon running: prefix {cfg.prefix}, rover {d.rover.name}, soil {d.soil.name}, "
              f"listening on {', '.join(listen_endpoints(cfg.zenoh)) or '-'}", flush=True)

    try:
        with _zenoh_errors():
            return run_daemon(cfg, stop, ready, freeze_gc=True)
    except Exception:
        if not started.is_set():
            raise                   # a start-up error (config, port, ...): the CLI's one-line message
        # a failure of the running daemon is a bug, not a user error: the whole traceback, exit 1
        logging.getLogger("monitor.service").exception("slipmon run: the daemon failed while running")
        return 1


def _cmd_status(args: argparse.Namespace) -> int:
    from monitor.service.runner import client_settings, query_status

    try:
        with _zenoh_errors():
            st = query_status(client_settings(args.connect, args.zenoh_config), args.prefix, args.part, args.timeout)
    except TimeoutError as e:
        print(f"slipmon status: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    aws = st.get("aws")
    print(f"slipmon {st['version']} up {st['uptime_s']:.1f} s, rover {st.get('rover', '?')}")
    if aws:
        conf = "-" if aws["smoothed_confidence"] is None else f"{aws['smoothed_confidence']:.2f}"
        print(f"  AWS: {aws['state']} (level {aws['level']}, confidence {conf}) {aws['reason']}")
    for name, ind in (st.get("indicators") or {}).items():
        c = "-" if ind["confidence"] is None else f"{ind['confidence']:.2f}"
        print(f"  {name:<8} {ind['level']:<15} confidence {c:>5}  flag {ind['flag']}  {ind['reason']}")
    for name, inp in (st.get("inputs") or {}).items():
        age = "-" if inp["age_s"] is None else f"{inp['age_s']:.3f} s"
        print(f"  input {name:<7} rate {inp['rate_hz']:7.2f} Hz  age {age:>9}  accepted {inp['accepted']}  "
              f"rejected {sum(inp['rejected'].values())}  dropped {inp['dropped']}")
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from monitor.config import resolve_config_path
    from monitor.service.runner import client_settings, install_signal_handlers, record

    meta = {"rover_toml": Path(resolve_config_path(args.rover, "rovers")).read_text(),
            "soil_toml": Path(resolve_config_path(args.soil, "soils")).read_text(),
            "ground_truth": "none", "source": "slipmon record"}
    stop = threading.Event()
    install_signal_handlers(stop)
    with _zenoh_errors():
        counts = record(client_settings(args.connect, args.zenoh_config), args.keys, args.output, stop,
                        duration_s=args.duration, metadata=meta)
    print(f"recorded {counts['recorded']} messages to {args.output} ({counts['not_json']} not JSON and "
          f"{counts['bad_stamp']} with an unusable stamp_s skipped; {counts['off_clock']} on another clock, "
          "logged at their receive time)")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from monitor.service.runner import client_settings, install_signal_handlers, replay

    stop = threading.Event()
    install_signal_handlers(stop)
    counts: dict[str, int] = {}
    with _zenoh_errors():
        n = replay(client_settings(args.connect, args.zenoh_config), args.log, args.prefix, args.rate, stop,
                   log_prefix=args.log_prefix, counts=counts)
    print(f"replayed {n} messages from {args.log}: " + (", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
                                                         or "no sensor channel"))
    return 0
