"""The daemon's thin adapters: sd_notify, the state file, the managed CAN bus."""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import socket
import subprocess
import sys
import time

import can
import pytest
from daemon_support import host_interface

from ipecd import config, state_file
from ipecd.bus import FIRST_RETRY_S, BusIOError, ManagedBus, can_filters, open_bus
from ipecd.core.types import Pose2D
from ipecd.errors import ConfigError
from ipecd.systemd import Notifier

# --- systemd -------------------------------------------------------------------------------------


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield str(path), sock
    sock.close()


def test_notifier_sends_ready_watchdog_stopping_and_status(notify_socket):
    path, sock = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.ready("up") and n.watchdog_ping() and n.status("fine") and n.stopping()
    got = [sock.recv(4096).decode() for _ in range(4)]
    assert got == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STATUS=fine", "STOPPING=1"]
    n.close()


def test_notifier_abstract_socket():
    name = f"ipecd-test-{os.getpid()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert sock.recv(100) == b"READY=1"
        n.close()
    finally:
        sock.close()


def test_notifier_without_socket_does_nothing():
    n = Notifier({})
    assert not n.enabled and not n.ready() and n.watchdog_interval_s is None


def test_watchdog_interval_is_half_of_watchdog_usec_and_only_for_this_pid():
    assert Notifier({"WATCHDOG_USEC": "3000000"}).watchdog_interval_s == 1.5
    assert Notifier({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_interval_s == 1.5
    assert Notifier({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "1"}).watchdog_interval_s is None
    assert Notifier({"WATCHDOG_USEC": "junk"}).watchdog_interval_s is None


def test_notifier_ignores_a_vanished_socket(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.enabled and not n.ready()


# --- state file ----------------------------------------------------------------------------------

MSG = {"stamp": 1.5, "seq": 7, "frame_id": "odom", "robot": {"x": 1.0, "y": -2.0, "theta": 0.5},
       "trailer": {"x": 0.2, "y": -2.1, "theta": 0.4}, "phi": 0.1,
       "correction": {"robot": 0.0, "trailer": 0.0}, "method": "ipec"}


def test_state_file_round_trip_leaves_no_temporary_files(tmp_path):
    path = tmp_path / "sub" / "pose.json"
    state_file.save(path, MSG)
    state_file.save(path, {**MSG, "seq": 8})
    assert state_file.load(path)["seq"] == 8
    assert state_file.robot_pose(state_file.load(path)) == Pose2D(1.0, -2.0, 0.5)
    assert [p.name for p in path.parent.iterdir()] == ["pose.json"]


def test_state_file_missing_is_none_and_corrupt_is_a_clear_error(tmp_path):
    assert state_file.load(tmp_path / "none.json") is None
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1, "pose": {"robot": {"x": 1}}}')
    with pytest.raises(state_file.StateFileError, match="bad.json: not a saved ipecd pose"):
        state_file.load(bad)
    bad.write_text("{not json")
    with pytest.raises(state_file.StateFileError):
        state_file.load(bad)
    # not text (a torn write on a FAT card): was a UnicodeDecodeError, a traceback at the start instead
    # of "starting at the origin"; and a NaN, which ipecd never writes
    bad.write_bytes(json.dumps({"version": 1, "pose": MSG}).encode() + b"\xff")
    with pytest.raises(state_file.StateFileError, match="bad.json: not a saved ipecd pose"):
        state_file.load(bad)
    bad.write_text(json.dumps({"version": 1, "pose": {**MSG, "phi": math.nan}}))
    with pytest.raises(state_file.StateFileError, match="NaN in the saved pose"):
        state_file.load(bad)
    bad.write_text(json.dumps({"version": 1, "pose": MSG}).replace('"phi": 0.1', '"phi": 1e999'))
    with pytest.raises(state_file.StateFileError, match="1e999 in the saved pose is not a finite number"):
        state_file.load(bad)  # read as inf, it crashed the resume (the pose JSON refuses it)
    bad.write_text(json.dumps({"version": 1, "pose": MSG}).replace('"x": 1.0', '"x": 1' + "0" * 400))
    with pytest.raises(state_file.StateFileError, match="not a saved ipecd pose"):
        state_file.load(bad)  # an integer no float holds: an OverflowError, which crashed the resume too


def test_a_state_file_nested_too_deep_an_unknown_version_or_no_object_is_a_clear_error(tmp_path):
    """'[' x 100000 made json.loads raise RecursionError, which escaped: the daemon died at every start
    (into systemd's start limit) instead of starting at the origin. Version 9 was read as if 1."""
    bad = tmp_path / "bad.json"
    bad.write_text("[" * 100000)
    with pytest.raises(state_file.StateFileError, match="bad.json: not a saved ipecd pose .*RecursionError"):
        state_file.load(bad)
    bad.write_text(json.dumps({"version": 9, "pose": MSG}))
    with pytest.raises(state_file.StateFileError, match="bad.json: a state file of version 9, which this ipecd "
                                                        r"cannot read \(it reads version 1\)"):
        state_file.load(bad)
    for payload in ([1, 2], "pose", {"version": 1, "pose": MSG, "identity": "robot1"}):
        bad.write_text(json.dumps(payload))
        with pytest.raises(state_file.StateFileError, match="bad.json: not a saved ipecd pose"):
            state_file.load(bad)


def test_the_state_file_keeps_its_fields_and_adds_the_identity(tmp_path):
    """A contract others may read: version and pose as before, the identity beside them; a file
    without identity (an older ipecd's) is still read."""
    path = tmp_path / "pose.json"
    state_file.save(path, MSG, {"name": "robot1", "channel": "can0"})
    assert json.loads(path.read_text()) == {"version": 1, "pose": MSG,
                                            "identity": {"name": "robot1", "channel": "can0"}}
    assert state_file.read(path) == (MSG, {"name": "robot1", "channel": "can0"})
    path.write_text(json.dumps({"version": 1, "pose": MSG}))
    assert state_file.read(path) == (MSG, None) and state_file.load(path) == MSG


def test_state_file_refuses_nan(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"version": 1, "pose": {**MSG, "robot": {"x": 1e400, "y": 0, "theta": 0}}}))
    with pytest.raises(state_file.StateFileError):
        state_file.load(path)


@pytest.mark.parametrize("stamp", [10**400, True, "1.5", [1.0]])
def test_a_stamp_that_is_not_a_finite_number_makes_the_state_file_unusable(tmp_path, stamp):
    """A stamp of 10**400 was read as good, and the resume's "saved N s ago" raised OverflowError out of
    every start; a bool or a string was taken too. Null stays good: ipecd writes it for a pose set
    before the first sample."""
    path = tmp_path / "pose.json"
    path.write_text(json.dumps({"version": 1, "pose": {**MSG, "stamp": stamp}}))
    with pytest.raises(state_file.StateFileError, match=r"pose.json: not a saved ipecd pose \(ValueError\(.stamp .* is "
                                                        "not a finite number"):
        state_file.read(path)
    path.write_text(json.dumps({"version": 1, "pose": {**MSG, "stamp": None}}))
    assert state_file.load(path)["stamp"] is None


def test_the_state_file_mode_follows_the_umask(tmp_path):
    """mkstemp made every state file 0600 whatever the umask, though others may read it (the contract)."""
    path = tmp_path / "pose.json"
    old = os.umask(0o022)
    try:
        state_file.save(path, MSG)
        state_file.save(path, {**MSG, "seq": 8})  # the replacing file too
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_only_the_temporaries_of_the_state_files_own_naming_are_removed(tmp_path):
    """A save killed between create and rename left its `.pose.json.XXXXXXXX` for ever, one per kill."""
    path = tmp_path / "pose.json"
    state_file.save(path, MSG)
    leftovers = {state_file._temporary_name(path).name for _ in range(2)} | {".pose.json.abcd_123"}  # mkstemp's too
    kept = {"pose.json", ".pose.json.abc", ".pose.json.abcd12345", ".other.json.abcd1234", "pose.json.abcd1234",
            "pose.json.refused-20261225T051500Z"}
    for name in leftovers | kept - {"pose.json"}:
        (tmp_path / name).write_text("{")
    assert state_file.remove_temporaries(path) == len(leftovers)
    assert {p.name for p in tmp_path.iterdir()} == kept and state_file.load(path) == MSG
    assert state_file.remove_temporaries(tmp_path / "missing" / "pose.json") == 0


def test_state_file_default_path():
    assert state_file.default_path("/x/p.json", {}) == state_file.Path("/x/p.json")
    assert state_file.default_path(None, {"STATE_DIRECTORY": "/var/lib/ipecd"}) == state_file.Path(
        "/var/lib/ipecd/pose.json")
    assert state_file.default_path(None, {}) is None


# --- bus -----------------------------------------------------------------------------------------

def virtual_cfg(channel: str) -> config.Can:
    return config.from_mapping({"can": {"interface": "virtual", "channel": channel}}).can


def test_kernel_filters_pass_only_the_four_standard_ids():
    assert can_filters(config.CanIds()) == [
        {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x080, 0x181, 0x182, 0x183)]


def test_open_bus_on_virtual_passes_every_frame_to_the_decoder_including_error_frames():
    # python-can filters in software on non-kernel interfaces and would drop error frames with the
    # strangers; the decoder counts the strangers instead
    cfg = virtual_cfg("adapters-filters")
    bus = open_bus(cfg, config.CanIds())
    peer = can.Bus(interface="virtual", channel="adapters-filters")
    try:
        peer.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\0"))
        peer.send(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))
        peer.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\1"))
        got = [bus.recv(1.0) for _ in range(3)]
        assert [(m.arbitration_id, m.is_error_frame) for m in got] == [(0x123, False), (0x004, True), (0x181, False)]
        assert bus.filters is None
    finally:
        peer.shutdown()
        bus.shutdown()


def test_unknown_interface_is_a_config_error():
    cfg = config.Can(interface="no-such-interface")  # past the configuration's own check, which refuses it
    with pytest.raises(ConfigError, match="can.interface"):
        open_bus(cfg, config.CanIds())


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_missing_bus_is_retried_with_exponential_backoff_up_to_reopen_max():
    # a fake opener: a CAN interface that appears after some attempts cannot be produced on this kernel
    attempts = []
    cfg = config.from_mapping({"can": {"interface": "virtual", "channel": "adapters-backoff",
                                       "reopen_max_s": 0.5}}).can
    clock = Clock()

    def opener(c, ids):
        attempts.append(clock.t)
        if len(attempts) < 6:
            raise BusIOError("cannot open CAN socketcan can9", errno.ENODEV)
        return open_bus(c, ids)

    bus = ManagedBus(cfg, config.CanIds(), clock=clock, opener=opener)
    for _ in range(5000):
        if bus.ensure_open():
            break
        clock.t += 0.001
    try:
        gaps = [b - a for a, b in zip(attempts, attempts[1:], strict=False)]
        assert gaps == pytest.approx([0.1, 0.2, 0.4, 0.5, 0.5], abs=0.0015)
        assert bus.is_open and bus.opens == 1 and bus.last_error is None
    finally:
        bus.close()


def test_a_known_interface_whose_driver_is_missing_here_is_retried_and_said_not_a_loop_of_tracebacks(caplog):
    """NI-CAN is a python-can interface that needs Windows: opening it here is a ConfigError from
    python-can's CanInterfaceNotImplementedError (a real open, no fake). The daemon's bus retries it
    with backoff, logs it once as an error and keeps it in last_error, as it does a missing channel."""
    cfg = config.from_mapping({"can": {"interface": "nican", "channel": "CAN0", "reopen_max_s": 0.5}}).can
    clock = Clock()
    bus = ManagedBus(cfg, config.CanIds(), clock=clock)
    with caplog.at_level(logging.WARNING, logger="ipecd.bus"):
        opened = [bus.ensure_open() for _ in range(3)]  # the 2nd and 3rd wait for the backoff
        clock.t += 1.0
        opened.append(bus.ensure_open())  # tried again: the same error, not logged again
    assert opened == [False] * 4 and not bus.is_open and bus.opens == 0
    assert "can.interface: 'nican' is not usable here" in bus.last_error
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "retrying with backoff" in errors[0].getMessage()


def _ics_installed() -> bool:
    import importlib.util

    return importlib.util.find_spec("ics") is not None


@pytest.mark.parametrize(("interface", "error", "said"), [
    ("socketcand", "TypeError", "cannot open CAN socketcand can0: TypeError("),
    pytest.param("neovi", "ConfigError", "can.interface: 'neovi' needs a package that is not installed here: "
                 "Please install python-ics",
                 marks=pytest.mark.skipif(_ics_installed(), reason="python-ics is installed here")),
])
def test_whatever_python_can_raises_at_open_is_the_bus_waiting_with_its_reason(interface, error, said, caplog):
    """Real opens, no fake: python-can's socketcand without host and port raises TypeError, neovi
    without python-ics ImportError. Both escaped ensure_open (only CanError, OSError and ValueError
    were caught), so that every pass of the loop failed. Now each is a bus that does not open:
    last_error says why, logged once, retried with backoff."""
    cfg = config.from_mapping({"can": {"interface": interface, "channel": "can0", "reopen_max_s": 0.5}}).can
    clock = Clock()
    bus = ManagedBus(cfg, config.CanIds(), clock=clock)
    with caplog.at_level(logging.WARNING, logger="ipecd.bus"):
        opened = [bus.ensure_open()]
        clock.t += 1.0
        opened.append(bus.ensure_open())
    assert opened == [False, False] and not bus.is_open and bus.opens == 0
    assert said in bus.last_error, bus.last_error
    assert [r.levelno for r in caplog.records if r.name == "ipecd.bus"] == [
        logging.ERROR if error == "ConfigError" else logging.WARNING]


def test_a_misspelt_interface_is_a_configuration_error_naming_the_valid_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"can.interface: 'socketcann' is not a python-can interface \(one of "
                                          r".*socketcan, socketcand, .*udp_multicast, .*virtual\)"):
        config.from_mapping({"can": {"interface": "socketcann"}})
    cfg_path = tmp_path / "typo.yaml"
    cfg_path.write_text("can: {interface: socketcann}\n")
    done = subprocess.run([sys.executable, "-m", "ipecd", "--config", str(cfg_path)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and "can.interface: 'socketcann' is not a python-can interface" in done.stderr
    done = subprocess.run([sys.executable, "-m", "ipecd", "check-config", str(cfg_path)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and "not a python-can interface" in done.stderr


@pytest.mark.skipif(host_interface(up=True) is None, reason="no network interface here is up")
def test_a_socketcan_channel_that_is_no_can_interface_says_so():
    """can.channel eth0 (or lo): the kernel's bind refuses it with ENODEV, and the status said "no such
    device" for an interface that is there. sysfs says what it is (this kernel has no SocketCAN at all:
    without the check, the open failed for that reason instead)."""
    channel = host_interface(up=True)
    with pytest.raises(ConfigError, match=rf"can.channel: {channel} is a network interface of this host but not a "
                       r"CAN one \(its type is \d+, a CAN interface's is 280\)"):
        open_bus(config.Can(interface="socketcan", channel=channel), config.CanIds())


def test_missing_bus_error_names_the_channel_and_errno_meaning():
    err = BusIOError("cannot open CAN socketcan can9", errno.ENODEV)
    assert str(err) == "cannot open CAN socketcan can9 (no such device)" and err.errno == errno.ENODEV


class FlakyBus:
    """A python-can bus double whose send/recv raise chosen OS errors: ENOBUFS, ENETDOWN and ENODEV
    cannot be produced on demand without a real SocketCAN interface, which this kernel does not have.
    Raised as python-can's socketcan raises them: a CanOperationError from the OSError."""

    def __init__(self, send_errors=(), recv_errors=()) -> None:
        self.send_errors = list(send_errors)
        self.recv_errors = list(recv_errors)
        self.sent = []
        self.shut = False

    def send(self, msg, timeout=None):
        if self.send_errors:
            code = self.send_errors.pop(0)
            raise can.CanOperationError(f"Failed to transmit: {os.strerror(code)}", code) from OSError(
                code, os.strerror(code))
        self.sent.append(msg)

    def recv(self, timeout=None):
        if self.recv_errors:
            code = self.recv_errors.pop(0)
            raise can.CanOperationError(f"Failed to receive: {os.strerror(code)}", code) from OSError(
                code, os.strerror(code))
        return can.Message(arbitration_id=0x181)

    def shutdown(self):
        self.shut = True


def managed(fake) -> ManagedBus:
    bus = ManagedBus(virtual_cfg("unused"), config.CanIds(), opener=lambda c, i: fake)
    assert bus.ensure_open()
    return bus


def test_enobufs_on_send_is_retried_then_sent():
    fake = FlakyBus(send_errors=[errno.ENOBUFS] * 3)
    bus = managed(fake)
    assert bus.send(can.Message(arbitration_id=0x80), budget_s=0.01)
    assert len(fake.sent) == 1 and bus.send_retries == 3 and bus.send_dropped == 0


def test_enobufs_that_persists_gives_up_within_the_budget_and_keeps_the_bus():
    fake = FlakyBus(send_errors=[errno.ENOBUFS] * 100000)
    bus = managed(fake)
    t0 = time.monotonic()
    assert not bus.send(can.Message(arbitration_id=0x80), budget_s=0.002)
    assert time.monotonic() - t0 < 1.0  # loose safety bound (a stalled host); the budget is 2 ms
    assert len(fake.send_errors) > 99_000  # it gave up after a few attempts, not after the 100 000 errors
    assert bus.send_dropped == 1 and bus.is_open and not fake.shut


class VendorStatusBus(FlakyBus):
    """python-can's kvaser backend raises CANLIBOperationError with canlib's own status in error_code,
    -13 (canERR_TXBUFOFL) for a full transmit buffer, with no OSError behind it. A stand-in: python-can
    raises it only from canlib, which is not installed here; the error is built as CANLIBError builds it."""

    def __init__(self, full_for: int) -> None:
        super().__init__()
        self.full_for = full_for

    def send(self, msg, timeout=None):
        if self.full_for:
            self.full_for -= 1
            raise can.CanOperationError("Function canWrite failed - Transmit buffer overflow", -13)
        super().send(msg, timeout)


def test_a_vendor_status_code_is_no_errno_so_a_full_transmit_buffer_is_retried_and_the_bus_kept():
    """-13 read as an errno was a bus fault: the bus closed and reopened, its receive queue lost."""
    fake = VendorStatusBus(full_for=3)
    bus = ManagedBus(config.Can(interface="kvaser", channel="0"), config.CanIds(), opener=lambda c, i: fake)
    assert bus.ensure_open()
    assert bus.send(can.Message(arbitration_id=0x80), budget_s=0.5)
    assert len(fake.sent) == 1 and bus.send_retries == 3 and bus.send_dropped == 0
    assert bus.is_open and not fake.shut and bus.losses == 0 and bus.opens == 1


def test_error_codes_are_errnos_only_from_an_os_error_behind_them():
    from ipecd.bus import _errno_of

    vendor = can.CanOperationError("Function canWrite failed - Transmit buffer overflow", -13)
    assert _errno_of(vendor) is None  # kvaser's canlib status, no errno
    for message, code in (("Failed to transmit: No buffer space available", errno.ENOBUFS),  # socketcan's
                          ("failed to send via socket", errno.ENETDOWN)):  # udp_multicast's
        try:
            raise can.CanOperationError(message) from OSError(code, "as python-can raises it")
        except can.CanOperationError as exc:
            assert _errno_of(exc) == code
    assert _errno_of(OSError(errno.ENODEV, "No such device")) == errno.ENODEV


class RefusingBus(FlakyBus):
    """A bus whose send raises `refusal` while it is set: python-can's socketcan raises
    CanOperationError("Transmit buffer full") without an errno when the socket is not writable, pcan
    its PcanCanOperationError; neither can be had here (no SocketCAN, no PCAN-Basic): a stand-in."""

    refusal: Exception | None = None

    def send(self, msg, timeout=None):
        if self.refusal is not None:
            raise self.refusal
        super().send(msg, timeout)


def test_send_failures_without_an_errno_are_logged_at_1_2_4_8_and_in_last_error_until_a_send_works(caplog):
    """They were retried, dropped and counted, and said nowhere: no log line, last_error null."""
    fake = RefusingBus()
    fake.refusal = can.CanOperationError("Transmit buffer full")
    bus = managed(fake)
    with caplog.at_level(logging.INFO, logger="ipecd.bus"):
        dropped = [bus.send(can.Message(arbitration_id=0x80), budget_s=0.0) for _ in range(100)]
    assert dropped == [False] * 100 and bus.send_dropped == 100 and bus.is_open and bus.losses == 0
    said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(said) == 7, said  # the 1st, 2nd, 4th, ..., 64th
    assert said[-1] == "CAN unused: send failed: Transmit buffer full; frame dropped (64 in a row)"
    assert bus.last_error == "CAN unused: send failed: Transmit buffer full"
    fake.refusal = None
    assert bus.send(can.Message(arbitration_id=0x80), budget_s=0.0) and bus.last_error is None
    fake.refusal = can.CanOperationError("Transmit buffer full")  # a new row, said at once (not at the 128th)
    with caplog.at_level(logging.INFO, logger="ipecd.bus"):
        assert not bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
    assert caplog.records[-1].getMessage().endswith("frame dropped (1 in a row)")


def test_a_send_that_fails_with_an_error_python_can_does_not_raise_is_dropped_at_once_with_its_traceback(caplog):
    """A TypeError is a bug, not a full queue: it was retried for the whole budget, and said nowhere."""
    fake = RefusingBus()
    fake.refusal = TypeError("a bug in a backend")
    bus = managed(fake)
    with caplog.at_level(logging.WARNING, logger="ipecd.bus"):
        assert not bus.send(can.Message(arbitration_id=0x80), budget_s=1.0)
    assert bus.send_retries == 0 and bus.send_dropped == 1 and bus.is_open
    assert bus.last_error == "CAN unused: send failed: TypeError('a bug in a backend')"
    (record,) = caplog.records
    assert record.exc_info is not None and record.exc_info[0] is TypeError


def test_enetdown_keeps_the_socket_and_marks_the_link_down_until_a_frame_arrives():
    fake = FlakyBus(recv_errors=[errno.ENETDOWN])
    bus = managed(fake)
    assert bus.recv(0.01) is None
    assert bus.link_down and bus.is_open and not bus.working and "link down" in bus.last_error
    assert bus.recv(0.01) is not None and bus.working


@pytest.mark.skipif(host_interface(up=False) is None, reason="no network interface here is down")
def test_frames_queued_before_the_link_went_down_do_not_end_the_link_down():
    """A daemon behind its bus when the link goes down gets ENETDOWN, then the frames its socket had
    queued before (seen in the VM under load: the status went `stale`, never `degraded`). The link
    is a real interface of this host that is down; the bus double only replays that order."""
    fake = FlakyBus(recv_errors=[errno.ENETDOWN])
    bus = ManagedBus(virtual_cfg(host_interface(up=False)), config.CanIds(), opener=lambda c, i: fake)
    assert bus.ensure_open()
    assert bus.recv(0.01) is None and bus.link_down
    assert bus.recv(0.01) is not None  # a frame from before the outage, delivered after the error
    assert bus.link_down and not bus.working


class QuietAfterErrors(FlakyBus):
    """FlakyBus whose receive, once its errors are out, hears nothing: a follower whose SYNC master is off."""

    def recv(self, timeout=None):
        if self.recv_errors:
            return super().recv(timeout)
        return None


@pytest.mark.skipif(host_interface(up=True) is None, reason="no network interface here is up")
def test_a_link_down_ends_when_its_interface_is_up_again_with_no_frame_and_nothing_sent():
    """A follower sends nothing: after one ENETDOWN only a frame ended the link down, and with the SYNC
    master off too none came, so the status said "link down" for good. The link is a real interface of
    this host that is up; the bus double only gives the one ENETDOWN (no SocketCAN here)."""
    fake = QuietAfterErrors(recv_errors=[errno.ENETDOWN])
    clock = Clock()
    bus = ManagedBus(virtual_cfg(host_interface(up=True)), config.CanIds(), clock=clock, opener=lambda c, i: fake)
    assert bus.ensure_open()
    assert bus.recv(0.0) is None and bus.recv(0.0) is None
    assert bus.link_down and not bus.working
    bus.check_link()
    assert not bus.link_down and bus.working and bus.last_error is None and bus.opens == 1


@pytest.mark.skipif(host_interface(up=False) is None, reason="no network interface here is down")
def test_a_link_down_stays_down_while_its_interface_is_down_or_unknown():
    for channel in (host_interface(up=False), "no-such-interface"):  # unknown: udp_multicast's group, a vendor's name
        bus = ManagedBus(virtual_cfg(channel), config.CanIds(), clock=Clock(),
                         opener=lambda c, i: QuietAfterErrors(recv_errors=[errno.ENETDOWN]))
        assert bus.ensure_open() and bus.recv(0.0) is None
        bus.check_link()
        assert bus.link_down and "link down" in bus.last_error


def test_enodev_closes_the_bus_and_it_is_reopened_after_the_backoff():
    fake = FlakyBus(recv_errors=[errno.ENODEV])
    clock = Clock()
    bus = ManagedBus(virtual_cfg("unused"), config.CanIds(), clock=clock, opener=lambda c, i: fake)
    assert bus.ensure_open()
    assert bus.recv(0.01) is None
    assert not bus.is_open and fake.shut and bus.losses == 1
    assert not bus.ensure_open()
    clock.t += FIRST_RETRY_S
    assert bus.ensure_open() and bus.opens == 2


def test_a_reopen_onto_a_new_interface_is_a_controller_restart_the_same_interface_is_not(monkeypatch):
    """A USB adapter plugged in again, an interface deleted and re-created: a new ifindex, a controller
    that starts error-active (the vcan test re-creates one for real). A reopen of the same interface
    restarts nothing. The ifindex comes from sysfs: a stand-in here, as the lost bus is (ENODEV)."""
    from ipecd import bus as bus_module

    ifindex = [7]
    monkeypatch.setattr(bus_module, "interface_index", lambda name: ifindex[0])
    clock, restarts = Clock(), []
    bus = ManagedBus(virtual_cfg("unused"), config.CanIds(), clock=clock,
                     opener=lambda c, i: FlakyBus(recv_errors=[errno.ENODEV]))
    bus.on_controller_restart = restarts.append

    def lost_and_reopened() -> None:
        assert bus.recv(0.01) is None and not bus.is_open
        clock.t += 60
        assert bus.ensure_open()

    assert bus.ensure_open() and restarts == []  # the first open: nothing was learnt before it
    lost_and_reopened()
    assert bus.opens == 2 and restarts == []  # the same interface
    ifindex[0] = 8
    lost_and_reopened()
    assert bus.opens == 3 and restarts == ["the interface is new"]


def test_a_reopen_starts_a_new_row_of_dropped_sends(caplog):
    """Three sends dropped (a full queue, the bus kept), then the bus lost and reopened and a send gone:
    the count of drops in a row went on over the reopen, so the next drop was logged as the 4th in a
    row and the one after not at all (the docstring: the next failure is said at once)."""
    clock, buses = Clock(), []

    def opener(c, ids):
        buses.append(FlakyBus(send_errors=[errno.ENOBUFS] * 3, recv_errors=[errno.ENODEV]))
        return buses[-1]

    bus = ManagedBus(virtual_cfg("unused"), config.CanIds(), clock=clock, opener=opener)
    assert bus.ensure_open()
    for _ in range(3):
        assert not bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
    assert bus.recv(0.01) is None and not bus.is_open  # ENODEV: lost
    clock.t += 60
    assert bus.ensure_open()
    buses[-1].send_errors = []
    assert bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
    buses[-1].send_errors = [errno.ENOBUFS] * 2
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ipecd.bus"):
        for _ in range(2):
            assert not bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
    assert [r.getMessage().rsplit("(", 1)[1] for r in caplog.records] == ["1 in a row)", "2 in a row)"]


def test_a_bus_that_opens_and_fails_at_once_is_reopened_with_the_backoff_growing_and_said_once(caplog):
    """A bus open resets nothing; one that has worked does. Each open reset the backoff and the error,
    so that such a bus was reopened every 0.1 s for ever, with two log lines each time. A stand-in:
    a send that fails with ENXIO (a socket bound to no interface, tests/test_vcan_bus_faults.py has
    it on real SocketCAN) cannot be had here."""
    cfg = config.from_mapping({"can": {"interface": "virtual", "channel": "unused", "reopen_max_s": 0.5}}).can
    clock, opened, buses = Clock(), [], []

    def opener(c, ids):
        opened.append(clock.t)
        buses.append(FlakyBus(send_errors=[errno.ENXIO]))
        return buses[-1]

    bus = ManagedBus(cfg, config.CanIds(), clock=clock, opener=opener)
    with caplog.at_level(logging.INFO, logger="ipecd.bus"):
        for _ in range(300):  # 3 s
            if bus.ensure_open():
                assert not bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
            clock.t += 0.01
        gaps = [b - a for a, b in zip(opened, opened[1:], strict=False)]
        assert gaps == pytest.approx([0.1, 0.2, 0.4, 0.5, 0.5, 0.5, 0.5], abs=0.011)
        said = [r.getMessage() for r in caplog.records]
        assert said == ["CAN virtual unused open",
                        "CAN unused: send failed: Failed to transmit: No such device or address [Error Code 6] "
                        "(no such device)"]
        # once a bus works, a loss starts the backoff from its first step again, and says itself again
        while not bus.ensure_open():
            clock.t += 0.01
        buses[-1].send_errors = []
        assert bus.send(can.Message(arbitration_id=0x80), budget_s=0.0)
        assert "works, after 8 opens that failed at once" in caplog.records[-1].getMessage()
        buses[-1].recv_errors = [errno.ENODEV]
        lost_at = clock.t
        assert bus.recv(0.0) is None and not bus.is_open
        while not bus.ensure_open():
            clock.t += 0.01
        assert opened[-1] - lost_at == pytest.approx(FIRST_RETRY_S, abs=0.011)
        assert caplog.records[-2].getMessage().endswith("receive failed: Failed to receive: No such device "
                                                        "[Error Code 19] (no such device)")
        assert caplog.records[-1].getMessage() == "CAN virtual unused open"
    bus.close()


def test_notifier_never_blocks_on_a_reader_that_does_not_read(notify_socket):
    path, sock = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path})
    t0 = time.monotonic()
    sent = [n.watchdog_ping() for _ in range(1000)]  # far beyond net.unix.max_dgram_qlen
    assert time.monotonic() - t0 < 5.0 and sent[0] and not all(sent)
    n.close()


# --- health and hot reload (pure) -------------------------------------------------------------------

def test_stale_watch_times_each_node_and_restarts_when_the_bus_is_back():
    from ipecd.health import StaleWatch

    w = StaleWatch(("robot", "joint"))
    assert w.update({"robot": 1, "joint": 1}, True, 10.0, 0.5) == []
    assert w.update({"robot": 2, "joint": 1}, True, 10.4, 0.5) == []
    assert w.update({"robot": 3, "joint": 1}, True, 10.6, 0.5) == ["joint"]
    assert w.update({"robot": 3, "joint": 1}, False, 11.0, 0.5) == []  # bus down: its own state
    assert w.update({"robot": 3, "joint": 1}, True, 11.1, 0.5) == []  # timers start again
    assert w.update({"robot": 3, "joint": 1}, True, 11.7, 0.5) == ["robot", "joint"]


def test_stale_watch_waits_for_the_first_node_and_forgets_a_node_that_answered_since():
    """Before any node has answered the daemon is waiting, not stale (it warned "no usable answer ...
    stale" at every start, before the nodes were up, and marked the first poses stale: review S)."""
    from ipecd.health import StaleWatch

    w = StaleWatch(("robot", "joint"))
    assert w.update({}, True, 10.0, 0.5, armed=False) == []
    assert w.update({"robot": 0, "joint": 0}, True, 20.0, 0.5, armed=False) == []  # long after: still waiting
    assert w.update({"robot": 1}, True, 20.1, 0.5) == []  # the first node heard: the timers start now
    assert w.update({"robot": 2}, True, 20.7, 0.5) == ["joint"]  # the joint did not follow
    stale = w.update({"robot": 3}, True, 21.3, 0.5)
    assert stale == ["joint"] and w.still_stale(stale, {"robot": 3}) == ["joint"]
    assert w.still_stale(stale, {"robot": 4, "joint": 1}) == []  # its answer went into a sample since


def test_health_state_precedence():
    from ipecd.health import state

    ok = dict(bus_open=True, bus_ever_opened=True, link_down=False, controller="error-active",
              any_node_heard=True, stale_nodes=[], zenoh_up=True, second_master=False)
    assert state(**ok) == "ok"
    assert state(**{**ok, "bus_open": False, "bus_ever_opened": False}) == "waiting"
    assert state(**{**ok, "bus_open": False}) == "degraded"
    assert state(**{**ok, "link_down": True, "stale_nodes": ["joint"]}) == "degraded"
    assert state(**{**ok, "controller": "bus-off"}) == "degraded"
    assert state(**{**ok, "any_node_heard": False}) == "waiting"
    assert state(**{**ok, "stale_nodes": ["joint"]}) == "stale"
    assert state(**{**ok, "controller": "error-passive"}) == "degraded"
    assert state(**{**ok, "zenoh_up": False}) == "degraded"
    assert state(**{**ok, "second_master": True}) == "degraded"
    assert state(**{**ok, "second_master": True, "stale_nodes": ["joint"]}) == "stale"  # the node says more


def test_latency_percentiles_and_frame_rates():
    from ipecd.health import FrameRates, Latency

    lat = Latency()
    assert lat.as_dict() == {"p50": None, "p99": None, "n": 0}
    for ms in range(1, 101):
        lat.add(ms / 1000)
    assert lat.as_dict() == {"p50": 51.0, "p99": 100.0, "n": 100}
    rates = FrameRates(0.0)
    assert rates.update({"0x181": 50}, 0.2) == {}  # too soon
    assert rates.update({"0x181": 100}, 1.0) == {"0x181": 100.0}
    assert rates.update({"0x181": 150}, 2.0) == {"0x181": 50.0}


def test_pose_age_is_judged_behind_on_the_median_of_the_poses_since_the_last_judgment():
    from ipecd.health import PoseAge

    age = PoseAge(behind_s=0.02, window=8)
    assert age.as_dict() == {"p50": None, "p99": None, "max": None, "n": 0}
    assert age.judge() is False and age.median_s is None  # nothing put: not behind
    for s in (0.001, 0.002, 0.5):  # one stalled pose among fresh ones is not a queue
        age.add(s)
    assert age.judge() is False and age.median_s == 0.002
    for s in (0.5, 0.4, 0.3, 0.001):  # a backlog worked off: most left late
        age.add(s)
    assert age.judge() is True and age.median_s == 0.4
    for s in (0.015, 0.012, 0.011):  # under the limit, but not yet under half of it: still behind
        age.add(s)
    assert age.judge() is True and age.median_s == 0.012
    for s in (0.009, 0.002, 0.001):  # under half: caught up
        age.add(s)
    assert age.judge() is False and age.median_s == 0.002
    assert age.as_dict() == {"p50": 11.0, "p99": 300.0, "max": 300.0, "n": 8}  # the window: the last 8 of 13
    for s in (0.5, 0.5, 0.5):
        age.add(s)
    assert age.judge() is True
    assert age.judge() is False  # nothing since: the queue is gone, or the state says why
    for s in (-0.1, 3600.0, 1.7e9):  # stamps from another clock: no age, and nothing to judge
        age.add(s)
    assert age.judge() is False and age.as_dict()["n"] == 8
    for s in (0.03,) * 10:  # the window keeps the last 8; the judgment takes the 8 it still has
        age.add(s)
    assert age.judge() is True and age.as_dict() == {"p50": 30.0, "p99": 30.0, "max": 30.0, "n": 8}


def test_hot_reload_splits_safe_and_unsafe_changes():
    from ipecd import hot_reload

    running = config.from_mapping({})
    new = config.from_mapping({"publish": {"rate_hz": 10}, "hitch": {"offset_m": 0.4}, "sync": {"stale_after_s": 2}})
    safe, unsafe = hot_reload.changes(running, new)
    assert safe == {"publish.rate_hz": 10.0, "sync.stale_after_s": 2.0} and unsafe == ["hitch.offset_m"]
    applied = hot_reload.apply(running, safe)
    assert applied.publish.rate_hz == 10.0 and applied.sync.stale_after_s == 2.0 and applied.hitch.offset_m == 0.3
