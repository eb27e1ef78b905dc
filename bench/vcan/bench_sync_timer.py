"""Who keeps the SYNC schedule, measured on a real SocketCAN bus: the daemon's loop or the kernel.

    python bench/vcan/bench_sync_timer.py [--iface vcan0] [--rates 50,100] [--seconds 30] [--short]

It needs a SocketCAN interface that is up (vcan or real CAN), so it is not in `bench/run`. Where the
host has none, in the VM that tests/vm/run-vcan-tests boots (docs/sync-timer.md has the command):
there Python runs ~6x slower than on the host, so its CPU figures compare the two timers with each
other, not with the host's targets.

For each rate and each `sync.timer` (daemon, kernel), four processes: bench/support/responder.py
answers every SYNC at once, the daemon (`ipecd --config`, the SYNC master) runs, a Zenoh subscriber
process (bench_live's) stamps each pose on arrival, and this process reads the bus as the daemon
does, with the kernel's receive stamp of every frame. Over the window:
- the SYNC interval, one SYNC to the next: p50, p99, max;
- missed slots: slots of the nominal schedule, over the span from the first SYNC to the last, that
  have no SYNC (slots - SYNCs). The daemon's loop keeps a fixed grid and skips a slot it woke too
  late for: for it this is the slots skipped. The kernel's timer skips none, but re-arms from each
  expiry (no grid): a stall, or a timer still slow before the daemon has tuned it, delays every SYNC
  after it, and for it this count is the rate's shortfall over the span (0.3 s of stall at 100 Hz:
  29), not SYNCs it failed to send. `late`: SYNCs half a period or more after the slot before
  them, i.e. intervals of 1.5 periods or more beyond those the missed slots explain (a SYNC late
  and the next on time is one late SYNC, no missed slot);
- complete samples: SYNCs followed by all three answers on the bus, against rate x window;
- latency: the pose's arrival at the subscriber - the bus stamp of the last node frame of its
  sample (both CLOCK_REALTIME of one machine), p50, p99, p99.9, max, as bench_live measures it on
  udp_multicast;
- the daemon's CPU (% of one core) and its loop thread's wake-ups per sample;
- `behind`: how many times the daemon warned, within the window, that it was behind the bus (its
  poses leaving a median of more than two periods, and 10 ms, after their frames; docs/status.md),
  from its log; the warnings of the whole run go to stderr.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # bench_live and bench_timer (python -P drops it)

import bench_live  # noqa: E402
import bench_timer  # noqa: E402

from ipecd.bus import open_bus  # noqa: E402
from ipecd.config import Can  # noqa: E402
from ipecd.protocol import Codec, SyncFrame  # noqa: E402
from ipecd.rx import SocketReader  # noqa: E402

TIMERS = ("daemon", "kernel")
START_TIMEOUT_S = 120.0  # the VM starts Python processes in tens of seconds
WARMUP_S = 5.0  # the daemon tunes the kernel's interval once a second: a few seconds to settle


@dataclass
class Run:
    rate_hz: float
    timer: str
    window_s: float
    intervals_us: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    syncs: int = 0
    missed_slots: int = 0
    late: int = 0
    complete: int = 0
    daemon_cpu: float = 0.0
    wakeups: int = 0
    steal_ms: float = 0.0
    behind_warnings: int = 0
    poses: int = 0  # the window's poses received (their SYNC sent inside it)
    missing: int = 0  # the window's samples with no pose (bench_live.window_poses)
    untimed: dict[str, int] = field(default_factory=dict)  # poses with no latency, by why (bench_live.untimed)
    problem: str | None = None

    @property
    def expected(self) -> int:
        return round(self.rate_hz * self.window_s)

    @property
    def achieved_hz(self) -> float:
        """SYNCs per second over the window, from the first SYNC's stamp to the last's."""
        return 1e6 * len(self.intervals_us) / sum(self.intervals_us) if self.intervals_us else float("nan")


def read_bus(channel: str, seconds: float) -> list[tuple[float, object]]:
    """(kernel receive stamp, decoded frame) of every protocol frame on `channel` over `seconds`, read
    as the daemon reads: a python-can socketcan bus with the protocol's kernel filters, through ipecd.rx."""
    can_cfg = Can(interface="socketcan", channel=channel)
    codec, bus = Codec(can_cfg.ids, 14), open_bus(can_cfg, can_cfg.ids)
    reader = SocketReader(bus, "socketcan")
    frames: list[tuple[float, object]] = []
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            frames.extend((frame.timestamp, codec.decode(frame)) for frame in reader.read(0.05, 256))
    finally:
        reader.close()
        bus.shutdown()
    return frames


def schedule_gaps(syncs: list[float], period_s: float) -> tuple[int, int]:
    """(missed slots, late SYNCs) of SYNC stamps against a schedule of `period_s`, as the docstring says."""
    if len(syncs) < 2:
        return 0, 0
    missed = max(0, round((syncs[-1] - syncs[0]) / period_s) + 1 - len(syncs))
    long_intervals = sum(b - a >= 1.5 * period_s for a, b in itertools.pairwise(syncs))
    return missed, max(0, long_intervals - missed)


def measure(run: Run, frames: list[tuple[float, object]], poses: list[tuple[float, int, float]],
            window: tuple[float, float]) -> None:
    """The schedule, the complete samples and the latency, from what the bus carried over the window and
    what the subscriber got: (arrival, seq, stamp) per pose, of which only the poses whose SYNC was sent
    within `window` (wall clock) count, as in bench_live: the window's samples with no pose are missing,
    and its poses with no latency are counted by why. A pose is the sample of the SYNC with its counter
    (seq mod 256) whose bus stamp is nearest its own stamp, within 64 periods."""
    period_s = 1.0 / run.rate_hz
    syncs = [stamp for stamp, f in frames if isinstance(f, SyncFrame)]
    run.syncs = len(syncs)
    run.intervals_us = sorted(1e6 * (b - a) for a, b in itertools.pairwise(syncs))
    run.missed_slots, run.late = schedule_gaps(syncs, period_s)
    samples = bench_live.bus_samples(frames)
    run.complete = sum(len(answers) == 3 for group in samples.values() for _, answers in group)
    inside, samples_of_window, run.problem = bench_live.window_poses(poses, *window)
    run.poses = len(inside)
    run.missing = samples_of_window - len({seq for _, seq, _ in inside})
    on_bus = complete = 0
    for arrival, seq, stamp in inside:
        near = bench_live.nearest_sync(samples, seq, stamp, period_s)
        on_bus += near is not None
        # a pose that left before its sample's last frame was estimated without it (the frame came
        # after the answer window: the responder fell behind): no latency, as in bench_live
        if near is not None and len(near[1]) == 3:
            complete += 1
            if (last := max(near[1].values())) <= arrival:
                run.latency_ms.append(1e3 * (arrival - last))
    run.latency_ms.sort()
    run.untimed = bench_live.untimed(run.poses, on_bus, complete, len(run.latency_ms))


def behind_warnings(log_text: str, window: tuple[float, float], label: str) -> int:
    """The daemon's "behind the bus" warnings stamped within `window` (wall clock); all of them to stderr."""
    within = 0
    for line in log_text.splitlines():
        if "behind the bus:" in line:
            print(f"bench_sync_timer ({label}): the daemon said: {line}", file=sys.stderr)
            stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()  # local time
            within += window[0] <= stamp <= window[1]
    return within


def one_run(rate_hz: float, timer: str, window_s: float, channel: str, tmp: Path) -> Run:
    run = Run(rate_hz, timer, window_s)
    cfg = tmp / f"{timer}-{rate_hz:g}.yaml"
    endpoint = f"tcp/127.0.0.1:{bench_live._free_tcp_port()}"
    cfg.write_text(f"name: syncbench\ncan: {{interface: socketcan, channel: {channel}}}\n"
                   f"sync: {{rate_hz: {rate_hz:g}, timer: {timer}}}\n"
                   f"zenoh: {{mode: peer, multicast_scouting: false, listen: ['{endpoint}']}}\n", encoding="utf-8")
    procs: dict[str, subprocess.Popen[bytes]] = {}
    poses_file = tmp / f"{timer}-{rate_hz:g}.poses.json"
    try:
        daemon_log = tmp / f"{timer}-{rate_hz:g}.daemon.err"
        with (tmp / f"{timer}-{rate_hz:g}.err").open("w") as err, daemon_log.open("w") as daemon_err:
            procs["subscriber"] = subprocess.Popen([sys.executable, "-P", bench_live.__file__, "--subscriber", endpoint,
                                                    "ipecd/syncbench", str(poses_file)],
                                                   stdout=subprocess.DEVNULL, stderr=err)
            procs["nodes"] = subprocess.Popen([sys.executable, "-P", str(bench_live.RESPONDER), "--config", str(cfg)],
                                              stdout=subprocess.DEVNULL, stderr=err)
            procs["daemon"] = subprocess.Popen([sys.executable, "-P", "-m", "ipecd", "--log-level", "warning",
                                                "--config", str(cfg)], stdout=subprocess.DEVNULL,
                                               stderr=daemon_err)
            deadline = time.monotonic() + START_TIMEOUT_S
            while not any(isinstance(f, SyncFrame) for _, f in read_bus(channel, 0.5)):
                if time.monotonic() > deadline or procs["daemon"].poll() is not None:
                    daemon_err.flush()
                    said = daemon_log.read_text().strip().splitlines()[-1:] or ["nothing"]
                    raise SystemExit(f"bench_sync_timer: no SYNC on {channel} from the daemon ({timer}); "
                                     f"it said: {said[0]}")
            time.sleep(WARMUP_S)
            pid = procs["daemon"].pid
            cpu0, wake0, steal0, t0 = sum(bench_live.proc_cpu_s(pid)), bench_live.wakeups(pid), \
                bench_timer.steal_s(), time.monotonic()
            start = time.time()
            window = (start, start + window_s)
            frames = read_bus(channel, window_s)
            elapsed = time.monotonic() - t0
            run.daemon_cpu = 100.0 * (sum(bench_live.proc_cpu_s(pid)) - cpu0) / elapsed
            run.wakeups = bench_live.wakeups(pid) - wake0
            run.steal_ms = 1e3 * (bench_timer.steal_s() - steal0)
            time.sleep(max(0.2, 10.0 / rate_hz))  # poses after the window: its last edge's losses are counted
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    if not poses_file.exists():
        raise SystemExit(f"bench_sync_timer: the subscriber process wrote no poses ({timer}, {rate_hz:g} Hz)")
    measure(run, frames, [tuple(p) for p in json.loads(poses_file.read_text())["poses"]], window)
    run.behind_warnings = behind_warnings(daemon_log.read_text(), window, f"{timer}, {rate_hz:g} Hz")
    return run


def print_table(runs: list[Run], channel: str) -> None:
    print(f"SYNC schedule on {channel} (socketcan), the daemon as SYNC master: CPython "
          f"{platform.python_version()}, {os.cpu_count()} cores, kernel {platform.release()}, load average "
          f"{os.getloadavg()[0]:.2f}; bus read by a raw socket with kernel stamps")
    print(f"{'rate Hz':>8} {'timer':>7} {'window s':>9} {'SYNCs':>7} {'SYNC Hz':>9} {'missed':>7} {'late':>5} "
          f"{'interval p50':>13} "
          f"{'p99':>7} {'max us':>8} {'complete':>15} {'missing':>7} {'timed of poses':>16} "
          f"{'latency p50':>12} {'p99':>6} {'p99.9':>6} "
          f"{'max ms':>7} {'daemon CPU':>11} {'wakes/sample':>13} {'stole ms':>9} {'behind':>7}")
    for r in runs:
        iv, lat = r.intervals_us or [float("nan")], r.latency_ms or [float("nan")]
        print(f"{r.rate_hz:8g} {r.timer:>7} {r.window_s:9.1f} {r.syncs:7d} {r.achieved_hz:9.2f} "
              f"{r.missed_slots:7d} {r.late:5d} {bench_live._percentile(iv, 0.5):13.0f} "
              f"{bench_live._percentile(iv, 0.99):7.0f} {iv[-1]:8.0f} "
              f"{r.complete:7d} of {r.expected:5d} {r.missing:7d} {len(r.latency_ms):6d} of {r.poses:6d} "
              f"{bench_live._percentile(lat, 0.5):12.2f} "
              f"{bench_live._percentile(lat, 0.99):6.2f} {bench_live._percentile(lat, 0.999):6.2f} {lat[-1]:7.2f} "
              f"{r.daemon_cpu:10.1f}% "
              f"{r.wakeups / max(1, r.syncs):13.2f} {r.steal_ms:9.0f} {r.behind_warnings:7d}"
              + (f"  ! {r.problem}" if r.problem else ""))
        if any(r.untimed.values()):
            print(f"{'':8} untimed: " + ", ".join(f"{n} {why}" for why, n in r.untimed.items() if n))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iface", default=os.environ.get("IPECD_TEST_CAN", "vcan0"), help="SocketCAN interface")
    parser.add_argument("--rates", default="50,100", help="SYNC rates, Hz, comma-separated (default 50,100)")
    parser.add_argument("--seconds", type=float, default=30.0, help="window per run (default 30; --short: 3)")
    parser.add_argument("--short", action="store_true", help="one rate, a few seconds per timer (CI)")
    args = parser.parse_args(argv)
    if not Path("/sys/class/net", args.iface).exists():
        print(f"bench_sync_timer: no SocketCAN interface {args.iface} here; run it where one is up, or in the "
              f"VM (docs/sync-timer.md)", file=sys.stderr)
        return 2
    rates = [50.0] if args.short else [float(r) for r in args.rates.split(",")]
    seconds = 3.0 if args.short else args.seconds
    with tempfile.TemporaryDirectory(prefix="ipecd-syncbench-") as tmp:
        runs = [one_run(rate, timer, seconds, args.iface, Path(tmp)) for rate in rates for timer in TIMERS]
    print_table(runs, args.iface)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
