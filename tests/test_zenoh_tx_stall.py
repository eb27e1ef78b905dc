"""Zenoh's transmit thread starved: ipecd's pose publisher delays poses and loses none, where an express
one (what it was until 2026-12-14) drops them and makes `put` wait.

The stall is real, not faked: the publisher's `tx` thread is pinned to one CPU and a SCHED_FIFO process
spins there for STALL_MS every half second, while the putting thread runs on another and a subscriber
in its own process counts what arrives. So it needs two CPUs and the right to use SCHED_FIFO (root).
`python -P -m pytest -s tests/test_zenoh_tx_stall.py` prints the figures.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import zenoh
from zenoh_helpers import PREFIX, free_endpoint, open_link, pose_payload, zcfg

RATE_HZ = 5000.0  # the capacity target's rate: the queue's 16 express batches are 3.2 ms of poses
STALL_MS = 10.0
SECONDS = 3.0

SUBSCRIBER = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[3])})
from ipecd import config, zenoh_io
session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[sys.argv[1]], multicast_scouting=False))
got = []
sub = session.declare_subscriber(sys.argv[2], lambda sample: got.append(1))
print("ready", flush=True)
for line in sys.stdin:  # "N S": how many have come, once N have or after S seconds
    want, wait_s = line.split()
    until = time.monotonic() + float(wait_s)
    while len(got) < int(want) and time.monotonic() < until:
        time.sleep(0.01)
    print(len(got), flush=True)
sub.undeclare()
session.close()
"""

HOG = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[3])})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
stall_s, end = float(sys.argv[1]) / 1000, time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    time.sleep(0.5)
    until = time.monotonic() + stall_s
    while time.monotonic() < until:
        pass
"""

CPUS = sorted(os.sched_getaffinity(0))[:2]  # the putting side, and the starved transmit thread

pytestmark = pytest.mark.skipif(
    len(CPUS) < 2 or os.geteuid() != 0,
    reason="needs two CPUs and SCHED_FIFO (root) to starve one thread of the publisher")


def put_through_stalls(express: bool | None) -> tuple[int, int]:
    """Put RATE_HZ poses for SECONDS while Zenoh's tx thread is starved now and then; (sent, received).
    The puts that took over 0.5 ms are printed. express None: ipecd's own publisher (zenoh_io.DaemonLink)."""
    endpoint, key = free_endpoint(), f"{PREFIX}/pose"
    stopped: list[subprocess.Popen] = []  # killed whatever happens (a no-op once they have exited)
    affinity = os.sched_getaffinity(0)  # this thread's, given back whatever happens
    session, link = open_link(zcfg(listen=(endpoint,)))
    try:
        if express is None:
            put = link.put_pose
        else:
            put = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, express=express,
                                            priority=zenoh.Priority.REAL_TIME).put
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, key, str(CPUS[0])], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        stopped.append(sub)
        assert sub.stdout is not None and sub.stdin is not None
        assert sub.stdout.readline().strip() == "ready"

        def count(want: int, wait_s: float) -> int:
            assert sub.stdin is not None and sub.stdout is not None
            sub.stdin.write(f"{want} {wait_s}\n")
            sub.stdin.flush()
            return int(sub.stdout.readline())

        # the link up and the subscription known: a probe arrives (review AC: a sleep of 0.5 s assumed it)
        probes, up_by = 0, time.monotonic() + 30
        while time.monotonic() < up_by:
            put(pose_payload(0))
            probes += 1
            if count(1, 0.2):
                break
        baseline = count(probes, 1.0)  # every probe that will come; those before the subscription never do
        assert baseline, "the subscriber received no probe in 30 s"
        tx = [int(t) for t in os.listdir("/proc/self/task")
              if open(f"/proc/self/task/{t}/comm").read().startswith("tx")]
        assert tx, "Zenoh's transmit thread was not found (its name starts with 'tx')"
        os.sched_setaffinity(0, {CPUS[0]})  # this, the putting thread
        for tid in tx:
            os.sched_setaffinity(tid, {CPUS[1]})
        hog = subprocess.Popen([sys.executable, "-c", HOG, str(STALL_MS), str(SECONDS), str(CPUS[1])])
        stopped.append(hog)
        sent, slow, period, start = 0, [], 1.0 / RATE_HZ, time.perf_counter()
        while time.perf_counter() - start < SECONDS:
            while time.perf_counter() < start + sent * period:
                pass
            before = time.perf_counter()
            put(pose_payload(sent))
            took = time.perf_counter() - before
            if took > 0.5e-3:
                slow.append(took)
            sent += 1
        hog.wait(10)
        received = count(baseline + sent, 3.0) - baseline  # what was delayed arrives: waited for, up to 3 s
        sub.stdin.close()
        sub.wait(10)
    finally:
        os.sched_setaffinity(0, affinity)
        for proc in stopped:
            proc.kill()
        link.close()
        session.close()
    print(f"\nexpress={express}: sent {sent}, received {received}, lost {sent - received}, "
          f"puts over 0.5 ms: {len(slow)}, slowest {max(slow, default=0.0) * 1e3:.2f} ms")
    return sent, received


def test_a_starved_transmit_thread_delays_the_poses_and_loses_none():
    sent, received = put_through_stalls(express=None)
    assert received == sent
    # the same stalls with an express publisher: they are real, and they would have cost poses
    sent, received = put_through_stalls(express=True)
    assert received < sent
