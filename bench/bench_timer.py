"""What this machine's scheduler gives any program: a bare periodic timer, none of ipecd's work, no I/O.

    python bench/bench_timer.py [--rate HZ] [--seconds S] [--priority default|fifo] [--spin] [--short]

The daemon as SYNC master wakes at k x period (a monotonic schedule) and misses a slot when it wakes
a whole period or more after it. This loop does exactly that and nothing else: `select()` with a
timeout up to the next k x period, then the daemon's own slot arithmetic (`ipecd.sync_timing`,
`SyncSchedule`). What it misses is what the machine takes away, not what ipecd costs: a lower
bound for the live daemon's missed slots in the same conditions. Also printed: the wake-up lateness
percentiles and the vCPU time the host stole from this VM during the window (/proc/stat).

`--spin` polls the clock instead of sleeping (a whole core burnt): what is still missed then is
time the vCPU did not run at all. Spin with the default scheduling: under SCHED_FIFO the kernel's
RT throttling (`/proc/sys/kernel/sched_rt_runtime_us`, 950 ms in every second by default) stops a
spinning task for 50 ms a second, which would be counted as missed slots.

Nothing here asserts: tests/test_bench_short.py runs `--short` and checks only that it ran.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import select
import time
from dataclasses import dataclass, field
from pathlib import Path

from ipecd.sync_timing import SyncSchedule

CLK_TCK = os.sysconf("SC_CLK_TCK")


def steal_s() -> float:
    """CPU time stolen from this VM by its host so far, all vCPUs (/proc/stat, the 8th cpu field)."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()
    return int(fields[8]) / CLK_TCK if len(fields) > 8 else 0.0


def percentile(ordered: list[float], q: float) -> float:
    """The nearest-rank percentile of sorted values: the smallest value with at least q of them at or below
    it. The one rule of every bench (bench_live, bench_emulator, bench/vcan/bench_sync_timer)."""
    if not ordered:
        return float("nan")
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered) - 1e-9) - 1))]


@dataclass
class TimerResult:
    rate_hz: float
    seconds: float
    slots: int = 0
    missed_slots: int = 0
    late_us: list[float] = field(default_factory=list)  # per wake-up: wake time - its slot's time
    steal_ms: float = 0.0
    cpu_pct: float = 0.0

    def percentile(self, q: float) -> float:
        return percentile(sorted(self.late_us), q)


def run(rate_hz: float, seconds: float, spin: bool = False) -> TimerResult:
    """One window of the bare loop in this thread (its scheduling is the caller's); `spin`: never sleep."""
    result = TimerResult(rate_hz, seconds)
    schedule = SyncSchedule(1.0 / rate_hz)  # the daemon's own
    steal0, cpu0 = steal_s(), time.thread_time()
    start = time.monotonic()
    schedule.start = start
    while (now := time.monotonic()) - start < seconds:
        due = schedule.due_at()
        assert due is not None  # started above
        if now < due:
            if not spin:
                select.select((), (), (), due - now)
            continue
        schedule.take(now)
        result.late_us.append(1e6 * (now - due))
    result.slots, result.missed_slots = schedule.k, schedule.missed_slots
    result.steal_ms = 1e3 * (steal_s() - steal0)
    result.cpu_pct = 100.0 * (time.thread_time() - cpu0) / seconds
    return result


def set_priority(priority: str) -> None:
    if priority == "fifo":
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))  # what the systemd units set


def line(r: TimerResult) -> str:
    return (f"{r.rate_hz:8g} {r.seconds:8.1f} {r.slots:7d} {r.missed_slots:7d} "
            + " ".join(f"{r.percentile(q):7.0f}" for q in (0.5, 0.99, 0.999))
            + f" {max(r.late_us, default=float('nan')):7.0f} {r.cpu_pct:6.1f}% {r.steal_ms:8.0f}")


def parse_row(out: str) -> list[str]:
    """The figures of the last row this bench printed (`line`): slots, missed, the four lateness
    percentiles in µs, CPU and stolen ms, for the benches that run it in a child process."""
    return out.splitlines()[-1].split()[2:]


HEADER = (f"{'rate Hz':>8} {'window s':>8} {'slots':>7} {'missed':>7} {'p50 µs':>7} {'p99':>7} {'p99.9':>7} "
          f"{'max':>7} {'CPU':>7} {'stolen ms':>8}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz (default 1000)")
    parser.add_argument("--seconds", type=float, help="window (default 60; 2 with --short)")
    parser.add_argument("--priority", choices=("default", "fifo"), default="default",
                        help="SCHED_FIFO 10 as the systemd units set (needs root), or the default")
    parser.add_argument("--spin", action="store_true", help="poll the clock instead of sleeping (burns a core)")
    parser.add_argument("--short", action="store_true", help="a couple of seconds (CI)")
    args = parser.parse_args(argv)
    seconds = args.seconds or (2.0 if args.short else 60.0)
    set_priority(args.priority)
    policy = "fifo" if os.sched_getscheduler(0) == os.SCHED_FIFO else "default"  # chrt may have set it
    spinning = ", spinning" if args.spin else ""
    print(f"bare timer: CPython {platform.python_version()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; scheduling {policy}{spinning}; lateness of each wake-up after its slot")
    print(HEADER)
    print(line(run(args.rate, seconds, args.spin)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
