"""Why a sample costs more CPU at 100 Hz than at 1 kHz: the cost of waking up, and of cold caches.

    python bench/bench_cold.py [--short]

Two measurements in this one process, CPU time of its thread:
1. An empty wake-up: `select()` with a timeout up to the next k x period, nothing else, at 100 Hz
   and 1 kHz: what the kernel and the VM charge for leaving idle and coming back.
2. The daemon's per-sample work (4 frames of the paper-square log through the Pipeline, the
   estimate, the pose JSON line; no I/O) back to back, then paced with a sleep of 1 ms and 10 ms
   between samples, as the live loop is: the same instructions, found by the CPU in caches that
   the sleep (and any neighbour) has cooled.

3. The two outside calls of a sample, paced the same way: the SYNC's send on a python-can
   `udp_multicast` bus of its own (ipecd's SYNC frames and `ManagedBus.send`, as the daemon sends them; the
   kernel delivers the multicast loopback copy in the sender's time) and the pose's put on a Zenoh
   publisher declared as the daemon declares it (`DaemonLink`, a peer session with no listener).
At the end, the daemon's 100 Hz sample as the sum of what it is made of: two wake-ups (the SYNC's,
then the answers'), the work, the send and the put, against the target's 500 µs.

If the paced figures are several times the back-to-back one, the 100 Hz target (<= 5 % of a core,
500 µs per sample for everything) is spent on the machine's idle exits and cache misses before
ipecd's own code is anywhere near it; docs/performance.md has the numbers of the last run.
"""

from __future__ import annotations

import argparse
import os
import platform
import select
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_replay (python -P drops the script's dir)


def empty_wakeup_us(rate_hz: float, seconds: float) -> float:
    period = 1.0 / rate_hz
    c0, start, k = time.thread_time(), time.monotonic(), 0
    while time.monotonic() - start < seconds:
        k += 1
        wait = start + k * period - time.monotonic()
        if wait > 0:
            select.select((), (), (), wait)
    return 1e6 * (time.thread_time() - c0) / k


def sample_cost_us(pace_s: float, samples: int) -> float:
    import bench_replay  # the seeded emulator log, cached  # noqa: I001 (a sibling file, not a package)

    from ipecd import candump_log, config, pose
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    path = bench_replay.make_log(*bench_replay.SHORT)
    cfg = config.load()
    groups: list[list[Any]] = []  # Frame tuples, which Pipeline.on_frame takes as it takes a Message
    for frame in candump_log.frames(path):
        if frame.arbitration_id == cfg.can.ids.sync or not groups:
            groups.append([])
        groups[-1].append(frame)
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg))
    cpu, poses = 0.0, 0
    for group in groups[:samples]:
        if pace_s:
            time.sleep(pace_s)
        c0 = time.thread_time()
        for frame in group:
            for est in pipeline.on_frame(frame):
                pose.dumps(pose.estimate_message(est))
                poses += 1
        cpu += time.thread_time() - c0
    measured = min(samples, len(groups))
    # a pipeline that rejected frames would cost less a sample: the figure stands only for complete ones
    assert poses == measured, f"{poses} poses out of {measured} samples"
    return 1e6 * cpu / measured


def _paced_us(call: Callable[[], object], pace_s: float, calls: int) -> float:
    cpu = 0.0
    for _ in range(calls):
        if pace_s:
            time.sleep(pace_s)
        c0 = time.thread_time()
        call()
        cpu += time.thread_time() - c0
    return 1e6 * cpu / calls


def outside_calls_us(pace_s: float, calls: int) -> tuple[float, float]:
    """(SYNC send, pose put) µs CPU each, paced by `pace_s`. The put has no subscriber to reach, so
    Zenoh's transmit thread does less than in the daemon: a lower bound."""
    from ipecd import config, zenoh_io
    from ipecd.bus import ManagedBus
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    group = f"239.{os.getpid() >> 8 & 0xFF}.{os.getpid() & 0xFF}.7"  # a group of its own: nobody else hears it
    cfg = config.from_mapping({"can": {"interface": "udp_multicast", "channel": group},
                               "zenoh": {"mode": "peer", "multicast_scouting": False}})
    codec = Pipeline.from_config(cfg, make_estimator(cfg)).codec
    syncs = [codec.encode_sync(k) for k in range(256)]  # built once, as the daemon builds them
    bus = ManagedBus(cfg.can, cfg.can.ids)
    bus.ensure_open()
    session = zenoh_io.open_session(cfg.zenoh)
    link = zenoh_io.DaemonLink(session, f"ipecd/bench-cold-{os.getpid()}")
    line = ('{"seq":123456,"stamp":1765650000.123456,"frame_id":"odom","method":"ipec","robot":{"x":12.3456,'
            '"y":-4.5678,"theta":1.2345},"trailer":{"x":11.9,"y":-4.9,"theta":1.1},"hitch_deg":12.34,'
            '"corrections":{"robot_deg":0.012,"trailer_deg":-0.004},"flags":[]}')
    counter = iter(range(1 << 30))
    try:
        send = _paced_us(lambda: bus.send(syncs[next(counter) % 256], budget_s=1e-3), pace_s, calls)
        put = _paced_us(lambda: link.put_pose(line), pace_s, calls)
    finally:
        link.close()
        session.close()
        bus.close()
    return send, put


def hundred_hz_sample_us(seconds: float, samples: int) -> tuple[float, float, float, float]:
    """(one wake-up, the work, the SYNC send, the pose put) of a 100 Hz sample, µs CPU each; the sample
    is two wake-ups (the SYNC's, then the answers') and one of each of the rest."""
    wake, work, (send, put) = empty_wakeup_us(100.0, seconds), sample_cost_us(0.01, samples), \
        outside_calls_us(0.01, samples)
    return wake, work, send, put


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="a second or two (CI)")
    args = parser.parse_args(argv)
    seconds, samples = (0.5, 50) if args.short else (5.0, 500)
    print(f"cold costs: CPython {platform.python_version()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; CPU time of this thread")
    for rate in (100.0, 1000.0):
        print(f"  empty wake-up at {rate:6g} Hz: {empty_wakeup_us(rate, seconds):6.1f} µs CPU each")
    for pace in (0.0, 0.001, 0.01):
        label = "back to back" if not pace else f"paced {pace * 1e3:g} ms"
        print(f"  one sample's work (4 frames, estimate, pose JSON), {label:>12}: "
              f"{sample_cost_us(pace, samples):6.1f} µs CPU")
        send, put = outside_calls_us(pace, samples)
        print(f"  SYNC send (udp_multicast) {send:6.1f} µs, pose put (Zenoh) {put:6.1f} µs CPU, {label}")
    wake, work, send, put = hundred_hz_sample_us(seconds, samples)
    total = 2 * wake + work + send + put
    print(f"  a 100 Hz sample, re-measured: 2 x {wake:.0f} (wake-ups) + {work:.0f} (work) + {send:.0f} (send) + "
          f"{put:.0f} (put) = {total:.0f} µs = {total / 100:.1f} % of a core at 100 Hz (target 5 %: 500 µs); "
          f"without ipecd's own work {total - work:.0f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
