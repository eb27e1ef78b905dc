"""python-can socketcan on a real kernel: what the daemon's bus sees, and what it never sees.

Only a real SocketCAN kernel shows these (the virtual bus has no kernel filters, no error frames
and no MTU): run with tests/vm/run-vcan-tests on a machine without vcan0.
"""

from __future__ import annotations

import errno
import socket
import struct
from typing import Any

import can
import pytest

from ipecd.bus import open_bus
from ipecd.config import Can, CanIds
from ipecd.core.types import WheelReading
from ipecd.errors import ProtocolError
from ipecd.protocol import Codec, ErrorFrame, FdFrame, NodeFrame, RemoteFrame

pytestmark = pytest.mark.vcan

# linux/can/error.h
CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_EFF_FLAG = 0x80000000

FIRST_FRAME_TIMEOUT_S = 2.0  # generous: Python in the qemu VM is several times slower
QUIET_S = 0.3


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec(CanIds())


def drain(bus: can.BusABC) -> list[can.Message]:
    """Every frame the bus delivers until it has been quiet for QUIET_S."""
    frames = []
    msg = bus.recv(FIRST_FRAME_TIMEOUT_S)
    while msg is not None:
        frames.append(msg)
        msg = bus.recv(QUIET_S)
    return frames


def raw_send(channel: str, can_id: int, data: bytes) -> None:
    """Write one classic frame through a bare CAN_RAW socket, as canerrsim does for error frames."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.bind((channel,))
        s.send(struct.pack("=IB3x8s", can_id, len(data), data.ljust(8, b"\0")))


def std(can_id: int, data: bytes = bytes(8), **flags: bool) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **flags)


def test_kernel_filters_pass_only_the_four_configured_standard_ids(vcan_channel: str) -> None:
    ids = CanIds()
    with open_bus(Can(channel=vcan_channel), ids) as rx, can.Bus(interface="socketcan", channel=vcan_channel) as tx:
        # the filters live in the kernel: one (id, mask) per configured id, the mask carrying
        # CAN_EFF_FLAG so that a 29-bit frame with the same low bits does not match
        raw = rx.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * 8)
        assert sorted(struct.iter_unpack("=II", raw)) == [
            (0x080, CAN_EFF_FLAG | 0x7FF), (0x181, CAN_EFF_FLAG | 0x7FF),
            (0x182, CAN_EFF_FLAG | 0x7FF), (0x183, CAN_EFF_FLAG | 0x7FF)]
        for can_id in (0x080, 0x100, 0x181, 0x184, 0x182, 0x7FF, 0x183, 0x000):
            tx.send(std(can_id, bytes([can_id & 0xFF]) * 8))
        tx.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True))
        tx.send(can.Message(arbitration_id=0x183, is_extended_id=True, is_remote_frame=True, dlc=4))
        tx.send(std(0x182, is_remote_frame=True, dlc=8))
        got = [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in drain(rx)]
    # the kernel filter does not look at the RTR bit: a standard RTR frame on a configured id gets
    # through, and it is the decoder's job to reject it (test_protocol_rejects_what_the_filters_let_through)
    assert got == [(0x080, False, False), (0x181, False, False), (0x182, False, False), (0x183, False, False),
                   (0x182, False, True)]


def test_protocol_rejects_what_the_filters_let_through(vcan_channel: str, codec: Codec) -> None:
    with open_bus(Can(channel=vcan_channel), CanIds()) as rx, \
            can.Bus(interface="socketcan", channel=vcan_channel) as tx:
        tx.send(codec.encode_wheels("robot", WheelReading(1000, 2000), counter=7))
        tx.send(std(0x181, is_remote_frame=True, dlc=8))
        decoded, rtr = drain(rx)
    assert codec.decode(decoded) == NodeFrame("robot", 7, WheelReading(1000, 2000, 0))
    with pytest.raises(RemoteFrame):
        codec.decode(rtr)


def test_error_frames_pass_the_filters_and_are_never_decoded(vcan_channel: str, codec: Codec) -> None:
    frames = [(CAN_ERR_FLAG | CAN_ERR_BUSOFF, bytes(8)),
              (CAN_ERR_FLAG | CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_OVERFLOW]) + bytes(6)),
              (CAN_ERR_FLAG | CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_PASSIVE]) + bytes(6))]
    with open_bus(Can(channel=vcan_channel), CanIds()) as rx:
        for can_id, data in frames:
            raw_send(vcan_channel, can_id, data)
        got = drain(rx)
    assert [(m.is_error_frame, m.arbitration_id, bytes(m.data)) for m in got] == [
        (True, CAN_ERR_BUSOFF, bytes(8)),
        (True, CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_OVERFLOW]) + bytes(6)),
        (True, CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_PASSIVE]) + bytes(6))]
    for msg in got:
        with pytest.raises(ErrorFrame) as caught:
            codec.decode(msg)
        assert isinstance(caught.value, ProtocolError) and caught.value.kind == "error_frame"


def test_error_frame_with_the_class_bits_of_sync_is_still_an_error_frame(vcan_channel: str, codec: Codec) -> None:
    # CAN_ERR_FLAG | 0x080 carries class bits 0x080 (CAN_ERR_RESTARTED): the same low bits as SYNC
    with open_bus(Can(channel=vcan_channel), CanIds()) as rx:
        raw_send(vcan_channel, CAN_ERR_FLAG | 0x080, bytes(8))
        (msg,) = drain(rx)
    assert msg.is_error_frame and msg.arbitration_id == 0x080
    with pytest.raises(ErrorFrame):
        codec.decode(msg)


def test_an_fd_frame_cannot_be_sent_on_a_classic_mtu_16_vcan(vcan_channel: str) -> None:
    with can.Bus(interface="socketcan", channel=vcan_channel, fd=True) as tx, \
            pytest.raises(can.CanOperationError) as caught:
        tx.send(std(0x181, bytes(12), is_fd=True))
    assert caught.value.error_code == errno.EINVAL


def test_fd_frames_reach_only_fd_sockets_and_are_rejected_by_the_decoder(vcanfd_channel: str, codec: Codec) -> None:
    with (can.Bus(interface="socketcan", channel=vcanfd_channel, fd=True) as fd_rx,
          open_bus(Can(channel=vcanfd_channel), CanIds()) as classic_rx,
          can.Bus(interface="socketcan", channel=vcanfd_channel, fd=True) as tx):
        tx.send(std(0x181, bytes(range(8)), is_fd=True))
        tx.send(std(0x183, bytes(range(12)), is_fd=True, bitrate_switch=True))
        tx.send(std(0x182, bytes(8)))
        fd_seen = drain(fd_rx)
        classic_seen = drain(classic_rx)
    assert [(m.arbitration_id, m.is_fd, len(m.data)) for m in fd_seen] == [(0x181, True, 8), (0x183, True, 12),
                                                                         (0x182, False, 8)]
    assert fd_seen[1].bitrate_switch
    # a socket without CAN_RAW_FD_FRAMES (the daemon's classic bus) is never handed an FD frame
    assert [(m.arbitration_id, m.is_fd) for m in classic_seen] == [(0x182, False)]
    for msg in fd_seen[:2]:
        with pytest.raises(FdFrame):
            codec.decode(msg)


def _read_all(reader: Any, n: int) -> list[Any]:
    got: list[Any] = []
    while len(got) < n:
        more = reader.read(FIRST_FRAME_TIMEOUT_S, 100)
        if not more:
            break
        got += more
    return got


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_the_fast_reader_sees_what_python_can_recv_sees(vcan_channel: str, vcanfd_channel: str, fd: bool) -> None:
    """ipecd.rx reads the socket of python-can's bus itself: same frames, flags and kernel stamps."""
    from ipecd.rx import Frame, SocketReader, reader_for

    channel = vcanfd_channel if fd else vcan_channel
    sent = [std(0x181, bytes(range(8))), std(0x080, b"\x05"),
            can.Message(arbitration_id=0x1ABCDE, data=b"\x01\x02", is_extended_id=True),
            std(0x183, b"", is_remote_frame=True, dlc=4)]
    if fd:
        sent.append(std(0x182, bytes(range(12)), is_fd=True))
    with can.Bus(interface="socketcan", channel=channel, fd=fd) as tx, \
            can.Bus(interface="socketcan", channel=channel, fd=fd) as slow_bus, \
            can.Bus(interface="socketcan", channel=channel, fd=fd) as fast_bus:
        reader = reader_for(fast_bus, "socketcan")
        assert isinstance(reader, SocketReader)
        try:
            for msg in sent:
                tx.send(msg)
            raw_send(channel, CAN_ERR_FLAG | CAN_ERR_BUSOFF, bytes(8))
            slow = drain(slow_bus)
            fast = _read_all(reader, len(sent) + 1)
        finally:
            reader.close()
    assert len(slow) == len(sent) + 1
    assert all(isinstance(f, Frame) for f in fast)
    assert [(f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.is_error_frame, f.is_fd) for f in fast] == \
           [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd) for m in slow]
    assert [bytes(f.data) for f in fast if not f.is_remote_frame] == \
           [bytes(m.data) for m in slow if not m.is_remote_frame]
    assert [f.timestamp for f in fast] == pytest.approx([m.timestamp for m in slow], abs=0.05)
