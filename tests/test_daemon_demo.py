"""`ipecd demo`: emulator, daemon and echo in one process; poses beside the truth, then the accuracy."""

from __future__ import annotations

import re
import subprocess
import sys

from daemon_support import SCENARIO


def demo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ipecd", "demo", *args], capture_output=True, text=True,
                          timeout=120)


def test_demo_prints_poses_beside_the_truth_and_the_accuracy_and_exits_0(tmp_path):
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    result = demo("--scenario", str(scenario), "--speed", "2")
    assert result.returncode == 0, result.stderr
    lines = [ln for ln in result.stdout.splitlines() if ln.startswith("t ")]
    assert len(lines) >= 4 and "truth x" in lines[0]
    errors = dict(re.findall(r"^\s+(ipec|dead-reckoning): final position error\s+([\d.]+) mm", result.stdout, re.M))
    assert set(errors) == {"ipec", "dead-reckoning"}
    # frames are stamped in world time, so the run is the same however loaded the host (seen: 0.5 mm, 101 mm)
    assert float(errors["ipec"]) < 20.0 and float(errors["ipec"]) < float(errors["dead-reckoning"])


def test_demo_refuses_a_speed_that_is_not_positive():
    result = demo("--speed", "0")
    assert result.returncode == 2 and "--speed" in result.stderr
