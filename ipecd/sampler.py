"""Assemble SYNC samples: the three node frames that answer one SYNC counter become one `Sample`.

Pure: no clock, no bus. The caller passes every SYNC (received in follow mode and replay, or the
daemon's own sent SYNC when it produces them) and every decoded node frame, each with its stamp.

Rules (protocol v1):
- `Sample.seq` is the 8-bit SYNC counter unwrapped by a running count, with the SYNCs' stamps to
  settle what 8 bits cannot (ipecd/sync_counter.py: a step back, or the same counter, after a silence
  with room for that many SYNCs, is lost SYNCs). A forward step of d > 1 means d - 1 SYNCs were lost
  (`counter_gaps`). A repeated counter is a duplicate SYNC and is ignored. A restart of the master (a
  step backwards the silence before it had no room for) is counted as a `sync_jump`; seq then
  advances by one so that it stays strictly increasing, and every open sample is closed.
- A sample is emitted as soon as its three node frames are in. A sample still incomplete when a newer
  one completes, or older than `window_syncs` SYNCs, is emitted incomplete (missing node = None).
  Samples always leave in seq order.
- Every node frame is counted exactly once: `used` (placed in a sample), `duplicates` (the node
  already answered that counter), `late` (for a recent sample already emitted without that node) or
  `orphans` (its counter matches no recent SYNC). The cumulative encoder counts make a lost or late
  wheel frame cost no distance: the next sample's delta spans both periods.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Protocol

from ipecd.core.types import JointReading, Sample, WheelReading
from ipecd.sync_counter import COUNTER_MODULUS, JUMP, SyncCounter

NODES = ("robot", "trailer", "joint")
_BACKWARDS = COUNTER_MODULUS // 2
_new = tuple.__new__  # builds a Sample without the NamedTuple constructor's keyword handling (once per sample)


def window_syncs(rate_hz: float, window_s: float) -> int:
    """The SYNCs a sample waits for its late answers (`Sampler.for_rate`): `window_s` of them, rounded
    up, 3..100; sync.stale_after_s is bounded by it too."""
    return min(100, max(3, math.ceil(window_s * rate_hz - 1e-9)))


class NodeFrameLike(Protocol):
    """What the sampler needs of protocol.NodeFrame."""

    node: str
    counter: int
    reading: WheelReading | JointReading


@dataclass
class SamplerStats:
    """Cumulative counts; `node_frames == used + duplicates + late + orphans` always holds."""

    syncs: int = 0
    sync_duplicates: int = 0
    sync_jumps: int = 0
    counter_gaps: int = 0  # SYNCs lost between two received ones
    samples: int = 0
    complete: int = 0
    incomplete: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))
    frames_by_node: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))
    used_by_node: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))  # went into a sample
    # the frames of each node that were not used, and why (counted on the rare paths only)
    late_by_node: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))
    duplicates_by_node: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))
    orphans_by_node: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NODES, 0))

    @property
    def node_frames(self) -> int:
        return sum(self.frames_by_node.values())

    @property
    def used(self) -> int:
        return sum(self.used_by_node.values())

    @property
    def duplicates(self) -> int:
        return sum(self.duplicates_by_node.values())

    @property
    def late(self) -> int:
        return sum(self.late_by_node.values())

    @property
    def orphans(self) -> int:
        return sum(self.orphans_by_node.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "syncs": self.syncs, "sync_duplicates": self.sync_duplicates, "sync_jumps": self.sync_jumps,
            "counter_gaps": self.counter_gaps, "node_frames": self.node_frames, "used": self.used,
            "duplicates": self.duplicates, "late": self.late, "orphans": self.orphans,
            "samples": self.samples, "complete": self.complete, "incomplete": dict(self.incomplete),
        }


class _Open:
    """A sample waiting for its answers (a slotted class: one is made per SYNC)."""

    __slots__ = ("seq", "counter", "stamp", "readings")

    def __init__(self, seq: int, counter: int, stamp: float) -> None:
        self.seq, self.counter, self.stamp = seq, counter, stamp
        self.readings: dict[str, Any] = {}


class Sampler:
    """Frames in, samples out. `window_syncs`: how many SYNCs a sample waits for its late frames;
    `recent_syncs`: how far back a frame counts as `late` rather than `orphan`."""

    def __init__(self, window_syncs: int = 3, recent_syncs: int = 32, period_s: float | None = None) -> None:
        if not 1 <= window_syncs < recent_syncs < _BACKWARDS:
            raise ValueError(f"need 1 <= window_syncs < recent_syncs < {_BACKWARDS}")
        self.window_syncs = window_syncs
        self.recent_syncs = recent_syncs
        self.stats = SamplerStats()
        self._counter = SyncCounter(period_s)
        self._last_seq = -1
        self._last_stamp = 0.0
        self._open: OrderedDict[int, _Open] = OrderedDict()  # by counter, oldest first
        # counter -> (seq, the nodes heard: the emitted sample's readings, then the late ones as None, so
        # that a copy of a late frame is a duplicate). One entry per 8-bit counter at most; one older than
        # recent_syncs is ignored where it is looked up (a rare late, duplicate or orphan frame) rather
        # than removed on every SYNC.
        self._emitted: dict[int, tuple[int, dict[str, Any]]] = {}

    @classmethod
    def for_rate(cls, rate_hz: float, window_s: float = 0.05) -> Sampler:
        """A sampler whose window is `window_s` of SYNCs at `rate_hz` (at least 3, at most 100): answers
        delayed by a busy host still make their sample; complete samples leave at once regardless.
        Rounded up, so that the window is never shorter than `window_s` below the cap (100 SYNCs: still
        20 ms at the highest rate, 5 kHz)."""
        window = window_syncs(rate_hz, window_s)
        return cls(window_syncs=window, recent_syncs=min(_BACKWARDS - 1, max(32, 2 * window)), period_s=1.0 / rate_hz)

    @property
    def last_counter(self) -> int | None:
        """The counter of the last SYNC taken (None before the first)."""
        return self._counter.last

    @property
    def last_sync(self) -> tuple[int, float] | None:
        """(seq, stamp) of the last SYNC taken (None before the first): how fast SYNCs come."""
        return None if self._counter.last is None else (self._last_seq, self._last_stamp)

    def on_sync(self, counter: int, stamp: float) -> list[Sample]:
        """A SYNC with this 8-bit counter: opens a sample; returns the samples it closes."""
        counter &= COUNTER_MODULUS - 1
        self.stats.syncs += 1
        out: list[Sample] = []
        first = self._counter.last is None
        step = self._counter.step(counter, stamp)
        if first:
            seq = counter
        elif step == 0:
            self.stats.sync_duplicates += 1
            return out
        elif step == JUMP:
            self.stats.sync_jumps += 1
            out.extend(self._close_all())
            self._emitted.clear()
            seq = self._last_seq + 1
        else:
            self.stats.counter_gaps += step - 1
            seq = self._last_seq + step
        self._last_seq = seq
        self._last_stamp = stamp
        self._emitted.pop(counter, None)
        # the samples this one ends the window of leave first: after a silence of 256 SYNCs one of them
        # may hold this very counter, and must not be overwritten unseen
        opened = self._open
        while opened and next(iter(opened.values())).seq <= seq - self.window_syncs:
            out.append(self._emit(opened.popitem(last=False)[1]))
        opened[counter] = _Open(seq, counter, stamp)
        return out

    def on_node(self, frame: NodeFrameLike, stamp: float) -> list[Sample]:
        """A node's answer; returns the samples this completes (and older ones it forces out)."""
        del stamp  # a sample is stamped by its SYNC; the node frame's own time carries no information
        self.stats.frames_by_node[frame.node] += 1
        counter = frame.counter & (COUNTER_MODULUS - 1)
        pending = self._open.get(counter)
        if pending is None:
            emitted = self._emitted.get(counter)
            stats = self.stats
            if emitted is None or emitted[0] <= self._last_seq - self.recent_syncs:
                stats.orphans_by_node[frame.node] += 1
            elif frame.node in emitted[1]:
                stats.duplicates_by_node[frame.node] += 1
            else:
                stats.late_by_node[frame.node] += 1
                emitted[1][frame.node] = None  # heard: its copy is a duplicate
            return []
        if frame.node in pending.readings:
            self.stats.duplicates_by_node[frame.node] += 1
            return []
        self.stats.used_by_node[frame.node] += 1
        pending.readings[frame.node] = frame.reading
        if len(pending.readings) != len(NODES):
            return []
        out = []
        while True:
            oldest = self._open.popitem(last=False)[1]
            out.append(self._emit(oldest))
            if oldest is pending:
                return out

    @property
    def pending(self) -> int:
        """Samples still waiting for answers."""
        return len(self._open)

    def flush(self) -> list[Sample]:
        """Emit every open sample (end of a log, shutdown)."""
        return self._close_all()

    def _close_all(self) -> list[Sample]:
        out = [self._emit(s) for s in self._open.values()]
        self._open.clear()
        return out

    def _emit(self, s: _Open) -> Sample:
        stats, readings = self.stats, s.readings
        stats.samples += 1
        if len(readings) == len(NODES):
            stats.complete += 1
        else:
            for node in NODES:
                if node not in readings:
                    stats.incomplete[node] += 1
        self._emitted[s.counter] = (s.seq, readings)  # s has left _open: only late frames' names are added
        return _new(Sample, (s.seq, s.stamp, readings.get("robot"), readings.get("trailer"), readings.get("joint")))
