"""`ipecd emulate` as a user runs it: a separate process, its log read by cantools, signals, determinism."""

from __future__ import annotations

import importlib.util
import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from ipecd import resources

IPECD = [sys.executable, "-m", "ipecd"]
LOG_LINE = re.compile(r"^\((\d+\.\d{6})\) vcan0 ([0-9A-F]{3}|[0-9A-F]{8})#(R|[0-9A-F]*) [RT]$")


def emulate(*args: str, timeout: float = 120, **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*IPECD, "emulate", *args], capture_output=True, text=True, timeout=timeout, check=False,
                          **kwargs)


def summary_of(stderr: str) -> dict[str, object]:
    (line,) = [ln for ln in stderr.splitlines() if ln.startswith('{"emulate"')]
    return json.loads(line)["emulate"]


def test_paper_square_on_virtual_records_a_log_that_cantools_decodes(tmp_path: Path) -> None:
    log, truth = tmp_path / "run.log", tmp_path / "truth.jsonl"
    done = emulate("--interface", "virtual", "--sync", "--scenario", "paper-square", "--record", str(log),
                   "--truth", str(truth), "--no-zenoh")
    assert done.returncode == 0, done.stderr
    summary = summary_of(done.stderr)
    n = summary["steps"]
    assert summary["ended"] == "scenario_end" and summary["syncs"] == n and summary["truths"] == n
    lines = log.read_text().splitlines()
    assert len(lines) == 4 * n
    assert all(LOG_LINE.match(ln) for ln in lines)
    truths = [json.loads(ln) for ln in truth.read_text().splitlines()]
    assert [t["seq"] for t in truths] == list(range(n))
    assert truths[0]["method"] == "truth" and truths[-1]["stamp"] == pytest.approx((n - 1) / 100)
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(resources.dbc_path())],
                             input=log.read_text(), capture_output=True, text=True, timeout=120, check=False)
    assert decoded.returncode == 0, decoded.stderr
    out = decoded.stdout
    assert (out.count("SYNC("), out.count("ROBOT_WHEELS("), out.count("TRAILER_WHEELS("),
            out.count("JOINT_ANGLE(")) == (n, n, n, n)
    assert "Unknown frame" not in out

    poses_path = tmp_path / "poses.jsonl"
    replayed = subprocess.run([*IPECD, "replay", str(log), "--output", str(poses_path)], capture_output=True,
                              text=True, timeout=120, check=False)
    assert replayed.returncode == 0, replayed.stderr
    poses = [json.loads(ln) for ln in poses_path.read_text().splitlines()]
    assert [p["seq"] for p in poses] == list(range(n))  # every sample, in order, numbered as the truth
    assert [p["stamp"] for p in poses] == [t["stamp"] for t in truths]  # exactly: truth and pose join by stamp
    final, true = poses[-1]["robot"], truths[-1]["robot"]
    error_m = math.hypot(final["x"] - true["x"], final["y"] - true["y"])
    print(f"paper-square via emulate + replay: {poses[-1]['method']} final position error {error_m * 1000:.1f} mm "
          f"after {n} samples")
    assert error_m < 0.03


def test_every_frame_of_a_sync_masters_log_names_the_configured_channel(tmp_path: Path) -> None:
    # python-can's candump writer names a frame sent without a channel vcan0, whatever --iface said
    log = tmp_path / "can7.log"
    done = emulate("--interface", "virtual", "--iface", "can7", "--sync", "--scenario", "paper-square",
                   "--record", str(log), "--no-zenoh")
    assert done.returncode == 0, done.stderr
    lines = log.read_text().splitlines()
    assert len(lines) == sum(summary_of(done.stderr)["frames_by_kind"].values())
    assert {ln.split()[1] for ln in lines} == {"can7"}


def test_a_real_time_truth_is_stamped_with_its_syncs_time_as_the_replayed_pose_is(tmp_path: Path) -> None:
    # truth was stamped in world time from 0 (0.0, 0.01, ...) while the pose of the same seq has the
    # SYNC's bus time (1797608057.17, ...): the two lined up by seq only
    (tmp_path / "short.yaml").write_text("seed: 2\npath: [{straight: 0.3}]\nfaults: {drop: {sync: 0.1}}\n"
                                         "speed: {cruise_mps: 1.0, accel_mps2: 2.0}\n")
    log, truth_path, poses_path = tmp_path / "rt.log", tmp_path / "truth.jsonl", tmp_path / "poses.jsonl"
    done = emulate("--interface", "virtual", "--sync", "--speed", "10", "--scenario", str(tmp_path / "short.yaml"),
                   "--record", str(log), "--truth", str(truth_path), "--no-zenoh")
    assert done.returncode == 0, done.stderr
    summary = summary_of(done.stderr)
    replayed = subprocess.run([*IPECD, "replay", str(log), "--output", str(poses_path)], capture_output=True,
                              text=True, timeout=120, check=False)
    assert replayed.returncode == 0, replayed.stderr
    truths = {t["seq"]: t for t in map(json.loads, truth_path.read_text().splitlines())}
    poses = [json.loads(ln) for ln in poses_path.read_text().splitlines()]
    assert len(truths) == summary["steps"] and summary["faults"]["drop_sync"] > 0
    assert len(poses) == summary["steps"] - summary["faults"]["drop_sync"]
    for p in poses:  # exactly: the truth is stamped to the microsecond the log keeps
        assert p["stamp"] == truths[p["seq"]]["stamp"], p["seq"]
    assert poses[0]["stamp"] > 1e9  # the wall clock, as a real bus stamps frames
    lost = sorted(set(truths) - {p["seq"] for p in poses})
    assert all(truths[s - 1]["stamp"] < truths[s]["stamp"] < truths[s + 1]["stamp"] for s in lost if s + 1 in truths)


def test_a_db_record_holds_every_frame_sent(tmp_path: Path) -> None:
    # python-can's SqliteWriter writes from a thread and its stop() dropped what was still queued:
    # 501 of 15204 frames at --speed 0
    import sqlite3

    db = tmp_path / "run.db"
    done = emulate("--interface", "virtual", "--sync", "--scenario", "paper-square", "--record", str(db), "--no-zenoh")
    assert done.returncode == 0, done.stderr
    summary = summary_of(done.stderr)
    with sqlite3.connect(db) as conn:
        rows = conn.execute("select count(*), count(distinct ts) from messages").fetchone()
    assert sum(summary["frames_by_kind"].values()) == 4 * summary["steps"] == rows[0] == rows[1]


def test_the_same_seed_gives_a_byte_identical_log_and_another_seed_does_not(tmp_path: Path) -> None:
    text = (resources.scenarios_dir() / "fault-mixed.yaml").read_text()
    (tmp_path / "other.yaml").write_text(re.sub(r"(?m)^seed: .*$", "seed: 424242", text))
    logs = []
    for i, scenario in enumerate(("fault-mixed", "fault-mixed", str(tmp_path / "other.yaml"))):
        log = tmp_path / f"run{i}.log"
        done = emulate("--interface", "virtual", "--sync", "--scenario", scenario, "--record", str(log), "--no-zenoh")
        assert done.returncode == 0, done.stderr
        logs.append(log.read_bytes())
    assert logs[0] == logs[1]
    assert logs[0] != logs[2]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_a_real_time_run_cleanly_with_the_log_complete(tmp_path: Path, signum: int) -> None:
    log = tmp_path / "live.log"
    proc = subprocess.Popen([*IPECD, "emulate", "--interface", "virtual", "--sync", "--speed", "1", "--loop",
                             "--scenario", "paper-square", "--record", str(log), "--no-zenoh"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not (log.exists() and log.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.1)  # python-can's Logger writes through a buffer: wait until the first lines are out
        time.sleep(0.3)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert summary_of(stderr)["ended"] == "stopped"
    lines = log.read_text().splitlines()
    assert lines and all(LOG_LINE.match(ln) for ln in lines)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full, a device every write to fails")
@pytest.mark.parametrize("option, name, scenario, said, ended", [
    ("--record", "full.log", "paper-square", "No space left on device", "error"),  # a failing write, mid-run
    ("--truth", "full.jsonl", "paper-square", "No space left on device", "error"),
    ("--record", "full.blf", "short", "No space left on device", "scenario_end"),  # only closing fails (a seek)
    ("--record", "full.db", "paper-square", "database or disk is full", None),  # in python-can's writer thread
])
def test_an_output_that_cannot_be_written_is_a_one_line_error_after_the_summary(
        tmp_path: Path, option: str, name: str, scenario: str, said: str, ended: str | None) -> None:
    # these were tracebacks, without the summary (or, for .db, a traceback of the writer's thread, a
    # file without a frame and exit 0)
    (tmp_path / "short.yaml").write_text("seed: 2\npath: [{straight: 0.05}]\n")
    out = tmp_path / name
    out.symlink_to("/dev/full")
    done = emulate("--interface", "virtual", "--sync", "--scenario",
                   scenario if scenario == "paper-square" else str(tmp_path / "short.yaml"), option, str(out),
                   "--no-zenoh")
    assert done.returncode == 2, done.stderr
    assert done.stderr.endswith(f"\nipecd: {option} {out}: cannot write: {said}\n"), done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr
    summary = summary_of(done.stderr)
    assert summary["syncs"] > 0
    assert (summary["ended"] == ended) if ended else (summary["ended"] in {"error", "scenario_end"})


@pytest.mark.skipif(importlib.util.find_spec("asammdf") is not None, reason="asammdf is installed: .mf4 is written")
def test_a_log_format_python_can_cannot_write_here_is_a_clear_error(tmp_path: Path) -> None:
    # python-can writes .mf4 only with asammdf (which ipecd does not need); its NotImplementedError was a traceback
    done = emulate("--interface", "virtual", "--sync", "--scenario", "paper-square", "--record",
                   str(tmp_path / "run.mf4"), "--no-zenoh")
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f"ipecd: --record {tmp_path / 'run.mf4'}: cannot write: The asammdf package "
                                  "was not found"), done.stderr
    assert "Traceback" not in done.stderr


def test_an_unknown_scenario_is_a_clear_error_not_a_traceback(tmp_path: Path) -> None:
    done = emulate("--interface", "virtual", "--sync", "--scenario", "no-such-scenario", "--no-zenoh")
    assert done.returncode == 2
    assert "no-such-scenario" in done.stderr and "Traceback" not in done.stderr


def test_a_run_that_the_scenario_does_not_have_is_refused(tmp_path: Path) -> None:
    done = emulate("--interface", "virtual", "--sync", "--scenario", "paper-square", "--run", "5", "--no-zenoh")
    assert done.returncode == 2
    assert "--run: 5" in done.stderr


@pytest.mark.parametrize("speed", ["nan", "inf", "-1"])
def test_a_speed_that_is_no_finite_number_at_least_0_is_refused(speed: str) -> None:
    # nan passed `speed < 0` and the run sent no frame at all
    done = emulate("--interface", "virtual", "--sync", "--speed", speed, "--scenario", "paper-square", "--no-zenoh")
    assert done.returncode == 2, done.stderr
    assert f"--speed: {float(speed)} is not a finite number >= 0" in done.stderr and "Traceback" not in done.stderr


def test_a_speed_without_sync_is_refused_not_ignored() -> None:
    # without --sync the emulator follows another master's SYNC: --speed 10 was ignored, in silence
    done = emulate("--interface", "virtual", "--speed", "10", "--scenario", "paper-square", "--no-zenoh", timeout=30)
    assert done.returncode == 2
    assert done.stderr == ("ipecd: --speed 10: only with --sync; without it the emulator answers another master's "
                           "SYNCs (the daemon's), which set the pace: give --sync too, or leave --speed out\n")


def test_a_follower_whose_scenario_rate_is_not_the_sync_rate_is_refused(tmp_path: Path) -> None:
    # following the daemon's SYNC at sync.rate_hz (100) while stepping the world by 1/20 s would drive
    # the robot five times too fast; as SYNC master the emulator's own rate is the SYNC's
    scenario = tmp_path / "rate20.yaml"
    scenario.write_text("rate_hz: 20\npath: [{straight: 0.2}]\n")
    done = emulate("--interface", "virtual", "--scenario", str(scenario), "--no-zenoh", timeout=30)
    assert done.returncode == 2, done.stderr
    assert "rate_hz 20 Hz" in done.stderr and "sync.rate_hz 100 Hz" in done.stderr
    done = emulate("--interface", "virtual", "--sync", "--speed", "0", "--scenario", str(scenario), "--no-zenoh")
    assert done.returncode == 0, done.stderr



def test_a_zenoh_session_that_cannot_open_leaves_the_record_and_truth_files_as_they_were(tmp_path: Path) -> None:
    # the files were opened first: exit 2, and the user's previous run.log and truth.jsonl were emptied
    (tmp_path / "ipecd.yaml").write_text("zenoh: {mode: client, connect: ['tcp/127.0.0.1:1'], "
                                         "multicast_scouting: false}\n")
    log, truth = tmp_path / "run.log", tmp_path / "truth.jsonl"
    log.write_text("(0.000000) vcan0 080#00 R\n")
    truth.write_text('{"seq": 0}\n')
    done = emulate("--config", str(tmp_path / "ipecd.yaml"), "--interface", "virtual", "--sync", "--scenario",
                   "paper-square", "--record", str(log), "--truth", str(truth), timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("ipecd: cannot open a Zenoh session (mode client; connect tcp/127.0.0.1:1)")
    assert (log.read_text(), truth.read_text()) == ("(0.000000) vcan0 080#00 R\n", '{"seq": 0}\n')


def truth_received(session: Any, prefix: str, *args: str) -> tuple[list[str], subprocess.CompletedProcess[str]]:
    """The truth messages `session` (closed at the end) receives on `prefix` while `ipecd emulate ARGS`
    runs a virtual bus as SYNC master at 4x, and the emulator's result."""
    from ipecd import zenoh_io

    received: list[str] = []
    try:
        sub = zenoh_io.subscribe_poses(session, prefix, received.append, key="truth", raw=True)
        done = emulate(*args, "--interface", "virtual", "--sync", "--speed", "4")
        count, deadline = -1, time.monotonic() + 10.0  # the last puts may be in flight when the emulator exits
        while count != len(received) and time.monotonic() < deadline:
            count = len(received)
            time.sleep(0.5)
        sub.undeclare()
    finally:
        session.close()
    return received, done


def test_the_ground_truth_reaches_a_zenoh_subscriber_as_written_to_the_truth_file(tmp_path: Path,
                                                                                 zenoh_endpoint: str) -> None:
    from ipecd import config, zenoh_io

    (tmp_path / "ipecd.yaml").write_text(f"name: h6truth\nzenoh: {{mode: peer, multicast_scouting: false, "
                                         f"connect: ['{zenoh_endpoint}']}}\n")
    (tmp_path / "short.yaml").write_text("seed: 2\npath: [{straight: 0.5}]\n"
                                         "speed: {cruise_mps: 0.5, accel_mps2: 1.0, hold_start_s: 4.0}\n")
    truth = tmp_path / "truth.jsonl"
    session = zenoh_io.open_session(config.Zenoh(mode="peer", listen=[zenoh_endpoint], multicast_scouting=False))
    received, done = truth_received(session, "ipecd/h6truth", "--config", str(tmp_path / "ipecd.yaml"),
                                    "--scenario", str(tmp_path / "short.yaml"), "--truth", str(truth))
    assert done.returncode == 0, done.stderr
    assert summary_of(done.stderr)["truth_put_failures"] == 0  # the publisher's count is in the summary
    written = truth.read_text().splitlines()
    # the first ones may go out before the subscription has reached the emulator's session: the robot
    # stands still for 4 s of world time (1 s of wall time at --speed 4, most of the run), so a tail of
    # at least half must arrive, in order, unchanged
    assert len(received) >= 0.5 * len(written)
    assert received == written[len(written) - len(received):]


def test_with_the_daemons_own_file_the_truth_goes_to_the_daemons_listener(tmp_path: Path, free_tcp_port: int) -> None:
    """The daemon's file listens on tcp/0.0.0.0:<port> (as the README suggests, 7447): the emulator took
    that listener as its own and stopped, 'Address already in use', exit 2, while the daemon ran. It
    connects to it now (scouting off: the file's endpoint is the only way) and the truth arrives."""
    from ipecd import config, zenoh_io

    listen = f"tcp/0.0.0.0:{free_tcp_port}"
    (tmp_path / "ipecd.yaml").write_text(f"name: besidetruth\nzenoh: {{listen: ['{listen}'], "
                                         f"multicast_scouting: false}}\n")
    (tmp_path / "short.yaml").write_text("seed: 2\npath: [{straight: 0.5}]\n"
                                         "speed: {cruise_mps: 0.5, accel_mps2: 1.0, hold_start_s: 4.0}\n")
    session = zenoh_io.open_session(config.load(tmp_path / "ipecd.yaml").zenoh)  # the daemon's, from the same file
    received, done = truth_received(session, "ipecd/besidetruth", "--config", str(tmp_path / "ipecd.yaml"),
                                    "--scenario", str(tmp_path / "short.yaml"))
    assert done.returncode == 0, done.stderr
    assert len(received) >= 0.5 * summary_of(done.stderr)["truths"]
