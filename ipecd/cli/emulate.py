"""`ipecd emulate`: the virtual trailer, three encoder nodes answering SYNC on a CAN bus.

It reads the same configuration file as the daemon (IDs, geometry, rate), so the two agree by
construction; the scenario may override the TRUE geometry to emulate a mis-calibrated robot.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
from contextlib import ExitStack
from typing import Any

from ipecd import rx, signals
from ipecd.cli import common
from ipecd.errors import ConfigError

log = logging.getLogger(__name__)



def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "emulate", help="the virtual trailer: robot, trailer and hitch encoder nodes on a CAN bus",
        description="Behave as the three encoder nodes of protocol v1: on every SYNC, answer with the "
        "counts the simulated robot and trailer latched at it (faults from the scenario's `faults` "
        "section). Publishes the ground truth on Zenoh at ipecd/<name>/truth. With the daemon's "
        "configuration file (--config), its Zenoh session connects to the endpoints the daemon listens on "
        "(zenoh.listen, 0.0.0.0 as 127.0.0.1) rather than listening there itself.",
        epilog="Example: ipecd emulate --interface virtual --sync --scenario paper-square "
        "--record run.log --truth truth.jsonl (as fast as possible: nobody else is on a virtual bus "
        "in another process), then `ipecd replay run.log`.")
    common.add_config_option(parser)
    common.add_bus_options(parser)
    parser.add_argument("--scenario", required=True, metavar="NAME|FILE.yaml",
                        help="a shipped scenario by name (config/scenarios/NAME.yaml) or a scenario file")
    parser.add_argument("--run", dest="run_index", type=int, default=0, metavar="N",
                        help="which run of the scenario (default 0)")
    parser.add_argument("--sync", action="store_true",
                        help="also be the SYNC master (for runs without the daemon, or a daemon with "
                        "sync.produce: false)")
    parser.add_argument("--speed", type=float, metavar="X",
                        help="with --sync (refused without it: the SYNC master sets the pace): X times real "
                        "time, a finite X (nan and inf are refused); 0 = as fast as the bus takes it, with "
                        "synthetic log timestamps (default 1, or 0 with --interface virtual and --record)")
    parser.add_argument("--record", metavar="FILE",
                        help="write the bus traffic with python-can's Logger (.log = candump -L; .asc, "
                        ".blf, .csv, ... by suffix)")
    parser.add_argument("--truth", metavar="FILE.jsonl", help="also write the ground truth, one JSON line per sample")
    parser.add_argument("--loop", action="store_true",
                        help="drive the scenario again at its end, counters and truth continuing")
    parser.add_argument("--name", default=common.UNSET,
                        help="robot name, the Zenoh key prefix ipecd/<name>/ (overrides name)")
    parser.add_argument("--no-zenoh", action="store_true", help="do not publish the ground truth on Zenoh")
    return parser


def _speed(args: argparse.Namespace, interface: str) -> float:
    """--speed, else its default. nan is refused (the run sent nothing), and so is inf: it is no time
    scale, and "as fast as possible" is 0. Without --sync it was ignored in silence: the emulator answers
    the SYNC master's SYNCs and keeps no time of its own, so it is refused."""
    if args.speed is not None and not args.sync:
        raise ConfigError(f"--speed {args.speed:g}: only with --sync; without it the emulator answers another "
                          "master's SYNCs (the daemon's), which set the pace: give --sync too, or leave --speed out")
    if args.speed is not None:
        if not (math.isfinite(args.speed) and args.speed >= 0):
            raise ConfigError(f"--speed: {args.speed} is not a finite number >= 0")
        return args.speed
    recording_only = interface == "virtual" and args.record is not None
    return 0.0 if args.sync and recording_only else 1.0


def _truth_sink(outlets: list[Any]) -> Any:
    from ipecd.pose import dumps, truth_message

    def sink(truth: Any) -> None:
        line = dumps(truth_message(truth))
        for put in outlets:
            put(line)

    return sink if outlets else None


def run(args: argparse.Namespace) -> int:
    from ipecd.bus import open_bus
    from ipecd.emulator import Emulator
    from ipecd.recording import Recorder, TruthFile
    from ipecd.world import load_scenario

    cfg = common.load_config(args)
    scenario = load_scenario(args.scenario, cfg)
    if not 0 <= args.run_index < len(scenario.runs):
        raise ConfigError(f"--run: {args.run_index} is not a run of {scenario.name} (0..{len(scenario.runs) - 1})")
    speed = _speed(args, cfg.can.interface)
    stop = threading.Event()
    signals.handle({signal.SIGINT: stop.set, signal.SIGTERM: stop.set})
    emulator = publisher = None
    try:
        with ExitStack() as stack:
            bus = open_bus(cfg.can, cfg.can.ids)
            stack.callback(bus.shutdown)
            rx.enlarge_receive_buffer(bus)
            outlets: list[Any] = []
            if not args.no_zenoh:  # before the files: a Zenoh that fails must leave the user's last ones whole
                from ipecd import zenoh_io

                # the file's zenoh.listen is the daemon's: connected to, not listened on
                session = common.open_beside_daemon(getattr(args, "config", None), cfg.zenoh)
                stack.callback(session.close)
                publisher = zenoh_io.TruthPublisher(session, cfg.key_prefix)
                stack.callback(publisher.close)
                outlets.append(publisher.put)
            recorder = None
            if args.record is not None:
                recorder = stack.enter_context(Recorder(args.record))
            if args.truth is not None:
                outlets.append(stack.enter_context(TruthFile(args.truth)).write)
            emulator = Emulator(cfg, scenario, bus, run=args.run_index, produce_sync=args.sync, speed=speed,
                                recorder=recorder, truth_sink=_truth_sink(outlets), loop=args.loop)
            mode = "answering SYNC"
            if args.sync:
                mode = f"SYNC master at {speed:g}x real time" if speed else "SYNC master, as fast as possible"
            log.info("emulating %s run %d on %s %s (%s)", scenario.name, args.run_index, cfg.can.interface,
                     cfg.can.channel, mode)
            emulator.run(stop)
    finally:
        # what the run did, also when an output failed it or failed to close (ipecd prints that error next)
        if emulator is not None:
            # truth puts Zenoh refused (a session that closed under the run) are counted, not raised
            failures = publisher.failures if publisher is not None else 0
            print(json.dumps({"emulate": {**emulator.summary.as_dict(), "truth_put_failures": failures}},
                             sort_keys=True), file=sys.stderr)
    return 0
