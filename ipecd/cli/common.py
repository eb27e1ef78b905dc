"""Options and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from ipecd import config
from ipecd.errors import ConfigError

METHODS = ("ipec", "ipec-1994", "dead-reckoning")
# The options the top level and a subcommand both have share a dest: a subcommand's default would
# overwrite what was given before it (`ipecd --config F emulate` would run on the defaults), so
# neither has one; load_config reads a missing one as None.
UNSET = argparse.SUPPRESS


# the configuration key each top-level flag overrides -> the flag's dest (and name: --iface)
OVERRIDES = {"can.channel": "iface", "can.interface": "interface", "estimator.method": "estimator", "name": "name"}


def add_config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", default=UNSET,
                        help="configuration file (default: built-in defaults, "
                        "the same as config/ipecd.yaml)")


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--iface", metavar="CH", default=UNSET,
                        help="CAN channel, e.g. vcan0 or can0 (overrides can.channel)")
    parser.add_argument("--interface", metavar="NAME", default=UNSET,
                        help="python-can interface: socketcan, virtual, "
                        "udp_multicast, pcan, ... (overrides can.interface)")


def add_daemon_options(parser: argparse.ArgumentParser) -> None:
    """The top-level options: they configure the daemon that runs when no subcommand is given."""
    add_config_option(parser)
    add_bus_options(parser)
    parser.add_argument("--estimator", choices=METHODS, default=UNSET,
                        help="estimation method (overrides estimator.method)")
    parser.add_argument("--name", default=UNSET,
                        help="robot name, the Zenoh key prefix ipecd/<name>/ (overrides name)")
    add_log_level_option(parser, default="info")


def add_log_level_option(parser: argparse.ArgumentParser, default: str = UNSET) -> None:
    """Before the subcommand or after it, as --config is: `ipecd emulate ... --log-level error` too."""
    parser.add_argument("--log-level", default=default, choices=("debug", "info", "warning", "error"),
                        help="logging threshold (default: info)")


def load_config(args: argparse.Namespace, *, daemon: bool = False, path: str | None = None) -> config.Config:
    """The configuration file named by --config (or `path`), with the command-line flags applied on
    top; `daemon`: checked for the daemon too (config.check_for_daemon)."""
    overrides = {key: getattr(args, dest, None) for key, dest in OVERRIDES.items()}
    flags = {key: f"--{dest}" for key, dest in OVERRIDES.items()}
    return config.load(path or getattr(args, "config", None), overrides, daemon=daemon, flags=flags)


def open_beside_daemon(path: str | None, zcfg: config.Zenoh, overrides: Mapping[str, Any] | None = None,
                       flags: Mapping[str, str] | None = None) -> Any:
    """The Zenoh session of a program beside the daemon (echo, emulate) whose configuration file `path`
    gave `zcfg` (zenoh_io.open_beside_daemon: it connects to the daemon's zenoh.listen endpoints rather
    than listening there), with the command line's zenoh.* `overrides` as this session's own. What Zenoh
    refuses is blamed on the file (the daemon would refuse it too) or on its flag (`flags`)."""
    from ipecd import zenoh_io

    overrides, flags = overrides or {}, flags or {}
    try:
        zenoh_io.zenoh_config(zcfg)  # the file's keys, as the daemon reads them
    except ConfigError as exc:
        raise ConfigError(config.blame(str(exc), path, {}, flags)) from None
    own = {k.removeprefix("zenoh."): v for k, v in overrides.items() if k.startswith("zenoh.")}
    try:
        return zenoh_io.open_beside_daemon(zcfg, **own)
    except ConfigError as exc:  # an endpoint Zenoh cannot parse: named by its flag, as config.load names the rest
        raise ConfigError(config.blame(str(exc), path, overrides, flags)) from None
