"""The soak of issue 6 row 15 in its 2-minute CI form: bench/soak.py as a user runs it, with the
emulator, the daemon and a Zenoh subscriber as separate processes on a udp_multicast bus of this test.

The books must close exactly whatever the machine's load; what load can move (frames lost on the
multicast bus, RSS noise in a short run, the `stale` status of a silence) gets loose bounds here and
its real figure from the 30-minute run (`bench/soak.py`, docs/reliability.md)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

SOAK = Path(__file__).resolve().parent.parent / "bench" / "soak.py"
MINUTES = 2
GARBAGE_KINDS = ("wrong_dlc", "unknown_id", "rtr", "extended")


@pytest.fixture(scope="module")
def soak_report(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("soak")
    digest = zlib.crc32(f"soak-short:{os.getpid()}".encode())
    channel = f"239.{(digest >> 16) & 0xFF}.{(digest >> 8) & 0xFF}.{max(digest & 0xFF, 1)}"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    report = tmp / "report.json"
    proc = subprocess.Popen(
        [sys.executable, "-P", str(SOAK), "--minutes", str(MINUTES), "--channel", channel, "--port", str(port),
         "--report", str(report), "--keep", str(tmp / "run"),
         # loose: a loaded CI machine may starve a process and the multicast socket overflow
         "--max-loss", "0.02", "--max-rss-growth", "0.25"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        output, _ = proc.communicate(timeout=60 * MINUTES + 300)
    except subprocess.TimeoutExpired:  # the soak and its emulator and daemon: nothing may outlive the test
        os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate()
    assert report.exists(), output[-6000:]
    data = json.loads(report.read_text())
    data["_output"] = output
    data["_returncode"] = proc.returncode
    data["_daemon_log"] = (tmp / "run" / "daemon.log").read_text(errors="replace")
    return data


def _checks(report: dict) -> dict[str, bool]:
    return {c["name"]: c["ok"] for c in report["checks"]}


@pytest.mark.slow
def test_soak_passes_every_check(soak_report):
    failed = [name for name, ok in _checks(soak_report).items() if not ok]
    assert not failed, soak_report["_output"][-6000:]
    assert soak_report["_returncode"] == 0
    assert "soak: every check passed" in soak_report["_output"]


@pytest.mark.slow
def test_the_daemon_ran_throughout_and_stopped_cleanly(soak_report):
    r = soak_report
    assert r["dead_samples"] == 0 and r["alive_samples"] >= 60 * MINUTES - 10
    assert r["daemon_exit"] == 0 and r["emulator_exit"] == 0
    final = r["final_status"]
    assert final["final"] is True and final["internal_errors"] == 0
    assert final["uptime_s"] >= 60 * MINUTES - 5
    assert r["watchdog"]["ready"] and r["watchdog"]["stopping"] and r["watchdog"]["pings"] >= 30


@pytest.mark.slow
def test_every_received_frame_is_used_rejected_or_counted(soak_report):
    final, books = soak_report["final_status"], soak_report["account"]["books"]
    s = final["sampler"]
    assert books["unaccounted"] == 0
    rejected = sum(final["decode_errors"].values())
    assert books["received"] == (final["own_sync_echoes"] + final["foreign_syncs"] + rejected + final["error_frames"]
                                 + s["used"] + s["duplicates"] + s["late"] + s["orphans"])
    assert s["node_frames"] == s["used"] + s["duplicates"] + s["late"] + s["orphans"]
    assert s["samples"] == final["sync"]["sent"] == s["syncs"] and s["counter_gaps"] == 0
    assert 3 * s["samples"] == s["used"] + sum(s["incomplete"].values())
    assert final["estimates"] == s["samples"] - final["empty_samples"] and final["nonfinite_estimates"] == 0


@pytest.mark.slow
def test_the_daemons_counts_agree_with_what_the_emulator_sent_and_injected(soak_report):
    acct = soak_report["account"]
    versus, injected, gaps = acct["versus"], acct["injected"], acct["gaps"]
    sent_all, got_all = versus["all_frames"]
    assert 0 <= sent_all - got_all <= 0.02 * sent_all
    for what, (sent, got) in versus.items():
        if what != "duplicates":
            assert got <= sent, what
    for kind in GARBAGE_KINDS:  # each rejection reason is the garbage the emulator sent of that kind
        sent, got = versus[f"garbage_{kind}"]  # planned: lost on the bus, or refused by the emulator's own bus
        assert sent > 0 and sent - got <= sent_all - got_all + acct["not_sent"].get("garbage", 0), kind
    assert set(soak_report["final_status"]["decode_errors"]) <= set(GARBAGE_KINDS)
    assert gaps["explained"] == gaps["incomplete"]
    assert gaps["dropped_by_fault"] == sum(injected.get(f"drop_{n}", 0) for n in ("robot", "trailer", "joint"))


@pytest.mark.slow
def test_the_first_two_minutes_hold_every_kind_of_fault(soak_report):
    injected = soak_report["account"]["injected"]
    for name in ("drop_robot", "drop_trailer", "drop_joint", "drop_sync", "duplicate", "reorder", "error_frame",
                 "restart_robot", "restart_trailer", "restart_joint", "silent_robot", "silent_trailer", "silent_joint",
                 "encoder_fault_frames", "joint_fault_frames", "implausible_trailer",
                 *(f"garbage_{k}" for k in GARBAGE_KINDS)):
        assert injected.get(name, 0) > 0, name


@pytest.mark.slow
def test_no_nan_pose_and_poses_in_order(soak_report):
    poses = soak_report["poses_seen"]
    assert poses["count"] >= 0.5 * 100 * 60 * MINUTES  # loose: a starved daemon skips SYNC slots
    assert poses["nonfinite"] == 0 and poses["out_of_order"] == 0
    assert soak_report["final_error_m"] < 1.0  # loose: IPEC through every fault; the 30-min figure is in docs


@pytest.mark.slow
def test_memory_does_not_grow(soak_report):
    growth = soak_report["account"]["memory"]["growth"]
    assert growth is not None and growth <= 0.25
