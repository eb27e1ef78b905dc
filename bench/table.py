"""Every figure of issue 7 in one run, as the README's performance table (markdown on stdout).

    python bench/table.py [--minutes M] [--seconds S] [--short]

One process runs, one after the other on the same machine: replay throughput (bench_replay.py's
contenders over its 310 620-frame log), the estimator step (bench_estimator.py), a 100 Hz sample
from its parts and the same work compiled with mypyc (bench_cold.py, bench_compiled.py), the bare 1 kHz
timer (bench_timer.py: what the machine lets any program keep), live latency, lost samples and CPU
at 100 Hz and 1 kHz under default scheduling and under SCHED_FIFO 10 (what the systemd units set),
where the loop thread's CPU goes at 100 Hz (bench_live.py --breakdown), the same live runs under
fifo with the emulator as SYNC master and the daemon following, the capacity sweeps (bench_live.py's,
nodes by bench/support/responder.py) and the RSS of the daemon at 1 kHz over M minutes (default 10).
About 23 minutes; `--short` takes ~2 and exists so that CI can run it. Each
row says which bench file and part measured it, so a single figure can be re-run alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benches (python -P drops it)

import bench_cold  # noqa: E402
import bench_compiled  # noqa: E402
import bench_estimator  # noqa: E402
import bench_live  # noqa: E402
import bench_replay  # noqa: E402
import bench_timer  # noqa: E402

RATES_MASTER = [500.0, 1000.0, 1500.0, 2000.0, 3000.0]
RATES_FOLLOWER = [2000.0, 3000.0, 4000.0, 4500.0, 5000.0]


def revision(repo: Path = Path(__file__).resolve().parent.parent) -> str:
    """The commit measured: `git rev-parse --short HEAD`, "dirty" if the tree has changes, "unknown" outside git."""
    import subprocess

    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        changed = subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True, text=True,
                                 check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{head} dirty" if changed else head


def yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def replay_rows(short: bool) -> list[list[str]]:
    scenario, repeat = bench_replay.SHORT if short else bench_replay.FULL
    best, _poses = bench_replay.contest(bench_replay.make_log(scenario, repeat), 1 if short else 3)
    frames = best["LogReader loop"][0]
    rate = {label: n / cpu for label, (n, cpu, _wall) in best.items()}
    base, replay, naive = rate["LogReader loop"], rate["ipecd replay (+ JSON out)"], rate["naive (cantools, dicts)"]
    cmd = "`python bench/bench_replay.py`"
    return [
        [f"replay: `ipecd replay` pipeline, in-process, start-up excluded, {frames:,} frames",
         f"{replay:,.0f} frames/CPU-s ({1e6 / replay:.1f} µs/frame)", "", "", cmd],
        ["replay: bare `for msg in can.LogReader(path)`", f"{base:,.0f} frames/CPU-s ({1e6 / base:.1f} µs/frame)",
         "", "", cmd],
        ["replay: naive pipeline (`db.decode_message`, dicts)", f"{naive:,.0f} frames/CPU-s", "", "", cmd],
        ["replay / LogReader", f"{replay / base:.3f}", f">= {bench_replay.REPLAY_TARGET:g}",
         yes(replay / base >= bench_replay.REPLAY_TARGET), cmd],
        ["replay / naive", f"{replay / naive:.2f}", "> 1", yes(replay > naive), cmd],
    ]


def estimator_rows(short: bool) -> list[list[str]]:
    from ipecd import config
    from ipecd.world import WorldSim, load_scenario

    cfg = config.load()
    samples = [s for s, _ in WorldSim(load_scenario("random-50m", cfg), cfg)]
    repeat = 1 if short else 5
    ipec = bench_estimator._step_us(cfg, "ipec", samples, repeat)
    dr = bench_estimator._step_us(cfg, "dead-reckoning", samples, repeat)
    cmd = "`python bench/bench_estimator.py --no-accuracy`"
    target = bench_live.TARGETS["ipec_step_us"]
    return [["`ipec` step", f"{ipec:.1f} µs CPU", f"<= {target:g} µs", yes(ipec <= target), cmd],
            ["`dead-reckoning` step", f"{dr:.1f} µs CPU", "", "", cmd]]


def cold_rows(short: bool) -> list[list[str]]:
    """What a 100 Hz sample is made of, each part paced 10 ms as the live loop paces it; and the same
    per-sample work compiled with mypyc, beside the interpreted one, in the same minutes."""
    wake, work, send, put = bench_cold.hundred_hz_sample_us(*((0.5, 50) if short else (5.0, 500)))
    total = 2 * wake + work + send + put
    share = bench_live.TARGETS["cpu_100"]
    budget = share / 100 * 1e6 / 100  # µs of a 100 Hz sample's 10 ms
    interpreted, compiled, _built_s = bench_compiled.compare(short)
    cold, warm = "a sample's work, paced 10 ms", "a sample's work, paced 1 ms"
    return [["a 100 Hz sample from its parts, CPU: 2 wake-ups + ipecd's work + SYNC send + pose put",
             f"2 x {wake:.0f} + {work:.0f} + {send:.0f} + {put:.0f} = {total:.0f} µs ({total / 100:.1f} % of a "
             f"core); without ipecd's work {total - work:.0f} µs", f"<= {budget:g} µs ({share:g} %)",
             yes(total <= budget),
             "`python bench/bench_cold.py`"],
            ["ipecd's work per sample compiled with mypyc (same poses): paced 10 ms / 1 ms; `ipec` step",
             f"{interpreted[cold]:.0f} -> {compiled[cold]:.0f} µs / {interpreted[warm]:.0f} -> "
             f"{compiled[warm]:.0f} µs; {interpreted['ipec step']:.1f} -> {compiled['ipec step']:.1f} µs", "", "",
             "`python bench/bench_compiled.py`"]]


def _lat(r: bench_live.RunResult) -> str:
    lat = r.latency_ms
    if not lat:
        return f"no latency: {r.problem}"
    p = bench_live._percentile
    return (f"p50 {p(lat, 0.5):.2f}, p99 {p(lat, 0.99):.2f}, p99.9 {p(lat, 0.999):.2f}, max {lat[-1]:.2f} ms "
            f"({bench_live.timed(r)})")


def timer_rows(seconds: float) -> list[list[str]]:
    """The bare 1 kHz timer under SCHED_FIFO 10, in a child process (this one keeps its scheduling)."""
    import subprocess

    out = subprocess.run([sys.executable, bench_timer.__file__, "--priority", "fifo", "--seconds", f"{seconds:g}"],
                         capture_output=True, text=True, check=True).stdout
    slots, missed, p50, p99, p999, late_max, _cpu, stolen = bench_timer.parse_row(out)
    return [[f"bare 1 kHz timer, no ipecd, fifo, {seconds:g} s: missed slots (the machine's floor)",
             f"{missed} of {int(slots):,}; lateness p50 {p50}, p99 {p99}, p99.9 {p999}, max {late_max} µs; "
             f"the host stole {stolen} ms", "", "", "`python bench/bench_timer.py --priority fifo`"]]


def _cpu_row(r: bench_live.RunResult, label: str, target: float | None, cmd: str) -> list[str]:
    cpu = r.cpu.get("daemon", float("nan"))
    return [label, f"{cpu:.1f} % of a core (RSS {r.rss_mb.get('daemon', float('nan')):.1f} MB; loop thread woke "
            f"{r.wakeups / max(1, r.expected):.2f} times per sample)",
            f"<= {target:g} %" if target else "", yes(cpu <= target) if target else "", cmd]


def breakdown_rows(seconds: float, tmp: Path) -> list[list[str]]:
    """Where the loop thread's CPU goes at 100 Hz as SYNC master under fifo: the profile behind the 100 Hz row."""
    profile = tmp / "breakdown-100.json"
    r = bench_live.live_run(100.0, seconds, tmp, profile_to=profile, priority="fifo", profiler="parts")
    b = bench_live.Breakdown.read(profile)
    label = f"the loop thread's CPU at 100 Hz by part, fifo, {seconds:g} s (its own probe included)"
    cmd = f"`python bench/bench_live.py --breakdown 100 --seconds {seconds:g} --priority fifo`"
    if b is None:
        return [[label, f"no breakdown: {r.problem or 'the daemon wrote none'}", "", "", cmd]]
    parts = ", ".join(f"{name} {b.us(part):.0f}" for name, part in (
        ("the SYNC", "SYNC"), ("its send", "send"), ("reading frames, waits included", "read frames (waits included)"),
        ("the estimator step", "estimator step"), ("the pose JSON", "pose JSON"), ("the Zenoh put", "Zenoh put"),
        ("the hold's sleep", "the hold's sleep"), ("housekeeping", "housekeeping")))
    return [[label, f"{b.cpu_us:.0f} µs per sample ({b.share:.1f} % of a core); of it {parts}; the probe "
             f"~{b.probe_calls * b.probe_call_us:.0f} µs warm", "", "", cmd]]


def follower_rows(seconds: float, tmp: Path) -> list[list[str]]:
    """The same live runs with the emulator as SYNC master: what the daemon does without its own timer."""
    rows: list[list[str]] = []
    cmd = "`python bench/bench_live.py --parts latency --priority fifo --latency-master nodes`"
    for rate in (100.0, 1000.0):
        r = bench_live.live_run(rate, seconds, tmp, priority="fifo", daemon_syncs=False)
        rows += [
            [f"daemon following the emulator's SYNC, {rate:g} Hz, fifo: lost samples over {seconds:g} s "
             "(missing/incomplete)",
             f"{r.lost} of {r.slots:,} SYNC slots ({r.missing}/{r.incomplete}){r.missing_why}; latency " + _lat(r),
             "", "", cmd],
            _cpu_row(r, f"daemon CPU following, {rate:g} Hz, fifo", None, cmd),
        ]
    return rows


def live_rows(seconds: float, tmp: Path) -> list[list[str]]:
    rows: list[list[str]] = []
    p99_max = bench_live.TARGETS["p99_ms_1k"]
    for priority in ("fifo", "default"):
        cmd = f"`python bench/bench_live.py --parts latency{' --priority fifo' if priority == 'fifo' else ''}`"
        r100, r1k = (bench_live.live_run(rate, seconds, tmp, priority=priority, probe=True) for rate in (100.0, 1000.0))
        p99 = bench_live._percentile(r1k.latency_ms, 0.99) if r1k.latency_ms else float("inf")
        rows += [
            [f"latency 100 Hz, last node frame -> subscriber, {priority}", _lat(r100), "", "", cmd],
            [f"latency 1 kHz, {priority}", _lat(r1k), f"p99 <= {p99_max:g} ms", yes(p99 <= p99_max), cmd],
            [f"lost samples 1 kHz over {seconds:g} s, {priority} "
             "(missing/incomplete/missed SYNC slots/failed SYNC sends)",
             f"{r1k.lost} of {r1k.slots:,} SYNC slots {r1k.split}; a bare timer alongside missed {r1k.probe_missed} of "
             f"{r1k.probe_slots:,} slots; the host stole {r1k.steal_ms:.0f} ms of vCPU time meanwhile; delivered "
             f"{r1k.delivered_hz:,.0f} Hz", f"0, >= {100 * bench_live.SUSTAINED_SHARE:g} % of 1 kHz delivered",
             yes(r1k.kept_up), cmd],
            [f"lost samples 100 Hz, {priority}", f"{r100.lost} of {r100.slots:,} SYNC slots", "", "", cmd],
        ]
        for r, target in ((r100, bench_live.TARGETS["cpu_100"]), (r1k, bench_live.TARGETS["cpu_1k"])):
            rows.append(_cpu_row(r, f"daemon CPU {r.rate_hz:g} Hz over {seconds:g} s, {priority}", target, cmd))
    return rows


def capacity_rows(seconds: float, tmp: Path, short: bool) -> list[list[str]]:
    rows: list[list[str]] = []
    target = bench_live.TARGETS["capacity_fps"]
    sweeps = ((False, RATES_FOLLOWER[:1]), (True, RATES_MASTER[:1])) if short else \
        ((False, RATES_FOLLOWER), (True, RATES_MASTER))
    for daemon_syncs, rates in sweeps:
        runs = bench_live.capacity(rates, seconds, tmp, "fifo", daemon_syncs)
        cap = bench_live.capacity_of(runs)
        first_lost = next((r for r in runs if not r.kept_up), None)
        lost = (f"; {first_lost.rate_hz:g} Hz delivered {first_lost.delivered_hz:,.0f} Hz, lost {first_lost.lost} "
                f"{first_lost.split}" if first_lost else "")
        who = "daemon as SYNC master" if daemon_syncs else "daemon following the nodes' SYNC"
        sweep = ",".join(f"{r:g}" for r in rates)
        cmd = f"`python bench/bench_live.py --parts capacity --priority fifo --capacity-master " \
              f"{'daemon' if daemon_syncs else 'nodes'} --seconds {seconds:g} --rates {sweep}`"
        share = f"{100 * bench_live.SUSTAINED_SHARE:g} %"
        rows.append([f"capacity, {who}, fifo: highest sustained rate (zero loss, >= {share} delivered, every "
                     f"lower rate too) over {seconds:g} s windows",
                     f"{bench_live.nominal_text(cap, rates)} nominal, {cap.delivered_hz:,.0f} Hz delivered = "
                     f"{cap.fps:,.0f} frames/s = "
                     f"{cap.x_8_byte_frames:.2f} x a saturated 1 Mbit/s bus in 8-byte frames; "
                     f"{cap.x_protocol_samples:.2f} x one in this protocol's samples "
                     f"({bench_live.BUS_BITS_PER_S / bench_live.wire_bits_per_sample():,.0f} samples/s){lost}",
                     f">= {target:,} frames/s", yes(cap.fps >= target), cmd])
    return rows


def memory_rows(minutes: float, tmp: Path) -> list[list[str]]:
    r = bench_live.live_run(1000.0, 60.0 * minutes, tmp, rss_every_s=max(1.0, 6.0 * minutes), priority="fifo",
                            nodes="responder")
    if not r.rss_trace or r.problem:
        return [["daemon RSS over the long run", f"failed: {r.problem}", "", "**no**", ""]]
    first, last = r.rss_trace[0][1], r.rss_trace[-1][1]
    peak = max(mb for _, mb in r.rss_trace)
    drift = bench_live.rss_drift(r.rss_trace)
    flat, small = bench_live.TARGETS["rss_drift"], bench_live.TARGETS["rss_mb"]
    cmd = f"`python bench/bench_live.py --parts memory --minutes {minutes:g} --priority fifo`"
    return [[f"daemon RSS at 1 kHz, {minutes:g} min", f"{first:.1f} MB after warm-up -> {last:.1f} MB at the end "
             f"({100 * (last - first) / first:+.1f} %), peak {peak:.1f} MB, largest departure from the first "
             f"{100 * drift:.1f} % over {len(r.rss_trace)} samples; lost {r.lost} of {r.slots:,} SYNC slots",
             f"flat within {100 * flat:g} %, < {small:g} MB", yes(drift <= flat and peak < small), cmd]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="seconds instead of minutes (CI)")
    parser.add_argument("--seconds", type=float, help="latency window per rate (default 60; 2 with --short)")
    parser.add_argument("--minutes", type=float, help="the memory run (default 10; 0.1 with --short)")
    args = parser.parse_args(argv)
    seconds = args.seconds or (2.0 if args.short else 60.0)
    minutes = args.minutes or (0.1 if args.short else 10.0)
    sweep_s = min(seconds, 10.0)
    t0 = time.monotonic()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load0 = os.getloadavg()[0]
    rows: list[list[Any]] = []
    rows += replay_rows(args.short)
    rows += estimator_rows(args.short)
    rows += cold_rows(args.short)
    with tempfile.TemporaryDirectory(prefix="ipecd-bench-table-") as tmp_name:
        tmp = Path(tmp_name)
        rows += timer_rows(seconds)
        rows += live_rows(seconds, tmp)
        rows += breakdown_rows(min(seconds, 30.0), tmp)
        rows += follower_rows(seconds, tmp)
        rows += capacity_rows(sweep_s, tmp, args.short)
        rows += memory_rows(minutes, tmp)
    print(f"One run of `python bench/table.py` at commit {revision()}, {started}, "
          f"{(time.monotonic() - t0) / 60:.0f} min: CPython "
          f"{platform.python_version()}, {os.cpu_count()} cores ({platform.machine()}), Linux {platform.release()}; "
          f"load average {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; live figures on "
          "python-can udp_multicast between processes of this host.")
    print()
    print("| figure | measured | target | met | command |")
    print("|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
