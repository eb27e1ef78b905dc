"""Zenoh adapter figures: put cost per pose, and publish -> subscriber-process latency at 100 Hz and 1 kHz;
then the put stall a stalled subscriber causes with DROP (ipecd's publisher) versus BLOCK.

    python bench/bench_zenoh.py [--seconds 3]

Two peers on 127.0.0.1 (multicast scouting off); the subscriber is a separate process. Latency uses
CLOCK_MONOTONIC, which is shared by all processes of one host.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import time

SUBSCRIBER = """
import json, sys, time
from ipecd import config, zenoh_io
session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[sys.argv[1]], multicast_scouting=False))
stall_s = float(sys.argv[2])
latencies = []
def on_pose(msg):
    latencies.append(time.monotonic() - msg["t_pub"])
    if stall_s:
        time.sleep(stall_s)
zenoh_io.subscribe_poses(session, "ipecd/bench", on_pose)
zenoh_io.watch_alive(session, "ipecd/bench", lambda alive: print("alive", flush=True))
sys.stdin.readline()
print(json.dumps(latencies), flush=True)
session.close()
"""


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def payload(seq: int) -> str:
    return json.dumps({"stamp": seq / 100, "seq": seq, "frame_id": "odom",
                       "robot": {"x": 1.2345678, "y": -0.5432109, "theta": 0.25},
                       "trailer": {"x": 0.4345678, "y": -0.5432109, "theta": 0.2}, "phi": 0.05,
                       "correction": {"robot": 1e-4, "trailer": -2e-4}, "method": "ipec",
                       "t_pub": time.monotonic()}, separators=(",", ":"))


def pct(values: list[float], p: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(p / 100 * len(ordered)))]


def start_subscriber(endpoint: str, stall_s: float = 0.0) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, endpoint, str(stall_s)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "alive"
    return proc


def stop_subscriber(proc: subprocess.Popen[str]) -> list[float]:
    assert proc.stdin is not None and proc.stdout is not None
    time.sleep(0.3)  # let the last poses arrive
    proc.stdin.write("\n")
    proc.stdin.flush()
    latencies = json.loads(proc.stdout.readline())
    proc.kill()  # a stalled subscriber would take long to close: its answer is all we need
    proc.wait()
    return latencies


def paced(put, rate_hz: float, seconds: float) -> list[float]:
    """Put at `rate_hz` on a monotonic schedule (no drift); the cost of each put, s."""
    costs = []
    period = 1 / rate_hz
    start = time.monotonic()
    for seq in range(int(rate_hz * seconds)):
        delay = start + seq * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        text = payload(seq)
        t = time.perf_counter()
        put(text)
        costs.append(time.perf_counter() - t)
    return costs


def us(v: float) -> str:
    return f"{v * 1e6:8.1f}"


def main() -> int:
    import zenoh

    from ipecd import config, zenoh_io

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="duration of each paced run (default 3)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config for the publishing session")
    args = parser.parse_args()
    endpoint = free_endpoint()
    session = zenoh_io.open_session(config.Zenoh(mode="peer", listen=[endpoint], multicast_scouting=False,
                                                 config_file=args.zenoh_config))
    link = zenoh_io.DaemonLink(session, "ipecd/bench")
    link.announce()  # the subscriber process starts on its token
    print("put cost (us) and publish -> subscriber process latency (us)")
    print(f"{'rate':>8} {'sent':>6} {'recv':>6} {'put p50':>8} {'put p99':>8} {'put max':>8} "
          f"{'lat p50':>8} {'lat p99':>8} {'lat max':>8}")
    for rate_hz in (100.0, 1000.0):
        sub = start_subscriber(endpoint)
        costs = paced(link.put_pose, rate_hz, args.seconds)
        lat = stop_subscriber(sub)
        print(f"{rate_hz:6.0f}Hz {len(costs):6d} {len(lat):6d} {us(pct(costs, 50))} {us(pct(costs, 99))} "
              f"{us(max(costs))} {us(pct(lat, 50))} {us(pct(lat, 99))} {us(max(lat))}")
    print("\nstalled subscriber (sleeps 50 ms per pose), 40000 puts at full speed:")
    block = session.declare_publisher("ipecd/bench/pose", encoding=zenoh.Encoding.APPLICATION_JSON,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
    for name, put in (("DROP (ipecd)", link.put_pose), ("BLOCK", block.put)):
        sub = start_subscriber(endpoint, stall_s=0.05)
        texts = [payload(seq) for seq in range(40_000)]
        costs = []
        t0 = time.perf_counter()
        for text in texts:
            t = time.perf_counter()
            put(text)
            costs.append(time.perf_counter() - t)
        total = time.perf_counter() - t0
        received = len(stop_subscriber(sub))
        print(f"  {name:13s} total {total:6.2f} s  mean {us(statistics.mean(costs))} us  p99 {us(pct(costs, 99))} us"
              f"  max {max(costs) * 1e3:8.1f} ms  received {received}")
    block.undeclare()
    link.close()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
