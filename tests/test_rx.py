"""The fast receive path (ipecd.rx) gives the frames python-can's recv() gives, on real sockets.

udp_multicast here (two real python-can buses on one group); socketcan's `struct can_frame` parsing
on frames packed by python-can's own builder (and an error frame packed by hand), and on real vcan
in tests/test_vcan_socketcan.py.
"""

from __future__ import annotations

import os
import socket
import struct
import time
from typing import Any

import can
import msgpack
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame
from can.interfaces.udp_multicast.utils import pack_message
from daemon_support import read_after_a_burst

from ipecd import config, rx
from ipecd.bus import ManagedBus
from ipecd.rx import RECEIVE_BUFFER_BYTES, Frame, PythonCanReader, SocketReader, parse_can_frame, reader_for

FRAMES = [
    can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x080, data=b"\x07", is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
    can.Message(arbitration_id=0x183, is_remote_frame=True, dlc=4, is_extended_id=False),
    can.Message(arbitration_id=0x004, data=bytes(8), is_error_frame=True, is_extended_id=False),
    can.Message(arbitration_id=0x182, data=bytes(range(12)), is_fd=True, is_extended_id=False),
]
FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd")


def same_frame(fast: Any, slow: can.Message) -> None:
    assert {k: getattr(fast, k) for k in FIELDS} == {k: getattr(slow, k) for k in FIELDS}
    if not slow.is_remote_frame:  # python-can puts dlc zero bytes in a remote frame's data
        assert bytes(fast.data) == bytes(slow.data)
    assert fast.timestamp == pytest.approx(slow.timestamp, abs=0.05)


def open_udp(udp: Any, n: int) -> list[can.BusABC]:
    return [can.Bus(**udp.bus_kwargs) for _ in range(n)]


def test_udp_multicast_frames_equal_python_can_recv(udp_multicast_channel: Any) -> None:
    tx, slow_bus, fast_bus = open_udp(udp_multicast_channel, 3)
    reader = reader_for(fast_bus, "udp_multicast")
    try:
        assert isinstance(reader, SocketReader)
        for msg in FRAMES:
            tx.send(msg)
        slow = [slow_bus.recv(2.0) for _ in FRAMES]
        fast = reader.read(2.0, 100)
        while len(fast) < len(FRAMES):
            more = reader.read(2.0, 100)
            assert more, f"only {len(fast)} of {len(FRAMES)} frames"
            fast += more
        assert all(isinstance(f, Frame) for f in fast)
        for f, s in zip(fast, slow, strict=True):
            assert s is not None
            same_frame(f, s)
    finally:
        reader.close()
        for bus in (tx, slow_bus, fast_bus):
            bus.shutdown()


def test_a_batch_stops_at_the_limit_and_the_rest_stays_queued(udp_multicast_channel: Any) -> None:
    tx, rx = open_udp(udp_multicast_channel, 2)
    reader = reader_for(rx, "udp_multicast")
    try:
        for k in range(10):
            tx.send(can.Message(arbitration_id=0x080, data=bytes([k]), is_extended_id=False))
        time.sleep(0.2)
        first = reader.read(1.0, 4)
        rest = reader.read(1.0, 100)
        deadline = time.monotonic() + 10
        while len(rest) < 6 and time.monotonic() < deadline:  # a loaded host may deliver the last ones late
            rest += reader.read(0.5, 100)
        assert [f.data[0] for f in first] == [0, 1, 2, 3]
        assert [f.data[0] for f in rest] == list(range(4, 10))
        t0 = time.monotonic()
        assert reader.read(0.05, 100) == []  # nothing queued: waits its timeout, then returns nothing
        assert time.monotonic() - t0 >= 0.04
        assert reader.read(0.0, 100) == []
        rmem_max = int(open("/proc/sys/net/core/rmem_max").read())
        with socket.fromfd(rx.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as bus_socket:  # a dup
            granted = bus_socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert granted >= min(RECEIVE_BUFFER_BYTES, rmem_max)  # the bus's own socket: one buffer for both
    finally:
        reader.close()
        tx.shutdown()
        rx.shutdown()


def test_a_datagram_that_is_no_frame_is_counted_and_skipped(udp_multicast_channel: Any) -> None:
    udp = udp_multicast_channel
    cfg = config.Can(interface="udp_multicast", channel=udp.channel)
    managed = ManagedBus(cfg, config.CanIds(), opener=lambda c, i: can.Bus(**udp.bus_kwargs))
    (tx,) = open_udp(udp, 1)
    try:
        assert managed.ensure_open()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            raw.sendto(b"\xc1not msgpack", (udp.channel, udp.port))
            raw.sendto(b"\x93\x01\x02\x03", (udp.channel, udp.port))  # msgpack, but a list, not a frame
            # a frame's map with values no frame has: an identifier of None was a Frame, and its key in the
            # pipeline's counts then made every status fail (TypeError) for the rest of the run
            good = msgpack.unpackb(pack_message(FRAMES[0]))
            for wrong in ({"arbitration_id": None}, {"arbitration_id": "0x181"}, {"arbitration_id": -1},
                          {"arbitration_id": 1 << 29}, {"data": "ab"}, {"data": bytes(65)}):
                raw.sendto(msgpack.packb({**good, **wrong}), (udp.channel, udp.port))
        tx.send(FRAMES[0])
        got = []
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            got = managed.recv_batch(0.5, 10)
        assert [f.arbitration_id for f in got] == [0x181]
        assert managed.undecodable == 8
        assert managed.working  # garbage on the bus is not a bus fault
    finally:
        managed.close()
        tx.shutdown()


@pytest.mark.parametrize("msg", FRAMES, ids=lambda m: f"{m.arbitration_id:x}{'-fd' if m.is_fd else ''}")
def test_can_frame_parsing_matches_python_can(msg: can.Message) -> None:
    if msg.is_error_frame:
        raw = struct.pack("=IB3x8s", 0x004 | 0x20000000, 8, bytes(8))
    else:
        raw = build_can_frame(msg)
    frame = parse_can_frame(raw, 12.5)
    expected = can.Message(timestamp=12.5, arbitration_id=msg.arbitration_id, data=msg.data,
                           is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                           is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, dlc=msg.dlc)
    same_frame(frame, expected)


def test_interfaces_without_a_socket_fall_back_to_recv() -> None:
    with can.Bus(interface="virtual", channel="rx-fallback") as tx, \
            can.Bus(interface="virtual", channel="rx-fallback") as rx:
        reader = reader_for(rx, "virtual")
        assert isinstance(reader, PythonCanReader)
        for msg in FRAMES[:3]:
            tx.send(msg)
        got = reader.read(1.0, 2) + reader.read(1.0, 10)
        assert [m.arbitration_id for m in got] == [m.arbitration_id for m in FRAMES[:3]]
        assert reader.read(0.0, 10) == []


class _FailingAfter:
    """A stand-in bus whose link goes down after `n` frames (a real bus cannot be made to fail
    between two frames of one read; on vcan, tests/test_vcan_bus_faults.py takes the link down)."""

    def __init__(self, n: int) -> None:
        self.frames = [can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False) for _ in range(n)]

    def recv(self, timeout: float) -> can.Message | None:
        if self.frames:
            return self.frames.pop(0)
        raise can.CanOperationError("link down", 100) from OSError(100, "Network is down")  # as socketcan's

    def shutdown(self) -> None:
        pass


def test_a_fault_after_some_frames_keeps_those_frames_and_is_raised_by_the_next_read() -> None:
    reader = PythonCanReader(_FailingAfter(2))  # type: ignore[arg-type]
    assert len(reader.read(0.1, 16)) == 2
    with pytest.raises(can.CanOperationError):
        reader.read(0.1, 16)
    cfg = config.Can(interface="virtual", channel="rx-fault")
    managed = ManagedBus(cfg, config.CanIds(), opener=lambda c, i: _FailingAfter(3))
    assert managed.ensure_open()
    assert len(managed.recv_batch(0.1, 16)) == 3  # the frames before the fault are delivered
    assert managed.recv_batch(0.1, 16) == []  # then the fault: ENETDOWN, so the link is down, socket kept
    assert managed.is_open and managed.link_down and managed.losses == 0


def test_packed_sends_on_udp_multicast_arrive_as_python_can_sent_them_in_order():
    """ManagedBus packs each distinct frame once (PackedSender); a plain python-can receiver sees the
    frames, their contents and their order exactly, repeats included."""
    from ipecd import config
    from ipecd.bus import ManagedBus, PackedSender

    group = f"239.{os.getpid() >> 8 & 0xFF}.{os.getpid() & 0xFF}.21"
    cfg = config.from_mapping({"can": {"interface": "udp_multicast", "channel": group}})
    bus = ManagedBus(cfg.can, cfg.can.ids)
    receiver = can.Bus(interface="udp_multicast", channel=group)
    try:
        assert bus.ensure_open() and isinstance(bus._packed_sender, PackedSender)
        frames = [can.Message(arbitration_id=0x080, data=[c], is_extended_id=False) for c in (1, 2, 1, 1)]
        frames += [can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
                   can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=True),
                   can.Message(arbitration_id=0x080, is_remote_frame=True, dlc=1, is_extended_id=False)]
        for msg in frames:
            assert bus.send(msg, budget_s=0.01)
        got = [receiver.recv(2.0) for _ in frames]
        assert all(m is not None for m in got)
        assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data)) for m in got] == \
            [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data)) for m in frames]
        assert len(bus._packed_sender._packed) == 5  # 0x080 [1] and [2], two 0x181s, the remote frame
    finally:
        receiver.shutdown()
        bus.close()


def udp_managed(udp: Any) -> ManagedBus:
    cfg = config.Can(interface="udp_multicast", channel=udp.channel)
    return ManagedBus(cfg, config.CanIds(), opener=lambda c, i: can.Bus(**udp.bus_kwargs))


def test_the_granted_receive_buffer_is_in_the_status_and_a_short_one_is_said_once(
        udp_multicast_channel: Any, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """The kernel sets at most net.core.rmem_max (212992 on a stock kernel: 0.13 s of frames at 1 kHz),
    silently: the size asked was never read back, nothing said it. Asked for more than rmem_max here,
    as a stock kernel gives less than the 4 MiB the daemon asks (root would not change it: SO_RCVBUF
    is capped for root too)."""
    rmem_max = rx.rmem_max()
    assert rmem_max is not None
    monkeypatch.setattr(rx, "RECEIVE_BUFFER_BYTES", rmem_max + 65536)
    managed = udp_managed(udp_multicast_channel)
    try:
        with caplog.at_level("WARNING", logger="ipecd.bus"):
            assert managed.ensure_open()
            managed.close()
            assert managed.ensure_open()  # said once, not at every open
        with socket.fromfd(managed._bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as bus_socket:  # a dup
            assert managed.receive_buffer_bytes == bus_socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert managed.receive_buffer_bytes == 2 * rmem_max  # Linux reports twice what it set
        (said,) = [r.getMessage() for r in caplog.records if r.name == "ipecd.bus"]
        assert f"of the {(rmem_max + 65536) // 1024} KiB asked, capped by net.core.rmem_max ({rmem_max})" in said
        assert f"sysctl -w net.core.rmem_max={rmem_max + 65536}" in said
    finally:
        managed.close()
    caplog.clear()
    monkeypatch.setattr(rx, "RECEIVE_BUFFER_BYTES", min(rmem_max, 65536))  # within the cap: nothing to say
    managed = udp_managed(udp_multicast_channel)
    try:
        with caplog.at_level("WARNING", logger="ipecd.bus"):
            assert managed.ensure_open()
        assert managed.receive_buffer_bytes == 2 * min(rmem_max, 65536)
        assert not [r for r in caplog.records if r.name == "ipecd.bus"]
    finally:
        managed.close()
    virtual = ManagedBus(config.Can(interface="virtual", channel="rx-no-socket"), config.CanIds())
    try:
        assert virtual.ensure_open() and virtual.receive_buffer_bytes is None and virtual.rx_dropped is None
    finally:
        virtual.close()


class SocketOnly:
    """What SocketReader takes of a bus: its socket's descriptor."""

    def __init__(self, sock: socket.socket) -> None:
        self.fileno = sock.fileno


def test_frames_queued_behind_a_socket_error_are_read_before_it_is_raised() -> None:
    """An interface removed: the kernel sets the socket's error (ENODEV), reports it at the next read,
    and keeps the frames it had queued; the bus closes the socket on that error, and those frames went
    with it. Real sockets, with a real pending error in front of real queued datagrams: a connected UDP
    socket refused once (ECONNREFUSED standing for ENODEV, which needs SocketCAN), then three frames."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        peer.bind(("127.0.0.1", 0))
        address = peer.getsockname()
        peer.close()  # nobody at that port now: the send below is refused (ICMP port unreachable)
        sock.bind(("127.0.0.1", 0))
        sock.connect(address)
        sock.send(b"refused")
        time.sleep(0.1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            sender.bind(address)  # the connected peer's address: the socket takes datagrams from it only
            for frame in FRAMES[:3]:
                sender.sendto(pack_message(frame), sock.getsockname())
        time.sleep(0.1)
        reader = SocketReader(SocketOnly(sock), "udp_multicast")
        try:
            frames = reader.read(0.5, 100)
            assert [f.arbitration_id for f in frames] == [m.arbitration_id for m in FRAMES[:3]]
            with pytest.raises(ConnectionRefusedError):
                reader.read(0.0, 100)  # the error, after its frames
        finally:
            reader.close()


def test_frames_the_kernel_drops_from_a_full_receive_queue_are_counted(udp_multicast_channel: Any) -> None:
    """SO_RXQ_OVFL: the kernel's count of datagrams it could not queue comes with the next one queued.
    Real sockets: the receive buffer made as small as the kernel allows, a burst while nobody reads
    (fewer than net.core.netdev_max_backlog, so that none is lost before the socket). A vcan test does
    the same on SocketCAN (tests/test_vcan_bus_faults.py). They were counted nowhere."""
    managed = udp_managed(udp_multicast_channel)
    (tx,) = open_udp(udp_multicast_channel, 1)
    try:
        assert managed.ensure_open() and managed.rx_dropped == 0
        with socket.fromfd(managed._bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as bus_socket:  # a dup
            bus_socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
        burst = [can.Message(arbitration_id=0x181, data=bytes([k]), is_extended_id=False) for k in range(64)]
        sent, received = read_after_a_burst(managed, tx.send, burst, FRAMES[1])
        assert managed.rx_dropped > 0 and received + managed.rx_dropped == sent, (received, managed.rx_dropped)
        managed.close()  # closed: its count is kept, for the next open to add to
        assert managed.rx_dropped == sent - received
    finally:
        managed.close()
        tx.shutdown()
