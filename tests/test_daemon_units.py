"""The systemd units: `systemd-analyze verify` finds nothing to say, and the contract's settings are there."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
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
        text = (SYSTEMD / name).read_text().replace("/usr/bin/ipecd", str(ipecd))
        (tmp_path / name).write_text(text)
    result = subprocess.run(["systemd-analyze", "verify", "--man=no", "ipecd.service", "ipecd@vcan0.service"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    ours = [line for line in (result.stdout + result.stderr).splitlines() if "ipecd" in line]
    assert result.returncode == 0 and not ours, result.stdout + result.stderr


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
