"""The daemon, with the CPU time of its loop thread counted per part of the loop (bench_live.py --breakdown).

    python bench/support/parts_probe.py OUT.json [ipecd arguments...]

Why not cProfile: at 100 Hz a sample's cost is cold caches, and cProfile's hook on every call and
return changes the very thing measured, inflating small functions most. Here only the parts below
are wrapped, each with two reads of the thread's CPU clock (`time.thread_time_ns`), counted only on
the loop's own thread, between SIGUSR1 and SIGUSR2; SIGUSR2 writes OUT.json. A call inside another
wrapped call is counted under it, so the result is a tree: each part's time includes its children's.
The probe's own cost (two clock reads and a Python frame per wrapped call) is in the figures; OUT
says how many wrapped calls there were, and the warm cost of one, so that it can be weighed.
"""

from __future__ import annotations

import importlib
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

# (label, "module:attribute path"): what a sample of the live loop is made of
PARTS = (
    ("loop pass", "ipecd.daemon:Daemon._iterate"),
    ("SYNC", "ipecd.daemon:Daemon._produce_sync"),
    ("receive", "ipecd.daemon:Daemon._receive"),
    ("read frames (waits included)", "ipecd.bus:ManagedBus.recv_batch"),
    ("send", "ipecd.bus:ManagedBus.send"),
    ("open the sample", "ipecd.pipeline:Pipeline.on_own_sync"),
    ("a frame", "ipecd.daemon:Daemon._on_frame"),
    ("estimator step", "ipecd.core.ipec:Ipec.step"),
    ("estimator step", "ipecd.core.ipec1994:Ipec1994.step"),
    ("estimator step", "ipecd.core.dead_reckoning:DeadReckoning.step"),
    ("publish", "ipecd.daemon:Daemon._publish"),
    ("pose message", "ipecd.pose:estimate_message"),
    ("pose JSON", "ipecd.pose:dumps"),
    ("Zenoh put", "ipecd.zenoh_io:DaemonLink.put_pose"),
    ("the hold's sleep", "time:sleep"),
    ("housekeeping", "ipecd.daemon:Daemon._housekeeping"),
    ("status", "ipecd.daemon:Daemon._publish_status"),
    ("watchdog", "ipecd.daemon:Daemon._watchdog"),
)


class Probe:
    def __init__(self) -> None:
        self.on = False
        self.thread = threading.main_thread().ident  # the daemon's loop runs on the main thread
        self.stack: list[str] = []
        self.tree: dict[tuple[str, ...], list[int]] = {}  # path of labels -> [calls, CPU ns]
        self.cpu0 = self.wall0 = 0

    def wrap(self, label: str, target: str) -> None:
        module_name, _, path = target.partition(":")
        owner: Any = importlib.import_module(module_name)
        *parents, name = path.split(".")
        for part in parents:
            owner = getattr(owner, part)
        original: Callable[..., Any] = getattr(owner, name)
        clock, ident, stack, tree = time.thread_time_ns, threading.get_ident, self.stack, self.tree

        def counted(*args: Any, **kwargs: Any) -> Any:
            if not self.on or ident() != self.thread:
                return original(*args, **kwargs)
            stack.append(label)
            key = tuple(stack)
            c0 = clock()
            try:
                return original(*args, **kwargs)
            finally:
                spent = clock() - c0
                stack.pop()
                entry = tree.get(key)
                if entry is None:
                    tree[key] = [1, spent]
                else:
                    entry[0] += 1
                    entry[1] += spent

        setattr(owner, name, counted)

    def start(self, *_: Any) -> None:
        self.tree.clear()
        self.cpu0, self.wall0 = time.thread_time_ns(), time.monotonic_ns()
        self.on = True

    def stop(self, out: str) -> None:
        self.on = False
        cpu, wall = time.thread_time_ns() - self.cpu0, time.monotonic_ns() - self.wall0
        with open(out, "w", encoding="utf-8") as fh:
            json.dump({"thread_cpu_ns": cpu, "wall_ns": wall, "wrapped_call_ns": _wrapped_call_ns(),
                       "parts": [[list(k), n, ns] for k, (n, ns) in self.tree.items()]}, fh)


class _Holder:
    @staticmethod
    def nothing() -> None:
        pass


def _wrapped_call_ns() -> float:
    """The probe's own cost per wrapped call, warm: a wrapped no-op against the bare one."""
    bare = _Holder.nothing
    probe = Probe()
    probe.thread = threading.get_ident()
    probe.wrap("no-op", f"{__name__}:_Holder.nothing")
    probe.on = True
    calls = 20000
    t0 = time.thread_time_ns()
    for _ in range(calls):
        _Holder.nothing()
    wrapped = time.thread_time_ns() - t0
    t0 = time.thread_time_ns()
    for _ in range(calls):
        bare()
    return (wrapped - (time.thread_time_ns() - t0)) / calls


def main(argv: list[str]) -> int:
    if not argv or argv[0].startswith("-"):  # --help is no file name: say how to call it, run nothing
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        return 2
    out, ipecd_args = argv[0], argv[1:]
    probe = Probe()
    for label, target in PARTS:
        probe.wrap(label, target)
    signal.signal(signal.SIGUSR1, probe.start)
    signal.signal(signal.SIGUSR2, lambda *_: probe.stop(out))
    from ipecd.cli import entry

    entry(ipecd_args)  # the daemon's own exit (ipecd.cli.entry: no finalization once Zenoh is loaded)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
