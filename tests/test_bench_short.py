"""Every benchmark's short form runs and prints its table, so that none can rot unnoticed.

Only loose safety bounds are asserted (a figure ten times off its target still passes): the
benchmarks print figures, and a timed assertion on a shared machine would flake. Each bench runs
through `bench/run --short NAME`, the same command CI and the docs use.
"""

from __future__ import annotations

import functools
import importlib
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
BENCHES = sorted(p.name for p in BENCH.glob("*.py"))


@functools.cache  # each bench runs once per session, however many tests read its table
def run_short(name: str, timeout_s: float = 300) -> str:
    done = subprocess.run(["bash", str(BENCH / "run"), "--short", name], capture_output=True, text=True,
                          timeout=timeout_s, env={**os.environ, "PYTHON": sys.executable})
    assert done.returncode == 0, f"bench/run --short {name} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def test_every_bench_is_found() -> None:
    assert {"bench_replay.py", "bench_live.py"} <= set(BENCHES)


@pytest.mark.parametrize("name", BENCHES)
def test_short_form_runs_and_prints_a_table(name: str) -> None:
    out = run_short(name)
    lines = [ln for ln in out.splitlines() if ln.strip() and not ln.startswith("===")]
    assert len(lines) >= 3, f"{name} printed no table:\n{out}"


def test_replay_bench_replay_is_not_absurdly_slow() -> None:
    out = run_short("bench_replay.py")
    number = r"\s+([\d.,]+)"
    row = re.search(r"^ipecd replay \(\+ JSON out\)" + 5 * number + r"  \(in-process, start-up excluded\)$", out, re.M)
    assert row, out
    assert float(row.group(5)) > 0.1, f"replay below 0.1 x the bare LogReader loop:\n{out}"


def test_live_bench_gets_poses_through_three_processes() -> None:
    out = run_short("bench_live.py")
    row = re.search(r"^\s+100\s+[\d.]+\s+(\d+)\s+([\d.]+)\s+([\d.]+)", out, re.M)
    assert row, out
    poses, p50_ms = int(row.group(1)), float(row.group(2))
    assert poses >= 100, f"2 s at 100 Hz should give ~200 poses:\n{out}"  # loose: a loaded machine loses some
    assert 0.0 < p50_ms < 100.0, out
    assert "! " not in out, out
    assert re.search(r"^capacity:", out, re.M) and re.search(r"^memory: daemon", out, re.M), out


def test_bare_timer_bench_counts_every_slot_of_its_window() -> None:
    out = run_short("bench_timer.py")
    row = re.search(r"^\s+1000\s+([\d.]+)\s+(\d+)\s+(\d+)\s", out, re.M)
    assert row, out
    seconds, slots, missed = float(row.group(1)), int(row.group(2)), int(row.group(3))
    assert abs(slots - 1000 * seconds) <= 2 and 0 <= missed < slots, out  # the slots are the clock's, met or missed


def test_the_one_run_table_has_every_figure_of_issue_7() -> None:
    out = run_short("table.py")
    rows = [ln for ln in out.splitlines() if ln.startswith("| ") and not ln.startswith("| figure")]
    for figure in ("replay / LogReader", "replay / naive", "`ipec` step", "`dead-reckoning` step",
                   "latency 100 Hz", "latency 1 kHz", "lost samples 1 kHz", "daemon CPU 100 Hz",
                   "daemon CPU 1000 Hz", "capacity, daemon as SYNC master", "capacity, daemon following",
                   "daemon RSS at 1 kHz", "bare 1 kHz timer", "daemon following the emulator's SYNC, 1000 Hz",
                   "daemon CPU following, 100 Hz", "a 100 Hz sample from its parts", "compiled with mypyc",
                   "the loop thread's CPU at 100 Hz by part"):
        assert any(figure in row for row in rows), f"no {figure!r} row:\n{out}"
    assert all(row.count("|") == 6 and "`python bench/" in row for row in rows), out


def test_live_bench_breaks_the_loop_thread_down_per_part_of_a_sample() -> None:
    """`--breakdown` is an option of bench_live rather than its short form: run on its own, 2 s."""
    done = subprocess.run([sys.executable, "-P", str(BENCH / "bench_live.py"), "--breakdown", "100", "--seconds", "2"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    total = re.search(r"CPU time per part: (\d+) µs per sample in all, [\d.]+ % of a core, over (\d+) samples", out)
    assert total and int(total.group(2)) >= 100, out
    rows: dict[str, tuple[float, float, float, int]] = {}
    for m in re.finditer(r"^\s*([\d.]+)\s+(-?[\d.]+)\s+([\d.]+)  (\s*\S.*)$", out, re.M):
        # a part's first line: one named again lower down is that part outside the tree above it (a pose the
        # shutdown published, 0.01 calls a sample), not the per-sample one
        rows.setdefault(m.group(4).strip(), (float(m.group(1)), float(m.group(2)), float(m.group(3)),
                                             len(m.group(4)) - len(m.group(4).lstrip())))
    for part in ("loop pass", "SYNC", "send", "open the sample", "a frame", "estimator step", "publish",
                 "pose JSON", "Zenoh put", "read frames (waits included)"):
        assert part in rows, f"no {part!r}:\n{out}"
    # one SYNC sent and one pose put per sample, the send under the SYNC under a pass of the loop
    assert 0.8 <= rows["send"][2] <= 1.25 and 0.8 <= rows["Zenoh put"][2] <= 1.25, out
    assert rows["send"][3] > rows["SYNC"][3] > rows["loop pass"][3], out
    assert rows["loop pass"][0] <= int(total.group(1)) + 1, out  # a part of the thread, not more than it


def test_live_bench_profiles_the_daemon_loop_under_nice() -> None:
    """`--profile` (cProfile of the loop thread) and `--priority nice`, not in any short form: 2 s on their own."""
    done = subprocess.run([sys.executable, "-P", str(BENCH / "bench_live.py"), "--profile", "100", "--seconds", "2",
                           "--priority", "nice"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    total = re.search(r"daemon main thread, cProfile timed by its CPU time: ([\d.]+) CPU s in the window", out)
    assert total and float(total.group(1)) > 0, out
    shares = [(float(m.group(1)), m.group(2)) for m in re.finditer(r"^\s*([\d.]+)% +[\d.]+% +\d+  (.+)$", out, re.M)]
    assert len(shares) >= 10 and sum(share for share, _ in shares) <= 100.5, out
    assert any("(ipecd/" in where for _, where in shares), out  # the daemon's own functions, not only the profiler's


def test_a_process_that_does_not_stop_shows_where_it_is_stuck(tmp_path: Path) -> None:
    """bench_live's shutdown: a process that ignores SIGTERM is named, with the Python stack it wrote."""
    bench_live = _bench("bench_live")
    err = tmp_path / "stuck.err"
    script = ("import signal, sys, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('up', flush=True)\n"
              "def stuck_here():\n    time.sleep(60)\nstuck_here()\n")
    with err.open("w") as stderr:
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=stderr, text=True,
                                env={**os.environ, "PYTHONFAULTHANDLER": "1"})
        try:
            assert proc.stdout is not None and proc.stdout.readline() == "up\n"
            proc.terminate()
            with pytest.raises(RuntimeError, match=r"the stuck one .* did not exit within 0.5 s of SIGTERM") as caught:
                bench_live.wait_exit(proc, "stuck one", 0.5, err)
        finally:
            proc.kill()
            proc.wait()
    assert "in stuck_here" in str(caught.value)


def _bench(name: str, folder: Path = BENCH) -> Any:
    """A benchmark module, imported as its pure functions are tested (its folder is no package)."""
    sys.path.insert(0, str(folder))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(folder))


def _status(stamp: float, missed: int = 0, send_failed: int = 0) -> tuple[float, dict]:
    return stamp + 0.01, {"stamp": stamp, "sampler": {"samples": 0, "complete": 0}, "empty_samples": 0,
                          "counter_gaps": 0, "sync": {"missed_slots": missed, "send_failed": send_failed}}


def test_live_bench_counts_the_daemons_losses_over_all_of_its_window() -> None:
    """A slot missed in the window's first or last second, between a status and the window's end, is lost."""
    bench_live = _bench("bench_live")
    t0, t1 = 100.0, 104.0
    sub = {"poses": [(t0 + k / 100 + 0.001, k, t0 + k / 100) for k in range(-1, 401)],
           "statuses": [_status(99.6), _status(100.6, missed=1), _status(103.6, missed=1),
                        _status(104.2, missed=2, send_failed=1)]}
    result = bench_live.RunResult(100.0, 4.0)
    bench_live._analyse(result, sub, {}, t0, t1)
    assert (result.missed_slots, result.send_failed, result.lost, result.problem) == (2, 1, 3, None)


def test_capacity_is_the_highest_rate_below_which_every_rate_kept_up() -> None:
    bench_live = _bench("bench_live")

    def run(rate_hz: float, delivered_share: float = 1.0, missing: int = 0):
        return bench_live.RunResult(rate_hz, 10.0, delivered_hz=delivered_share * rate_hz, missing=missing)

    # a clean window above a lossy one, or one whose SYNC fell behind the nominal rate, is not capacity
    assert bench_live.sustained([run(500), run(1000, missing=3), run(1500)]).rate_hz == 500
    assert bench_live.sustained([run(500), run(1000, delivered_share=0.95), run(1500)]).rate_hz == 500
    assert bench_live.sustained([run(500), run(1000, delivered_share=0.995)]).rate_hz == 1000
    assert bench_live.sustained([run(500, missing=1), run(1000)]) is None


def test_a_can_frame_is_counted_bit_for_bit_as_the_wire_carries_it() -> None:
    bench_live = _bench("bench_live")
    ascii_bits = [int(b) for ch in b"123456789" for b in format(ch, "08b")]
    assert bench_live.crc15(ascii_bits) == 0x059E  # CRC-15/CAN's check value
    assert bench_live.stuff_bits([0] * 4) == 0 and bench_live.stuff_bits([0] * 5) == 1
    assert bench_live.stuff_bits([0] * 9) == 1 and bench_live.stuff_bits([0] * 10) == 2
    assert bench_live.stuff_bits([0] * 5 + [1] * 4) == 2  # the stuff bit (a 1) starts the run of ones
    for can_id, data in ((0x181, bytes(8)), (0x181, b"\xff" * 8), (0x555, bytes(range(8)))):
        assert 111 <= bench_live.can_frame_bits(can_id, data) <= 135
    assert 55 <= bench_live.can_frame_bits(0x80, b"\x2a") <= 65


def test_live_bench_matches_a_pose_to_its_sync_on_the_bus_whatever_the_daemon_heard_first() -> None:
    """The daemon, following, heard its first SYNC 300 after the tap's: its seq is the tap's count - 256."""
    bench_live = _bench("bench_live")
    answers = {"robot": 0.0005, "trailer": 0.0008, "joint": 0.001}
    tap: dict[int, list] = {}
    for k in range(600):
        tap.setdefault(k % 256, []).append((0.01 * k, {node: 0.01 * k + dt for node, dt in answers.items()}))
    sub = {"poses": [(0.01 * k + 0.003, k - 256, 0.01 * k + 0.0001) for k in range(299, 601)],
           "statuses": [_status(2.9), _status(6.1)]}
    result = bench_live.RunResult(100.0, 3.0)
    bench_live._analyse(result, sub, tap, 3.0, 6.0)
    assert result.unmatched == 0 and len(result.latency_ms) == 300, result
    assert all(abs(v - 2.0) < 1e-6 for v in result.latency_ms), result.latency_ms[:3]


def test_live_bench_keeps_the_latency_of_a_pose_whose_send_was_preempted() -> None:
    """As SYNC master the daemon stamps a sample after its send returns: 0.6 ms after the SYNC went at
    1 kHz is such a pose, the latest and the one the tail is about; 300 periods off is another turn."""
    bench_live = _bench("bench_live")
    tap = {0: [(10.0, {})], 1: [(10.001, {})]}
    assert bench_live.nearest_sync(tap, 256, 10.0006, 0.001) == (10.0, {})
    assert bench_live.nearest_sync(tap, 257, 10.001 + 0.3, 0.001) is None


def test_live_bench_does_not_call_a_run_with_a_problem_lossless(capsys: pytest.CaptureFixture[str]) -> None:
    bench_live = _bench("bench_live")
    runs = [bench_live.RunResult(rate, 2.0, latency_ms=[0.5], cpu={"daemon": 1.0}) for rate in (100.0, 1000.0)]
    runs[1].problem = "no status of the daemon after the window"
    bench_live.print_targets(*runs)
    assert "1 kHz zero loss and >= 99 % delivered: not judged (no status of the daemon after the window)" \
        in capsys.readouterr().out


def test_live_bench_calls_a_window_that_delivered_too_few_samples_not_lossless(
        capsys: pytest.CaptureFixture[str]) -> None:
    bench_live = _bench("bench_live")
    runs = [bench_live.RunResult(rate, 2.0, latency_ms=[0.5], cpu={"daemon": 1.0}, delivered_hz=0.9 * rate)
            for rate in (100.0, 1000.0)]
    bench_live.print_targets(*runs)
    assert "1 kHz zero loss and >= 99 % delivered: NOT met" in capsys.readouterr().out


def test_live_bench_counts_the_poses_lost_at_the_edges_of_its_window() -> None:
    """100 Hz over [100, 104): the first and last 0.3 s of poses never came; the poses either side of the
    window did. The 60 missing are lost, not a shorter run of seqs with none missing."""
    bench_live = _bench("bench_live")
    t0, t1 = 100.0, 104.0
    kept = [k for k in range(-5, 405) if not (0 <= k < 30 or 370 <= k < 400)]
    sub = {"poses": [(t0 + k / 100 + 0.001, k, t0 + k / 100) for k in kept],
           "statuses": [_status(99.6), _status(104.2)]}
    result = bench_live.RunResult(100.0, 4.0)
    bench_live._analyse(result, sub, {}, t0, t1)
    assert (result.expected, result.missing, result.lost, result.problem) == (400, 60, 60, None), result
    assert not result.kept_up


def test_live_bench_without_a_pose_after_its_window_does_not_judge_its_losses() -> None:
    bench_live = _bench("bench_live")
    t0, t1 = 100.0, 104.0
    sub = {"poses": [(t0 + k / 100 + 0.001, k, t0 + k / 100) for k in range(-5, 370)],
           "statuses": [_status(99.6), _status(104.2)]}
    result = bench_live.RunResult(100.0, 4.0)
    bench_live._analyse(result, sub, {}, t0, t1)
    assert result.problem and "after the window" in result.problem and not result.kept_up


def test_sync_timer_bench_tells_a_late_sync_from_a_missed_slot() -> None:
    """bench/vcan/bench_sync_timer.py needs a SocketCAN bus to run; its count of the schedule does not."""
    bench_sync_timer = _bench("bench_sync_timer", BENCH / "vcan")
    period = 0.010
    assert bench_sync_timer.schedule_gaps([0.0, 0.010, 0.026, 0.030, 0.040], period) == (0, 1)  # one sent late
    assert bench_sync_timer.schedule_gaps([0.0, 0.010, 0.030, 0.040], period) == (1, 0)  # one slot with no SYNC
    assert bench_sync_timer.schedule_gaps([0.0, 0.0101, 0.0199, 0.0302], period) == (0, 0)


def test_replay_bench_makes_its_log_again_when_the_world_or_the_config_changes(tmp_path: Path) -> None:
    bench_replay = _bench("bench_replay")
    for name, text in (("ipecd/world/kinematics.py", "A = 1\n"), ("ipecd/protocol.py", "B = 2\n"),
                       ("config/ipecd.yaml", "sync: {rate_hz: 100}\n")):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    before = bench_replay.sources(tmp_path)
    for name in ("ipecd/world/kinematics.py", "ipecd/protocol.py", "config/ipecd.yaml"):
        (tmp_path / name).write_text((tmp_path / name).read_text() + "# changed\n")
        assert bench_replay.sources(tmp_path) != before, name
        before = bench_replay.sources(tmp_path)


def test_live_bench_counts_lost_samples_out_of_the_windows_sync_slots() -> None:
    """A skipped slot does not advance the seq: 19 lost over 60 s at 1 kHz are of 60 000 slots, not 59 981."""
    bench_live = _bench("bench_live")
    r = bench_live.RunResult(1000.0, 60.0, expected=59_981, missed_slots=19)
    assert r.slots == 60_000


def test_live_bench_counts_the_poses_it_could_not_time_and_why() -> None:
    """Of 10 poses at 100 Hz: one with no SYNC on the tap, one with two answers there, one that arrived
    before its last answer. 7 of 10 timed, each reason counted, the tap's drops said."""
    bench_live = _bench("bench_live")
    answers = {"robot": 0.0005, "trailer": 0.0008, "joint": 0.001}
    tap: dict[int, list] = {}
    for k in range(12):
        if k == 3:
            continue  # no SYNC on the tap
        got = {n: dt for n, dt in answers.items() if not (k == 5 and n == "joint")}
        tap.setdefault(k, []).append((1.0 + 0.01 * k, {n: 1.0 + 0.01 * k + dt for n, dt in got.items()}))
    sub = {"poses": [(1.0 + 0.01 * k + (0.0009 if k == 7 else 0.003), k, 1.0 + 0.01 * k + 0.0001) for k in range(12)],
           "statuses": [_status(0.9), _status(1.2)]}
    result = bench_live.RunResult(100.0, 0.1)
    result.tap_dropped = 2
    bench_live._analyse(result, sub, tap, 1.01, 1.11)
    assert result.poses == 10 and len(result.latency_ms) == 7, result
    assert result.untimed == {"no SYNC of its counter on the tap": 1, "fewer than three answers on the tap": 1,
                              "arrived before its last answer": 1}
    text = bench_live.timed(result)
    assert text.startswith("7 of 10 poses timed (1 no SYNC") and "2 datagrams dropped" in text, text


def test_live_bench_memory_is_flat_only_if_every_sample_of_the_trace_is() -> None:
    """A spike of 10 % in the middle of the run is not flat within 5 %, though the ends agree."""
    bench_live = _bench("bench_live")
    trace = [(0.0, 50.0), (60.0, 55.0), (120.0, 50.5)]
    assert abs(bench_live.rss_drift(trace) - 0.10) < 1e-9


def test_replay_contest_refuses_a_contender_that_skipped_frames_or_wrote_other_poses(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """bench_replay.contest is what bench_replay and table.py both measure with: its checks are theirs."""
    bench_replay = _bench("bench_replay")

    def contender(frames: int, pose: str):
        def make(_path: Path, out: Path):
            def run() -> int:
                out.write_text(pose + "\n")
                return frames
            return run
        return make

    def race(naive_frames: int, naive_pose: str) -> None:
        monkeypatch.setattr(bench_replay, "CONTENDERS", [
            ("LogReader loop", contender(10, "{}")), ("ipecd replay (+ JSON out)", contender(10, '{"x": 1}')),
            ("naive (cantools, dicts)", contender(naive_frames, naive_pose))])
        bench_replay.contest(tmp_path / "log", 1)

    race(10, '{"x": 1}')
    with pytest.raises(RuntimeError, match="not the same"):
        race(10, '{"x": 2}')
    with pytest.raises(RuntimeError, match="naive .* saw 9 frames, the log has 10"):
        race(9, '{"x": 1}')


def test_table_names_the_commit_it_measured(tmp_path: Path) -> None:
    table = _bench("table")
    assert re.fullmatch(r"[0-9a-f]{4,40}( dirty)?", table.revision()), table.revision()
    assert table.revision(tmp_path) == "unknown"


def test_capacity_at_the_top_of_the_sweep_is_a_floor() -> None:
    bench_live = _bench("bench_live")
    assert bench_live.rate_limit_hz() == 5000
    cap = bench_live.Capacity(5000.0, 4990.0)
    assert bench_live.nominal_text(cap, [2000.0, 5000.0]) == ">= 5000 Hz (the sweep's top and sync.rate_hz's limit)"
    assert bench_live.nominal_text(bench_live.Capacity(3000.0, 3000.0), [500.0, 3000.0]) == \
        ">= 3000 Hz (the sweep's top)"
    assert bench_live.nominal_text(bench_live.Capacity(1500.0, 1500.0), [500.0, 1500.0, 2000.0]) == "1500 Hz"


def test_sync_timer_bench_counts_only_the_windows_poses_and_the_ones_it_lost_or_could_not_time() -> None:
    """50 Hz over [10, 11): poses before and after the window do not count; of the window's 50 samples
    two have no pose (one at its edge), one pose has two answers on the bus, one came before its last."""
    bench_sync_timer = _bench("bench_sync_timer", BENCH / "vcan")
    from ipecd.protocol import NodeFrame, SyncFrame

    frames: list = []
    for k in range(50):
        t = 10.0 + 0.02 * k
        frames.append((t, SyncFrame(k % 256)))
        frames += [(t + 0.001 * (i + 1), NodeFrame(node, k % 256, None))
                   for i, node in enumerate(("robot", "trailer", "joint")) if not (k == 7 and node == "joint")]
    poses = [(10.0 + 0.02 * k + (0.002 if k == 9 else 0.005), k, 10.0 + 0.02 * k + 0.0001)
             for k in range(-3, 53) if k not in (0, 20)]
    run = bench_sync_timer.Run(50.0, "daemon", 1.0)
    bench_sync_timer.measure(run, frames, poses, (10.0, 11.0))
    assert (run.poses, run.missing, run.problem) == (48, 2, None), run
    assert run.untimed == {"no SYNC of its counter on the tap": 0, "fewer than three answers on the tap": 1,
                           "arrived before its last answer": 1}
    assert len(run.latency_ms) == 46 and abs(run.latency_ms[0] - 2.0) < 1e-6, run.latency_ms[:3]


def test_every_bench_takes_percentiles_by_nearest_rank() -> None:
    bench_timer, bench_live = _bench("bench_timer"), _bench("bench_live")
    values = [float(v) for v in range(1, 11)]
    assert [bench_timer.percentile(values, q) for q in (0.14, 0.5, 0.99, 1.0)] == [2.0, 5.0, 10.0, 10.0]
    assert bench_live._percentile is bench_timer.percentile
    assert bench_timer.TimerResult(1000.0, 1.0, late_us=values[::-1]).percentile(0.5) == 5.0


def test_estimator_bench_sweeps_corners_with_two_faults() -> None:
    """bench_estimator --corners (docs/estimator.md's figures of review AA's sweep): both wheels, the worst cases."""
    out = run_short("bench_estimator.py")
    assert len(re.findall(r"^  (left|right) +wheel lost: \d+ corners, sum +[\d.]+ cm", out, re.M)) == 2, out
    assert len(re.findall(r"^ +[\d.]+ +[\d.]+ +-?\d+  (left|right) +[\d.]+$", out, re.M)) == 5, out
