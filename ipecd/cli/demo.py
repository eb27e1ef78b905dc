"""Placeholder until its issue lands: `ipecd demo`."""

from __future__ import annotations

import argparse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return subparsers.add_parser("demo", help="(not yet built)")


def run(args: argparse.Namespace) -> int:
    raise SystemExit("ipecd demo: not yet built")
