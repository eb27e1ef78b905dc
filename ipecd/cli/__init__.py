"""The `ipecd` command: the daemon when no subcommand is given, else one subcommand per module.

Each subcommand module has `add_parser(subparsers)` and `run(args) -> int`, and imports its heavy
dependencies (cantools, zenoh, python-can) inside `run`, so `ipecd --help` stays quick.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from ipecd import __version__
from ipecd.cli import common
from ipecd.errors import IpecdError

SUBCOMMANDS = ("check_config", "simulate", "emulate", "replay", "echo", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ipecd",
        description="Dead reckoning with Internal Position Error Correction (Borenstein 1994) on a "
        "Smart Encoder Trailer: reads wheel and hitch encoders from CAN, publishes corrected poses "
        "over Zenoh. Without a subcommand, runs the daemon.",
        epilog="Run `ipecd SUBCOMMAND --help` for a subcommand's options. Start with `ipecd demo`.",
    )
    parser.add_argument("--version", action="version", version=f"ipecd {__version__}")
    common.add_daemon_options(parser)
    subparsers = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"ipecd.cli.{name}")
        sub = module.add_parser(subparsers)
        common.add_log_level_option(sub)
        sub.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), stream=sys.stderr,
                        format="%(asctime)s ipecd %(levelname)s %(name)s: %(message)s")
    run = getattr(args, "run", None)
    if run is None:
        from ipecd.cli import daemon

        run = daemon.run
    try:
        return int(run(args))
    except IpecdError as exc:
        print(f"ipecd: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `ipecd replay run.log | head`: the reader has all it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush is quiet
        return 141  # 128 + SIGPIPE, as a shell reports a command killed by it
