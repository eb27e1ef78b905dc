"""tests/vm/run-vcan-tests can never pass without running vcan tests, and reads pytest's report right.

The VM itself is exercised by running the script (tests/run does); here are its decisions, plus one
real run of it on this machine against an interface that is up but is not CAN (`lo`), where every
vcan test skips: the runner must fail.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).parent / "vm" / "run-vcan-tests"


@pytest.fixture(scope="module")
def runner() -> Iterator[ModuleType]:
    loader = importlib.machinery.SourceFileLoader("run_vcan_tests", str(SCRIPT))
    spec = importlib.util.spec_from_file_location("run_vcan_tests", SCRIPT, loader=loader)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["run_vcan_tests"] = module  # its dataclass looks itself up there
    loader.exec_module(module)
    yield module
    del sys.modules["run_vcan_tests"]


JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites name="pytest tests">
<testsuite name="pytest" errors="{errors}" failures="{failures}" skipped="{skipped}" tests="{tests}" time="1.0">
</testsuite></testsuites>"""


def junit(tmp_path: Path, **counts: int) -> Path:
    path = tmp_path / "junit.xml"
    path.write_text(JUNIT.format(**{"errors": 0, "failures": 0, "skipped": 0, "tests": 0, **counts}))
    return path


def test_junit_counts(runner: ModuleType, tmp_path: Path) -> None:
    counts = runner.read_junit(junit(tmp_path, tests=9, failures=1, errors=2, skipped=3))
    assert (counts.passed, counts.failures, counts.errors, counts.skipped, counts.ran) == (3, 1, 2, 3, 6)
    assert str(counts) == "3 passed, 1 failed, 2 errors, 3 skipped"
    assert runner.read_junit(tmp_path / "missing.xml") is None


@pytest.mark.parametrize(("rc", "counts", "expected"), [
    (0, {"tests": 4}, 0),                  # all ran and passed
    (0, {"tests": 4, "skipped": 1}, 0),    # a skip with its reason does not fail the run ...
    (0, {"tests": 4, "skipped": 4}, 1),    # ... but no test having run does
    (5, {"tests": 0}, 1),                  # pytest: no tests collected
    (1, {"tests": 4, "failures": 1}, 1),   # a failure is passed on
    (2, {"tests": 1, "errors": 1}, 2),     # as is any other pytest exit code (here: a collection error)
])
def test_verdict(runner: ModuleType, tmp_path: Path, rc: int, counts: dict[str, int], expected: int) -> None:
    assert runner.verdict("here", rc, runner.read_junit(junit(tmp_path, **counts))) == expected


def test_verdict_without_pytest_having_run_fails(runner: ModuleType) -> None:
    assert runner.verdict("in the VM", None, None) == 1
    assert runner.verdict("in the VM", 0, None) == 1  # exit 0 but no report: not trusted


def test_verdict_speaks_for_the_systemd_runner_when_it_asks(runner: ModuleType, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """tests/vm/run-systemd-tests calls this verdict with its own name and suite's."""
    counts = runner.read_junit(junit(tmp_path, tests=2, skipped=2))
    assert runner.verdict("in the VM", 0, counts, "run-systemd-tests", "systemd") == 1
    assert capsys.readouterr().out.splitlines() == [
        "run-systemd-tests: systemd suite in the VM: 0 passed, 0 failed, 0 errors, 2 skipped (pytest exit code 0)",
        "run-systemd-tests: FAILED: no systemd test ran"]


def test_the_vcan_files_are_always_selected(runner: ModuleType) -> None:
    files = runner.vcan_test_files()
    assert "tests/test_vcan_socketcan.py" in files and "tests/test_vcan_daemon.py" in files
    assert runner.names_tests(["tests/test_vcan_socketcan.py", "-x"]) and not runner.names_tests(["-k", "x"])


def test_the_guest_gets_the_pythonpath_of_the_run(runner: ModuleType, tmp_path: Path) -> None:
    """The guest inherits no environment: PYTHONPATH=<worktree> was lost there, and the VM tested the
    ipecd the venv installs (another checkout's) instead of the worktree's."""
    assert "\nexport PYTHONPATH='/work/a b:/c'\n" in runner.guest_script(tmp_path, [], "/work/a b:/c")
    assert "PYTHONPATH" not in runner.guest_script(tmp_path, [], None)


def test_a_run_where_every_vcan_test_skips_fails(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("IPECD_REQUIRE_VCAN", "IPECD_REQUIRE_ALL")}
    env["IPECD_TEST_CAN"] = "lo"  # up, so the runner stays native; not CAN, so every vcan test skips
    done = subprocess.run([sys.executable, str(SCRIPT), "tests/test_vcan_socketcan.py"], cwd=SCRIPT.parents[2],
                          env=env, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
                          check=False)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "'lo' is not a CAN interface" in done.stdout
    assert "run-vcan-tests: FAILED: no vcan test ran" in done.stdout


def test_under_require_all_the_suite_runs_natively_only_where_it_can_run_whole(runner: ModuleType) -> None:
    """IPECD_REQUIRE_ALL=1 fails every skip: a machine with vcan0 but no CAN FD interface (or not root)
    would have failed .ci/run natively, where the VM passes. `lo` stands in for an interface that is up."""
    base = {"IPECD_TEST_CAN": "lo", "IPECD_TEST_CANFD": "ipecd-none0"}
    assert runner.where_to_run(base, vm=False) == ("native", "lo is up here")
    assert runner.where_to_run(base, vm=True) == ("vm", "--vm")
    gone = {**base, "IPECD_TEST_CAN": "ipecd-none0"}
    assert runner.where_to_run(gone, vm=False) == ("vm", "ipecd-none0 is not up here")
    strict = {**base, "IPECD_REQUIRE_ALL": "1"}
    where, why = runner.where_to_run(strict, vm=False)
    assert where == "vm" and "ipecd-none0 is not up" in why and "IPECD_REQUIRE_ALL=1" in why
    where, why = runner.where_to_run({**strict, "IPECD_TEST_CANFD": "lo"}, vm=False)
    assert where == "vm" and "lo is not CAN FD (mtu 65536, not 72)" in why
