"""The python-can adapter: open with kernel filters, receive, send with bounded retry, reopen with backoff.

python-can's errors are translated here into `BusIOError` (an `ipecd.errors.BusError`) carrying the
errno where the kernel gave one, and the daemon only ever sees three situations:
- the bus is open and working;
- the link is down (ENETDOWN): a bound CAN_RAW socket stays bound and works again when the link
  returns, so it is kept open and the state clears with the next frame received or sent, or when
  the interface's flags say it is up (`check_link`, from the daemon's housekeeping);
- the bus is lost (ENODEV: the adapter went away, or any other failure): it is closed and reopened
  with exponential backoff up to `can.reopen_max_s`. A bus that cannot be opened at start is the
  same situation (status `waiting`), never an exit, unless the configuration itself is wrong. The
  backoff starts from its first step again only once a bus has worked (received or sent a frame):
  one that opens and fails at once is an open that failed.

On socketcan, kernel filters pass only the four configured standard (11-bit) identifiers; error
frames are not subject to them and are still received; frames with other identifiers, and extended
frames, are dropped by the kernel and never reach the decoder. Other interfaces get no filters:
python-can would filter there in software, and would drop error frames with the rest, so every
frame reaches the decoder instead, which counts the strangers (`unknown_id`, `extended`).
"""

from __future__ import annotations

import errno as errno_codes
import logging
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ipecd import rx
from ipecd.config import FIRST_RETRY_S, Can, CanIds
from ipecd.errors import BusError, ConfigError
from ipecd.rx import PythonCanReader, SocketReader, reader_for

if TYPE_CHECKING:
    import can

log = logging.getLogger(__name__)

LINK_CHECK_S = 0.1  # while the link is down, its interface's flags are read this often (check_link)
RETRY_SLEEP_S = 0.0002
_MEANING = {
    errno_codes.ENETDOWN: "link down",
    errno_codes.ENODEV: "no such device",
    errno_codes.ENOBUFS: "transmit queue full",
    errno_codes.ENXIO: "no such device",
    errno_codes.EMSGSIZE: "frame too large for the interface",
    errno_codes.EAFNOSUPPORT: "this kernel has no SocketCAN",
}


class BusIOError(BusError):
    """A bus operation failed; `errno` is the kernel's error number where there is one."""

    def __init__(self, message: str, errno: int | None = None) -> None:
        meaning = _MEANING.get(errno) if errno is not None else None
        super().__init__(f"{message} ({meaning})" if meaning else message)
        self.errno = errno


def can_filters(ids: CanIds) -> list[dict[str, Any]]:
    """One exact-match filter per configured identifier, standard frames only."""
    return [{"can_id": value, "can_mask": 0x7FF, "extended": False} for value in asdict(ids).values()]


def _errno_of(exc: BaseException) -> int | None:
    """The kernel's errno behind `exc`, or None. python-can raises a CanError that carries an errno
    from the OSError (socketcan and udp_multicast in 4.4 to 4.6: `raise ... from error`), so that is
    where it is read; a CanError's own error_code is not: other backends put their status codes there
    (kvaser's canlib -13, canERR_TXBUFOFL, is a full transmit buffer, not EACCES), and a code taken for
    an errno closes and reopens a bus that only has to wait."""
    if isinstance(exc, OSError):
        return exc.errno
    if isinstance(exc.__cause__, OSError):
        return exc.__cause__.errno
    return None


def interface_up(name: str) -> bool | None:
    """IFF_UP of a network interface, from sysfs (Linux); None where sysfs does not say (no such
    interface: udp_multicast's channel is a group address, a vendor's an adapter's name)."""
    try:
        return bool(int(Path("/sys/class/net", name, "flags").read_text(), 16) & 0x1)
    except (OSError, ValueError):
        return None


ARPHRD_CAN = 280  # a network interface's type, in sysfs, when it is a CAN interface (vcan too)


def interface_index(name: str) -> int | None:
    """The kernel's index of a network interface, from sysfs: a new one each time it is created (a
    USB adapter plugged in again, `ip link add`); None where sysfs does not know the channel."""
    return _sysfs_int(name, "ifindex")


def _sysfs_int(name: str, attribute: str) -> int | None:
    try:
        return int(Path("/sys/class/net", name, attribute).read_text())
    except (OSError, ValueError):
        return None


def interface_is_up(name: str) -> bool:
    """IFF_UP of a network interface, from sysfs (Linux); True where sysfs does not say."""
    return interface_up(name) is not False


# interfaces that never hand a bus object the frames it sent itself: open_bus passes no
# receive_own_messages, and python-can's default is False (socketcan: CAN_RAW_RECV_OWN_MSGS off)
_NO_OWN_ECHO = frozenset({"socketcan", "virtual"})


def echoes_own_frames(interface: str) -> bool:
    """Whether the daemon may receive its own sends back: udp_multicast does (the group is looped back to
    the sender), socketcan and virtual never do; of a vendor's interface it is not known, so assumed."""
    return interface not in _NO_OWN_ECHO


def open_bus(can_cfg: Can, ids: CanIds) -> can.BusABC:
    """Open the configured python-can bus; BusIOError if it cannot be opened now, ConfigError if never.
    Every exception of the backend is one of the two: one that escaped would fail every pass of the
    loop, and the watchdog would restart the unit instead of the status saying why."""
    import can

    if can_cfg.interface == "socketcan":
        kind = _sysfs_int(can_cfg.channel, "type")
        if kind is not None and kind != ARPHRD_CAN:  # the kernel's bind says ENODEV, "no such device"
            raise ConfigError(f"can.channel: {can_cfg.channel} is a network interface of this host but not a CAN "
                              f"one (its type is {kind}, a CAN interface's is {ARPHRD_CAN}): name a CAN "
                              f"interface (ip -details link show type can)")
    try:
        filters = can_filters(ids) if can_cfg.interface == "socketcan" else None
        return can.Bus(interface=can_cfg.interface, channel=can_cfg.channel, can_filters=filters)
    except can.CanInterfaceNotImplementedError as exc:
        raise ConfigError(f"can.interface: {can_cfg.interface!r} is not usable here: {exc}") from exc
    except ImportError as exc:  # a backend whose own package is missing (neovi without python-ics)
        module = f" (module {exc.name!r})" if exc.name else ""
        raise ConfigError(f"can.interface: {can_cfg.interface!r} needs a package that is not installed "
                          f"here{module}: {exc}") from exc
    except (can.CanError, OSError, ValueError) as exc:
        raise BusIOError(f"cannot open CAN {can_cfg.interface} {can_cfg.channel}: {exc}",
                         _errno_of(exc)) from exc
    except Exception as exc:  # backends raise what they like (socketcand without host and port: TypeError)
        raise BusIOError(f"cannot open CAN {can_cfg.interface} {can_cfg.channel}: {exc!r}") from exc


class PackedSender:
    """udp_multicast only: python-can packs every frame it sends into a msgpack dict, ~20 µs warm and
    ~60 cold, and the daemon sends the same 256 SYNC frames over and over. The receivers replace the
    packed timestamp with their kernel's, so a frame's datagram is the same bytes every time: each
    distinct frame is packed once, by python-can's own `pack_message`, and its bytes are sent as
    python-can would send them."""

    LIMIT = 1024  # distinct frames kept; more than that and the cache starts again

    def __init__(self, multicast: Any) -> None:
        from can.interfaces.udp_multicast.utils import pack_message

        self._pack = pack_message
        self._send = multicast.send
        self._packed: dict[tuple[Any, ...], bytes] = {}

    @staticmethod
    def for_bus(bus: Any) -> PackedSender | None:
        multicast = getattr(bus, "_multicast", None)  # python-can's UdpMulticastBus keeps its socket there
        return PackedSender(multicast) if callable(getattr(multicast, "send", None)) else None

    def send(self, msg: can.Message) -> None:
        """A classic frame (FD frames go through python-can, which checks that the bus allows them)."""
        key = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.dlc,
               msg.channel, bytes(msg.data))
        data = self._packed.get(key)
        if data is None:
            if len(self._packed) >= self.LIMIT:
                self._packed.clear()
            data = self._packed[key] = self._pack(msg)
        self._send(data, 0)


class ManagedBus:
    """A bus that is opened, lost and reopened behind one object; every call returns, none raises
    for a bus fault. `opener` is `open_bus` except in tests of faults a real bus cannot produce."""

    def __init__(self, can_cfg: Can, ids: CanIds, *, clock: Callable[[], float] = time.monotonic,
                 opener: Callable[[Can, CanIds], Any] = open_bus) -> None:
        import can

        self._can_error = can.CanError
        self._cfg = can_cfg
        self._ids = ids
        self._clock = clock
        self._opener = opener
        self._bus: Any = None
        self._reader: SocketReader | PythonCanReader | None = None
        self._packed_sender: PackedSender | None = None
        self._cycle: Any = None  # the kernel's cyclic SYNC task (sync.timer kernel), if running
        self._retune_failed = False  # said once, until a retune works again
        self._cycle_error: str | None = None  # why the last start_cycle failed, while it is last_error
        self._send_error: str | None = None  # why the last send was dropped, until one succeeds
        self._send_failures = 0  # sends dropped in a row on a bus that was kept (logged at 1, 2, 4, ...)
        self._next_attempt = clock()
        self._backoff_s = FIRST_RETRY_S  # the next wait before an open: reset only by a bus that worked
        self._said: str | None = None  # the last open or bus error logged, not logged again until the bus works
        self._proven = False  # the bus open now has received a frame or sent one
        self._quiet_opens = 0  # opens not logged since the bus last worked (each lost before it worked)
        # a frame received or sent has news: the open is unproven, the link down, or sends are failing;
        # the one flag the per-frame paths look at
        self._watch = False
        self._next_link_check = 0.0
        self._ifindex: int | None = None  # of the interface open now, where sysfs knows it
        # called when the controller was restarted with no error frame to say so (the daemon resets the
        # bus state it learnt from error frames): the link was seen down and up, or the interface is new
        self.on_controller_restart: Callable[[str], None] | None = None
        self.link_down = False
        self.last_error: str | None = None
        self.opens = 0
        self.losses = 0
        self.send_retries = 0
        self.send_dropped = 0
        self._undecodable_before = 0  # counted by readers of earlier opens
        self._rx_dropped_before: int | None = None  # the same, where the kernel counted them
        self.receive_buffer_bytes: int | None = None  # the socket's, as the kernel reports it (ipecd.rx)
        self._short_buffer_said = False

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    @property
    def working(self) -> bool:
        return self._bus is not None and not self.link_down

    def ensure_open(self) -> bool:
        """Try to (re)open when the backoff allows; True if the bus is open."""
        if self._bus is not None:
            return True
        now = self._clock()
        if now < self._next_attempt:
            return False
        try:
            self._bus = self._opener(self._cfg, self._ids)
        except (BusIOError, ConfigError) as exc:  # ConfigError: a known interface whose driver is missing here
            if self._said != str(exc):
                log.log(logging.ERROR if isinstance(exc, ConfigError) else logging.WARNING,
                        "%s; retrying with backoff up to %.1f s", exc, self._cfg.reopen_max_s)
            self.last_error = self._said = str(exc)
            self._next_attempt = now + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, self._cfg.reopen_max_s)
            return False
        self._reader = reader_for(self._bus, self._cfg.interface)
        if self._cfg.interface == "udp_multicast":
            self._packed_sender = PackedSender.for_bus(self._bus)
        self.opens += 1
        self.link_down = False
        self.last_error = self._send_error = None
        self._send_failures = 0  # a row of drops on the bus before is not this one's
        ifindex, self._ifindex = self._ifindex, interface_index(self._cfg.channel)
        if self.opens > 1 and self._ifindex is not None and self._ifindex != ifindex:
            self._controller_restarted("the interface is new")
        # not a working bus yet: one that opens and fails at once (a vendor adapter in bus-off, a socket
        # bound to no interface) is reopened with the backoff growing, and said once, not every 0.1 s
        if self._proven or self.opens == 1:
            log.info("CAN %s %s open", self._cfg.interface, self._cfg.channel)
        else:
            self._quiet_opens += 1
            log.debug("CAN %s %s open again", self._cfg.interface, self._cfg.channel)
        self._check_receive_buffer(self._reader)
        self._proven = False
        self._watch = True
        return True

    def _check_receive_buffer(self, reader: SocketReader | PythonCanReader) -> None:
        """What the kernel granted goes in the status; one short of what was asked (net.core.rmem_max
        caps it, silently) is said once, not at each open, with the setting that would give it."""
        self.receive_buffer_bytes = reader.receive_buffer_bytes
        if not reader.receive_buffer_short or self._short_buffer_said:
            return
        self._short_buffer_said = True
        cap = rx.rmem_max()
        log.warning("CAN %s: the kernel set the socket's receive buffer to %d KiB of the %d KiB asked, capped by "
                    "net.core.rmem_max (%s): a stall of the daemon longer than that holds loses frames "
                    "(bus.rx_dropped). "
                    "Raise it: sysctl -w net.core.rmem_max=%d, or install systemd/sysctl.d/60-ipecd.conf",
                    self._cfg.channel,
                    (self.receive_buffer_bytes or 0) // 2048, rx.RECEIVE_BUFFER_BYTES // 1024,
                    "unknown" if cap is None else cap, rx.RECEIVE_BUFFER_BYTES)

    def recv(self, timeout_s: float) -> Any:
        """One frame (a `can.Message` or an `ipecd.rx.Frame`), or None after `timeout_s` (at once if
        the bus is not open: the caller waits)."""
        frames = self.recv_batch(timeout_s, 1)
        return frames[0] if frames else None

    def recv_batch(self, timeout_s: float, limit: int) -> list[Any]:
        """The frames queued now (at most `limit`), waiting up to `timeout_s` if there are none."""
        if self._reader is None:
            return []
        try:
            frames = self._reader.read(timeout_s, limit)
        except Exception as exc:  # python-can backends raise CanError, OSError or their own: all a bus fault
            self._fault("receive", exc)
            return []
        if frames and self._watch:
            self._frames_came()
        return frames

    def _frames_came(self) -> None:
        """Frames on an open that was unproven or a link that was down. Frames the socket queued
        before the link went down still come after ENETDOWN: only those on a link that is up again
        say it is back."""
        if not self.link_down or interface_is_up(self._cfg.channel):
            self._works()

    def _works(self) -> None:
        """The bus carried a frame: the next loss starts the backoff from its first step again, and
        an error seen before is said again."""
        self._watch = self._send_error is not None  # only a send that goes ends a send failure
        if not self._proven:
            self._proven = True
            self._backoff_s = FIRST_RETRY_S
            self._said = None
            if self._quiet_opens:
                log.info("CAN %s %s works, after %d opens that failed at once", self._cfg.interface,
                         self._cfg.channel, self._quiet_opens)
                self._quiet_opens = 0
        if self.link_down:
            self._link_up()

    @property
    def rx_dropped(self) -> int | None:
        """Frames the kernel dropped from the socket's full receive queue, over every open; None where
        it does not count them (no socket: virtual, vendor adapters)."""
        now = self._reader.rx_dropped if self._reader is not None else None
        if now is None:
            return self._rx_dropped_before
        return now + (self._rx_dropped_before or 0)

    @property
    def undecodable(self) -> int:
        """Datagrams on a udp_multicast bus that were not CAN frames (ipecd.rx)."""
        return self._undecodable_before + (self._reader.undecodable if self._reader is not None else 0)

    def send(self, msg: can.Message, budget_s: float) -> bool:
        """Send, retrying a full queue (or a CanError with no errno) for at most `budget_s`; False if the
        frame was not sent. A failure with any other errno is a bus fault (`_fault`)."""
        if self._bus is None:
            return False
        deadline = time.monotonic() + budget_s
        while True:
            try:
                if self._packed_sender is not None and not msg.is_fd:  # python-can's FD check stays its own
                    self._packed_sender.send(msg)
                else:
                    self._bus.send(msg, timeout=0)
            except Exception as exc:  # see recv
                code = _errno_of(exc)
                if code not in (errno_codes.ENOBUFS, None):
                    self.send_dropped += 1
                    self._fault("send", exc)
                    return False
                # a full queue, or a CanError without an errno (socketcan's own "Transmit buffer full", a
                # vendor's status): it may pass in a moment. Anything else (a TypeError: a bug) will not
                if (code is not None or isinstance(exc, self._can_error)) and \
                        time.monotonic() + RETRY_SLEEP_S < deadline:
                    self.send_retries += 1
                    time.sleep(RETRY_SLEEP_S)
                    continue
                self.send_dropped += 1
                self._send_failed(exc, code)
                return False
            if self._watch:
                if self._send_error is not None:
                    self._send_works()
                self._works()
            return True

    def _send_failed(self, exc: Exception, code: int | None) -> None:
        """A frame dropped on a bus that is kept: `last_error` says why while sends fail, and the log at
        the 1st, 2nd, 4th, 8th, ... drop in a row (a bus that refuses every SYNC would log each one);
        a send that goes ends the row, so the next failure is said at once, days later too."""
        self._send_failures += 1
        detail = str(exc) if isinstance(exc, self._can_error) else repr(exc)
        error = BusIOError(f"CAN {self._cfg.channel}: send failed: {detail}", code)
        self.last_error = self._send_error = str(error)
        self._watch = True
        if self._send_failures & (self._send_failures - 1) == 0:
            log.warning("%s; frame dropped (%d in a row)", error, self._send_failures,
                        exc_info=None if isinstance(exc, self._can_error) else exc)

    def _send_works(self) -> None:
        """A send succeeded: the send failure in `last_error` is over, and so is the row of drops."""
        if self.last_error == self._send_error:
            self.last_error = None
        self._send_error = None
        self._send_failures = 0

    @property
    def cycling(self) -> bool:
        """The kernel is sending a cycle of frames on this bus (`start_cycle`)."""
        return self._cycle is not None

    def start_cycle(self, msgs: list[can.Message], period_s: float) -> bool:
        """Have the kernel send `msgs` in turn, one every `period_s`, until `stop_cycle` or the bus
        closes (SocketCAN's broadcast manager, TX_SETUP with one frame per message; at most 256). The
        kernel keeps the schedule on its own timer, so a late or busy process costs no frame, and it
        ends the cycle by itself when the process exits. False (logged) if it cannot now. Not on a
        link that is down: the broadcast manager would move on through its frames without sending
        them, and the counters would jump when the link is up (an interface re-created before it is
        up is the common case)."""
        if self._bus is None:
            return False
        if not interface_is_up(self._cfg.channel):
            self.link_down = self._watch = True  # the first frame received once the cycle runs clears it
            return False
        self.stop_cycle()
        try:
            self._cycle = self._bus.send_periodic(msgs, period_s, store_task=False)
        except Exception as exc:  # no can-bcm module, the interface gone meanwhile, ...
            error = BusIOError(f"CAN {self._cfg.channel}: the kernel's cyclic send (broadcast manager) "
                               f"could not start: {exc}", _errno_of(exc))
            if self.last_error != str(error):
                log.warning("%s", error)
            self.last_error = self._cycle_error = str(error)
            return False
        if self.last_error is not None and self.last_error == self._cycle_error:
            self.last_error = None  # the cycle runs now: that error is over
        self._cycle_error = None
        self._retune_failed = False
        return True

    def retune_cycle(self, period_s: float) -> bool:
        """Change the running cycle's interval in place: TX_SETUP with SETTIMER alone, so that no
        frame goes out of turn and the sequence goes on (python-can's restart sets STARTTIMER too,
        and the kernel then sends one frame at once). It builds the message with python-can's own
        BCM helpers, which are not its public API: if they change, the cycle keeps its interval and
        one warning says so. False if no cycle runs or the change was not made."""
        cycle = self._cycle
        if cycle is None:
            return False
        try:
            from can.interfaces.socketcan import constants
            from can.interfaces.socketcan.socketcan import build_bcm_header, build_can_frame, send_bcm

            seconds = int(period_s)
            header = build_bcm_header(constants.CAN_BCM_TX_SETUP, cycle.flags | constants.SETTIMER, 0, 0, 0,
                                      seconds, round(1e6 * (period_s - seconds)), cycle.task_id, len(cycle.messages))
            send_bcm(cycle.bcm_socket, header + b"".join(build_can_frame(m) for m in cycle.messages))
        except Exception as exc:  # the interface went away (a reopen starts a new cycle), or python-can changed
            if not self._retune_failed:
                log.warning("CAN %s: cannot change the kernel's SYNC interval (%s); it stays at %.1f µs",
                            self._cfg.channel, exc, 1e6 * cycle.period)
            self._retune_failed = True
            return False
        cycle.period = period_s
        self._retune_failed = False
        return True

    def stop_cycle(self) -> None:
        """End the kernel's cycle, if one runs (TX_DELETE). Closing its socket ends it too."""
        cycle, self._cycle = self._cycle, None
        if cycle is None:
            return
        try:
            cycle.stop()
        except Exception as exc:  # the interface is gone, and the cycle with it
            log.debug("stopping the kernel's cyclic send: %s", exc)

    def close(self) -> None:
        self.stop_cycle()
        if self._reader is not None:
            self._undecodable_before += self._reader.undecodable
            self._rx_dropped_before = self.rx_dropped
            self._reader.close()
            self._reader = None
        self._packed_sender = None
        if self._bus is not None:
            bus, self._bus = self._bus, None
            try:
                bus.shutdown()
            except Exception as exc:  # closing a broken bus may fail again; nothing is left to save
                log.debug("closing the bus: %s", exc)

    def check_link(self) -> None:
        """Housekeeping, never per frame: a link that is down is up again once its interface says so,
        frame or not. A follower sends nothing, and with the SYNC master off too no frame would come to
        say it: the status stayed "link down" for good. Only where sysfs knows the channel."""
        if not self.link_down or self._bus is None:
            return
        now = self._clock()
        if now < self._next_link_check:
            return
        self._next_link_check = now + LINK_CHECK_S
        if interface_up(self._cfg.channel):
            self._link_up()

    def _link_up(self) -> None:
        """The link works again: its error is over (the status's last_error is null once the bus works),
        and the next outage is said again."""
        self.link_down = False
        self.last_error = self._said = None
        log.info("CAN %s: the link is up again", self._cfg.channel)
        if self._ifindex is not None:  # a CAN controller's driver restarts it on `ip link set up`
            self._controller_restarted("the link went down and up")

    def _controller_restarted(self, why: str) -> None:
        if self.on_controller_restart is not None:
            self.on_controller_restart(why)

    def _fault(self, what: str, exc: BaseException) -> None:
        """ENETDOWN: the link is down, the socket kept. Anything else: the bus is lost, closed and
        reopened after the backoff; one lost before it ever worked counts as an open that failed."""
        code = _errno_of(exc)
        error = BusIOError(f"CAN {self._cfg.channel}: {what} failed: {exc}", code)
        if self._said != str(error):
            log.warning("%s", error)
        self.last_error = self._said = str(error)
        if code == errno_codes.ENETDOWN:
            self.link_down = self._watch = True
            return
        self.losses += 1
        self.close()
        self._next_attempt = self._clock() + self._backoff_s
        if not self._proven:
            self._backoff_s = min(2 * self._backoff_s, self._cfg.reopen_max_s)
