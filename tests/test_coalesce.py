"""Answer coalescing (ipecd.coalesce): the hold the loop sleeps after a SYNC, learnt from the answers."""

from __future__ import annotations

import pytest

from ipecd.coalesce import HOLD_MAX_S, QUANTILE, WINDOW, AnswerCoalescer


def test_no_hold_until_a_whole_window_of_samples_was_seen() -> None:
    c = AnswerCoalescer(period_s=0.001)
    for _ in range(WINDOW - 1):
        c.add(0.0004)
    assert c.hold_s == 0.0
    c.add(0.0004)
    assert c.hold_s == pytest.approx(0.0004)


def test_the_hold_is_the_quantile_of_the_recent_delays() -> None:
    c = AnswerCoalescer(period_s=0.01)
    delays = [0.0001 * (i + 1) for i in range(WINDOW)]  # 0.1 .. 12.8 ms
    for d in delays:
        c.add(d)
    assert c.hold_s == pytest.approx(min(sorted(delays)[int(QUANTILE * (WINDOW - 1))], 0.9 * 0.01))
    assert 0.0025 < c.hold_s < 0.0045


def test_the_hold_ends_before_the_next_sync_and_within_the_absolute_cap() -> None:
    fast = AnswerCoalescer(period_s=0.001)
    slow = AnswerCoalescer(period_s=10.0)
    for _ in range(WINDOW):
        fast.add(0.005)  # answers later than a period: the hold still ends before the next SYNC
        slow.add(5.0)  # a slow rate: the hold is capped, the loop keeps reacting
    assert fast.hold_s == pytest.approx(0.0009)
    assert slow.hold_s == HOLD_MAX_S


def test_a_negative_delay_from_a_clock_step_is_ignored() -> None:
    c = AnswerCoalescer(period_s=0.001)
    for _ in range(WINDOW):
        c.add(-1.0)
    assert c.hold_s == 0.0
