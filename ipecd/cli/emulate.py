"""Placeholder until its issue lands: `ipecd emulate`."""

from __future__ import annotations

import argparse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return subparsers.add_parser("emulate", help="(not yet built)")


def run(args: argparse.Namespace) -> int:
    raise SystemExit("ipecd emulate: not yet built")
