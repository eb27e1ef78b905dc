"""Shared test machinery: the `vcan` marker, a guard against leaked CAN buses, and small fixtures.

A test marked `vcan` needs a real SocketCAN interface: `$IPECD_TEST_CAN` (default `vcan0`). Where it
is missing or down the test is skipped with the reason, except under `IPECD_REQUIRE_VCAN=1` (set by
tests/vm/run-vcan-tests inside its VM), where that is a failure: CI must not pass with the suite
silently skipped. Likewise under `IPECD_REQUIRE_ALL=1` (set by .ci/run) any test that skips (a tool
missing, not root, no interface down) fails with its reason: CI installs everything, so a skip there
means that a test CI counts on did not run.

Fixtures for everyone: `free_tcp_port`, `zenoh_endpoint`, `udp_multicast_channel`; for vcan tests:
`vcan_channel`, `vcanfd_channel`, `scratch_vcan`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import zlib
from collections.abc import Iterator
from pathlib import Path

import pytest

ARPHRD_CAN = 280
IFF_UP = 0x1
CAN_MTU = 16
CANFD_MTU = 72
_SYS_NET = Path("/sys/class/net")


def _require_vcan() -> bool:
    return os.environ.get("IPECD_REQUIRE_VCAN", "") == "1"


def can_interface_problem(name: str, mtu: int | None = None) -> str | None:
    """Why `name` cannot carry the vcan tests, or None if it is a CAN interface that is up."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN (SocketCAN is Linux only)"
    link = _SYS_NET / name
    if not link.exists():
        return f"no CAN interface {name!r} here"
    if int((link / "type").read_text()) != ARPHRD_CAN:
        return f"{name!r} is not a CAN interface"
    if not int((link / "flags").read_text(), 16) & IFF_UP:
        return f"{name!r} is down"
    if mtu is not None and int((link / "mtu").read_text()) != mtu:
        return f"{name!r} has mtu {int((link / 'mtu').read_text())}, not {mtu}"
    return None


def _unavailable(problem: str) -> None:
    """Skip with the reason; under IPECD_REQUIRE_VCAN=1 fail instead."""
    hint = "; tests/vm/run-vcan-tests runs the vcan suite in a VM"
    if _require_vcan():
        pytest.fail(f"IPECD_REQUIRE_VCAN=1 but {problem}", pytrace=False)
    pytest.skip(problem + hint)


def _no_skip(report: pytest.TestReport | pytest.CollectReport, what: str) -> None:
    """Under IPECD_REQUIRE_ALL=1 a skip (of a test, or of a whole file at its collection) fails."""
    if report.skipped and os.environ.get("IPECD_REQUIRE_ALL", "") == "1" and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"IPECD_REQUIRE_ALL=1 (CI installs everything) but {what} skipped: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    _no_skip(outcome.get_result(), "the test")  # type: ignore[attr-defined]


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    outcome = yield
    _no_skip(outcome.get_result(), "the file")  # type: ignore[attr-defined]


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is None:
        return
    problem = can_interface_problem(os.environ.get("IPECD_TEST_CAN", "vcan0"))
    if problem is not None:
        _unavailable(problem)


# --- every test ---------------------------------------------------------------------------------

@pytest.fixture(autouse=True)
def no_can_bus_left_open(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Fail any test that leaves a python-can bus open (as python-can's own test suite does).

    Every bus constructed during the test is remembered (python-can backends end their constructor in
    `BusABC.__init__`); any not shut down at the end is shut down and the test fails. Buses of fixtures
    wider than a function are created before this fixture and are not checked.
    """
    import can

    opened: list[can.BusABC] = []
    original_init = can.BusABC.__init__

    def remembering_init(self: can.BusABC, *args: object, **kwargs: object) -> None:
        original_init(self, *args, **kwargs)
        opened.append(self)

    monkeypatch.setattr(can.BusABC, "__init__", remembering_init)
    yield
    left_open = [bus for bus in opened if not bus._is_shutdown]
    for bus in left_open:
        bus.shutdown()
    if left_open:
        pytest.fail(f"the test left {len(left_open)} CAN bus(es) open: "
                    + ", ".join(f"{type(b).__name__} {b.channel_info}" for b in left_open), pytrace=False)


@pytest.fixture
def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the kernel's choice, so parallel runs differ)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def zenoh_endpoint(free_tcp_port: int) -> str:
    """`tcp/127.0.0.1:<free port>`: listen on it in one peer and connect to it from the other."""
    return f"tcp/127.0.0.1:{free_tcp_port}"


@dataclasses.dataclass(frozen=True)
class UdpMulticastChannel:
    """A udp_multicast "bus" of its own: a group address and a port no other test uses.

    The port matters as much as the group: Linux delivers to a socket bound to `0.0.0.0:port` the
    datagrams of every group joined on the host for that port (IP_MULTICAST_ALL), so two tests on
    the same port hear each other even with different groups.
    """

    channel: str
    port: int

    @property
    def bus_kwargs(self) -> dict[str, object]:
        """For `can.Bus(**bus_kwargs)` in this process."""
        return {"interface": "udp_multicast", "channel": self.channel, "port": self.port}

    @property
    def env(self) -> dict[str, str]:
        """For a child process: python-can reads the port from `CAN_CONFIG` (the config has no key for it)."""
        return {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": self.channel,
                "CAN_CONFIG": json.dumps({"port": self.port})}


@pytest.fixture
def udp_multicast_channel(request: pytest.FixtureRequest) -> UdpMulticastChannel:
    """A unique udp_multicast channel per test: group 239.x.y.z from the test's id and process, a free port."""
    digest = zlib.crc32(f"{os.getpid()}:{request.node.nodeid}".encode())
    group = f"239.{(digest >> 16) & 0xFF}.{(digest >> 8) & 0xFF}.{max(digest & 0xFF, 1)}"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = int(s.getsockname()[1])
    return UdpMulticastChannel(group, port)


# --- vcan tests ---------------------------------------------------------------------------------

@pytest.fixture
def vcan_channel() -> str:
    """The classic-CAN interface of the vcan suite ($IPECD_TEST_CAN, default vcan0), checked to be up."""
    name = os.environ.get("IPECD_TEST_CAN", "vcan0")
    problem = can_interface_problem(name)
    if problem is not None:
        _unavailable(problem)
    return name


@pytest.fixture
def vcanfd_channel() -> str:
    """A CAN FD interface (mtu 72) for the FD tests ($IPECD_TEST_CANFD, default vcanfd0), checked to be up."""
    name = os.environ.get("IPECD_TEST_CANFD", "vcanfd0")
    problem = can_interface_problem(name, mtu=CANFD_MTU)
    if problem is not None:
        _unavailable(problem)
    return name


class ScratchVcan:
    """A vcan interface that one test owns, so it may take it down, delete and re-create it."""

    def __init__(self, name: str) -> None:
        self.name = name

    def _ip(self, *args: str) -> None:
        subprocess.run(["ip", "link", *args], check=True, capture_output=True, timeout=10)

    @property
    def exists(self) -> bool:
        return (_SYS_NET / self.name).exists()

    def create(self) -> None:
        """Add it as a classic vcan (mtu 16) and bring it up."""
        self._ip("add", "dev", self.name, "type", "vcan")
        self._ip("set", "dev", self.name, "mtu", str(CAN_MTU))
        self.up()

    def up(self) -> None:
        self._ip("set", "dev", self.name, "up")

    def down(self) -> None:
        self._ip("set", "dev", self.name, "down")

    def delete(self) -> None:
        self._ip("delete", "dev", self.name)


@pytest.fixture
def scratch_vcan(request: pytest.FixtureRequest) -> Iterator[ScratchVcan]:
    """A fresh vcan interface `ipecdtNNNN` (up, mtu 16), deleted afterwards. Needs root and `ip`."""
    if not hasattr(socket, "AF_CAN") or not (_SYS_NET / os.environ.get("IPECD_TEST_CAN", "vcan0")).exists():
        _unavailable("no SocketCAN here")
    if os.geteuid() != 0:
        _unavailable("creating a vcan interface needs root (CAP_NET_ADMIN)")
    link = ScratchVcan(f"ipecdt{zlib.crc32(request.node.nodeid.encode()) % 10000:04d}")
    if link.exists:
        link.delete()
    try:
        link.create()
    except subprocess.CalledProcessError as exc:
        _unavailable(f"cannot create vcan interface {link.name}: {exc.stderr.decode().strip()}")
    except OSError as exc:
        _unavailable(f"cannot run `ip` to create vcan interface {link.name}: {exc}")
    yield link
    if link.exists:
        link.delete()
