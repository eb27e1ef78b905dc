"""Frames straight from the bus's socket, many per wake-up: the live path's receive side.

python-can's `bus.recv()` costs ~15 µs of CPU per frame on socketcan and udp_multicast: a `select`
before every read (also when frames are already queued), a `can.Message` built and validated, a
log call. At 1 kHz that is 60 ms of CPU per second for four frames per sample, more than the
estimator. The bus object is still python-can's (it opens the socket, sets the filters and the
receive timestamps, sends); this module only reads, from a duplicate of the bus's file descriptor
(`bus.fileno()`, public API): one `select` when nothing is queued, then `recvmsg(MSG_DONTWAIT)`
until the queue is empty, each frame a `Frame` tuple with the attribute names of `can.Message`
that the codec and pipeline read.

What each socket carries, parsed as python-can parses it (tests/test_rx.py checks that both give
the same frames):
- socketcan: `struct can_frame` (16 bytes) or `struct canfd_frame` (72 bytes), the receive time in
  an SO_TIMESTAMPNS control message;
- udp_multicast: one msgpack map per datagram (python-can's `pack_message`), stamped with the
  receive time like python-can does. A datagram that is not such a map is not a frame: it is
  counted in `undecodable` and skipped, where python-can would raise out of `recv`.
Other interfaces (virtual, vendor adapters) have no socket to read: `reader_for` returns a reader
that calls `bus.recv()`, and the frames are `can.Message`s.

Frames the kernel could not queue, the socket's receive buffer full while the daemon was not
scheduled, are lost before this module sees them: SO_RXQ_OVFL has the kernel put its count of them
(cumulative, the socket's sk_drops) in a control message of each frame queued after the first drop,
and `rx_dropped` is the count the last frame of a read carried: read once per read, not per frame.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import struct
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    import can

log = logging.getLogger(__name__)

SO_TIMESTAMPNS = 35  # Linux asm-generic/socket.h; not exported by the socket module
SO_RXQ_OVFL = 40  # the same: the count of frames dropped from the receive queue, with each frame
CANFD_MTU = 72
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF
_CAN_HEAD = struct.Struct("=IB")  # can_id, len (can_dlc)
_TIMESPEC = struct.Struct("@ll")
_DROPS = struct.Struct("@I")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPS.size)
DATAGRAM_MAX = 2048  # a msgpack'd CAN FD frame is ~250 bytes
RECEIVE_BUFFER_BYTES = 4 << 20  # ~4000 frames: rides out a stall of a loaded machine at 1 kHz


class Frame(NamedTuple):
    """One received frame: the `can.Message` attributes the codec and the pipeline read."""

    timestamp: float
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False


_new = tuple.__new__  # a NamedTuple built without its Python-level __new__: a third of the cost


def _stamp(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            seconds, nanoseconds = _TIMESPEC.unpack_from(payload)
            return seconds + nanoseconds * 1e-9
    return None


def _drops(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
            return int(_DROPS.unpack_from(payload)[0])
    return None


def parse_can_frame(raw: bytes, stamp: float) -> Frame:
    """A `struct can_frame` or `struct canfd_frame` as SocketCAN delivers it."""
    can_id, length = _CAN_HEAD.unpack_from(raw)
    extended = bool(can_id & CAN_EFF_FLAG)
    return _new(Frame, (stamp, can_id & (CAN_EFF_MASK if extended else CAN_SFF_MASK), raw[8:8 + length],
                        extended, bool(can_id & CAN_RTR_FLAG), bool(can_id & CAN_ERR_FLAG), len(raw) == CANFD_MTU))


class SocketReader:
    """Reads a socket-based python-can bus through a duplicate of its descriptor, whose receive
    buffer it enlarges (RECEIVE_BUFFER_BYTES, capped by net.core.rmem_max): frames that arrive while
    the daemon is not scheduled wait in the kernel instead of being dropped. `receive_buffer_bytes`
    is what the kernel granted (None if it would not say); `rx_dropped` the frames it dropped all the
    same (None if it will not count them)."""

    def __init__(self, bus: can.BusABC, kind: str) -> None:
        self._sock = _dup_socket(bus.fileno())
        self._fd = self._sock.fileno()
        self.receive_buffer_bytes = _enlarge(self._sock, RECEIVE_BUFFER_BYTES)
        self.receive_buffer_short = short_receive_buffer(self.receive_buffer_bytes, RECEIVE_BUFFER_BYTES)
        self.rx_dropped: int | None = None
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.rx_dropped = 0
        except OSError as exc:  # not Linux, or a socket that does not count
            log.debug("the kernel will not count the frames it drops: %s", exc)
        self._kind = kind
        self._size = CANFD_MTU if kind == "socketcan" else DATAGRAM_MAX
        self.undecodable = 0
        self.pending_error: BaseException | None = None  # raised by the next read, after this one's frames
        if kind == "udp_multicast":
            import msgpack

            self._unpack = msgpack.unpackb

    def read(self, timeout_s: float, limit: int) -> list[Any]:
        """The frames queued now, at most `limit`; if none, wait up to `timeout_s` for the first.
        OSError (ENETDOWN, ENODEV, ...) goes to the caller as python-can's would; met after some
        frames, it is kept and raised by the next read, so that those frames are not lost."""
        _raise_pending(self)
        recvmsg, size, flags = self._sock.recvmsg, self._size, socket.MSG_DONTWAIT
        out: list[Any] = []
        ancillary: Any = ()
        while len(out) < limit:
            try:
                raw, ancillary, _, _ = recvmsg(size, _ANCILLARY, flags)
            except BlockingIOError:
                if out or timeout_s <= 0.0:
                    break
                ready, _, _ = select.select((self._fd,), (), (), timeout_s)
                if not ready:
                    break
                timeout_s = 0.0  # one wait per call; a wake-up without a frame ends it
                continue
            except OSError as exc:  # ENETDOWN, ENODEV, ...: the frames already read go out first
                if not out and exc.errno != errno.ENETDOWN:  # a link down keeps the socket and its queue
                    out = self._drain(limit)
                if not out:
                    raise
                self.pending_error = exc
                break
            frame = self._frame(raw, ancillary)
            if frame is not None:
                out.append(frame)
        if len(ancillary) > 1 or ancillary and ancillary[0][1] == SO_RXQ_OVFL:  # the last frame's: a drop count
            self.rx_dropped = _drops(ancillary) or self.rx_dropped  # (cumulative) came with it, beside its stamp
        return out

    def _drain(self, limit: int) -> list[Any]:
        """The frames queued behind a socket error. The kernel reports the error first (and clears it),
        the frames it queued before stay: an interface removed (ENODEV) loses the socket, which the bus
        then closes, and with it the frames read before the removal, unless they are read now."""
        out: list[Any] = []
        while len(out) < limit:
            try:
                raw, ancillary, _, _ = self._sock.recvmsg(self._size, _ANCILLARY, socket.MSG_DONTWAIT)
            except OSError:  # BlockingIOError: none left; another error: the next read raises it
                break
            frame = self._frame(raw, ancillary)
            if frame is not None:
                out.append(frame)
        return out

    def _frame(self, raw: bytes, ancillary: list[tuple[int, int, bytes]]) -> Frame | None:
        stamp = _stamp(ancillary) or time.time()
        if self._kind == "socketcan":
            return parse_can_frame(raw, stamp)
        try:
            m = self._unpack(raw)
            ident, data = m["arbitration_id"], m["data"]
            if type(ident) is not int or not 0 <= ident <= CAN_EFF_MASK or type(data) is not bytes or len(data) > 64:
                raise ValueError(f"arbitration_id {ident!r}, data {type(data).__name__} of {len(data)}")
            return _new(Frame, (stamp, ident, data, bool(m["is_extended_id"]), bool(m["is_remote_frame"]),
                                bool(m["is_error_frame"]), bool(m["is_fd"])))
        except Exception as exc:  # msgpack raises several types; none of them is a CAN frame
            self.undecodable += 1
            if self.undecodable & (self.undecodable - 1) == 0:
                log.warning("a datagram that is not a python-can udp_multicast frame (%d so far): %s: %r",
                            self.undecodable, exc, raw[:32])
            return None

    def close(self) -> None:
        self._sock.close()


class PythonCanReader:
    """Any other python-can bus: one `bus.recv()` per frame, waiting only for the first."""

    undecodable = 0
    receive_buffer_bytes: int | None = None  # python-can's business, unknown here
    receive_buffer_short = False
    rx_dropped: int | None = None

    def __init__(self, bus: can.BusABC) -> None:
        self._recv = bus.recv
        self.pending_error: BaseException | None = None

    def read(self, timeout_s: float, limit: int) -> list[Any]:
        _raise_pending(self)
        out: list[Any] = []
        msg = self._recv(timeout_s)
        while msg is not None:
            out.append(msg)
            if len(out) >= limit:
                break
            try:
                msg = self._recv(0.0)
            except Exception as exc:  # a bus fault after some frames: those go out first
                self.pending_error = exc
                break
        return out

    def close(self) -> None:
        pass


def _raise_pending(reader: SocketReader | PythonCanReader) -> None:
    """A bus fault met after some frames of the last read: raised now, once, as the read's own would be."""
    if reader.pending_error is not None:
        exc, reader.pending_error = reader.pending_error, None
        raise exc


def reader_for(bus: Any, interface: str) -> SocketReader | PythonCanReader:
    """The fastest reader this bus allows: its socket for socketcan and udp_multicast, else recv()."""
    if interface in ("socketcan", "udp_multicast"):
        try:
            if bus.fileno() >= 0:
                return SocketReader(bus, interface)
        except (NotImplementedError, OSError, AttributeError) as exc:  # a stand-in bus in tests, or no socket
            log.debug("no socket to read on %s, using recv(): %s", interface, exc)
    return PythonCanReader(bus)


def enlarge_receive_buffer(bus: Any, size_bytes: int = RECEIVE_BUFFER_BYTES) -> None:
    """A socket-based bus (udp_multicast, socketcan) drops frames the kernel cannot queue while this
    process is not scheduled; a larger receive buffer (capped by net.core.rmem_max) keeps them."""
    try:
        fd = bus.fileno()
    except NotImplementedError:  # virtual and most vendor interfaces have no socket
        return
    if fd < 0:
        return
    try:
        sock = _dup_socket(fd)
    except OSError as exc:  # not a socket (a serial adapter): nothing to enlarge
        log.debug("cannot enlarge the receive buffer: %s", exc)
        return
    with sock:
        _enlarge(sock, size_bytes)


def _dup_socket(fd: int) -> socket.socket:
    """A socket object of our own on the bus's socket (closing it leaves the bus's descriptor open)."""
    dup = os.dup(fd)
    try:
        return socket.socket(fileno=dup)
    except OSError:  # not a socket after all
        os.close(dup)
        raise


def _enlarge(sock: socket.socket, size_bytes: int) -> int | None:
    """Ask for `size_bytes`; what the kernel granted, as it reports it: Linux doubles what it sets, for
    its bookkeeping, and sets at most net.core.rmem_max without CAP_NET_ADMIN (the units grant none),
    silently. None if it will not say."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size_bytes)
    except OSError as exc:
        log.debug("cannot enlarge the receive buffer: %s", exc)
    try:
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError as exc:
        log.debug("cannot read the receive buffer's size: %s", exc)
        return None


def rmem_max() -> int | None:
    """net.core.rmem_max: the most SO_RCVBUF sets without CAP_NET_ADMIN (Linux; None elsewhere)."""
    try:
        return int(Path("/proc/sys/net/core/rmem_max").read_text())
    except (OSError, ValueError):
        return None


def short_receive_buffer(granted: int | None, asked: int) -> bool:
    """The kernel granted less than was asked (it reports twice what it set: granted is 2 x asked
    when it set all of it)."""
    return granted is not None and granted < 2 * asked
