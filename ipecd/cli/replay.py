"""Placeholder until its issue lands: `ipecd replay`."""

from __future__ import annotations

import argparse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return subparsers.add_parser("replay", help="(not yet built)")


def run(args: argparse.Namespace) -> int:
    raise SystemExit("ipecd replay: not yet built")
