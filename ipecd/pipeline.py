"""Frames in, estimates out: the one path from CAN frame to pose, shared by the daemon and replay.

    can.Message -> error frame? (counted, bus state learnt, never decoded)
                -> Codec.decode (ProtocolError counted by `.kind`, never raised out)
                -> Sampler (SYNC samples)
                -> estimator.step -> Estimate

Replay and the live daemon give the same poses because both feed the same frames, in the same order,
through this class. Nothing here reads a clock: every frame comes with its stamp.

SYNC frames: in follow mode and replay they come from the bus and open samples. When the daemon
produces SYNC itself it calls `on_own_sync` at send time (socketcan does not deliver a socket's own
frames back to it, and counting on `receive_own_messages` would tie correctness to a bus option);
SYNCs then received from the bus are not used. Where the bus loops the daemon's sends back
(udp_multicast; `own_echo`), a received SYNC is its own echo when it carries the counter of a send
not yet echoed and its stamp is within `echo_window_s` of that send's: each send is echoed at most
once. Every other SYNC is another master's, counted as `foreign_syncs` (two masters on one bus is a
configuration error worth seeing in the status). Where the bus never gives a sender its own frames
(socketcan, virtual: `own_echo=False`), every SYNC received is foreign.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from typing import TYPE_CHECKING, Any, Protocol

from ipecd.core.types import Estimate, Sample
from ipecd.errors import ProtocolError
from ipecd.protocol import SyncFrame
from ipecd.sampler import NODES, Sampler

if TYPE_CHECKING:
    import can

    from ipecd.config import Config

# Linux include/uapi/linux/can/error.h
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_WARNING = 0x04 | 0x08
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
# an own SYNC's echo carries a stamp this close to its send's (in SYNC periods): the receive stamp is the
# kernel's, taken as the datagram is looped back during the send, however late the loop reads it
ECHO_WINDOW_SYNCS = 8
ECHO_WINDOW_MIN_S = 0.05  # and at least this: the send's own stamp, taken after it returns, is late by any stall
# identifiers counted one by one (the protocol's own always): a bus with thousands (J1939, a fuzzer)
# must not grow the status, its JSON and the loop's time with them; the frames of the rest are counted together
MAX_COUNTED_IDS = 64
EXTENDED_KEY = 1 << 31  # frames_by_id: a 29-bit identifier is counted apart from the 11-bit one it resembles


def frame_id_name(key: int) -> str:
    """A frames_by_id key as the status writes it: 0x181 (11-bit), 0x00000181 (29-bit), as candump does."""
    return f"0x{key & ~EXTENDED_KEY:08X}" if key & EXTENDED_KEY else f"0x{key:03X}"


class Estimator(Protocol):
    def step(self, sample: Sample) -> Estimate: ...


class BusStateMonitor:
    """The controller state learnt from error frames (python-can's `bus.state` is always ACTIVE on
    socketcan). `state` is the latest: error-active, error-warning, error-passive or bus-off. It
    leaves bus-off on a restart's error frame, or by `reset` when the daemon saw the controller
    restarted without one; never on a data frame: an error frame does not say which controller
    reported it (a gateway's, an injected one), so another controller's frames prove nothing."""

    def __init__(self) -> None:
        self.state = "error-active"
        self.error_frames = 0
        self.error_passive_seen = 0
        self.bus_off_seen = 0
        self.restarts = 0
        self.link_resets = 0
        self.controller_overflows = 0

    def on_error_frame(self, msg: can.Message) -> None:
        """The controller bits first, then bus-off, then a restart, each overriding the one before,
        as the kernel's own drivers rank them: a controller in bus-off may report its passive bits in
        the same frame (bxCAN keeps them set; gs_usb passes them through)."""
        self.error_frames += 1
        cls = msg.arbitration_id
        ctrl = msg.data[1] if len(msg.data) > 1 else 0
        if cls & CAN_ERR_CRTL:
            if ctrl & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW):
                self.controller_overflows += 1
            if ctrl & CAN_ERR_CRTL_PASSIVE:
                self.state = "error-passive"
                self.error_passive_seen += 1
            elif ctrl & CAN_ERR_CRTL_WARNING:
                self.state = "error-warning"
            elif ctrl & CAN_ERR_CRTL_ACTIVE:
                self.state = "error-active"
        if cls & CAN_ERR_BUSOFF:
            self.state = "bus-off"
            self.bus_off_seen += 1
        if cls & CAN_ERR_RESTARTED:
            self.state = "error-active"
            self.restarts += 1

    def reset(self) -> bool:
        """The controller was restarted with no error frame to say so (its link set down and up, the
        interface re-created): it is error-active again. True if that changed the state."""
        if self.state == "error-active":
            return False
        self.state = "error-active"
        self.link_resets += 1
        return True

    def as_dict(self) -> dict[str, Any]:
        return {"state": self.state, "error_frames": self.error_frames,
                "error_passive_seen": self.error_passive_seen, "bus_off_seen": self.bus_off_seen,
                "restarts": self.restarts, "link_resets": self.link_resets,
                "controller_overflows": self.controller_overflows}


class CorrectionStats:
    """How often and how much the estimator corrected the headings (rad)."""

    def __init__(self) -> None:
        self.count = 0
        self.sum_abs_robot = 0.0
        self.sum_abs_trailer = 0.0
        self.max_abs = 0.0

    def add(self, est: Estimate) -> None:
        r, t = abs(est.correction_robot), abs(est.correction_trailer)
        if r or t:
            self.count += 1
            self.sum_abs_robot += r
            self.sum_abs_trailer += t
            self.max_abs = max(self.max_abs, r, t)

    def as_dict(self) -> dict[str, Any]:
        n = max(self.count, 1)
        return {"count": self.count, "mean_abs_robot_rad": self.sum_abs_robot / n,
                "mean_abs_trailer_rad": self.sum_abs_trailer / n, "max_abs_rad": self.max_abs}


def _finite(est: Estimate) -> bool:
    """Every number the pose message carries finite but phi (NaN there is "no hitch angle", null): the
    poses, the corrections and the covariance. A NaN correction with finite poses made every pose line
    and, kept in CorrectionStats, every later status fail to serialise. One sum is one call; a NaN or
    inf makes it non-finite, and only then (or when finite values overflow) are the values looked at
    one by one."""
    r, t, cov = est.robot, est.trailer, est.covariance
    total = r[0] + r[1] + r[2] + t[0] + t[1] + t[2] + est.correction_robot + est.correction_trailer
    if cov is not None:
        total += sum(cov)
    if math.isfinite(total):
        return True
    return all(math.isfinite(v) for v in (*r, *t, est.correction_robot, est.correction_trailer, *(cov or ())))


class Pipeline:
    """One frame at a time: `on_frame(msg)` returns the estimates that frame completed, in seq order."""

    def __init__(self, codec: Any, estimator: Estimator, *, own_sync: bool = False, own_echo: bool = True,
                 echo_window_s: float = ECHO_WINDOW_SYNCS / 100.0, sampler: Sampler | None = None) -> None:
        self.codec = codec
        self.estimator = estimator
        self.own_sync = own_sync
        self.own_echo = own_echo  # the bus may hand the daemon's own SYNCs back to it
        self.echo_window_s = echo_window_s  # from_config: ECHO_WINDOW_SYNCS periods, at least ECHO_WINDOW_MIN_S
        self.sampler = sampler or Sampler()
        self.bus_state = BusStateMonitor()
        self.corrections = CorrectionStats()
        # per-frame counts in plain dicts: a Counter's `+=` costs three times `d[k] = d.get(k, 0) + 1`
        self.frames_by_id: dict[int, int] = {}
        self.frames_of_other_ids = 0  # beyond MAX_COUNTED_IDS identifiers
        self._protocol_ids: frozenset[int] = codec.ids
        self.decode_errors: Counter[str] = Counter()
        self.empty_samples = 0
        self.nonfinite_estimates = 0
        self.own_sync_echoes = 0
        self.foreign_syncs = 0
        self.estimates = 0
        # counter -> stamp of its last own send not yet echoed (-inf: none): one list, no allocation per SYNC
        self._sent_at = [-math.inf] * 256
        self._decode = codec.decode  # bound once: the per-frame path looks them up 300 000 times a minute
        self._on_node = self.sampler.on_node

    @classmethod
    def from_config(cls, cfg: Config, estimator: Estimator, *, own_sync: bool = False,
                    own_echo: bool = True) -> Pipeline:
        """The pipeline the daemon, replay and the demo all build, so that they give the same poses."""
        from ipecd.protocol import Codec

        return cls(Codec(cfg.can.ids, cfg.joint.bits), estimator, own_sync=own_sync, own_echo=own_echo,
                   echo_window_s=max(ECHO_WINDOW_SYNCS / cfg.sync.rate_hz, ECHO_WINDOW_MIN_S),
                   sampler=Sampler.for_rate(cfg.sync.rate_hz, cfg.sync.answer_window_s))

    def on_frame(self, msg: can.Message, stamp: float | None = None) -> list[Estimate]:
        """Feed one received frame; `stamp` defaults to the frame's timestamp."""
        if msg.is_error_frame:
            self.bus_state.on_error_frame(msg)
            return []
        by_id, ident = self.frames_by_id, msg.arbitration_id
        if msg.is_extended_id:
            ident |= EXTENDED_KEY
        count = by_id.get(ident)
        if count is not None:
            by_id[ident] = count + 1
        elif len(by_id) < MAX_COUNTED_IDS or ident in self._protocol_ids:
            by_id[ident] = 1
        else:
            self.frames_of_other_ids += 1
        try:
            frame = self._decode(msg)
        except ProtocolError as exc:
            self.decode_errors[exc.kind] += 1
            return []
        when = msg.timestamp if stamp is None else stamp
        if isinstance(frame, SyncFrame):
            if self.own_sync:
                if abs(when - self._sent_at[frame.counter]) <= self.echo_window_s:
                    self._sent_at[frame.counter] = -math.inf  # a send is echoed once: the next is foreign
                    self.own_sync_echoes += 1
                else:
                    self.foreign_syncs += 1
                return []
            samples = self.sampler.on_sync(frame.counter, when)
        else:
            samples = self._on_node(frame, when)
        return self._estimate(samples) if samples else []

    @property
    def node_frames(self) -> dict[str, int]:
        """Decoded frames per node (the sampler counts them): whether a node was heard at all."""
        return self.sampler.stats.frames_by_node

    @property
    def node_answers_used(self) -> dict[str, int]:
        """Each node's answers that went into a sample, for the stale check: a node whose frames are all
        orphans, late or duplicates (a wrong counter, a clock far behind) adds nothing to the estimate."""
        return self.sampler.stats.used_by_node

    def on_own_sync(self, counter: int, stamp: float) -> list[Estimate]:
        """The daemon sent this SYNC (counter 0..255, `stamp` on the clock of the bus's receive stamps): it
        opens a sample exactly as a received one would. Remembered for its echo only where one comes."""
        if self.own_echo:
            self._sent_at[counter] = stamp
        return self._estimate(self.sampler.on_sync(counter, stamp))

    def flush(self) -> list[Estimate]:
        """Estimate the samples still open (end of a log, shutdown)."""
        return self._estimate(self.sampler.flush())

    def _estimate(self, samples: list[Sample]) -> list[Estimate]:
        out = []
        for sample in samples:
            if sample.robot is None and sample.trailer is None and sample.joint is None:
                self.empty_samples += 1  # nobody answered: nothing to estimate, the seq gap shows it
                continue
            est = self.estimator.step(sample)
            if not _finite(est):
                self.nonfinite_estimates += 1
                continue
            self.estimates += 1
            self.corrections.add(est)
            out.append(est)
        return out

    def counters(self) -> dict[str, Any]:
        """Everything counted so far, as plain data for the status message and replay's summary."""
        st = self.sampler.stats
        return {
            "nodes": {node: {"frames": st.frames_by_node[node], "used": st.used_by_node[node],
                             "late": st.late_by_node[node], "duplicates": st.duplicates_by_node[node],
                             "orphans": st.orphans_by_node[node], "incomplete": st.incomplete[node]}
                      for node in NODES},
            "sampler": st.as_dict(),
            "frames_by_id": {frame_id_name(k): v for k, v in sorted(self.frames_by_id.items())},
            "frames_of_other_ids": self.frames_of_other_ids,
            "decode_errors": dict(sorted(self.decode_errors.items())),
            "bus": self.bus_state.as_dict(),
            "estimator": plain_stats(getattr(self.estimator, "stats", None)),
            "corrections": self.corrections.as_dict(),
            "empty_samples": self.empty_samples,
            "nonfinite_estimates": self.nonfinite_estimates,
            "own_sync_echoes": self.own_sync_echoes,
            "foreign_syncs": self.foreign_syncs,
            "estimates": self.estimates,
        }


def plain_stats(stats: Any) -> dict[str, Any]:
    """An estimator's stats object (a dataclass, a mapping, or anything with `as_dict`) as a dict."""
    if stats is None:
        return {}
    if hasattr(stats, "as_dict"):
        return dict(stats.as_dict())
    if dataclasses.is_dataclass(stats) and not isinstance(stats, type):
        return dataclasses.asdict(stats)
    if isinstance(stats, dict):
        return dict(stats)
    return {k: v for k, v in vars(stats).items() if not k.startswith("_")}
