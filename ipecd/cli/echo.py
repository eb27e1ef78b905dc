"""`ipecd echo`: subscribe to a daemon's poses (or truth, or status) over Zenoh and print them.

One readable line per message, or with `--json` the payload exactly as published. Notices (the
daemon's liveliness token appearing or going, gaps in `seq`, malformed payloads) go to stderr as
lines starting with `#`, so that stdout stays one message per line.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
from typing import Any

from ipecd.cli import common

KEYS = ("pose", "truth", "status")


def _positive_int(text: str) -> int:
    """--count: 0 or less ended echo at once, exit 0, having waited for nothing."""
    try:
        if int(text) >= 1:
            return int(text)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "echo", help="print the poses a daemon publishes over Zenoh",
        description="Subscribe to ipecd/<name>/<key> and print one line per message: seq, stamp, robot and "
        "trailer x y (m) and theta (degrees), hitch angle phi, the heading corrections and the method. "
        "Notices about the daemon's liveliness and gaps in seq go to stderr. Ctrl-C ends.")
    # SUPPRESS: `ipecd --config F echo` must keep the top-level value rather than reset it to None
    parser.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                        help="the daemon's configuration file: its name and zenoh keys are used, as the "
                        "daemon's: echo connects to the endpoints the daemon listens on (zenoh.listen, "
                        "0.0.0.0 as 127.0.0.1) and to its zenoh.connect ones, rather than listening there "
                        "itself (a mode router file makes echo a peer)")
    parser.add_argument("--name", default=argparse.SUPPRESS, help="robot name, the key prefix ipecd/<name>/")
    parser.add_argument("--connect", metavar="EP", action="append",
                        help="Zenoh endpoint to connect to, e.g. tcp/192.0.2.1:7447 (repeatable), instead "
                        "of the file's zenoh.connect and zenoh.listen ones")
    parser.add_argument("--listen", metavar="EP", action="append",
                        help="Zenoh endpoint for echo to listen on (repeatable; default: a port of Zenoh's "
                        "choosing, found by scouting). The file's zenoh.listen is the daemon's, not echo's")
    parser.add_argument("--mode", choices=("peer", "client"),
                        help="Zenoh session mode (default: the file's zenoh.mode; peer for a router's file)")
    parser.add_argument("--no-scouting", action="store_true", help="do not discover peers by UDP multicast")
    parser.add_argument("--key", choices=KEYS, default="pose", help="what to print (default: pose)")
    parser.add_argument("--json", action="store_true", help="print each payload as published, one per line")
    parser.add_argument("--count", type=_positive_int, metavar="N", help="exit after N messages (N >= 1)")
    return parser


def _deg(rad: Any) -> str:
    return "-" if rad is None else f"{math.degrees(rad):8.3f}"


def _pose(p: dict[str, Any]) -> str:
    return f"x {p['x']:9.4f} y {p['y']:9.4f} th {_deg(p['theta'])}"


def format_pose(msg: dict[str, Any]) -> str:
    """One readable line for a pose or truth message: metres, and degrees for the angles."""
    try:
        corr = msg.get("correction") or {}
        return (f"seq {msg['seq']:>7} t {msg['stamp']:10.3f}  robot {_pose(msg['robot'])}  "
                f"trailer {_pose(msg['trailer'])}  phi {_deg(msg.get('phi'))}  "
                f"corr r {_deg(corr.get('robot'))} t {_deg(corr.get('trailer'))}  {msg.get('method', '?')}")
    except (KeyError, TypeError, ValueError):
        return f"(not a pose message) {msg}"


class SeqWatch:
    """Notices for a stream whose `seq` should grow by one (by `decimation`, where the daemon publishes
    one sample in N): gaps, and going back (a restart)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.missing = 0

    def notice(self, seq: Any, step: Any = 1) -> str | None:
        if not isinstance(seq, int) or isinstance(seq, bool):
            return None
        if not isinstance(step, int) or isinstance(step, bool) or step < 1:
            step = 1
        last, self.last = self.last, seq
        if last is None or last < seq < last + 2 * step:  # a lost sample moves the next pose on, no pose lost
            return None
        if seq <= last:
            return f"# seq went back from {last} to {seq} (daemon restarted?)"
        if step == 1:
            self.missing += seq - last - 1
            return f"# gap: {seq - last - 1} missing (seq {last + 1}..{seq - 1})"
        lost = (seq - last) // step - 1  # poses: the samples between them are left out on purpose
        self.missing += lost
        return f"# gap: {lost} missing (between seq {last} and {seq}, one sample in {step} published)"


_FLAGS = {"name": "--name", "zenoh.connect": "--connect", "zenoh.listen": "--listen", "zenoh.mode": "--mode",
          "zenoh.multicast_scouting": "--no-scouting"}  # for the error that refuses one


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {"name": getattr(args, "name", None), "zenoh.connect": args.connect, "zenoh.listen": args.listen,
            "zenoh.mode": args.mode, "zenoh.multicast_scouting": False if args.no_scouting else None}


def run(args: argparse.Namespace) -> int:
    from ipecd import config, signals, zenoh_io

    path, overrides = getattr(args, "config", None), _overrides(args)
    cfg = config.load(path, {"name": overrides["name"]}, flags=_FLAGS)
    prefix = cfg.key_prefix
    events: queue.Queue[tuple[str, Any]] = queue.Queue()
    stop = threading.Event()
    signals.handle({signal.SIGTERM: stop.set})
    seq = SeqWatch()
    sub = None
    session = common.open_beside_daemon(path, cfg.zenoh, overrides, _FLAGS)
    try:
        sub = zenoh_io.subscribe_poses(session, prefix, lambda text: events.put(("msg", text)), key=args.key,
                                       raw=True)
        # after the subscriber: "alive" then also means the daemon's side knows of the subscription
        zenoh_io.watch_alive(session, prefix, lambda alive: events.put(("alive", alive)))
        print(f"# listening on {prefix}/{args.key}", file=sys.stderr, flush=True)
        _print_loop(args, prefix, events, stop, sub, seq)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    received = sub.received if sub is not None else 0
    print(f"# {received} received, {seq.missing} missing by seq", file=sys.stderr, flush=True)
    return 0


def _print_loop(args: argparse.Namespace, prefix: str, events: queue.Queue[tuple[str, Any]],
                stop: threading.Event, sub: Any, seq: SeqWatch) -> None:
    printed = bad_seen = 0
    while not stop.is_set() and (args.count is None or printed < args.count):
        if sub.bad_messages != bad_seen:
            print(f"# {sub.bad_messages - bad_seen} malformed payload(s) skipped", file=sys.stderr, flush=True)
            bad_seen = sub.bad_messages
        try:
            kind, value = events.get(timeout=0.2)
        except queue.Empty:
            continue
        if kind == "alive":
            print(f"# daemon {prefix} {'alive' if value else 'gone'}", file=sys.stderr, flush=True)
            continue
        msg = json.loads(value)
        notice = seq.notice(msg.get("seq"), msg.get("decimation", 1)) if args.key != "status" else None
        if notice:
            print(notice, file=sys.stderr, flush=True)
        if args.json or args.key == "status":
            print(value, flush=True)
        else:
            print(format_pose(msg), flush=True)
        printed += 1
