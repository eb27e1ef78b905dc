"""The SocketCAN benchmark's short form runs and prints its table, so that it cannot rot: it needs a
real kernel's CAN, so it is not in `bench/run` (tests/test_bench_short.py) but here, in the vcan
suite. Loose bounds only: the figures are the benchmark's to print."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

BENCH = Path(__file__).resolve().parents[1] / "bench" / "vcan" / "bench_sync_timer.py"


def test_sync_timer_bench_short_form_measures_both_timers_on_the_bus(scratch_vcan) -> None:
    done = subprocess.run([sys.executable, "-P", str(BENCH), "--short", "--iface", scratch_vcan.name],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
    rows = re.findall(r"^\s+50\s+(daemon|kernel)\s+[\d.]+\s+(\d+)\s+([\d.]+)\s+\d+\s+\d+\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+"
                      r"(\d+) of\s+(\d+)\s+(\d+)\s+(\d+) of\s+(\d+)\s+([\d.]+)", done.stdout, re.M)
    assert [r[0] for r in rows] == ["daemon", "kernel"], done.stdout
    for timer, syncs, hz, complete, expected, missing, timed, poses, p50_ms in rows:
        assert int(syncs) >= 0.5 * int(expected), (timer, done.stdout)  # 3 s at 50 Hz: ~150
        assert 25.0 < float(hz) < 55.0, (timer, done.stdout)
        assert int(complete) >= 0.5 * int(expected), (timer, done.stdout)  # the responder answered
        assert int(poses) >= 0.5 * int(expected), (timer, done.stdout)  # and the subscriber got the poses
        assert int(missing) <= 0.5 * int(expected) and int(timed) >= 0.5 * int(poses), (timer, done.stdout)
        assert 0.0 < float(p50_ms) < 100.0, (timer, done.stdout)
