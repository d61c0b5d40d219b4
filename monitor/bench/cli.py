"""``slipmon bench <name>``: run a benchmark and print its figures."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

# name -> module exposing ``add_arguments(parser)`` and ``run(args) -> int``
BENCHMARKS: dict[str, str] = {
    "fuzzy": "monitor.bench.fuzzy",
    "daemon": "monitor.bench.daemon",
    "sinkage": "monitor.bench.sinkage",
    "contact": "monitor.bench.contact",
    "live": "monitor.bench.live",
}


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="run a benchmark (speed as ratios against a same-run baseline)")
    bsub = p.add_subparsers(dest="bench", metavar="BENCHMARK")
    for name, module in BENCHMARKS.items():
        mod = importlib.import_module(module)
        bp = bsub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(bp)
        bp.set_defaults(func=mod.run)

    def _none(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_none)
