"""Fuzzing the codec: whatever arrives, decode gives a valid frame or a ProtocolError subclass, nothing else.

Frames are drawn near the protocol's identifiers and lengths (where the interesting cases are) as well
as anywhere; every frame decoded is checked against cantools' own decoding of the same bytes, and
every reading encoded comes back unchanged.
"""

from __future__ import annotations

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ipecd import resources
from ipecd.core.types import JointReading, WheelReading
from ipecd.errors import ProtocolError
from ipecd.protocol import Codec, NodeFrame, SyncFrame

CODEC = Codec()
DB = cantools.database.load_file(str(resources.dbc_path()))
FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

DLC = {0x080: 1, 0x181: 8, 0x182: 8, 0x183: 4}
any_id = st.one_of(st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF))


@st.composite
def messages(draw: st.DrawFn) -> can.Message:
    """Mostly frames of the protocol's identifiers and lengths, so that most exercise the layouts."""
    frame_id = draw(st.sampled_from(sorted(DLC)) if draw(st.integers(0, 3)) else any_id)
    size = DLC.get(frame_id, 8) if draw(st.integers(0, 3)) else draw(st.integers(0, 64))
    flag = st.sampled_from([False] * 7 + [True])
    return can.Message(arbitration_id=frame_id, data=draw(st.binary(min_size=size, max_size=size)),
                       is_extended_id=draw(flag), is_remote_frame=draw(flag), is_error_frame=draw(flag),
                       is_fd=draw(flag), check=False)


def cantools_view(frame: SyncFrame | NodeFrame, msg: can.Message) -> dict[str, int]:
    s = DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    if isinstance(frame, SyncFrame):
        return {"counter": s["counter"]}
    if frame.node == "joint":
        return {"counter": s["sync_counter"], "angle_raw": s["angle_raw"] & 0x3FFF,
                "status": s["sensor_fault"] | s["restarted"] << 7}
    return {"counter": s["sync_counter"], "left_ticks": s["left_ticks"], "right_ticks": s["right_ticks"],
            "status": s["left_fault"] | s["right_fault"] << 1 | s["restarted"] << 7}


def fast_view(frame: SyncFrame | NodeFrame) -> dict[str, int]:
    if isinstance(frame, SyncFrame):
        return {"counter": frame.counter}
    return {"counter": frame.counter, **frame.reading._asdict()}


@settings(FUZZ, max_examples=4000)
@given(messages())
def test_decode_gives_a_frame_or_a_protocol_error(msg):
    try:
        frame = CODEC.decode(msg)
    except ProtocolError as exc:
        assert exc.kind in {"wrong_dlc", "unknown_id", "rtr", "extended", "fd", "reserved_bits", "error_frame"}
        assert str(exc)
        return
    assert not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd)
    assert fast_view(frame) == cantools_view(frame, msg)


@FUZZ
@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_any_eight_bytes_on_a_wheels_id_decode_iff_the_reserved_bits_are_zero(frame_id, data):
    msg = can.Message(arbitration_id=0x181 if frame_id % 2 else 0x182, data=data, is_extended_id=False)
    reserved = data[7] & 0x7C
    try:
        frame = CODEC.decode(msg)
    except ProtocolError as exc:
        assert reserved and exc.kind == "reserved_bits"
        return
    assert not reserved
    reencoded = CODEC.encode_wheels(frame.node, frame.reading, frame.counter)
    assert bytes(reencoded.data) == data


@FUZZ
@given(st.sampled_from(["robot", "trailer"]), st.integers(0, (1 << 24) - 1), st.integers(0, (1 << 24) - 1),
       st.integers(0, 255), st.sampled_from([0, 0x01, 0x02, 0x03, 0x80, 0x81, 0x82, 0x83]))
def test_wheels_round_trip(node, left, right, counter, status):
    reading = WheelReading(left, right, status)
    assert CODEC.decode(CODEC.encode_wheels(node, reading, counter)) == NodeFrame(node, counter, reading)


@FUZZ
@given(st.integers(0, (1 << 14) - 1), st.integers(0, 255), st.sampled_from([0, 0x01, 0x80, 0x81]))
def test_joint_and_sync_round_trip(angle_raw, counter, status):
    reading = JointReading(angle_raw, status)
    assert CODEC.decode(CODEC.encode_joint(reading, counter)) == NodeFrame("joint", counter, reading)
    assert CODEC.decode(CODEC.encode_sync(counter)) == SyncFrame(counter)


@pytest.mark.parametrize("status", range(256))
def test_every_status_byte_either_encodes_or_is_refused(status):
    defined = status & ~0x83 == 0
    try:
        msg = CODEC.encode_wheels("robot", WheelReading(0, 0, status), 0)
    except ProtocolError:
        assert not defined
        return
    assert defined and msg.data[7] == status
