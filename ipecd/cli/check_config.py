"""`ipecd check-config FILE`: validate a configuration and print the effective one."""

from __future__ import annotations

import argparse
import sys

from ipecd import config
from ipecd.cli.common import load_config


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "check-config", help="validate a configuration file and print the effective configuration",
        description="Validate FILE against the configuration schema, as the daemon reads it. Prints the "
        "effective configuration (every key, defaults filled in, the top-level flags such as --iface applied: "
        "`ipecd --iface can0 check-config FILE` shows what `ipecd --iface can0 --config FILE` would run), "
        "then, if publish.rate_hz is set, the rate it comes to as a comment, and exits 0; or names the "
        "offending key and exits 2. What is valid but likely a mistake (a state_file whose directory does "
        "not exist, a Zenoh session no other can find) is a line 'ipecd: warning: ...' on stderr, and the "
        "exit status stays 0, as the daemon runs with it (it logs the same warning at its start).")
    parser.add_argument("file", metavar="FILE", help="configuration file (YAML)")
    parser.add_argument("--keys", action="store_true", help="also list every key with its unit and meaning")
    return parser


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args, daemon=True, path=args.file)
    for warning in config.warnings(cfg):
        print(f"ipecd: warning: {warning}", file=sys.stderr)
    print(config.to_yaml(cfg), end="")
    if cfg.publish.rate_hz is not None:  # rounded to a whole divisor of the SYNC rate: say what it comes to
        every = config.decimation(cfg)
        print(f"# publish.rate_hz {cfg.publish.rate_hz:g}: one sample in {every} published, "
              f"{cfg.sync.rate_hz / every:g} Hz at sync.rate_hz {cfg.sync.rate_hz:g}")
    if args.keys:
        for path, default, unit, limits, doc in config.describe():
            print(f"# {path} [{unit or '-'}] default {default}{'; ' + limits if limits else ''}: {doc}")
    return 0
