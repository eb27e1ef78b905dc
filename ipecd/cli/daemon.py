"""`ipecd [--config FILE] [--iface CH] [--interface NAME] [--estimator M]`: the daemon (no subcommand).

The options are the top-level ones (ipecd.cli.common.add_daemon_options). SIGHUP re-reads the same
configuration file with the same command-line overrides.
"""

from __future__ import annotations

import argparse

from ipecd.cli import common


def run(args: argparse.Namespace) -> int:
    from ipecd import daemon

    cfg = common.load_config(args, daemon=True)
    return daemon.run(cfg, reload=lambda: common.load_config(args, daemon=True))
