"""The own timer's slots (ipecd.sync_timing.SyncSchedule), pure: the arithmetic the daemon as SYNC master
and bench/bench_timer.py share. The kernel timer's tuner is tested through the daemon: tests/test_kernel_timer.py."""

from __future__ import annotations

from ipecd.sync_timing import SyncSchedule

PERIOD_S = 1e-3


def test_a_late_wake_up_sends_one_sync_and_counts_the_slots_it_skipped() -> None:
    schedule = SyncSchedule(PERIOD_S)
    assert schedule.due_at() is None and schedule.take(10.0)  # the schedule starts at the first look
    assert schedule.due_at() == 10.0 + PERIOD_S and not schedule.take(10.0005)
    assert schedule.take(10.0 + 3.5 * PERIOD_S)  # slots 1 and 2 missed, slot 3 sent late: no burst
    assert (schedule.k, schedule.missed_slots) == (4, 2)
    assert not schedule.take(10.0 + 3.9 * PERIOD_S)  # slot 4 is not due before 10.004: no drift either
    assert schedule.due_at() == 10.0 + 4 * PERIOD_S


def test_a_restart_starts_the_schedule_at_the_next_look_and_keeps_the_count() -> None:
    schedule = SyncSchedule(PERIOD_S)
    schedule.take(10.0)
    schedule.take(10.0 + 5.2 * PERIOD_S)
    schedule.restart()  # the bus closed, or the link went down
    assert schedule.due_at() is None
    assert schedule.take(20.0) and schedule.due_at() == 20.0 + PERIOD_S  # nothing missed for the outage
    assert schedule.missed_slots == 4
