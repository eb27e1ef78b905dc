"""Why a sample costs more CPU at 100 Hz than at 1 kHz: the cost of waking up, and of cold caches.

    python bench/bench_cold.py [--short]

Two measurements in this one process, CPU time of its thread:
1. An empty wake-up: `select()` with a timeout up to the next k x period, nothing else, at 100 Hz
   and 1 kHz: what the kernel and the VM charge for leaving idle and coming back.
2. The daemon's per-sample work (4 frames of the paper-square log through the Pipeline, the
   estimate, the pose JSON line; no I/O) back to back, then paced with a sleep of 1 ms and 10 ms
   between samples, as the live loop is: the same instructions, found by the CPU in caches that
   the sleep (and any neighbour) has cooled.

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
from pathlib import Path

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
    groups: list[list[object]] = []
    for frame in candump_log.frames(path):
        if frame.arbitration_id == cfg.can.ids.sync or not groups:
            groups.append([])
        groups[-1].append(frame)
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg))
    cpu = 0.0
    for group in groups[:samples]:
        if pace_s:
            time.sleep(pace_s)
        c0 = time.thread_time()
        for frame in group:
            for est in pipeline.on_frame(frame):
                pose.dumps(pose.estimate_message(est))
        cpu += time.thread_time() - c0
    return 1e6 * cpu / min(samples, len(groups))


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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
