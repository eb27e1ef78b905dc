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


class Timer:
    """The broadcast manager as the tuner sees it through the loop-back: a SYNC every interval (the
    daemon's, as last retuned) plus the timer's latency, counter after counter."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self.counter = 0
        self.stamp = 100.0

    def run(self, n: int, latency_s: float, stall_s: float = 0.0, skip: int = 0) -> None:
        self.counter += skip
        self.stamp += stall_s
        for _ in range(n):
            self.stamp += self.daemon.kernel_tuner.interval_s + latency_s
            self.daemon.pipeline.sampler.on_sync(self.counter % 256, self.stamp)
            self.counter += 1

    def seconds(self, n: int, latency_s: float) -> None:
        """n seconds of SYNCs, the tuner looking at each second's end, as the status does."""
        for _ in range(n):
            self.run(int(RATE_HZ), latency_s)
            self.daemon._tune_kernel_cycle()

    def rate_hz(self, latency_s: float) -> float:
        return 1.0 / (self.daemon.kernel_tuner.interval_s + latency_s)


@pytest.fixture
def rig() -> tuple[Daemon, CycleStandIn, Timer]:
    bus = CycleStandIn()
    daemon = Daemon(config.from_mapping({"sync": {"rate_hz": RATE_HZ, "timer": "kernel"}}), bus=bus)  # type: ignore[arg-type]
    timer = Timer(daemon)
    timer.run(1, 0.0)
    daemon._tune_kernel_cycle()  # the first window starts here
    return daemon, bus, timer


def test_each_second_the_interval_loses_half_the_excess_the_loop_back_shows(rig) -> None:
    daemon, bus, timer = rig
    latency = 0.02 * PERIOD_S  # 0.2 ms: the kernel's timer 2 % slow
    assert daemon.kernel_tuner.last_latency_s is None
    timer.seconds(1, latency)
    assert bus.retuned == [pytest.approx(PERIOD_S - 0.5 * latency)]
    assert daemon.kernel_tuner.last_latency_s == pytest.approx(latency)  # what the status shows
    timer.seconds(1, latency)
    assert bus.retuned[-1] == pytest.approx(PERIOD_S - 0.75 * latency)
    assert daemon.kernel_tuner.interval_s == bus.retuned[-1]
    timer.seconds(10, latency)
    assert timer.rate_hz(latency) == pytest.approx(RATE_HZ, rel=1e-4)
    done = len(bus.retuned)
    timer.seconds(3, latency)  # on the rate, within the kernel's microsecond: nothing more to change
    assert len(bus.retuned) == done


def test_a_timer_a_third_slow_is_tuned_too_a_step_at_a_time(rig) -> None:
    """The VM's latency at 1 kHz would be ~0.3 ms, a third of the period: corrected in steps of at
    most KERNEL_TUNE_STEP of a period a second, it is tuned all the same."""
    daemon, bus, timer = rig
    latency = 0.3 * PERIOD_S
    timer.seconds(1, latency)
    assert bus.retuned == [pytest.approx(0.95 * PERIOD_S)]
    timer.seconds(20, latency)
    assert timer.rate_hz(latency) == pytest.approx(RATE_HZ, rel=1e-3)


def test_a_stall_within_one_window_moves_nothing(rig) -> None:
    """The kernel does not make up a stall (it re-arms from the late expiry): taken as latency, one
    would speed the SYNC up for seconds after it (a CI run in the VM saw 0.6 % fast)."""
    daemon, bus, timer = rig
    latency = 0.01 * PERIOD_S
    timer.seconds(15, latency)
    tuned = daemon.kernel_tuner.interval_s
    assert abs(tuned - (PERIOD_S - latency)) <= 1e-6  # on the rate, within the 1 µs the kernel resolves
    timer.run(1, latency, stall_s=0.3)  # the host stopped the VM for 0.3 s within one second
    timer.seconds(1, latency)
    assert daemon.kernel_tuner.interval_s == tuned
    timer.seconds(1, latency)
    assert daemon.kernel_tuner.interval_s == tuned


def test_a_stall_in_the_second_window_after_the_start_moves_nothing_either(rig) -> None:
    """Fewer than three windows have no median to speak of: the smallest latency is taken, which a
    stall (it only adds) cannot raise."""
    daemon, bus, timer = rig
    latency = 0.02 * PERIOD_S
    timer.seconds(1, latency)
    timer.run(int(RATE_HZ), latency, stall_s=0.3)
    daemon._tune_kernel_cycle()
    assert bus.retuned == [pytest.approx(PERIOD_S - 0.5 * latency), pytest.approx(PERIOD_S - 0.75 * latency)]


def test_a_timer_that_slows_for_good_is_followed(rig) -> None:
    """Not a stall: every window from some time on says the same, and the median follows it."""
    daemon, bus, timer = rig
    timer.seconds(15, 0.01 * PERIOD_S)
    timer.seconds(15, 0.03 * PERIOD_S)
    assert abs(daemon.kernel_tuner.interval_s - 0.97 * PERIOD_S) <= 1e-6


@pytest.mark.parametrize("what", ["a counter gap", "the link down", "a reopen"])
def test_a_window_across_an_outage_changes_nothing_and_the_next_one_counts(rig, what) -> None:
    daemon, bus, timer = rig
    latency = 0.02 * PERIOD_S
    if what == "a counter gap":
        timer.run(100, latency, skip=3)
    elif what == "a reopen":
        timer.run(100, latency)
        bus.opens += 1
    else:
        timer.run(100, latency)
        bus.link_down = True
        daemon._tune_kernel_cycle()
        bus.link_down = False
    daemon._tune_kernel_cycle()
    assert bus.retuned == []
    timer.seconds(1, latency)
    assert bus.retuned == [pytest.approx(PERIOD_S - 0.5 * latency)]


def test_a_status_out_of_turn_does_not_cut_the_window_short(rig) -> None:
    daemon, bus, timer = rig
    latency = 0.02 * PERIOD_S
    timer.run(10, latency)
    daemon._tune_kernel_cycle()  # a change of state published a status: 10 SYNCs say too little
    assert bus.retuned == []
    timer.run(90, latency)
    daemon._tune_kernel_cycle()
    assert bus.retuned == [pytest.approx(PERIOD_S - 0.5 * latency)]  # measured over all 100


def test_the_interval_stays_within_half_a_period_and_a_period(rig) -> None:
    daemon, bus, timer = rig
    timer.seconds(30, 0.8 * PERIOD_S)  # a timer far slower than any latency
    assert daemon.kernel_tuner.interval_s == pytest.approx(0.5 * PERIOD_S)
    timer.seconds(30, -0.5 * PERIOD_S)  # and one that runs fast
    assert daemon.kernel_tuner.interval_s == pytest.approx(PERIOD_S)


def test_the_daemon_timer_is_the_default_and_the_kernel_timer_is_shown_in_the_status() -> None:
    assert config.Config().sync.timer == "daemon"
    sync = Daemon(config.Config()).status()["sync"]
    assert sync["kernel_interval_us"] is None and sync["kernel_latency_us"] is None
    daemon = Daemon(config.from_mapping({"sync": {"rate_hz": RATE_HZ, "timer": "kernel"}}))  # bus not opened
    sync = daemon.status()["sync"]
    assert sync["timer"] == "kernel" and sync["kernel_cycle"] is False and sync["missed_slots"] == 0
    assert sync["kernel_interval_us"] == pytest.approx(1e6 * PERIOD_S) and sync["sent"] == 0
    assert sync["kernel_latency_us"] is None  # no window yet
    tuner = daemon.kernel_tuner  # a second's window of SYNCs 312 µs late each
    tuner.look((0, 100.0), (0, 1), link_down=False, cycling=True)
    tuner.look((100, 100.0 + 100 * (PERIOD_S + 312.04e-6)), (0, 1), link_down=False, cycling=True)
    assert daemon.status()["sync"]["kernel_latency_us"] == 312.0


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
