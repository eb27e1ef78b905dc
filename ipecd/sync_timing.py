"""Keeping sync.rate_hz, pure: the daemon's own SYNC slots, and the kernel timer's interval.

Two ways to be SYNC master (docs/sync-timer.md): the daemon's loop sends each SYNC at its slot
(`SyncSchedule`), or the kernel's CAN broadcast manager sends them on its own timer, whose interval
the daemon tunes from the SYNCs looped back to it (`KernelIntervalTuner`). Neither reads a clock or
touches a bus: the daemon passes the time and what the bus and the sampler saw, and applies the result.
"""

from __future__ import annotations

import statistics
from collections import deque

KERNEL_TUNE_GAIN = 0.5  # the share of the measured excess period taken off per second
KERNEL_TUNE_STEP = 0.05  # and at most this share of the period at once
KERNEL_TUNE_WINDOWS = 3  # the latency is the median of the last this many windows': a stall in one moves nothing


class SyncSchedule:
    """The own timer's slots, start + k x period on the monotonic clock: no drift. A slot the loop was
    too late for (it woke a whole period or more after it) is skipped and counted, never sent late in
    a burst. `restart()` (the bus closed, the link down) starts the schedule again at the next `take`."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.start: float | None = None
        self.k = 0  # the next slot
        self.missed_slots = 0

    def restart(self) -> None:
        self.start = None

    def due_at(self) -> float | None:
        """When the next slot is, or None before the schedule starts."""
        return None if self.start is None else self.start + self.k * self.period_s

    def take(self, now: float) -> bool:
        """True if a slot is due at `now` (the schedule starts now if it had not): the SYNC is sent then."""
        if self.start is None:
            self.start, self.k = now, 0
        if now < self.start + self.k * self.period_s:
            return False
        # max: start + k x period, divided back by the period, can round to k - 1, which is slot k on time
        k_now = max(self.k, int((now - self.start) / self.period_s))
        self.missed_slots += k_now - self.k
        self.k = k_now + 1
        return True


class KernelIntervalTuner:
    """sync.timer kernel: the broadcast manager re-arms its timer from each expiry, so SYNCs come
    every interval plus the timer's latency (docs/sync-timer.md). At each status (once a second) the
    timer's latency is measured on the loop-back stamps over the SYNCs since the last correction (a
    window), and the interval corrected by KERNEL_TUNE_GAIN of the excess period the median latency of
    the last KERNEL_TUNE_WINDOWS windows gives (the smallest, while there are fewer), at most
    KERNEL_TUNE_STEP of a period at once: the rate is sync.rate_hz on average, and a stall of the host
    within one window, which the kernel does not make up, moves nothing from the second window on. A
    window with a counter gap or jump, a reopen or the link down (an outage) says nothing about the
    timer: a new one starts."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.interval_s = self.period_s  # what the kernel's timer is set to
        self._min_window = 0.5 * rate_hz  # SYNCs: fewer say too little (a status out of turn)
        self._from: tuple[tuple[int, float], tuple[int, int]] | None = None  # (last SYNC, outage marks)
        self._latencies: deque[float] = deque(maxlen=KERNEL_TUNE_WINDOWS)  # seconds, one per window

    def restart(self) -> None:
        """A cycle (re)started: the next window starts at the next look."""
        self._from = None

    @property
    def last_latency_s(self) -> float | None:
        """The timer's latency over the last window (its mean SYNC period less the interval then set), or
        None before the first: shown in the status, since it is what the tuning follows."""
        return self._latencies[-1] if self._latencies else None

    def look(self, last_sync: tuple[int, float] | None, outages: tuple[int, int], link_down: bool,
             cycling: bool) -> float | None:
        """The interval to set now, or None. `last_sync`: the last SYNC's (seq, stamp); `outages`: marks
        that change with any outage (counter gaps + jumps, opens of the bus); `cycling`: the kernel's
        cycle is running. Once set on the bus, `interval_s` is the caller's to update."""
        if last_sync is None or link_down:
            self._from = None
            return None
        start = self._from
        if start is None or start[1] != outages or not cycling:
            self._from = (last_sync, outages)
            return None
        (seq0, stamp0), (seq1, stamp1) = start[0], last_sync
        if seq1 - seq0 < self._min_window:
            return None  # too few SYNCs yet (a status out of turn, on a change of state): the window goes on
        self._from = (last_sync, outages)
        self._latencies.append((stamp1 - stamp0) / (seq1 - seq0) - self.interval_s)
        latencies = self._latencies  # the smallest while fewer than three: a stall only adds
        latency = statistics.median(latencies) if len(latencies) == latencies.maxlen else min(latencies)
        excess = self.interval_s + latency - self.period_s
        step = max(-KERNEL_TUNE_STEP, min(KERNEL_TUNE_STEP, KERNEL_TUNE_GAIN * excess / self.period_s))
        interval = min(self.period_s, max(0.5 * self.period_s, self.interval_s - step * self.period_s))
        return interval if abs(interval - self.interval_s) >= 0.5e-6 else None
