"""The live receive path: python-can's `bus.recv()` against `ipecd.rx`, CPU per frame, on udp_multicast.

    python bench/bench_rx.py [--short] [--frames N]

One process opens three python-can udp_multicast buses on a group of its own: a sender, one read by
`bus.recv(0)` until empty, one read by `ipecd.rx.reader_for(bus).read(0, 16)` until empty. The sender
queues N ROBOT_WHEELS frames (both receivers get every one: the kernel buffers them, 4 MiB each), then
each receiver drains its socket; the CPU time of each drain divided by N is its cost per frame.
Repeated, best kept. vcan (socketcan) is measured by the same code in the VM's suite, not here.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import time
import zlib


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="one small round (CI)")
    parser.add_argument("--frames", type=int, default=3000, help="frames per round (default 3000)")
    args = parser.parse_args(argv)
    rounds, n = (1, 500) if args.short else (5, args.frames)

    import can

    from ipecd import config
    from ipecd.core.types import WheelReading
    from ipecd.protocol import Codec
    from ipecd.rx import enlarge_receive_buffer, reader_for

    digest = zlib.crc32(f"bench-rx-{os.getpid()}".encode())
    group = f"239.{(digest >> 16) & 0xFF}.{(digest >> 8) & 0xFF}.{max(digest & 0xFF, 1)}"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    kwargs = {"interface": "udp_multicast", "channel": group, "port": port}
    msg = Codec(config.CanIds()).encode_wheels("robot", WheelReading(123456, 654321, 0), 7)
    with can.Bus(**kwargs) as tx, can.Bus(**kwargs) as slow_bus, can.Bus(**kwargs) as fast_bus:
        enlarge_receive_buffer(slow_bus)
        reader = reader_for(fast_bus, "udp_multicast")  # enlarges its own
        best_slow = best_fast = float("inf")
        try:
            for _ in range(rounds):
                for _ in range(n):
                    tx.send(msg)
                time.sleep(0.05)
                c0 = time.process_time()
                got_slow = 0
                while slow_bus.recv(0) is not None:
                    got_slow += 1
                c1 = time.process_time()
                got_fast = 0
                while frames := reader.read(0.0, 16):
                    got_fast += len(frames)
                c2 = time.process_time()
                if got_slow != n or got_fast != n:
                    raise SystemExit(f"bench_rx: frames lost in the kernel ({got_slow}, {got_fast} of {n})")
                best_slow, best_fast = min(best_slow, (c1 - c0) / n), min(best_fast, (c2 - c1) / n)
        finally:
            reader.close()
    print(f"receive path on udp_multicast: CPython {platform.python_version()}, {os.cpu_count()} cores; "
          f"{n} frames per round, best of {rounds}, CPU time")
    print(f"  python-can bus.recv(0)             {1e6 * best_slow:6.2f} us per frame")
    print(f"  ipecd.rx SocketReader.read(0, 16)  {1e6 * best_fast:6.2f} us per frame   "
          f"({best_slow / best_fast:.1f}x faster)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
