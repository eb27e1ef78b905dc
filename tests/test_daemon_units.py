"""The systemd units: `systemd-analyze verify` finds nothing to say, and the contract's settings are there."""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parent.parent / "systemd"
UNITS = ("ipecd.service", "ipecd@.service")


def unit(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # keys are case-sensitive
    parser.read(SYSTEMD / name)
    return parser


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_systemd_analyze_verify_is_silent_on_the_units(tmp_path):
    # verify needs ExecStart to exist: point it at this venv's ipecd
    ipecd = Path(sys.executable).with_name("ipecd")
    for name in UNITS:
        text = (SYSTEMD / name).read_text().replace("/usr/local/bin/ipecd", str(ipecd))
        (tmp_path / name).write_text(text)
    result = subprocess.run(["systemd-analyze", "verify", "--man=no", "ipecd.service", "ipecd@vcan0.service"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    ours = [line for line in (result.stdout + result.stderr).splitlines() if "ipecd" in line]
    assert result.returncode == 0 and not ours, result.stdout + result.stderr


SYSTEMD_BINARY = Path("/lib/systemd/systemd")


def unit_dependencies(dump: str, name: str) -> set[str]:
    """The 'Kind: unit' lines of one unit in `systemd --test`'s dump, without their origins."""
    block = dump.split(f"-> Unit {name}:", 1)[1].split("-> Unit ", 1)[0]
    return {line.strip().split(" (", 1)[0] for line in block.splitlines() if ": " in line}


@pytest.mark.skipif(not SYSTEMD_BINARY.exists(), reason="systemd is not installed here")
def test_the_boot_does_not_wait_for_the_bus():
    """ipecd.service is activating until READY=1, which waits for can0, with no start timeout: the boot's
    multi-user.target, which wants it, must not be ordered after it. systemd itself computes the boot's
    transaction here (`systemd --test`, which refuses to run as root: it is run as nobody then, on units in
    a directory of its own that nobody can read: pytest's tmp_path is not)."""
    with tempfile.TemporaryDirectory() as scratch:
        result = boot_transaction(Path(scratch))
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr
    target = unit_dependencies(result.stdout, "multi-user.target")
    assert "Wants: ipecd.service" in target and "After: ipecd.service" not in target
    ours = unit_dependencies(result.stdout, "ipecd.service")
    # what DefaultDependencies=no took away, put back: after early boot, stopped before shutdown
    assert {"Requires: sysinit.target", "After: sysinit.target", "After: basic.target",
            "Conflicts: shutdown.target", "Before: shutdown.target", "After: network-online.target"} <= ours


def boot_transaction(units: Path) -> subprocess.CompletedProcess[str]:
    """The boot's transaction with ipecd.service enabled, as `systemd --test` dumps it."""
    text = (SYSTEMD / "ipecd.service").read_text().replace("/usr/local/bin/ipecd", "/bin/true")
    (units / "ipecd.service").write_text(text)
    (units / "multi-user.target.wants").mkdir()
    (units / "multi-user.target.wants" / "ipecd.service").symlink_to("../ipecd.service")
    for path in (units, units / "ipecd.service", units / "multi-user.target.wants"):
        path.chmod(0o755)
    command = [str(SYSTEMD_BINARY), "--test", "--system", "--unit=multi-user.target", "--no-pager"]
    if os.geteuid() == 0:
        command = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *command]
    # the trailing colon: the system's own unit directories after this one
    return subprocess.run(command, env={**os.environ, "SYSTEMD_UNIT_PATH": f"{units}:"},
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", UNITS)
def test_units_are_notify_with_watchdog_restart_and_hardening(name):
    service = unit(name)["Service"]
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    assert service["Restart"] == "on-failure" and float(service["WatchdogSec"]) > 0
    assert service["DynamicUser"] == "yes" and service["StateDirectory"].startswith("ipecd")
    assert service["CapabilityBoundingSet"] == "" and service["NoNewPrivileges"] == "yes"
    assert service["ProtectSystem"] == "strict"
    families = set(service["RestrictAddressFamilies"].split())
    assert {"AF_CAN", "AF_UNIX", "AF_INET", "AF_INET6"} <= families
    assert "PrivateNetwork" not in service  # it would hide the CAN interface
    assert unit(name)["Unit"]["StartLimitBurst"]


def test_the_template_takes_the_interface_from_the_instance():
    """%I, unescaped, is the interface (can-left for ipecd@can\\x2dleft); %i, escaped, names its device unit."""
    u = unit("ipecd@.service")
    assert u["Service"]["ExecStart"].endswith("--iface %I") and u["Service"]["StateDirectory"] == "ipecd/%I"
    assert "%i" not in u["Service"]["ExecStart"]
    assert u["Unit"]["BindsTo"] == "sys-subsystem-net-devices-%i.device"
    assert u["Install"]["WantedBy"] == "sys-subsystem-net-devices-%i.device"  # started when it appears


def test_the_modules_the_units_cannot_load_are_loaded_at_boot():
    lines = (SYSTEMD / "modules-load.d" / "ipecd.conf").read_text().splitlines()
    assert {"can", "can_raw", "can_bcm"} <= {line.strip() for line in lines if not line.startswith("#")}


def test_the_sysctl_drop_in_lets_the_receive_buffer_be_what_the_daemon_asks_for():
    """The units grant no CAP_NET_ADMIN: the kernel caps the socket's buffer at net.core.rmem_max."""
    from ipecd.rx import RECEIVE_BUFFER_BYTES

    lines = (SYSTEMD / "sysctl.d" / "60-ipecd.conf").read_text().splitlines()
    settings = dict(line.replace(" ", "").split("=") for line in lines if line.strip() and not line.startswith("#"))
    assert settings == {"net.core.rmem_max": str(RECEIVE_BUFFER_BYTES)}


def test_the_network_example_sets_bitrate_and_bus_off_restart():
    net = unit("80-can.network")
    assert net["CAN"]["BitRate"] and net["CAN"]["RestartSec"]


def test_the_units_run_the_ipecd_the_install_instructions_put_where_the_unit_can_see_it():
    """systemd/README.md said `pipx install` and a symlink to /usr/bin/ipecd: that pipx puts ipecd in
    ~/.local, which ProtectHome=yes hides from the unit (status 203/EXEC). `pipx install --global`
    (pipx >= 1.5) links it as /usr/local/bin/ipecd, the units' ExecStart=."""
    readme = (SYSTEMD / "README.md").read_text()
    binaries = {unit(name)["Service"]["ExecStart"].split()[0] for name in UNITS}
    assert binaries == {"/usr/local/bin/ipecd"}
    assert all(unit(name)["Service"]["ProtectHome"] == "yes" for name in UNITS)
    assert "sudo pipx install --global ." in readme and "The units run `/usr/local/bin/ipecd`" in readme
    assert "ln -s /opt/ipecd/bin/ipecd /usr/local/bin/ipecd" in readme


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_systemd_analyze_verify_is_silent_on_the_vm_tests_drop_ins(tmp_path):
    """tests/test_systemd_vm.py's drop-ins (the venv's ipecd, BindReadOnlyPaths=, ProtectHome=tmpfs where
    the interpreter is under a home) on the shipped units: a mistake in them shows here, without the VM."""
    from test_systemd_vm import drop_in

    for name, args in (("ipecd@.service", "--config /etc/ipecd/ipecd.yaml --iface %I"),
                       ("ipecd.service", "--config /etc/ipecd/ipecd.yaml")):
        (tmp_path / name).write_text((SYSTEMD / name).read_text())
        (tmp_path / f"{name}.d").mkdir()
        (tmp_path / f"{name}.d" / "test.conf").write_text(drop_in(name, args))
    env = dict(os.environ, SYSTEMD_UNIT_PATH=f"{tmp_path}:")
    result = subprocess.run(["systemd-analyze", "verify", "--man=no", "ipecd.service", "ipecd@vcan0.service"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60, env=env)
    ours = [line for line in (result.stdout + result.stderr).splitlines() if "ipecd" in line]
    assert result.returncode == 0 and not ours, result.stdout + result.stderr
