"""`ipecd demo`: emulator, daemon and echo in one process; poses beside the truth, then the accuracy."""

from __future__ import annotations

import re
import signal
import subprocess
import sys

import pytest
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


def test_a_configuration_the_daemon_refuses_is_one_line_with_the_demos_bus_and_session_closed(tmp_path):
    # the Daemon, made after the session, the subscriber and the emulator's bus, refused the file: they
    # were left open ("VirtualBus was not properly shut down", a session with a callback at exit)
    (tmp_path / "ipecd.yaml").write_text("sync: {stale_after_s: 0.02}\n")
    (tmp_path / "short.yaml").write_text(SCENARIO)
    result = demo("--config", str(tmp_path / "ipecd.yaml"), "--scenario", str(tmp_path / "short.yaml"))
    assert result.returncode == 2
    assert result.stderr == ("ipecd: sync.stale_after_s: 0.02 is shorter than 0.07 s at sync.rate_hz 100 (2 SYNC "
                             "periods plus the answer window's 5): a healthy node would go stale and back; make it "
                             "at least 0.07\n")


@pytest.mark.parametrize("speed", ["0", "inf"])
def test_demo_refuses_a_speed_that_is_not_a_finite_positive_number(speed):
    result = demo("--speed", speed)
    assert result.returncode == 2 and f"--speed: {float(speed)} is not a finite number > 0" in result.stderr


def _final_errors(stdout: str) -> dict[str, float]:
    found = re.findall(r"^\s+(ipec|dead-reckoning): final position error\s+([\d.]+) mm", stdout, re.M)
    return {method: float(mm) for method, mm in found}


def test_the_demo_samples_at_the_scenarios_own_rate(tmp_path):
    # the emulator steps the world by 1 / the scenario's rate_hz: frames stamped at sync.rate_hz (100)
    # made the daemon see five times the true speed and its speed gate refuse every sample (4434 mm)
    scenario = tmp_path / "rate20.yaml"
    scenario.write_text("rate_hz: 20\n" + SCENARIO)
    result = demo("--scenario", str(scenario), "--speed", "4")
    assert result.returncode == 0, result.stderr
    assert _final_errors(result.stdout)["ipec"] < 20.0
    seconds = float(re.search(r"accuracy after ([\d.]+) s", result.stdout).group(1))
    assert 5.0 < seconds < 7.0  # world time, at 20 Hz


def test_the_demo_starts_both_estimators_at_the_scenarios_start_pose(tmp_path):
    # both began at the origin: a run without a single bump was reported metres off (review: 3088 mm)
    scenario = tmp_path / "start.yaml"
    scenario.write_text("start: {x_m: 1.0, y_m: 2.0, theta_deg: 30}\n"
                        "speed: {cruise_mps: 0.8, accel_mps2: 0.8, hold_start_s: 0.3, hold_end_s: 0.3}\n"
                        "path: [{straight: 1.5}, {arc: {radius_m: 1.0, angle_deg: 90}}]\n")
    result = demo("--scenario", str(scenario), "--speed", "4")
    assert result.returncode == 0, result.stderr
    errors = _final_errors(result.stdout)
    assert errors["ipec"] < 5.0 and errors["dead-reckoning"] < 5.0


def test_ctrl_c_keeps_the_summary_and_exits_130(tmp_path):
    """Ctrl-C printed the accuracy summary and exited 0, where every other command exits 130 on SIGINT:
    a script could not tell a demo cut short from one that ran its scenario to the end."""
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    proc = subprocess.Popen([sys.executable, "-m", "ipecd", "demo", "--scenario", str(scenario), "--speed", "0.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert lines[1].startswith("t "), lines  # a pose beside its truth: the drive is under way
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "accuracy after" in out and "final position error" in out and "Traceback" not in err
