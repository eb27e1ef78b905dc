"""How fast the emulator produces a run, and how steady its SYNC schedule is in real time.

    python bench/bench_emulator.py

Prints frames per second as fast as possible (speed 0) on a `virtual` bus with and without a candump
log being written, and, at 100 Hz and 1 kHz in real time, the SYNC send times' deviation from the
k * period schedule as a second virtual bus receives them (p50, p99, max).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling bench_timer (python -P drops the dir)

import bench_timer  # noqa: E402


def fast(cfg, scenario, record: bool) -> tuple[int, float]:
    import can

    from ipecd.emulator import Emulator

    with tempfile.TemporaryDirectory() as tmp, can.Bus(interface="virtual", channel="bench-fast") as bus:
        logger = can.Logger(str(Path(tmp) / "run.log")) if record else None
        t0 = time.perf_counter()
        summary = Emulator(cfg, scenario, bus, produce_sync=True, speed=0, recorder=logger).run(threading.Event())
        seconds = time.perf_counter() - t0
        if logger is not None:
            logger.stop()
    return sum(summary.frames_by_kind.values()), seconds


def schedule(cfg, scenario, rate_hz: float, seconds: float) -> list[float]:
    """Deviation (s) of each received SYNC's arrival from start + k * period."""
    import dataclasses

    import can

    from ipecd.emulator import Emulator

    scenario = dataclasses.replace(scenario, rate_hz=rate_hz)
    stop = threading.Event()
    arrivals: list[float] = []
    with can.Bus(interface="virtual", channel="bench-rt") as bus, \
            can.Bus(interface="virtual", channel="bench-rt") as rx:
        emulator = Emulator(cfg, scenario, bus, produce_sync=True, speed=1.0, loop=True)
        worker = threading.Thread(target=emulator.run, args=(stop,))
        worker.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = rx.recv(0.1)
            if msg is not None and msg.arbitration_id == cfg.can.ids.sync:
                arrivals.append(time.monotonic())
        stop.set()
        worker.join()
    period = 1.0 / rate_hz
    start = arrivals[0]
    return [a - (start + k * period) for k, a in enumerate(arrivals)]


def main() -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    from ipecd import config
    from ipecd.world import load_scenario

    cfg = config.load()
    scenario = load_scenario("paper-square", cfg)
    print("as fast as possible, paper-square (virtual bus, no reader):")
    for record in (False, True):
        frames, seconds = fast(cfg, scenario, record)
        label = "with a candump -L log" if record else "no log"
        print(f"  {label:22s} {frames} frames in {seconds:.3f} s = {frames / seconds:,.0f} frames/s")
    print("real time, SYNC arrival vs k * period (another virtual bus reading):")
    for rate_hz, seconds in ((100.0, 3.0), (1000.0, 3.0)):
        dev = sorted(abs(d) for d in schedule(cfg, scenario, rate_hz, seconds))
        print(f"  {rate_hz:6.0f} Hz: {len(dev)} SYNCs, |deviation| p50 {statistics.median(dev) * 1e6:.0f} us, "
              f"p99 {bench_timer.percentile(dev, 0.99) * 1e6:.0f} us, max {dev[-1] * 1e6:.0f} us")


if __name__ == "__main__":
    main()
