"""Protocol v1: the golden vectors, every typed error, identifier remapping, and agreement with cantools."""

from __future__ import annotations

import json
import re
from pathlib import Path

import can
import cantools
import pytest

from ipecd import config, resources
from ipecd.core.types import JointReading, WheelReading
from ipecd.errors import ConfigError, ProtocolError
from ipecd.protocol import (
    MESSAGE_NAMES,
    Codec,
    EncodeError,
    ErrorFrame,
    ExtendedId,
    FdFrame,
    NodeFrame,
    RemoteFrame,
    ReservedBits,
    SyncFrame,
    UnknownId,
    WrongDlc,
)

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware_proto"
VECTORS = json.loads((FIRMWARE / "golden_vectors.json").read_text())
ROLE_OF = {name: role for role, name in MESSAGE_NAMES.items()}


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(resources.dbc_path()))


def frame(frame_id: int, data: bytes, **flags: bool) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=flags.pop("is_extended_id", False), **flags)


def encode_vector(codec: Codec, vec: dict) -> can.Message:
    f, role = vec["fields"], ROLE_OF[vec["message"]]
    if role == "sync":
        return codec.encode_sync(f["counter"])
    if role == "joint":
        return codec.encode_joint(JointReading(f["angle_raw"], f["status"]), f["sync_counter"])
    return codec.encode_wheels(role, WheelReading(f["left_ticks"], f["right_ticks"], f["status"]), f["sync_counter"])


def expected_frame(vec: dict) -> SyncFrame | NodeFrame:
    f = {**vec["fields"], **vec.get("decoded", {})}
    role = ROLE_OF[vec["message"]]
    if role == "sync":
        return SyncFrame(f["counter"])
    if role == "joint":
        return NodeFrame("joint", f["sync_counter"], JointReading(f["angle_raw"], f["status"]))
    return NodeFrame(role, f["sync_counter"], WheelReading(f["left_ticks"], f["right_ticks"], f["status"]))


def cantools_fields(db, frame_id: int, data: bytes) -> dict[str, int]:
    """What cantools makes of a frame, with the status flags folded into the status byte as on the wire."""
    s = db.decode_message(frame_id, data, decode_choices=False)
    if "left_fault" in s:
        s["status"] = s.pop("left_fault") | s.pop("right_fault") << 1 | s.pop("restarted") << 7
    elif "sensor_fault" in s:
        s["status"] = s.pop("sensor_fault") | s.pop("restarted") << 7
    return s


# --- the DBC ------------------------------------------------------------------------------------

def test_dbc_has_the_four_messages_of_the_issue(db):
    assert sorted(m.frame_id for m in db.messages) == [0x080, 0x181, 0x182, 0x183]
    assert {m.name: m.length for m in db.messages} == {"SYNC": 1, "ROBOT_WHEELS": 8, "TRAILER_WHEELS": 8,
                                                      "JOINT_ANGLE": 4}
    assert [n.name for n in db.nodes] == ["DAEMON", "ROBOT_NODE", "TRAILER_NODE", "JOINT_NODE"]
    for m in db.messages:
        assert not m.is_extended_frame and m.comment
        for s in m.signals:
            assert s.byte_order == "little_endian" and not s.is_signed and s.comment, (m.name, s.name)
            assert (s.minimum, s.maximum) == (0, (1 << s.length) - 1), (m.name, s.name)


def test_dbc_layout_matches_the_issue_table(db):
    def layout(name):
        return {s.name: (s.start, s.length) for s in db.get_message_by_name(name).signals}

    assert layout("SYNC") == {"counter": (0, 8)}
    wheels = {"left_ticks": (0, 24), "right_ticks": (24, 24), "sync_counter": (48, 8),
              "left_fault": (56, 1), "right_fault": (57, 1), "restarted": (63, 1)}
    assert layout("ROBOT_WHEELS") == wheels and layout("TRAILER_WHEELS") == wheels
    assert layout("JOINT_ANGLE") == {"angle_raw": (0, 16), "sync_counter": (16, 8), "sensor_fault": (24, 1),
                                     "restarted": (31, 1)}


# --- golden vectors -----------------------------------------------------------------------------

@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_golden_vector_encodes_to_its_bytes(codec, vec):
    msg = encode_vector(codec, vec)
    assert msg.data.hex() == vec["data"]
    assert (msg.arbitration_id, msg.dlc, msg.is_extended_id, msg.is_remote_frame, msg.is_fd) == (
        vec["id"], len(vec["data"]) // 2, False, False, False)


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_golden_vector_decodes_to_its_fields(codec, vec):
    assert codec.decode(frame(vec["id"], bytes.fromhex(vec["data"]))) == expected_frame(vec)


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_cantools_agrees_with_the_golden_vector(db, vec):
    data = bytes.fromhex(vec["data"])
    assert cantools_fields(db, vec["id"], data) == vec["fields"]
    msg = db.get_message_by_frame_id(vec["id"])
    assert msg.encode(db.decode_message(vec["id"], data, decode_choices=False)).hex() == vec["data"]


@pytest.mark.parametrize("vec", VECTORS["invalid"], ids=lambda v: v["name"])
def test_invalid_vector_gives_its_typed_error(codec, vec):
    flags = {k: vec[k] for k in ("is_extended_id", "is_remote_frame", "is_fd", "is_error_frame") if k in vec}
    with pytest.raises(ProtocolError) as err:
        codec.decode(frame(vec["id"], bytes.fromhex(vec["data"]), **flags))
    assert err.value.kind == vec["kind"]


# --- errors say what was seen ------------------------------------------------------------------

def test_error_kinds_are_stable_counter_keys():
    assert {c.kind for c in (WrongDlc, UnknownId, RemoteFrame, ExtendedId, FdFrame, ReservedBits, ErrorFrame)} == {
        "wrong_dlc", "unknown_id", "rtr", "extended", "fd", "reserved_bits", "error_frame"}
    assert all(issubclass(c, ProtocolError) for c in (WrongDlc, UnknownId, EncodeError))


def test_error_messages_name_what_was_seen(codec):
    cases = [
        (frame(0x181, bytes(6)), WrongDlc, "0x181: DLC 6, expected 8"),
        (frame(0x080, b""), WrongDlc, "0x080: DLC 0, expected 1"),
        (frame(0x184, bytes(4)), UnknownId, "0x184: unknown identifier (expected one of 0x080, 0x181, 0x182, 0x183)"),
        (frame(0x181, bytes(8), is_extended_id=True), ExtendedId, "0x00000181: extended (29-bit) identifier"),
        (frame(0x183, b"", is_remote_frame=True, dlc=4), RemoteFrame, "0x183: remote (RTR) frame"),
        (frame(0x182, bytes(8), is_fd=True), FdFrame, "0x182: CAN FD frame"),
        (frame(0x183, bytes.fromhex("00000042")), ReservedBits,
         "0x183: reserved bits set: 0x42000000 in data 00000042"),
        (frame(0x020000004, bytes(8), is_error_frame=True), ErrorFrame, "error frame, class 0x20000004"),
    ]
    for msg, error, text in cases:
        with pytest.raises(error) as err:
            codec.decode(msg)
        assert str(err.value).startswith(text)


def test_a_bad_frame_does_not_disturb_the_next_one(codec):
    good = codec.encode_wheels("trailer", WheelReading(1, 2, 0), 3)
    for bad in (frame(0x182, bytes(3)), frame(0x7FF, b""), frame(0x182, bytes(8), is_fd=True)):
        with pytest.raises(ProtocolError):
            codec.decode(bad)
        assert codec.decode(good) == NodeFrame("trailer", 3, WheelReading(1, 2, 0))


# --- encoding validates -------------------------------------------------------------------------

@pytest.mark.parametrize("call, text", [
    (lambda c: c.encode_sync(256), "SYNC.counter: 256 is not an integer in 0..255"),
    (lambda c: c.encode_sync(-1), "SYNC.counter: -1 is not an integer in 0..255"),
    (lambda c: c.encode_sync(True), "SYNC.counter: True is not an integer"),
    (lambda c: c.encode_wheels("robot", WheelReading(1 << 24, 0), 0),
     "ROBOT_WHEELS.left_ticks: 16777216 is not an integer in 0..16777215"),
    (lambda c: c.encode_wheels("trailer", WheelReading(0, -1), 0), "TRAILER_WHEELS.right_ticks: -1 is not"),
    (lambda c: c.encode_wheels("robot", WheelReading(0, 0.5), 0), "ROBOT_WHEELS.right_ticks: 0.5 is not"),
    (lambda c: c.encode_wheels("robot", WheelReading(0, 0), 300), "ROBOT_WHEELS.sync_counter: 300 is not"),
    (lambda c: c.encode_wheels("robot", WheelReading(0, 0, 0x04), 0),
     "ROBOT_WHEELS.status: 0x04 sets reserved bits (defined: 0x83)"),
    (lambda c: c.encode_wheels("robot", WheelReading(0, 0, 0x100), 0), "ROBOT_WHEELS.status: 256 is not a byte"),
    (lambda c: c.encode_wheels("joint", WheelReading(0, 0), 0), "wheels node: 'joint' is not 'robot' or 'trailer'"),
    (lambda c: c.encode_joint(JointReading(1 << 16), 0), "JOINT_ANGLE.angle_raw: 65536 is not an integer in 0..65535"),
    (lambda c: c.encode_joint(JointReading(0, 0x02), 0), "JOINT_ANGLE.status: 0x02 sets reserved bits (defined: 0x81)"),
])
def test_encoding_rejects_values_that_do_not_fit(codec, call, text):
    with pytest.raises(EncodeError) as err:
        call(codec)
    assert str(err.value).startswith(text)
    assert isinstance(err.value, ValueError) and err.value.kind == "encode"


# --- identifiers and joint bits -----------------------------------------------------------------

def test_ids_are_the_dbc_defaults(codec):
    assert codec.ids == frozenset({0x080, 0x181, 0x182, 0x183})


def test_every_identifier_can_be_remapped():
    ids = config.CanIds(sync=0x100, robot=0x601, trailer=0x7FF, joint=0x000)
    remapped = Codec(ids)
    assert remapped.ids == frozenset({0x100, 0x601, 0x7FF, 0x000})
    assert [m.arbitration_id for m in (remapped.encode_sync(9), remapped.encode_wheels("robot", WheelReading(1, 2), 9),
                                       remapped.encode_wheels("trailer", WheelReading(3, 4), 9),
                                       remapped.encode_joint(JointReading(5), 9))] == [0x100, 0x601, 0x7FF, 0x000]
    assert remapped.decode(frame(0x7FF, bytes.fromhex("0300000400000900"))) == NodeFrame(
        "trailer", 9, WheelReading(3, 4, 0))
    assert remapped.decode(frame(0x000, bytes.fromhex("05000900"))) == NodeFrame("joint", 9, JointReading(5, 0))
    with pytest.raises(UnknownId):
        remapped.decode(frame(0x181, bytes(8)))  # the default no longer means anything


def test_remapped_ids_are_checked():
    with pytest.raises(ConfigError, match=r"can.ids.trailer: 0x181 is already used by can.ids.robot"):
        Codec(config.CanIds(trailer=0x181))
    with pytest.raises(ConfigError, match=r"can.ids.sync: 2048 is not an 11-bit identifier"):
        Codec(config.CanIds(sync=0x800))


def test_angle_raw_keeps_only_the_low_joint_bits():
    data = bytes.fromhex("ffff0000")
    for bits, expected in ((16, 0xFFFF), (14, 0x3FFF), (12, 0x0FFF), (1, 1)):
        assert Codec(joint_bits=bits).decode(frame(0x183, data)).reading.angle_raw == expected
    with pytest.raises(ConfigError, match="joint.bits: 17 is not an integer in 1..16"):
        Codec(joint_bits=17)


# --- the DBC is checked at start ----------------------------------------------------------------

def broken_dbc(tmp_path: Path, old: str, new: str) -> Path:
    text = resources.dbc_path().read_text()
    assert old in text
    path = tmp_path / "broken.dbc"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old, new, text", [
    (" SG_ restarted : 63|1@1+", " SG_ restarted : 62|1@1+",
     "ROBOT_WHEELS.restarted is status bit 6, ipecd.core.types says 0x80"),
    (" SG_ sensor_fault : 24|1@1+ (1,0) [0|1]", " SG_ sensor_fault : 24|1@1- (1,0) [0|1]",
     "JOINT_ANGLE.sensor_fault: protocol v1 signals are little-endian unsigned"),
    (" SG_ restarted : 63|1@1+ (1,0) [0|1] \"\" DAEMON\n\nBO_ 386",
     " SG_ restarted : 63|1@1+ (1,0) [0|1] \"\" DAEMON\n SG_ spare : 58|2@1+ (1,0) [0|3] \"\" DAEMON\n\nBO_ 386",
     r"ROBOT_WHEELS has signals \[.*'spare'.*\], protocol v1 expects"),
    ("BO_ 387 JOINT_ANGLE", "BO_ 387 JOINT_ANGLES", "message JOINT_ANGLE is missing"),
    ("BO_ 128 SYNC: 1", "BO_ 128 SYNC: x", "not a valid DBC"),
])
def test_a_dbc_that_disagrees_with_protocol_v1_is_refused(tmp_path, old, new, text):
    with pytest.raises(ConfigError, match=text):
        Codec(dbc_path=broken_dbc(tmp_path, old, new))


def test_a_missing_dbc_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the DBC"):
        Codec(dbc_path=tmp_path / "nowhere.dbc")


def test_the_layout_comes_from_the_dbc(tmp_path):
    # swap the two counts of ROBOT_WHEELS in the DBC: the codec follows, TRAILER_WHEELS keeps its layout
    text = resources.dbc_path().read_text()
    robot = text.index("BO_ 385")
    block = text[robot:text.index("BO_ 386")]
    swapped = block.replace(" SG_ left_ticks : 0|24", " SG_ left_ticks : 24|24", 1).replace(
        " SG_ right_ticks : 24|24", " SG_ right_ticks : 0|24", 1)
    path = tmp_path / "swapped.dbc"
    path.write_text(text[:robot] + swapped + text[robot + len(block):])
    codec = Codec(dbc_path=path)
    data = bytes.fromhex("0100000200000300")
    assert codec.decode(frame(0x181, data)) == NodeFrame("robot", 3, WheelReading(2, 1, 0))
    assert codec.decode(frame(0x182, data)) == NodeFrame("trailer", 3, WheelReading(1, 2, 0))
    assert codec.encode_wheels("robot", WheelReading(2, 1), 3).data == data


def test_a_dbc_whose_widths_the_core_cannot_use_is_refused(tmp_path):
    path = broken_dbc(tmp_path, " SG_ right_ticks : 24|24@1+ (1,0) [0|16777215]",
                      " SG_ right_ticks : 24|16@1+ (1,0) [0|65535]")
    with pytest.raises(ConfigError, match="ROBOT_WHEELS.right_ticks has 16 bits, ipecd relies on 24"):
        Codec(dbc_path=path)


def test_a_dbc_whose_angle_raw_is_narrower_than_joint_bits_is_refused(tmp_path):
    """Masked to 12 bits but scaled by 2^14, every hitch angle would be a quarter of the truth."""
    path = broken_dbc(tmp_path, " SG_ angle_raw : 0|16@1+ (1,0) [0|65535]", " SG_ angle_raw : 0|12@1+ (1,0) [0|4095]")
    with pytest.raises(ConfigError, match=r"JOINT_ANGLE.angle_raw has 12 bits, joint.bits 14 needs at least 14"):
        Codec(joint_bits=14, dbc_path=path)
    narrow = Codec(joint_bits=12, dbc_path=path)  # as wide as the encoder: the reading is whole
    assert narrow.decode(frame(0x183, bytes.fromhex("ff0f0000"))).reading.angle_raw == 0xFFF


# --- through a real python-can bus --------------------------------------------------------------

def test_round_trip_through_a_virtual_bus(codec):
    sender = can.Bus(interface="virtual", channel="ipecd-test-protocol")
    receiver = can.Bus(interface="virtual", channel="ipecd-test-protocol")
    try:
        sent = [codec.encode_sync(255), codec.encode_wheels("robot", WheelReading(0xFFFFFF, 0, 0x80), 255),
                codec.encode_wheels("trailer", WheelReading(7, 8, 0x03), 255),
                codec.encode_joint(JointReading(8192, 1), 255)]
        for msg in sent:
            sender.send(msg)
        received = [codec.decode(receiver.recv(timeout=1.0)) for _ in sent]
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert received == [SyncFrame(255), NodeFrame("robot", 255, WheelReading(0xFFFFFF, 0, 0x80)),
                        NodeFrame("trailer", 255, WheelReading(7, 8, 0x03)),
                        NodeFrame("joint", 255, JointReading(8192, 1))]



# --- the README's worked example says what the codec does ----------------------------------------

WORKED_EXAMPLE = [  # (id, data as printed, what the codec makes of it), in the README's order
    (0x080, "29", SyncFrame(41)),
    (0x181, "f0 ff ff 40 42 0f 29 00", NodeFrame("robot", 41, WheelReading(16777200, 1000000, 0))),
    (0x182, "20 a1 07 84 a1 07 29 00", NodeFrame("trailer", 41, WheelReading(500000, 500100, 0))),
    (0x183, "2b 02 29 00", NodeFrame("joint", 41, JointReading(555, 0))),
    (0x080, "2a", SyncFrame(42)),
    (0x181, "45 00 00 96 42 0f 2a 00", NodeFrame("robot", 42, WheelReading(69, 1000086, 0))),
    (0x183, "2d 02 2a 00", NodeFrame("joint", 42, JointReading(557, 0))),
    (0x080, "2b", SyncFrame(43)),
    (0x181, "9a 00 00 eb 42 0f 2b 00", NodeFrame("robot", 43, WheelReading(154, 1000171, 0))),
    (0x182, "c9 a1 07 2f a2 07 2b 00", NodeFrame("trailer", 43, WheelReading(500169, 500271, 0))),
    (0x183, "2f 02 2b 00", NodeFrame("joint", 43, JointReading(559, 0))),
    (0x182, "0c 00 00 0b 00 00 2e 80", NodeFrame("trailer", 46, WheelReading(12, 11, 0x80))),
    (0x182, "61 00 00 60 00 00 2f 80", NodeFrame("trailer", 47, WheelReading(97, 96, 0x80))),
    (0x182, "b6 00 00 b5 00 00 30 80", NodeFrame("trailer", 48, WheelReading(182, 181, 0x80))),
    (0x182, "0b 01 00 0a 01 00 31 00", NodeFrame("trailer", 49, WheelReading(267, 266, 0))),
    (0x181, "ed 02 00 3e 45 0f 32 02", NodeFrame("robot", 50, WheelReading(749, 1000766, 0x02))),
    (0x181, "ed 02 00 3e 45 0f", "wrong_dlc"),
    (0x183, "2f 02 33 40", "reserved_bits"),
    (0x184, "00 00 00 00", "unknown_id"),
]


def test_readme_worked_example_is_what_the_codec_does(codec):
    readme = (FIRMWARE / "README.md").read_text()
    printed = [(int(i, 16), d) for i, d in re.findall(r"\|\s*([0-9a-f]{3})\s*\|\s*`([0-9a-f ]+)`\s*\|", readme)]
    assert printed == [(i, d) for i, d, _ in WORKED_EXAMPLE]
    for frame_id, data, expected in WORKED_EXAMPLE:
        msg = frame(frame_id, bytes.fromhex(data))
        if isinstance(expected, str):
            with pytest.raises(ProtocolError) as err:
                codec.decode(msg)
            assert err.value.kind == expected
        else:
            assert codec.decode(msg) == expected
