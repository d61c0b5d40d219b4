"""``slipmon sim <what> ...``: the simulators' generators, one sub-command per module."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

# Each module exposes ``register_sim(subparsers)`` adding one ``slipmon sim <name>`` command.
SIM_COMMAND_MODULES: tuple[str, ...] = (
    "monitor.sim.terramechanics_check",
    "monitor.sim.impacts",
    "monitor.sim.wheel_camera",
)


def register(sub: Any) -> None:
    p = sub.add_parser("sim", help="run a simulator to make test data (sim --help lists them)")
    simsub = p.add_subparsers(dest="sim_command", metavar="SIMULATOR")
    for name in SIM_COMMAND_MODULES:
        importlib.import_module(name).register_sim(simsub)

    def _no_sub(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_no_sub)
