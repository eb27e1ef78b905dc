"""A light stand-in for the three encoder nodes, for the capacity sweep of bench/bench_live.py.

    python bench/support/responder.py --config FILE.yaml [--sync]   (the daemon's configuration: bus, IDs, geometry)

It answers every SYNC at once with ROBOT_WHEELS, TRAILER_WHEELS and JOINT_ANGLE carrying that SYNC's
counter, for a robot and trailer driving straight at SPEED_MPS with the hitch at zero: real protocol
v1 frames through ipecd's Codec and python-can's bus, as `ipecd emulate` sends them, but without the
world model. Why a stand-in: `ipecd emulate` simulates the world (bumps, systematic errors, the
towed-link kinematics) at ~300 µs of CPU per sample, so above ~2 kHz on two cores the emulator, not
the daemon, would be what runs out. The daemon's cost per sample does not depend on the path
driven (the estimator does the same work on a straight line as on a curve).

`--sync`: it is also the SYNC master, at `sync.rate_hz` on a k x period grid, each SYNC followed at
once by its three answers, and the daemon follows (`sync.produce: false`). Unlike the daemon, it
does not skip the slots it was late for: it sends them all, in a burst. That is wrong for a node
(two latches in a row) and right for a load generator: every sample of the nominal rate reaches
the daemon, and what the sweep measures is whether the daemon keeps up with all of them.

SIGTERM or SIGINT stops it; it prints `{"responder": {"syncs": N, "answers": M}}` on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

SPEED_MPS = 0.5
COUNTS_MODULUS = 1 << 24


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="the daemon's configuration file")
    parser.add_argument("--sync", action="store_true", help="produce the SYNC too (the daemon follows)")
    args = parser.parse_args(argv)

    import can

    from ipecd import config, signals
    from ipecd.bus import open_bus
    from ipecd.core.types import JointReading, WheelReading
    from ipecd.protocol import Codec
    from ipecd.rx import reader_for

    cfg = config.load(args.config)
    codec = Codec(cfg.can.ids, cfg.joint.bits)
    bus = open_bus(cfg.can, cfg.can.ids)
    reader = reader_for(bus, cfg.can.interface)
    stop = threading.Event()
    signals.handle({signal.SIGTERM: stop.set, signal.SIGINT: stop.set})
    m_per_count = {node: 2 * math.pi * c.wheel_radius_m / c.ticks_per_rev
                   for node, c in (("robot", cfg.robot), ("trailer", cfg.trailer))}
    joint = JointReading(int(cfg.joint.zero) % (1 << cfg.joint.bits), 0)
    period_s = 1.0 / cfg.sync.rate_hz
    syncs = answers = 0

    def answer(counter: int) -> None:
        travel_m = syncs * SPEED_MPS * period_s
        for node in ("robot", "trailer"):
            ticks = round(travel_m / m_per_count[node]) % COUNTS_MODULUS
            bus.send(codec.encode_wheels(node, WheelReading(ticks, ticks, 0), counter))
        bus.send(codec.encode_joint(joint, counter))

    print("responding", file=sys.stderr, flush=True)
    try:
        if args.sync:
            start = time.monotonic()
            while not stop.is_set():
                wait = start + syncs * period_s - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                while start + syncs * period_s <= time.monotonic() and not stop.is_set():  # late: catch up
                    bus.send(codec.encode_sync(syncs % 256))
                    answer(syncs % 256)
                    syncs += 1
                    answers += 3
                reader.read(0.0, 1 << 16)  # our own echoes (udp_multicast loops them back): not kept
        while not stop.is_set():
            for frame in reader.read(0.05, 64):
                if frame.arbitration_id != cfg.can.ids.sync or frame.is_error_frame or len(frame.data) != 1:
                    continue
                answer(frame.data[0])
                syncs += 1
                answers += 3
    except (OSError, can.CanError) as exc:
        print(f"responder: bus failed: {exc}", file=sys.stderr)
    finally:
        reader.close()
        bus.shutdown()
        print(json.dumps({"responder": {"syncs": syncs, "answers": answers}}), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
