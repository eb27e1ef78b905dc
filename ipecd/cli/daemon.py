"""Placeholder until its issue lands: `ipecd daemon`."""

from __future__ import annotations

import argparse


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return subparsers.add_parser("daemon", help="(not yet built)")


def run(args: argparse.Namespace) -> int:
    raise SystemExit("ipecd daemon: not yet built")
