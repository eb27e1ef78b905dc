"""The 8-bit SYNC counter read as a distance in SYNCs, with the SYNCs' stamps where 8 bits are not enough.

Pure: no clock but the stamps it is given. The sampler numbers samples with it and the emulator's
follower moves its world by it, so that the two agree.

A step of the counter has two readings wherever a master may have restarted or SYNCs may have been
lost in between. The rule: take the reading that loses no sample, the smallest forward step the
counter allows that the time had room for.

- A step of 1..127 is what it says: d - 1 SYNCs lost (or a master that paused: ipecd's own timer
  sends nothing while the link is down and goes on from its next counter, as a CANopen producer
  does). A restart to a counter ahead of the last (200 -> 0: a step of 56) therefore reads as 55 SYNCs
  lost: a wrong count, where reading a real gap as a restart would close every open sample.
- A step back (128..255) is a restart (JUMP), unless the silence before it was long enough for that
  many SYNCs (an outage of 200 SYNCs: 199 lost, where the counter alone read a restart).
- The same counter again is a duplicate SYNC (a retransmission, an echo), unless a silence of at
  least WRAP_SAFE_PERIODS periods came first: then it is 255 lost SYNCs if the time had room for
  256, else a restart. Read as a duplicate, the first SYNC after an outage of exactly 256 was
  dropped, and the three answers to it with it.
- An outage of 256 SYNCs or more still reads modulo 256 (300 lost read as 44): the counter cannot tell it
  from a master that paused, and the paused reading loses nothing (the wheel counts are cumulative:
  a node keeps counting while no SYNC comes, as firmware_proto/README.md requires of its firmware).

A SYNC delivered again after a later one (a stale copy) is not looked for: on CAN one master's frames
cannot overtake each other, and reading a step back as stale would, after a real restart to a recent
counter, drop every SYNC until the counter passed the old one. It reads as a restart.

The time is `stamp - last stamp` over the master's period: the median of the last one-step intervals
(its own rate, whatever the configuration says), the configured one until LEARN_SYNCS have come.
Stamps that are missing, equal or going back (a log without stamps, a step of the clock backwards)
leave the counter alone to decide.
"""

from __future__ import annotations

import math

COUNTER_MODULUS = 256
JUMP = -1  # the master restarted: the counter tells nothing about the SYNCs in between
WRAP_SAFE_PERIODS = 96  # a duplicate SYNC comes right after its original, never after a silence this long
FIT = 1.05, 2.0  # d SYNCs fit a silence of p periods when d <= 1.05 p + 2 (jitter, a period learnt a little off)
LEARN_SYNCS = 16  # one-step intervals per update of the period: their median
MAX_SILENCE_S = 1e7  # ~4 months: a longer gap between two stamps is not a time, the counter decides


class SyncCounter:
    """`step(counter, stamp)` per SYNC, in the order received: how far it is from the last one."""

    __slots__ = ("last", "_last_stamp", "period_s", "_pause_s", "_intervals")

    def __init__(self, period_s: float | None = None) -> None:
        self.last: int | None = None  # the counter of the last SYNC taken
        self._last_stamp = math.nan
        self.period_s = period_s  # the master's period as last learnt (None: not yet known)
        # a one-step interval this long is a pause of the master, not its period
        self._pause_s = WRAP_SAFE_PERIODS * period_s if period_s else math.inf
        self._intervals: list[float] = []

    def step(self, counter: int, stamp: float) -> int:
        """This SYNC's distance from the last one: d >= 1 (d - 1 SYNCs lost), 0 (the same SYNC again,
        ignored: the last one stays the reference) or JUMP (the master restarted). The first is 1."""
        counter &= COUNTER_MODULUS - 1
        last = self.last
        if last is None:
            self.last, self._last_stamp = counter, stamp
            return 1
        step = (counter - last) % COUNTER_MODULUS
        elapsed = stamp - self._last_stamp
        if step == 1:  # the next SYNC: the common case, and a period to learn
            if 0.0 < elapsed < self._pause_s:
                intervals = self._intervals
                intervals.append(elapsed)
                if len(intervals) == LEARN_SYNCS:
                    self._learn()
        elif step == 0 or step >= COUNTER_MODULUS // 2:
            step = self._settle(step, elapsed)
        if step:
            self.last, self._last_stamp = counter, stamp
        return step

    def _settle(self, step: int, elapsed: float) -> int:
        """A repeated counter or a step back: what the time says of it."""
        period = self.period_s
        periods = elapsed / period if period is not None and 0.0 < elapsed < MAX_SILENCE_S else 0.0
        room = FIT[0] * periods + FIT[1]  # the most SYNCs the silence had room for
        if step == 0:
            if periods < WRAP_SAFE_PERIODS:
                return 0
            return COUNTER_MODULUS if COUNTER_MODULUS <= room else JUMP
        return step if periods and step <= room else JUMP

    def _learn(self) -> None:
        intervals = sorted(self._intervals)
        self._intervals.clear()
        self.period_s = intervals[len(intervals) // 2]
        self._pause_s = WRAP_SAFE_PERIODS * self.period_s
