"""The shipped units under a real systemd as PID 1, on a real vcan0: run by tests/vm/run-systemd-tests in
its VM, as root, where /etc is a writable overlay. Elsewhere these tests skip (a machine's own systemd is not
theirs to reconfigure), and the unit suite deselects them (`-m "not vcan and not systemd_vm"`).

systemd/ipecd@.service and ipecd.service are installed unchanged into /etc/systemd/system, with one drop-in
each that only a test machine needs (see drop_in()); /etc/ipecd/ipecd.yaml is config/ipecd.yaml with the
few keys a test needs changed (see write_config()). `ipecd emulate` answers on vcan0 and `ipecd echo`, a
process of its own, subscribes to the poses.

Every wait has a deadline and says, when it runs out, what it saw; nothing sleeps as an assertion. The
deadlines are generous: without KVM, Python starts in tens of seconds in the VM.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import pytest
import yaml

pytestmark = pytest.mark.systemd_vm

REPO = Path(__file__).resolve().parents[1]
UNITS = REPO / "systemd"
ETC_UNITS = Path("/etc/systemd/system")
CONFIG = Path("/etc/ipecd/ipecd.yaml")
TEMPLATE = "ipecd@vcan0.service"
SINGLE = "ipecd.service"
DEVICE = "sys-subsystem-net-devices-vcan0.device"
STATE = Path("/var/lib/private/ipecd/vcan0/pose.json")  # DynamicUser=: StateDirectory=ipecd/%I lives there
NAME = "vmtest"
ENDPOINT = "tcp/127.0.0.1:7447"
START_TIMEOUT_S = 180.0
TIMEOUT_S = 60.0
STATUS_TEXT = re.compile(r"^(ok|degraded|stale|waiting|starting)\b.*: \d+ samples, \d+ poses, \d+ gaps")


def in_the_vm() -> str | None:
    """Why these tests cannot run here, or None."""
    if os.environ.get("IPECD_SYSTEMD_VM") != "1":
        return "runs only in tests/vm/run-systemd-tests' VM (IPECD_SYSTEMD_VM=1): it installs units into /etc"
    if not Path("/run/systemd/system").is_dir() or Path("/proc/1/comm").read_text().strip() != "systemd":
        return "IPECD_SYSTEMD_VM=1 but PID 1 is not systemd"
    if os.geteuid() != 0:
        return "IPECD_SYSTEMD_VM=1 but this is not root"
    return None


def run(*argv: str, check: bool = True, timeout: float = TIMEOUT_S) -> str:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if check and done.returncode != 0:
        pytest.fail(f"{shlex.join(argv)} exited {done.returncode}: {done.stdout}{done.stderr}", pytrace=False)
    return done.stdout


def show(unit: str, *props: str) -> dict[str, str]:
    out = run("systemctl", "show", unit, *(f"--property={p}" for p in props))
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def journal(unit: str, since: float | None = None) -> str:
    """The journal lines of `unit` (its own and PID 1's about it), message only: the boot's, or those since
    `since` (time.time()). The journal, not `systemctl show`, tells how a stopped unit ended: an inactive
    unit is unloaded, and shown afresh (Result=success, ExecMainStatus=0, whatever happened)."""
    when = ["--since", f"@{since:.6f}"] if since is not None else []
    return run("journalctl", "-b", "--no-pager", "-o", "cat", "-u", unit, *when, check=False)


def wait_in_journal(unit: str, text: str, since: float | None = None, timeout_s: float = TIMEOUT_S) -> str:
    """`unit`'s journal (see journal()) once it holds `text`."""
    return wait_for(f"{text!r} in {unit}'s journal", lambda: (lambda t: t if text in t else None)(journal(unit, since)),
                    timeout_s, seen=lambda: journal(unit, since)[-3000:])


def remove_state_directories() -> None:
    """systemd/README.md's switch between the units: /var/lib/ipecd (a link or a directory) and
    /var/lib/private/ipecd gone, as on a machine where no unit ran yet."""
    shutil.rmtree("/var/lib/ipecd", ignore_errors=True)
    Path("/var/lib/ipecd").unlink(missing_ok=True)
    shutil.rmtree("/var/lib/private/ipecd", ignore_errors=True)


def wait_for(what: str, predicate: Callable[[], Any], timeout_s: float = TIMEOUT_S,
             seen: Callable[[], object] | None = None) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}"
                        + (f"; last seen: {seen()}" if seen else ""), pytrace=False)
        time.sleep(0.2)


def drop_in(unit_file: str, exec_args: str) -> str:
    """The test machine's drop-in: the venv's ipecd, and what the sandbox must let it read."""
    python = Path(sys.executable)
    ipecd = python.parent / "ipecd"
    paths = sorted({str(Path(sys.prefix).resolve()), str(Path(sys.base_prefix).resolve()),
                    str(python.resolve().parent.parent), *os.environ.get("PYTHONPATH", "").split(os.pathsep)} - {""})
    under_home = [p for p in paths if p == "/root" or p.startswith(("/root/", "/home/"))]
    lines = [
        "# tests/test_systemd_vm.py: only what a test machine needs; the shipped unit is unchanged otherwise",
        "[Service]",
        "# /usr/local/bin/ipecd is absent here: the ipecd of the venv the tests run from",
        "ExecStart=",
        f"ExecStart={ipecd} {exec_args}",
        "# the venv (in CI under /tmp/ipecd-ci.XXXXXX, which PrivateTmp=yes replaces with an empty /tmp), its",
        "# interpreter and any checkout on PYTHONPATH, read-only at the same paths inside the sandbox",
        "BindReadOnlyPaths=" + " ".join(paths),
    ]
    if under_home:
        lines += ["# the interpreter lives under a home (pyenv in /root): ProtectHome=yes makes /root and /home",
                  "# inaccessible, so that nothing can be bound under them; tmpfs hides them the same way but lets",
                  "# BindReadOnlyPaths= show the paths above",
                  "ProtectHome=tmpfs"]
    if os.environ.get("PYTHONPATH"):
        lines += ["# the checkout under test, as the tests' own PYTHONPATH (a worktree beside the venv's install)",
                  f"Environment=PYTHONPATH={os.environ['PYTHONPATH']}"]
    return "\n".join(lines) + "\n"


def write_config(**changes: Any) -> dict[str, Any]:
    """config/ipecd.yaml with a test's keys: its own name; SYNC at 20 Hz (the VM runs Python several
    times slower) with answer window and staleness to match; Zenoh listening on one TCP endpoint, without
    multicast scouting (the VM has no network but lo, which has no multicast), so that the subscriber can
    connect to it."""
    cfg = yaml.safe_load((REPO / "config" / "ipecd.yaml").read_text())
    cfg["name"] = NAME
    cfg["sync"].update(rate_hz=20, stale_after_s=2.0, answer_window_s=1.0)
    cfg["zenoh"].update(listen=[ENDPOINT], connect=[], multicast_scouting=False)
    cfg.update(changes)
    CONFIG.parent.mkdir(parents=True, exist_ok=True)
    CONFIG.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return cfg


@pytest.fixture(scope="module")
def installed() -> Iterator[None]:
    problem = in_the_vm()
    if problem is not None:
        if os.environ.get("IPECD_SYSTEMD_VM") == "1":
            pytest.fail(problem, pytrace=False)
        pytest.skip(problem)
    for unit, args in ((TEMPLATE.replace("vcan0", ""), "--config /etc/ipecd/ipecd.yaml --iface %I"),
                       (SINGLE, "--config /etc/ipecd/ipecd.yaml")):
        shutil.copyfile(UNITS / unit, ETC_UNITS / unit)
        (ETC_UNITS / f"{unit}.d").mkdir(exist_ok=True)
        (ETC_UNITS / f"{unit}.d" / "test.conf").write_text(drop_in(unit, args))
    write_config()
    run("systemctl", "daemon-reload")
    yield
    for unit in (TEMPLATE, SINGLE):
        run("systemctl", "stop", unit, check=False)


class Rig:
    """vcan0, the emulator and the subscriber of one test, all gone at its end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.since = time.time()
        self.procs: dict[str, subprocess.Popen[Any]] = {}
        self._files: list[IO[Any]] = []

    def add_vcan0(self) -> None:
        run("ip", "link", "add", "dev", "vcan0", "type", "vcan")
        run("ip", "link", "set", "dev", "vcan0", "up")
        wait_for(f"{DEVICE} to be active (udev tags net devices for systemd)",
                 lambda: show(DEVICE, "ActiveState")["ActiveState"] == "active",
                 seen=lambda: show(DEVICE, "ActiveState"))

    def del_vcan0(self) -> None:
        if Path("/sys/class/net/vcan0").exists():
            run("ip", "link", "del", "dev", "vcan0")

    def start(self, name: str, *args: str) -> subprocess.Popen[Any]:
        out = (self.tmp / f"{name}.out").open("w")
        err = (self.tmp / f"{name}.err").open("w")
        self._files += [out, err]
        proc = subprocess.Popen([sys.executable, "-m", "ipecd", *args], stdin=subprocess.DEVNULL, stdout=out,
                                stderr=err, text=True, cwd=self.tmp)
        self.procs[name] = proc
        return proc

    def emulate(self) -> None:
        self.start("emulate", "emulate", "--config", str(CONFIG), "--scenario", "paper-square", "--loop",
                   "--no-zenoh")

    def echo(self) -> None:
        self.start("echo", "echo", "--config", str(CONFIG), "--json")

    def poses(self) -> list[dict[str, Any]]:
        path = self.tmp / "echo.out"
        lines = path.read_text().splitlines() if path.exists() else []
        return [json.loads(line) for line in lines[:-1] if line.startswith("{")]  # the last may be half written

    def alive(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                pytest.fail(f"{name} exited {proc.returncode}:\n{self.stderr(name)}", pytrace=False)

    def stderr(self, name: str) -> str:
        path = self.tmp / f"{name}.err"
        return path.read_text()[-3000:] if path.exists() else ""

    def stop(self, name: str) -> None:
        proc = self.procs.pop(name)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name)
        for f in self._files:
            f.close()
        self.del_vcan0()


@pytest.fixture
def rig(installed: None, tmp_path: Path) -> Iterator[Rig]:
    remove_state_directories()  # every test on a machine where no unit ran yet, whatever another's left
    rig = Rig(tmp_path)
    try:
        yield rig
    finally:
        for unit in (TEMPLATE, SINGLE):
            run("systemctl", "stop", unit, check=False)
            run("systemctl", "reset-failed", unit, check=False)
        rig.close()


def unit_state(unit: str) -> dict[str, str]:
    return show(unit, "ActiveState", "SubState", "StatusText", "MainPID", "Result", "NRestarts")


def wait_active(unit: str, rig: Rig, timeout_s: float = START_TIMEOUT_S) -> dict[str, str]:
    """Wait for active (running); every state seen on the way, in order, is returned under 'seen'."""
    seen: list[str] = []

    def active() -> dict[str, str] | None:
        rig.alive()
        state = unit_state(unit)
        label = f"{state['ActiveState']}/{state['SubState']}"
        if not seen and label == "inactive/dead":  # the start job not run yet
            return None
        if not seen or seen[-1] != label:
            seen.append(label)
        if state["ActiveState"] == "failed" or state["SubState"] == "auto-restart":  # a start that failed
            pytest.fail(f"{unit} failed ({state}):\n{journal(unit)[-4000:]}", pytrace=False)
        return state if label == "active/running" else None

    state = wait_for(f"{unit} to be active (running)", active, timeout_s,
                     seen=lambda: f"{seen}; journal:\n{journal(unit)[-3000:]}")
    state["seen"] = " -> ".join(seen)
    return state


def test_the_template_starts_on_ready_reports_reloads_and_stops_cleanly(rig: Rig) -> None:
    """ipecd@vcan0: activating until READY=1, then active (running); STATUS= in StatusText; poses reach a
    separate subscriber; `systemctl reload` is SIGHUP, logged, the same process running on; `systemctl
    stop` is exit 0 and the pose saved under the DynamicUser's state directory."""
    STATE.unlink(missing_ok=True)
    rig.add_vcan0()
    rig.emulate()
    run("systemctl", "start", "--no-block", TEMPLATE)
    state = wait_active(TEMPLATE, rig)
    # Type=notify: the start job ends at READY=1 only; the daemon takes seconds to import and open the bus,
    # so systemd shows it activating first, and the daemon's own log line says when it sent READY=1
    assert state["seen"] == "activating/start -> active/running", state["seen"]
    pid = state["MainPID"]
    assert int(pid) > 0

    status = wait_for("the daemon's STATUS= line in StatusText",
                      lambda: STATUS_TEXT.match(show(TEMPLATE, "StatusText")["StatusText"]),
                      seen=lambda: show(TEMPLATE, "StatusText"))
    assert status

    rig.echo()
    wait_for("poses at the subscriber", lambda: (rig.alive(), len(rig.poses()) >= 20)[1], START_TIMEOUT_S,
             seen=lambda: f"{len(rig.poses())} poses; echo stderr: {rig.stderr('echo')}")
    assert all(p.get("seq") is not None for p in rig.poses())
    wait_for("StatusText to count poses and say ok",
             lambda: re.match(r"^ok: \d+ samples, [1-9]\d* poses", show(TEMPLATE, "StatusText")["StatusText"]),
             seen=lambda: show(TEMPLATE, "StatusText"))

    write_config(state_save_interval_s=2.0)
    run("systemctl", "reload", TEMPLATE)
    wait_in_journal(TEMPLATE, "SIGHUP: applied state_save_interval_s=2.0")
    after = unit_state(TEMPLATE)
    assert (after["ActiveState"], after["SubState"], after["MainPID"]) == ("active", "running", pid), after

    assert "Reloaded ipecd@vcan0.service" in journal(TEMPLATE, rig.since)

    rig.stop("emulate")
    run("systemctl", "stop", TEMPLATE)
    assert_stopped_cleanly(TEMPLATE, rig)
    saved = json.loads(STATE.read_text())
    assert saved["version"] == 1 and saved["identity"] == {"name": NAME, "channel": "vcan0"}, saved
    # DynamicUser=: the directory is /var/lib/private/ipecd/vcan0, /var/lib/ipecd/vcan0 a link to it
    assert Path("/var/lib/ipecd/vcan0").is_symlink() and Path("/var/lib/ipecd/vcan0/pose.json").exists()
    assert STATE.stat().st_mode & 0o777 == 0o600  # UMask=0077


def assert_stopped_cleanly(unit: str, rig: Rig, since: float | None = None) -> None:
    """Stopped, the main process exited 0: systemd says "Deactivated successfully" (and would have said
    "Main process exited, code=exited, status=1/FAILURE" and "Failed with result" otherwise); the
    journal since `since` (time.time()), by default since the test began."""
    since = rig.since if since is None else since
    text = wait_in_journal(unit, f"Stopped {unit}", since)
    assert f"{unit}: Deactivated successfully." in text, text[-3000:]
    assert "Main process exited" not in text and "Failed with result" not in text, text[-3000:]
    assert show(unit, "ActiveState")["ActiveState"] == "inactive"


def test_the_single_unit_stays_activating_until_its_interface_appears(rig: Rig) -> None:
    """ipecd.service with can.channel vcan0 missing: activating, its STATUS= saying so, for as long as the
    interface is missing (no READY=1 before the bus is open); active (running) once vcan0 is created."""
    rig.del_vcan0()
    run("systemctl", "start", "--no-block", SINGLE)
    waiting = wait_for("STATUS= while vcan0 is missing",
                       lambda: (lambda s: s if s["StatusText"] else None)(unit_state(SINGLE)), START_TIMEOUT_S,
                       seen=lambda: f"{unit_state(SINGLE)}; journal:\n{journal(SINGLE)[-3000:]}")
    assert (waiting["ActiveState"], waiting["SubState"]) == ("activating", "start"), waiting
    assert "waiting" in waiting["StatusText"], waiting
    # and still so a few status periods later (the daemon retries the bus meanwhile): checked by state, the
    # pause only gives it the chance to go wrong
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        state = unit_state(SINGLE)
        assert (state["ActiveState"], state["SubState"]) == ("activating", "start"), state
        time.sleep(0.5)
    rig.add_vcan0()
    rig.emulate()
    state = wait_active(SINGLE, rig)
    assert state["MainPID"] == waiting["MainPID"], (state, waiting)  # the same process, not a restart
    run("systemctl", "stop", SINGLE)
    assert_stopped_cleanly(SINGLE, rig)


@pytest.mark.parametrize("first, second", [(TEMPLATE, SINGLE), (SINGLE, TEMPLATE)])
def test_switching_units_needs_the_state_directories_removed_as_the_readme_says(rig: Rig, first: str,
                                                                                second: str) -> None:
    """systemd/README.md: use one unit on a machine. Under DynamicUser=, StateDirectory=ipecd makes
    /var/lib/ipecd a link to private/ipecd, StateDirectory=ipecd/%I a directory holding a link vcan0 ->
    ../private/ipecd/vcan0; the second unit to start finds the first's and fails with
    status=238/STATE_DIRECTORY ("File exists"). The switch the README gives (stop the old unit, remove
    /var/lib/ipecd and /var/lib/private/ipecd) lets the second start, in either order."""
    rig.add_vcan0()
    rig.emulate()
    run("systemctl", "start", "--no-block", first)
    wait_active(first, rig)
    run("systemctl", "stop", first)
    assert_stopped_cleanly(first, rig)

    run("systemctl", "start", "--no-block", second)
    refused = wait_in_journal(second, "status=238/STATE_DIRECTORY", rig.since, START_TIMEOUT_S)
    assert "Failed to set up special execution directory in /var/lib: File exists" in refused, refused[-3000:]
    run("systemctl", "stop", second)
    run("systemctl", "reset-failed", second, check=False)

    assert Path("/var/lib/private/ipecd").is_dir()  # the first unit's, which the switch removes
    remove_state_directories()
    restarted = time.time()
    run("systemctl", "start", "--no-block", second)
    wait_active(second, rig)
    rig.stop("emulate")
    run("systemctl", "stop", second)
    assert_stopped_cleanly(second, rig, since=restarted)


def test_the_sysctl_drop_in_gives_the_daemon_its_receive_buffer(rig: Rig) -> None:
    """systemd/sysctl.d/60-ipecd.conf raises net.core.rmem_max: the unit (no capability) then gets the
    4 MiB it asks for, and the daemon does not warn (it does on a stock kernel's 208 KiB)."""
    before = Path("/proc/sys/net/core/rmem_max").read_text().strip()
    run("/lib/systemd/systemd-sysctl", str(UNITS / "sysctl.d" / "60-ipecd.conf"))  # as at boot
    try:
        rig.add_vcan0()
        rig.emulate()
        run("systemctl", "start", "--no-block", TEMPLATE)
        wait_active(TEMPLATE, rig)
        text = journal(TEMPLATE, rig.since)
        assert "CAN socketcan vcan0 open" in text and "receive buffer" not in text, text[-3000:]
        rig.stop("emulate")
        run("systemctl", "stop", TEMPLATE)
    finally:
        Path("/proc/sys/net/core/rmem_max").write_text(before)


def test_a_hung_daemon_is_killed_by_the_watchdog_and_restarted(rig: Rig) -> None:
    """SIGSTOP the main process: no WATCHDOG=1 for WatchdogSec=5, systemd kills it (SIGABRT) and, by
    Restart=on-failure, starts a new one, which becomes active again."""
    rig.add_vcan0()
    rig.emulate()
    run("systemctl", "start", "--no-block", TEMPLATE)
    first = wait_active(TEMPLATE, rig)
    os.kill(int(first["MainPID"]), signal.SIGSTOP)
    wait_for("systemd's watchdog timeout in the journal", lambda: "Watchdog timeout" in journal(TEMPLATE),
             seen=lambda: f"{unit_state(TEMPLATE)}; journal:\n{journal(TEMPLATE)[-2000:]}")
    second = wait_for("a new main process, active (running)",
                      lambda: (lambda s: s if s["MainPID"] not in ("0", first["MainPID"])
                               and (s["ActiveState"], s["SubState"]) == ("active", "running") else None)(
                          unit_state(TEMPLATE)), START_TIMEOUT_S,
                      seen=lambda: f"{unit_state(TEMPLATE)}; journal:\n{journal(TEMPLATE)[-2000:]}")
    assert int(second["NRestarts"]) >= 1, second
    text = journal(TEMPLATE)
    assert "Failed with result 'watchdog'" in text, text[-3000:]


def test_the_watchdog_is_armed_before_ready(rig: Rig) -> None:
    """systemd/README.md: the pings start with the loop's first pass, before READY=1, and systemd arms the
    watchdog on any WATCHDOG=1. ipecd.service waiting for a missing vcan0 (activating, its loop running)
    and then SIGSTOPped is killed by the watchdog all the same, not left activating for good
    (TimeoutStartSec=infinity)."""
    rig.del_vcan0()
    run("systemctl", "start", "--no-block", SINGLE)
    waiting = wait_for("STATUS= waiting while vcan0 is missing",
                       lambda: (lambda s: s if "waiting" in s["StatusText"] else None)(unit_state(SINGLE)),
                       START_TIMEOUT_S, seen=lambda: f"{unit_state(SINGLE)}; journal:\n{journal(SINGLE)[-3000:]}")
    assert waiting["ActiveState"] == "activating", waiting
    os.kill(int(waiting["MainPID"]), signal.SIGSTOP)
    wait_for("systemd's watchdog timeout in the journal", lambda: "Watchdog timeout" in journal(SINGLE, rig.since),
             seen=lambda: f"{unit_state(SINGLE)}; journal:\n{journal(SINGLE, rig.since)[-2000:]}")
    text = journal(SINGLE, rig.since)
    assert "Failed with result 'watchdog'" in text, text[-3000:]


def test_removing_the_interface_stops_the_template_unit(rig: Rig) -> None:
    """BindsTo=sys-subsystem-net-devices-vcan0.device: `ip link del vcan0` stops ipecd@vcan0."""
    rig.add_vcan0()
    rig.emulate()
    run("systemctl", "start", "--no-block", TEMPLATE)
    wait_active(TEMPLATE, rig)
    rig.stop("emulate")
    run("ip", "link", "del", "dev", "vcan0")
    assert_stopped_cleanly(TEMPLATE, rig)


def test_memory_deny_write_execute_experiment(rig: Rig) -> None:
    """Not a contract (the shipped units leave MemoryDenyWriteExecute= off, unverified): the template with it
    on, to see whether Zenoh's and orjson's native code run under it."""
    extra = ETC_UNITS / "ipecd@.service.d" / "zz-mdwe.conf"
    extra.write_text("[Service]\nMemoryDenyWriteExecute=yes\n")
    run("systemctl", "daemon-reload")
    try:
        rig.add_vcan0()
        rig.emulate()
        run("systemctl", "start", "--no-block", TEMPLATE)
        wait_active(TEMPLATE, rig)
        rig.echo()
        wait_for("poses at the subscriber", lambda: (rig.alive(), len(rig.poses()) >= 20)[1], START_TIMEOUT_S,
                 seen=lambda: f"{len(rig.poses())} poses; echo stderr: {rig.stderr('echo')}")
        rig.stop("emulate")
        run("systemctl", "stop", TEMPLATE)
        assert_stopped_cleanly(TEMPLATE, rig)
    finally:
        extra.unlink()
        run("systemctl", "daemon-reload")
