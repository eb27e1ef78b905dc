"""Fault matrix rows 11 and 12 (issue 6) at the Zenoh adapter, with real sessions in separate processes.

Row 11: the router is absent at start, killed mid-run and back again; the publisher keeps putting
(never raising, never blocking) and a subscriber behind the router sees the gap in `seq`.
Row 12: a subscriber that stalls does not slow `put_pose` (DROP, real-time priority).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

from zenoh_helpers import (
    LineReader,
    echo_process,
    free_endpoint,
    open_link,
    pose_payload,
    router_process,
    zcfg,
)


def test_row11_router_absent_at_start_killed_and_back():
    router_endpoint = free_endpoint()
    # the daemon side: a peer that connects to the router; nothing listens there yet
    session, link = open_link(zcfg("peer", connect=(router_endpoint,)))
    seq = 0
    put_costs_s: list[float] = []

    def publish_for(duration_s: float, rate_hz: float = 100.0) -> None:
        nonlocal seq
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            started = time.perf_counter()
            link.put_pose(pose_payload(seq))
            put_costs_s.append(time.perf_counter() - started)
            seq += 1
            time.sleep(1 / rate_hz)

    router = echo = None
    try:
        publish_for(0.5)  # no router at all: puts go nowhere, and nothing fails
        router = router_process(router_endpoint)
        # a subscriber that can only hear the daemon through the router: a client of it
        echo = echo_process("--json", "--mode", "client", "--connect", router_endpoint)
        out, errors = LineReader(echo.stdout), LineReader(echo.stderr)
        deadline = time.monotonic() + 30
        while len(out.lines) < 20 and time.monotonic() < deadline:
            publish_for(0.1)
        assert len(out.lines) >= 20, f"no poses through the router; echo said {errors.lines}"
        router.kill()  # mid-run, without a goodbye
        router.wait()
        killed_at = seq
        publish_for(1.0)
        router = router_process(router_endpoint)
        resumed_at = seq
        deadline = time.monotonic() + 30
        while (not out.lines or json.loads(out.lines[-1])["seq"] < resumed_at + 20) and time.monotonic() < deadline:
            publish_for(0.1)
        echo.terminate()
        assert echo.wait(10) == 0
        out.join()
        errors.join()
    finally:
        for proc in (echo, router):
            if proc is not None:
                proc.kill()
                proc.wait()
        link.close()
        session.close()
    seqs = [json.loads(line)["seq"] for line in out.lines]
    assert seqs == sorted(set(seqs)), "poses arrive in order, none twice"
    assert seqs[-1] >= resumed_at + 20, "the stream came back after the router returned"
    gaps = [(a, b) for a, b in zip(seqs, seqs[1:], strict=False) if b != a + 1]
    # the poses put while the router was dead are the gap the subscriber sees
    assert any(a < killed_at + 1 and b > killed_at + 50 for a, b in gaps), gaps
    assert any(line.startswith("# gap: ") for line in errors.lines), errors.lines
    assert link.pose_failures == 0
    assert max(put_costs_s) < 0.5  # loose: the outage never blocked the publisher


STALLED_SUBSCRIBER = """
import sys, time
from ipecd import config, zenoh_io
session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[sys.argv[1]], multicast_scouting=False))
got = []
zenoh_io.subscribe_poses(session, "ipecd/ztest", lambda msg: (got.append(msg["seq"]), time.sleep(0.05)))
zenoh_io.watch_alive(session, "ipecd/ztest", lambda alive: print("alive", flush=True))
sys.stdin.readline()
print(len(got), flush=True)
"""


def test_row12_stalled_subscriber_does_not_slow_put_pose():
    endpoint = free_endpoint()
    session, link = open_link(zcfg(listen=(endpoint,)))
    sub = subprocess.Popen([sys.executable, "-c", STALLED_SUBSCRIBER, endpoint], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout is not None and sub.stdin is not None
        assert sub.stdout.readline().strip() == "alive"
        # enough to fill the socket buffers and Zenoh's queues many times over (about 9 MB), at full speed:
        # a BLOCK publisher stalls here for seconds (bench/bench_zenoh.py shows it)
        payloads = [pose_payload(seq) for seq in range(40_000)]
        costs_s = []
        for payload in payloads:
            started = time.perf_counter()
            link.put_pose(payload)
            costs_s.append(time.perf_counter() - started)
        sub.stdin.write("\n")
        sub.stdin.flush()
        received = int(sub.stdout.readline())
    finally:
        sub.kill()
        sub.wait()
        link.close()
        session.close()
    assert received < len(payloads) / 10, "the subscriber really stalled (else this test shows nothing)"
    assert link.pose_failures == 0  # dropping under congestion is not a failure of put
    # loose bounds only (2 shared cores): no put waits for the subscriber
    assert statistics.mean(costs_s) < 0.002
    assert max(costs_s) < 1.0
