"""`ipecd [--config FILE] [--iface CH] [--interface NAME] [--estimator M]`: the daemon (no subcommand).

The options are the top-level ones (ipecd.cli.common.add_daemon_options). SIGHUP re-reads the same
configuration file with the same command-line overrides.
"""

from __future__ import annotations

import argparse
import logging

from ipecd.cli import common

log = logging.getLogger(__name__)


def run(args: argparse.Namespace) -> int:
    from ipecd import config, daemon

    cfg = common.load_config(args, daemon=True)
    for warning in config.warnings(cfg):  # what check-config warns of: valid, likely a mistake
        log.warning("%s", warning)
    return daemon.run(cfg, reload=lambda: common.load_config(args, daemon=True))
