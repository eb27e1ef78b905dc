"""sync.timer kernel, the daemon's side: the tuning of the broadcast manager's interval from the SYNC
stamps, and the configuration that selects it. The kernel's side (the cycle itself, its loop-back,
its end with the process) needs real SocketCAN: tests/test_vcan_daemon.py."""

from __future__ import annotations

import pytest

from ipecd import config
from ipecd.daemon import Daemon

RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ


class CycleStandIn:
    """Stands in for the cycle side of ManagedBus (what the tuner reads, what it sets): a stand-in
    because the SYNC stamps here are made up, to give the tuner windows a real bus gives only by
    chance (a slow timer, an outage with the counters going on, a link down)."""

    is_open = True
    cycling = True

    def __init__(self) -> None:
        self.opens = 1
        self.link_down = False
        self.retuned: list[float] = []

    def retune_cycle(self, period_s: float) -> bool:
        self.retuned.append(period_s)
        return True


class Clock:
    """The SYNCs the sampler takes, as the loop-back would bring them: counter after counter."""

    def __init__(self, daemon: Daemon) -> None:
        self.sampler = daemon.pipeline.sampler
        self.counter = 0
        self.stamp = 100.0

    def syncs(self, n: int, period_s: float, skip: int = 0) -> None:
        self.counter += skip
        for _ in range(n):
            self.stamp += period_s
            self.sampler.on_sync(self.counter % 256, self.stamp)
            self.counter += 1


@pytest.fixture
def rig() -> tuple[Daemon, CycleStandIn, Clock]:
    bus = CycleStandIn()
    daemon = Daemon(config.from_mapping({"sync": {"rate_hz": RATE_HZ, "timer": "kernel"}}), bus=bus)  # type: ignore[arg-type]
    return daemon, bus, Clock(daemon)


def test_each_second_the_interval_loses_half_the_excess_the_loop_back_shows(rig) -> None:
    daemon, bus, clock = rig
    clock.syncs(1, PERIOD_S)
    daemon._tune_kernel_cycle()  # the first second starts here
    clock.syncs(100, 1.02 * PERIOD_S)  # the kernel's timer 2 % slow: 0.2 ms of latency per period
    daemon._tune_kernel_cycle()
    assert bus.retuned == [pytest.approx(PERIOD_S - 0.5 * 0.02 * PERIOD_S)]
    clock.syncs(100, 1.01 * PERIOD_S)  # half of it made up
    daemon._tune_kernel_cycle()
    assert bus.retuned[-1] == pytest.approx(PERIOD_S - 0.015 * PERIOD_S)
    assert daemon._kernel_interval_s == bus.retuned[-1]
    clock.syncs(100, PERIOD_S)  # on the rate: nothing to change
    daemon._tune_kernel_cycle()
    assert len(bus.retuned) == 2


@pytest.mark.parametrize("what", ["an outage, the counters going on", "a counter gap", "the link down", "a reopen"])
def test_a_second_that_is_not_the_timers_latency_changes_nothing_and_the_next_one_counts(rig, what) -> None:
    daemon, bus, clock = rig
    clock.syncs(1, PERIOD_S)
    daemon._tune_kernel_cycle()
    if what == "an outage, the counters going on":
        clock.syncs(100, 1.3 * PERIOD_S)
    elif what == "a counter gap":
        clock.syncs(100, 1.02 * PERIOD_S, skip=3)
    elif what == "a reopen":
        clock.syncs(100, 1.02 * PERIOD_S)
        bus.opens += 1
    else:
        clock.syncs(100, 1.02 * PERIOD_S)
        bus.link_down = True
        daemon._tune_kernel_cycle()
        bus.link_down = False
    daemon._tune_kernel_cycle()
    assert bus.retuned == []
    clock.syncs(100, 1.02 * PERIOD_S)
    daemon._tune_kernel_cycle()
    assert bus.retuned == [pytest.approx(0.99 * PERIOD_S)]


def test_the_interval_stays_within_half_a_period_and_a_period(rig) -> None:
    daemon, bus, clock = rig
    clock.syncs(1, PERIOD_S)
    daemon._tune_kernel_cycle()
    for _ in range(30):  # a timer forever 8 % slow, whatever it is set to
        clock.syncs(100, 1.08 * PERIOD_S)
        daemon._tune_kernel_cycle()
    assert min(bus.retuned) == pytest.approx(0.5 * PERIOD_S)
    for _ in range(30):  # and forever 8 % fast
        clock.syncs(100, 0.92 * PERIOD_S)
        daemon._tune_kernel_cycle()
    assert bus.retuned[-1] == pytest.approx(PERIOD_S)


def test_the_daemon_timer_is_the_default_and_the_kernel_timer_is_shown_in_the_status() -> None:
    assert config.Config().sync.timer == "daemon"
    assert Daemon(config.Config()).status()["sync"]["kernel_interval_us"] is None
    daemon = Daemon(config.from_mapping({"sync": {"rate_hz": RATE_HZ, "timer": "kernel"}}))  # bus not opened
    sync = daemon.status()["sync"]
    assert sync["timer"] == "kernel" and sync["kernel_cycle"] is False and sync["missed_slots"] == 0
    assert sync["kernel_interval_us"] == pytest.approx(1e6 * PERIOD_S) and sync["sent"] == 0


def test_a_cycle_the_kernel_does_not_run_cannot_be_retuned_and_says_so_once(caplog) -> None:
    """python-can's `virtual` bus runs a cyclic send in a Python thread, with none of the broadcast
    manager's handles: the same path as a python-can whose BCM helpers changed."""
    import can

    from ipecd.bus import ManagedBus
    from ipecd.config import Can

    bus = ManagedBus(Can(interface="virtual", channel="kernel-timer-retune"), Can().ids)
    listener = can.Bus(interface="virtual", channel="kernel-timer-retune")
    try:
        assert bus.ensure_open()
        assert bus.start_cycle([can.Message(arbitration_id=0x080, data=[i], is_extended_id=False)
                                for i in range(4)], 0.01)
        assert bus.cycling and listener.recv(2.0) is not None  # the cycle runs
        assert bus.retune_cycle(0.0099) is False and bus.retune_cycle(0.0098) is False
        warnings = [r for r in caplog.records if "cannot change the kernel's SYNC interval" in r.getMessage()]
        assert len(warnings) == 1 and "10000.0 µs" in warnings[0].getMessage()
    finally:
        bus.close()
        listener.shutdown()
    assert not bus.cycling
