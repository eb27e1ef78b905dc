"""candump `-L` logs read fast: what `ipecd replay` reads when the log is a `.log` file.

python-can's `CanutilsLogReader` costs ~3.3 µs per line: a `can.Message` built and checked per
frame, the data parsed two hex digits at a time. That is more than the decoder, the sampler and a
quarter of the estimator together, and replay's target is to cost no more than twice reading the
file. This reader parses the same lines into `ipecd.rx.Frame`s (split, `int(id, 16)`,
`binascii.a2b_hex`; bytes in, no text decoding) at ~1.1 µs. tests/test_candump_log.py checks it
against `can.LogReader` on the emulator's logs and on every frame kind.

The format, one frame per line (candump -L, and python-can's writer):
    (1700000000.123456) can0 181#0011223344556677        classic data frame, 3 hex digits: 11-bit
    (...) can0 1ABCDE00#0102                              8 hex digits: 29-bit identifier
    (...) can0 183#R  /  183#R4                           remote frame (with its DLC)
    (...) can0 182##1<hex>                                CAN FD, flags digit (BRS 1, ESI 2)
    (...) can0 20000004#0004000000000000                  error frame: CAN_ERR_FLAG in the identifier
with an optional trailing direction `T` or `R` (python-can's writer adds it).

Two choices differ from python-can, on purpose. A time stamp that is not a finite number ("(inf)",
"(nan)": Python's float() reads them, and python-can's reader takes them as they are) makes a line
that is not a frame: candump writes digits only, and such a stamp, passed on, would be a sample's and
a pose's stamp. And an identifier with CAN_ERR_FLAG is an error frame whatever its class bits, with
its class as `arbitration_id` and its data, as SocketCAN delivers it live (ipecd.rx) and as candump
writes it. python-can reads only the bus-error class as an error
frame (and drops class and data) and every other class as an extended data frame, so a controller
or bus-off report recorded by candump would replay as a stranger frame rather than as what it was.
"""

from __future__ import annotations

import binascii
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from ipecd.errors import IpecdError
from ipecd.rx import CAN_EFF_MASK, CAN_ERR_FLAG, CAN_SFF_MASK, Frame

_new = tuple.__new__


class CandumpFormatError(IpecdError):
    """A line of a candump log that is not a frame."""


class _NotAFrame(ValueError):
    """What this reader says of a line it checked and refused (its other ValueErrors and IndexErrors are
    Python's, of int(), float(), a2b_hex or a line too short: `_why` says those in the format's words)."""


_FORM = "expected '(seconds) interface id#data [T|R]'"


def _why(exc: Exception, parts: list[bytes]) -> str:
    """Why a line is not a frame, without Python's words for it ('list index out of range')."""
    if isinstance(exc, _NotAFrame):
        return str(exc)
    if len(parts) < 3 or b"#" not in parts[2]:
        return _FORM
    try:
        float(parts[0][1:-1])
    except ValueError:
        return "the time stamp is not a number of seconds"
    return "the identifier or the data is not hex digits as candump writes them"


def frames(path: str | Path) -> Iterator[Frame]:
    """Every frame of the log file, in order. The file is opened now, not at the first frame: a log
    that cannot be read (missing, no permission) raises OSError before anything else is done."""
    return read(open(path, "rb"), str(path))  # noqa: SIM115 (read closes it)


def read(lines: BinaryIO, name: str) -> Iterator[Frame]:
    """Every frame of an open binary stream (a file, a pipe), in order, closing it at the end;
    CandumpFormatError names the first line that is not a frame. Bytes: the ASCII never needs
    decoding, and `a2b_hex` takes bytes."""
    number, line = 0, b""
    parts: list[bytes] = []
    with lines:
        try:
            for number, line in enumerate(lines, 1):  # noqa: B007 (the number is for the error below)
                parts = line.split()
                if not parts:
                    continue
                stamp, ident, payload = parts[0], *parts[2].split(b"#", 1)
                if stamp[0] != _OPEN or stamp[-1] != _CLOSE or len(parts) > 4 or \
                        (len(parts) == 4 and parts[3] not in _DIRECTIONS):
                    raise _NotAFrame(_FORM)
                seconds = float(stamp[1:-1])
                if seconds - seconds != 0.0:  # inf or nan: candump writes digits only
                    raise _NotAFrame("the time stamp is not a finite number")
                if len(ident) == 3 and len(payload) <= 16 and payload[:1] not in _SPECIAL:  # classic, 11-bit, data
                    can_id = int(ident, 16)
                    if can_id > CAN_SFF_MASK or ident.strip(_HEX_DIGITS):  # int() also takes a sign, 0x and _
                        raise _NotAFrame("not an 11-bit identifier of 3 hex digits")
                    yield _new(Frame, (seconds, can_id, _unhex(payload), False, False, False, False))
                else:
                    yield _other(seconds, ident, payload)
        except (ValueError, IndexError) as exc:  # binascii.Error is a ValueError
            text = line.decode("ascii", "replace").strip()[:80]
            raise CandumpFormatError(f"{name}:{number}: not a candump -L frame: {text!r} ({_why(exc, parts)})") \
                from None


_OPEN, _CLOSE = ord("("), ord(")")
_SPECIAL = (b"#", b"R", b"r")
_DIRECTIONS = (b"T", b"R", b"t", b"r")
_unhex = binascii.a2b_hex
_RAW_DLC = frozenset(b"9ABCDEFabcdef")


_HEX_DIGITS = b"0123456789abcdefABCDEF"


def _raw_dlc(payload: bytes, before: int = 1) -> bytes:
    """`payload` without a raw-DLC suffix `_X` (X in 9..F), which can-utils writes after exactly `before`
    characters: the 16 digits of 8 bytes of data, or a remote frame's DLC 8."""
    if len(payload) == before + 2 and payload[before] == _UNDERSCORE and payload[-1] in _RAW_DLC:
        if before == 1 and payload[:1] != b"8":
            raise _NotAFrame("a raw DLC follows only DLC 8")
        return payload[:before]
    return payload


_UNDERSCORE = ord("_")


def _other(stamp: float, ident: bytes, payload: bytes) -> Frame:
    """A frame of another kind than a classic 11-bit data frame, checked as candump writes it: 3 or 8
    hex digits of identifier, at most 8 bytes classic and 64 FD, a remote frame's DLC 0..8; an
    8-byte classic frame may end in `_` and its raw DLC 9..F (can-utils' CC_DLC_DELIM, `cc-len8-dlc`)."""
    if len(ident) not in (3, 8) or ident.strip(_HEX_DIGITS):  # int() also takes a sign, 0x and _
        raise _NotAFrame("the identifier is not 3 or 8 hex digits")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    if not extended and can_id > CAN_SFF_MASK:
        raise _NotAFrame("not an 11-bit identifier")
    if payload[:1] == b"#":  # CAN FD: a flags digit, then the data
        int(payload[1:2], 16)
        data = _unhex(payload[2:])
        if len(data) > 64:  # python-can's writer writes any length up to that, as the live path takes it
            raise _NotAFrame(f"{len(data)} bytes in a CAN FD frame")
        return _new(Frame, (stamp, can_id & CAN_EFF_MASK, data, extended, False, False, True))
    if payload[:1] in (b"R", b"r"):
        dlc = _raw_dlc(payload[1:])
        if dlc and not (len(dlc) == 1 and dlc in b"012345678"):
            raise _NotAFrame("a remote frame's DLC is one digit 0..8")
        return _new(Frame, (stamp, can_id & CAN_EFF_MASK, b"", extended, True, False, False))
    data = _unhex(_raw_dlc(payload, 16))
    if len(data) > 8:
        raise _NotAFrame(f"{len(data)} bytes in a classic frame")
    if extended and can_id & CAN_ERR_FLAG:
        return _new(Frame, (stamp, can_id & CAN_EFF_MASK, data, False, False, True, False))
    return _new(Frame, (stamp, can_id & CAN_EFF_MASK, data, extended, False, False, False))
