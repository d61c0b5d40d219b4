"""The one command line: ``slipmon <command> ...``.

Thin by design: each command module exposes ``register(subparsers)``, which adds its
parser and sets ``func(args) -> int``. Heavy imports (torch, cv2, zenoh) happen inside
the command functions so that ``slipmon --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from monitor import __version__

__all__ = ["main", "build_parser", "CliError"]

# Modules that contribute subcommands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "monitor.demo",
    "monitor.indicators.cli",
    "monitor.indicators.calibration",
    "monitor.service.cli",
    "monitor.bench.cli",
    "monitor.sim.cli",
    "monitor.evaluate.cli",
    "monitor.contact.cli",
    "monitor.sinkage.cli",
)


# Which module registers which command, so that ``slipmon <command>`` imports only that
# module (start-up time matters for the daemon). tests/test_cli.py checks this against
# what the modules really register; a command missing here still works (all modules load).
COMMAND_INDEX: dict[str, str] = {
    "demo": "monitor.demo",
    "rover": "monitor.indicators.cli",
    "calibrate-current": "monitor.indicators.calibration",
    "run": "monitor.service.cli",
    "status": "monitor.service.cli",
    "record": "monitor.service.cli",
    "replay": "monitor.service.cli",
    "bench": "monitor.bench.cli",
    "sim": "monitor.sim.cli",
    "evaluate": "monitor.evaluate.cli",
    "simulate": "monitor.evaluate.cli",
    "import-borealtc": "monitor.evaluate.cli",
    "contact": "monitor.contact.cli",
    "sinkage": "monitor.sinkage.cli",
    "evaluate-sinkage": "monitor.sinkage.cli",
}


class CliError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The CLI parser; with ``command``, only the module that provides it is imported."""
    parser = argparse.ArgumentParser(
        prog="slipmon",
        description="Rover wheel slip & sinkage monitor.",
    )
    parser.add_argument("--version", action="version", version=f"slipmon {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    module = COMMAND_INDEX.get(command) if command else None
    for name in ([module] if module else COMMAND_MODULES):
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except CliError as e:
        print(f"slipmon {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as e:
        # Config errors, bad files, bad input: one line, no traceback.
        print(f"slipmon {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
