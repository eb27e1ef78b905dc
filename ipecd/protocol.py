"""Protocol v1 through the DBC: CAN frames to SYNC counters and node readings, and back.

`firmware_proto/ipecd.dbc` is the only place a layout is written. At start the Codec reads it with
cantools and turns every signal into a (shift, mask) pair over the frame read as one little-endian
integer, so that decoding a frame in the receive loop is one `int.from_bytes`, a reserved-bit test
and a few shifts: no cantools call and no dict per frame.

The DBC gives each status flag its own 1-bit signal (`left_fault`, `restarted`, ...); the readings
carry them as one `status` byte whose bit positions are the constants of `ipecd.core.types`, and the
Codec refuses a DBC that disagrees with them. Bits that no signal covers are reserved: a frame with
one set is rejected. `angle_raw` keeps only its low `joint_bits` bits; the others are ignored (a DBC
whose `angle_raw` has fewer bits than `joint_bits` is refused: the reading would be scaled wrongly).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import can

from ipecd import config, resources
from ipecd.core.types import (
    JOINT_SENSOR_FAULT,
    NODE_RESTARTED,
    TICKS_MODULUS,
    WHEEL_LEFT_FAULT,
    WHEEL_RIGHT_FAULT,
    JointReading,
    WheelReading,
)
from ipecd.errors import ConfigError, ProtocolError


class WrongDlc(ProtocolError):
    """A known frame whose data length differs from the DBC's."""

    kind = "wrong_dlc"


class UnknownId(ProtocolError):
    """A standard frame whose identifier is none of the four configured ones."""

    kind = "unknown_id"


class RemoteFrame(ProtocolError):
    """An RTR frame: protocol v1 never requests data, nodes answer SYNC."""

    kind = "rtr"


class ExtendedId(ProtocolError):
    """A 29-bit frame: protocol v1 uses 11-bit identifiers only."""

    kind = "extended"


class FdFrame(ProtocolError):
    """A CAN FD frame: protocol v1 is classic CAN."""

    kind = "fd"


class ReservedBits(ProtocolError):
    """A frame with a bit set that no DBC signal covers (reserved, must be 0)."""

    kind = "reserved_bits"


class ErrorFrame(ProtocolError):
    """An error frame from the controller: bus state, never data."""

    kind = "error_frame"


class EncodeError(ProtocolError, ValueError):
    """A value handed to an encoder does not fit its signal; nothing is sent."""

    kind = "encode"


class SyncFrame(NamedTuple):
    counter: int


class NodeFrame(NamedTuple):
    node: str  # "robot" | "trailer" | "joint"
    counter: int  # the counter of the SYNC this frame answers
    reading: WheelReading | JointReading


# which DBC message plays which role; the key is also the CanIds field that remaps its identifier
MESSAGE_NAMES = {"sync": "SYNC", "robot": "ROBOT_WHEELS", "trailer": "TRAILER_WHEELS", "joint": "JOINT_ANGLE"}
_VALUE_SIGNALS = {
    "sync": ("counter",),
    "robot": ("left_ticks", "right_ticks", "sync_counter"),
    "trailer": ("left_ticks", "right_ticks", "sync_counter"),
    "joint": ("angle_raw", "sync_counter"),
}
_WHEEL_FLAGS = {"left_fault": WHEEL_LEFT_FAULT, "right_fault": WHEEL_RIGHT_FAULT, "restarted": NODE_RESTARTED}
_STATUS_FLAGS: dict[str, dict[str, int]] = {
    "sync": {},
    "robot": _WHEEL_FLAGS,
    "trailer": _WHEEL_FLAGS,
    "joint": {"sensor_fault": JOINT_SENSOR_FAULT, "restarted": NODE_RESTARTED},
}
# widths the rest of ipecd relies on: the core's 2^24 tick modulus, the sampler's 8-bit counter
_FIXED_BITS = {"left_ticks": TICKS_MODULUS.bit_length() - 1, "right_ticks": TICKS_MODULUS.bit_length() - 1,
               "counter": 8, "sync_counter": 8}


class Field(NamedTuple):
    """One signal as a bit field of the frame read as a little-endian integer."""

    shift: int
    mask: int  # after shifting


class Layout(NamedTuple):
    """One message, as derived from the DBC."""

    role: str  # "sync" | "robot" | "trailer" | "joint"
    name: str  # DBC message name
    frame_id: int  # as configured (the DBC's unless remapped)
    dlc: int
    fields: dict[str, Field]  # the value signals
    status: Field  # the status byte (mask: the defined flags); Field(0, 0) for SYNC
    reserved_mask: int  # bits no signal covers


def _load_dbc(path: Path) -> Any:
    import cantools  # start-up only: the per-frame path never touches cantools

    try:
        return cantools.database.load_file(str(path), strict=True)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the DBC: {exc.strerror}") from exc
    except Exception as exc:  # cantools raises parse errors of several unrelated types
        raise ConfigError(f"{path}: not a valid DBC: {exc}") from exc


def _field(path: Path, msg: Any, sig: Any) -> Field:
    where = f"{path}: {msg.name}.{sig.name}"
    if sig.byte_order != "little_endian" or sig.is_signed or sig.scale != 1 or sig.offset != 0:
        raise ConfigError(f"{where}: protocol v1 signals are little-endian unsigned integers with scale 1, offset 0")
    if sig.is_multiplexer or sig.multiplexer_ids:
        raise ConfigError(f"{where}: protocol v1 has no multiplexed signals")
    return Field(sig.start, (1 << sig.length) - 1)


def _layout(path: Path, db: Any, role: str, frame_id: int) -> Layout:
    name = MESSAGE_NAMES[role]
    try:
        msg = db.get_message_by_name(name)
    except KeyError:
        raise ConfigError(f"{path}: message {name} is missing") from None
    if msg.is_extended_frame or msg.is_fd:
        raise ConfigError(f"{path}: {name} must be a classic CAN frame with an 11-bit identifier")
    signals = {s.name: s for s in msg.signals}
    expected = set(_VALUE_SIGNALS[role]) | set(_STATUS_FLAGS[role])
    if set(signals) != expected:
        raise ConfigError(f"{path}: {name} has signals {sorted(signals)}, protocol v1 expects {sorted(expected)}")
    fields = {n: _field(path, msg, signals[n]) for n in _VALUE_SIGNALS[role]}
    for n in fields:
        if n in _FIXED_BITS and signals[n].length != _FIXED_BITS[n]:
            raise ConfigError(f"{path}: {name}.{n} has {signals[n].length} bits, ipecd relies on {_FIXED_BITS[n]}")
    covered = 0
    for sig in msg.signals:
        f = _field(path, msg, sig)
        covered |= f.mask << f.shift
    status = Field(0, 0)
    flags = _STATUS_FLAGS[role]
    if flags:
        byte = {signals[n].start // 8 for n in flags}
        if len(byte) != 1 or any(signals[n].length != 1 for n in flags):
            raise ConfigError(f"{path}: {name}: the status flags must be 1-bit signals in one byte")
        shift = 8 * byte.pop()
        for n, bit in flags.items():
            if 1 << (signals[n].start - shift) != bit:
                raise ConfigError(f"{path}: {name}.{n} is status bit {signals[n].start - shift}, "
                                  f"ipecd.core.types says 0x{bit:02X}")
        status = Field(shift, sum(flags.values()))
    full = (1 << (8 * msg.length)) - 1
    return Layout(role, name, frame_id, msg.length, fields, status, full & ~covered)


def _check_ids(ids: config.CanIds) -> dict[str, int]:
    by_role = {role: getattr(ids, role) for role in MESSAGE_NAMES}
    seen: dict[int, str] = {}
    for role, frame_id in by_role.items():
        if not 0 <= frame_id <= 0x7FF:
            raise ConfigError(f"can.ids.{role}: {frame_id!r} is not an 11-bit identifier (0x000..0x7FF)")
        if frame_id in seen:
            raise ConfigError(f"can.ids.{role}: {config.can_id_text(frame_id)} is already used by "
                              f"can.ids.{seen[frame_id]}")
        seen[frame_id] = role
    return by_role


# The builders below run once per frame: they make their tuples with tuple.__new__, which skips the
# NamedTuple constructors' Python-level argument handling (a third of a builder's cost).
_new = tuple.__new__


def _sync_decoder(lay: Layout) -> Callable[[int], SyncFrame]:
    shift, mask = lay.fields["counter"]

    def build(raw: int) -> SyncFrame:
        return _new(SyncFrame, ((raw >> shift) & mask,))

    return build


def _wheels_decoder(lay: Layout) -> Callable[[int], NodeFrame]:
    node = lay.role
    ls, lm = lay.fields["left_ticks"]
    rs, rm = lay.fields["right_ticks"]
    cs, cm = lay.fields["sync_counter"]
    ss, sm = lay.status

    def build(raw: int) -> NodeFrame:
        return _new(NodeFrame, (node, (raw >> cs) & cm,
                                _new(WheelReading, ((raw >> ls) & lm, (raw >> rs) & rm, (raw >> ss) & sm))))

    return build


def _joint_decoder(lay: Layout, joint_bits: int) -> Callable[[int], NodeFrame]:
    a_shift, a_mask = lay.fields["angle_raw"]
    a_mask &= (1 << joint_bits) - 1
    cs, cm = lay.fields["sync_counter"]
    ss, sm = lay.status

    def build(raw: int) -> NodeFrame:
        return _new(NodeFrame, ("joint", (raw >> cs) & cm,
                                _new(JointReading, ((raw >> a_shift) & a_mask, (raw >> ss) & sm))))

    return build


def _check_value(lay: Layout, what: str, value: Any, mask: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= mask:
        raise EncodeError(f"{lay.name}.{what}: {value!r} is not an integer in 0..{mask}")
    return value


class Codec:
    """Protocol v1 frames, with every layout taken from the DBC and every identifier from `ids`."""

    def __init__(self, ids: config.CanIds = config.CanIds(), joint_bits: int = 14,
                 dbc_path: str | Path | None = None) -> None:
        if not isinstance(joint_bits, int) or not 1 <= joint_bits <= 16:
            raise ConfigError(f"joint.bits: {joint_bits!r} is not an integer in 1..16")
        path = Path(dbc_path) if dbc_path is not None else resources.dbc_path()
        db = _load_dbc(path)
        by_role = _check_ids(ids)
        self.layouts: dict[str, Layout] = {role: _layout(path, db, role, fid) for role, fid in by_role.items()}
        angle_bits = self.layouts["joint"].fields["angle_raw"].mask.bit_length()
        if angle_bits < joint_bits:  # masked to its width, angle_raw would be scaled by 2^joint.bits all the same
            raise ConfigError(f"{path}: JOINT_ANGLE.angle_raw has {angle_bits} bits, joint.bits {joint_bits} "
                              f"needs at least {joint_bits}")
        self.ids: frozenset[int] = frozenset(by_role.values())
        self.joint_bits = joint_bits
        builders: dict[str, Callable[[int], SyncFrame | NodeFrame]] = {
            "sync": _sync_decoder(self.layouts["sync"]),
            "robot": _wheels_decoder(self.layouts["robot"]),
            "trailer": _wheels_decoder(self.layouts["trailer"]),
            "joint": _joint_decoder(self.layouts["joint"], joint_bits),
        }
        # frame id -> (dlc, reserved mask, builder): everything the per-frame path needs, in one lookup
        self._decoders = {lay.frame_id: (lay.dlc, lay.reserved_mask, builders[role])
                          for role, lay in self.layouts.items()}

    def decode(self, msg: Any) -> SyncFrame | NodeFrame:
        """One received frame (anything with python-can Message attributes); raises a ProtocolError subclass."""
        entry = self._decoders.get(msg.arbitration_id)
        if entry is None or msg.is_error_frame or msg.is_extended_id or msg.is_fd or msg.is_remote_frame:
            raise self._rejection(msg)
        dlc, reserved, build = entry
        data = msg.data
        if len(data) != dlc:
            raise WrongDlc(f"{config.can_id_text(msg.arbitration_id)}: DLC {len(data)}, expected {dlc}")
        raw = int.from_bytes(data, "little")
        if raw & reserved:
            raise ReservedBits(f"{config.can_id_text(msg.arbitration_id)}: reserved bits set: "
                               f"0x{raw & reserved:0{2 * dlc}X} in data {bytes(data).hex()}")
        return build(raw)

    def _rejection(self, msg: Any) -> ProtocolError:
        """The specific error for a frame that failed the fast path's first test (the rare path)."""
        frame_id = msg.arbitration_id
        if msg.is_error_frame:
            return ErrorFrame(f"error frame, class 0x{frame_id:08X}, data {bytes(msg.data).hex() or '-'}")
        if msg.is_extended_id:
            return ExtendedId(f"0x{frame_id:08X}: extended (29-bit) identifier, protocol v1 uses 11-bit ones")
        if msg.is_fd:
            return FdFrame(f"{config.can_id_text(frame_id)}: CAN FD frame, protocol v1 is classic CAN")
        if msg.is_remote_frame:
            return RemoteFrame(f"{config.can_id_text(frame_id)}: remote (RTR) frame, protocol v1 has none")
        expected = ", ".join(config.can_id_text(lay.frame_id) for lay in self.layouts.values())
        return UnknownId(f"{config.can_id_text(frame_id)}: unknown identifier (expected one of {expected})")

    def _message(self, lay: Layout, raw: int) -> can.Message:
        return can.Message(arbitration_id=lay.frame_id, is_extended_id=False, dlc=lay.dlc,
                           data=raw.to_bytes(lay.dlc, "little"))

    def _status_bits(self, lay: Layout, status: Any) -> int:
        if not isinstance(status, int) or isinstance(status, bool) or not 0 <= status <= 0xFF:
            raise EncodeError(f"{lay.name}.status: {status!r} is not a byte")
        if status & ~lay.status.mask:
            raise EncodeError(f"{lay.name}.status: 0x{status:02X} sets reserved bits "
                              f"(defined: 0x{lay.status.mask:02X})")
        return status << lay.status.shift

    def encode_sync(self, counter: int) -> can.Message:
        lay = self.layouts["sync"]
        shift, mask = lay.fields["counter"]
        return self._message(lay, _check_value(lay, "counter", counter, mask) << shift)

    def encode_wheels(self, node: str, reading: WheelReading, counter: int) -> can.Message:
        """A ROBOT_WHEELS or TRAILER_WHEELS frame; ticks must already be reduced modulo 2^24."""
        if node not in ("robot", "trailer"):
            raise EncodeError(f"wheels node: {node!r} is not 'robot' or 'trailer'")
        lay = self.layouts[node]
        f = lay.fields
        raw = (_check_value(lay, "left_ticks", reading.left_ticks, f["left_ticks"].mask) << f["left_ticks"].shift
               | _check_value(lay, "right_ticks", reading.right_ticks, f["right_ticks"].mask) << f["right_ticks"].shift
               | _check_value(lay, "sync_counter", counter, f["sync_counter"].mask) << f["sync_counter"].shift
               | self._status_bits(lay, reading.status))
        return self._message(lay, raw)

    def encode_joint(self, reading: JointReading, counter: int) -> can.Message:
        """A JOINT_ANGLE frame; angle_raw may use all 16 bits (the receiver keeps the low joint_bits)."""
        lay = self.layouts["joint"]
        f = lay.fields
        raw = (_check_value(lay, "angle_raw", reading.angle_raw, f["angle_raw"].mask) << f["angle_raw"].shift
               | _check_value(lay, "sync_counter", counter, f["sync_counter"].mask) << f["sync_counter"].shift
               | self._status_bits(lay, reading.status))
        return self._message(lay, raw)
