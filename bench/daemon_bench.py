"""Figures for the daemon: loop latency, SYNC schedule jitter, replay throughput, stop time.

    python bench/daemon_bench.py [--rate-hz 100] [--seconds 5]

The daemon runs in this process and produces SYNC at --rate-hz on a udp_multicast bus; the three
encoder nodes answer from a separate process (as on a real bus, they do not share the daemon's GIL)
and time the SYNCs they see; poses go to a Zenoh peer session. Prints:
- frame -> publish processing latency p50/p99 (the daemon's own measure, `latency_ms`),
- the SYNC period as the nodes see it: mean, standard deviation, offset from the ideal schedule,
  missed slots (the schedule is start + k * period; a late loop skips, never bursts),
- the time from stop() to run() returning (SIGTERM's path: drain, flush, save, final status, close),
- replay throughput of the same pipeline over a synthetic candump log (frames/s).
Numbers depend on the machine and its load (print `uptime` beside them); nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from pathlib import Path


def nodes_child(group: str, port: int, seconds: float, rate_hz: float) -> None:
    """The encoder nodes' process: answer every SYNC, then print the SYNC arrival statistics."""
    import can

    from ipecd import config
    from ipecd.core.types import JointReading, WheelReading
    from ipecd.protocol import Codec, SyncFrame

    codec = Codec(config.CanIds(), 14)
    bus = can.Bus(interface="udp_multicast", channel=group, port=port)
    arrivals: list[float] = []
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id != 0x080:
                continue
            arrivals.append(time.monotonic())
            frame = codec.decode(msg)
            assert isinstance(frame, SyncFrame)
            ticks = (len(arrivals) * 100) % 2**24
            for node in ("robot", "trailer"):
                bus.send(codec.encode_wheels(node, WheelReading(ticks, ticks), frame.counter))
            bus.send(codec.encode_joint(JointReading(0), frame.counter))
    finally:
        bus.shutdown()
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    if len(gaps) > 2:
        period = 1.0 / rate_hz  # the daemon's nominal period: no drift means no trend in these offsets
        offsets = [(t - arrivals[0]) - round((t - arrivals[0]) / period) * period for t in arrivals]
        print(f"  SYNC period at the nodes ({len(arrivals)} SYNCs): mean {statistics.mean(gaps) * 1e3:.4f} ms, "
              f"sd {statistics.pstdev(gaps) * 1e3:.4f} ms, max {max(gaps) * 1e3:.3f} ms; offset from the "
              f"schedule {min(offsets) * 1e3:+.3f} .. {max(offsets) * 1e3:+.3f} ms", flush=True)


def live(rate_hz: float, seconds: float) -> None:
    import random
    import subprocess
    import sys

    from ipecd import config
    from ipecd.daemon import Daemon

    group = f"239.77.{random.randrange(1, 255)}.{random.randrange(1, 255)}"
    port = random.randrange(40000, 60000)
    cfg = config.from_mapping({"can": {"interface": "udp_multicast", "channel": group},
                               "sync": {"rate_hz": rate_hz},
                               "zenoh": {"mode": "peer", "listen": ["tcp/127.0.0.1:0"], "multicast_scouting": False}})
    child = subprocess.Popen([sys.executable, __file__, "--nodes-child", group, str(port), str(seconds + 1.5),
                              str(rate_hz)])
    time.sleep(1.0)  # the child's bus is open
    import os

    os.environ["CAN_CONFIG"] = f'{{"port": {port}}}'
    daemon = Daemon(cfg)
    runner = threading.Thread(target=daemon.run)
    runner.start()
    time.sleep(seconds)
    status = daemon.status()
    t0 = time.monotonic()
    daemon.stop()
    runner.join()
    stop_s = time.monotonic() - t0
    lat = status["latency_ms"]
    print(f"live, {rate_hz:g} Hz for {seconds:g} s: {status['samples']} samples, {status['poses']} poses, "
          f"{status['counter_gaps']} counter gaps, {status['sync']['missed_slots']} missed SYNC slots, "
          f"incomplete {status['incomplete']}")
    print(f"  frame->publish latency: p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms (n={lat['n']})")
    print(f"  stop() -> run() returned: {stop_s * 1e3:.1f} ms", flush=True)
    child.wait(30)


def replay_throughput(samples: int) -> None:
    import can

    from ipecd import config
    from ipecd.cli.replay import replay
    from ipecd.core import make_estimator
    from ipecd.core.types import JointReading, WheelReading
    from ipecd.pipeline import Pipeline
    from ipecd.protocol import Codec

    cfg = config.Config()
    codec = Codec(cfg.can.ids, cfg.joint.bits)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.log"
        with can.Logger(str(path)) as logger:
            for k in range(samples):
                t = 1.0 + k * 0.01
                for msg in (codec.encode_sync(k % 256),
                            codec.encode_wheels("robot", WheelReading(k * 90 % 2**24, k * 110 % 2**24), k % 256),
                            codec.encode_wheels("trailer", WheelReading(k * 95 % 2**24, k * 105 % 2**24), k % 256),
                            codec.encode_joint(JointReading(100), k % 256)):
                    msg.timestamp = t
                    logger.on_message_received(msg)
        for method in ("dead-reckoning", "ipec"):
            pipeline = Pipeline(codec, make_estimator(cfg, method=method))
            reader = can.LogReader(str(path))
            with open(Path(tmp) / "out.jsonl", "w") as out:
                t0 = time.perf_counter()
                frames, poses = replay(reader, pipeline, out)
                dt = time.perf_counter() - t0
            reader.stop()
            print(f"replay {method}: {frames} frames, {poses} poses in {dt:.2f} s: {frames / dt:,.0f} frames/s "
                  f"({poses / dt:,.0f} samples/s, {dt / poses * 1e6:.1f} us per sample incl. log parsing)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--replay-samples", type=int, default=20000)
    parser.add_argument("--nodes-child", nargs=4, metavar=("GROUP", "PORT", "SECONDS", "RATE"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.nodes_child:
        nodes_child(args.nodes_child[0], int(args.nodes_child[1]), float(args.nodes_child[2]),
                    float(args.nodes_child[3]))
        return
    live(args.rate_hz, args.seconds)
    replay_throughput(args.replay_samples)


if __name__ == "__main__":
    main()
