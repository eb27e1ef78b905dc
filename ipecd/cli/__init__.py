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
from typing import NoReturn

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


def entry(argv: list[str] | None = None) -> NoReturn:
    """The console script and `python -m ipecd` (and the benchmarks' wrapped daemons): `main`, then,
    once Zenoh was loaded, an exit that skips the interpreter's finalization. CPython before 3.14
    ends with pthread_exit any thread that takes the GIL during finalization (cpython gh-87135);
    Zenoh's Rust threads take it to run or drop a callback, and that forced unwind through Rust aborts
    the process ("FATAL: exception not rethrown", exit -6: seen once in `bench/soak.py --short`, after
    the daemon had stopped cleanly and saved its state). By then every file is closed (the commands
    open them in `with`), and the session and the bus too; the log and the standard streams are
    flushed here, and the process leaves with its code."""
    code = main(argv)
    if "zenoh" not in sys.modules:
        sys.exit(code)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a reader gone (`| head`), a stream closed: nothing more to say
            pass
    os._exit(code)
