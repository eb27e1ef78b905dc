"""Answer coalescing: the loop wakes once when a SYNC's answers are in, not once per answer.

A wake-up costs 30..90 µs of CPU on this kind of machine before any work is done (a VM leaving idle;
docs/performance.md has the measurement), and every sample brings three answers a few hundred µs
apart, plus the SYNC's own echo on udp_multicast. So after sending a SYNC the loop sleeps without
watching the bus for a hold, then takes everything queued at once, as a network card's interrupt
coalescing does; answers later than that wake the loop one by one as before, and the next SYNC
drains whatever is queued first, as it always did. The hold is the `quantile` of the last `window`
SYNC -> completing-answer delays: with the default 0.25 a quarter of the samples are complete when
it ends, and by then the echo and most early answers are queued, so the wake-ups per sample fall
from ~3.3 to ~2.0 while a pose waits at most (hold - its own delay) longer. A higher quantile saves
little more CPU and costs latency: 0.5 took the p99 at 1 kHz from ~0.8 to ~1.2 ms.

What it keeps: the frames, their kernel receive stamps and their order are those of the bus, so the
estimates are the same. What it costs: latency. A pose comes out at the hold's end rather than with
its last frame, at most (hold - that sample's delay) later; the quantile bounds how often a sample
misses the hold (then its pose comes with its last frame, as without coalescing).
"""

from __future__ import annotations

from collections import deque

QUANTILE = 0.25
WINDOW = 128  # samples per re-estimate of the hold
HOLD_MAX_FRACTION = 0.9  # of the SYNC period: the hold always ends before the next SYNC is due
HOLD_MAX_S = 0.01  # and never exceeds this, whatever the nodes do: the loop must react to signals


class AnswerCoalescer:
    """Learns how long after its SYNC a sample is complete; `hold_s` is 0 until it has `window` delays."""

    def __init__(self, period_s: float, quantile: float = QUANTILE, window: int = WINDOW) -> None:
        self._delays: deque[float] = deque(maxlen=window)
        self._quantile = quantile
        self._window = window
        self._max_s = min(HOLD_MAX_FRACTION * period_s, HOLD_MAX_S)
        self._added = 0
        self.hold_s = 0.0

    def add(self, delay_s: float) -> None:
        """One complete sample: the delay from its SYNC to the frame that completed it."""
        if delay_s < 0.0:  # clock stepped between the two stamps: says nothing
            return
        self._delays.append(delay_s)
        self._added += 1
        if self._added % self._window == 0:
            ordered = sorted(self._delays)
            self.hold_s = min(self._max_s, ordered[int(self._quantile * (len(ordered) - 1))])
