"""Fault matrix rows 1-3 at the bus adapter, on a real kernel: link down/up, interface deleted and
re-created, interface missing at start. `ipecd.bus.ManagedBus` must see what SocketCAN really does
(RELIABILITY.md: ENETDOWN keeps the socket bound; ENODEV unbinds it), with no restart and no frame
of the returned link lost. Each test owns a fresh vcan interface (`scratch_vcan`), so taking it down
disturbs no other test. The daemon-level rows are in test_vcan_daemon_faults.py.
"""

from __future__ import annotations

import errno
import functools
import itertools

import can
import pytest
from daemon_support import read_after_a_burst

from ipecd.bus import ManagedBus, open_bus
from ipecd.config import Can, CanIds
from ipecd.core.types import WheelReading
from ipecd.protocol import Codec

pytestmark = pytest.mark.vcan

RECV_TIMEOUT_S = 2.0  # generous: Python in the qemu VM is several times slower


class ManualClock:
    """The monotonic clock ManagedBus schedules its reopen attempts by, advanced by the test."""

    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


@functools.cache
def codec() -> Codec:
    return Codec(CanIds())


def frame(counter: int) -> can.Message:
    return codec().encode_wheels("robot", WheelReading(counter, 2 * counter), counter)


def recv_data(bus: ManagedBus) -> can.Message | None:
    """The next data frame, looking past the one ENETDOWN/ENODEV report a fault leaves behind."""
    for _ in range(3):
        msg = bus.recv(RECV_TIMEOUT_S)
        if msg is not None:
            return msg
    return None


def test_row1_link_down_then_up_keeps_the_socket_and_loses_nothing_after_it(scratch_vcan) -> None:
    bus = ManagedBus(Can(channel=scratch_vcan.name), CanIds())
    assert bus.ensure_open()
    with can.Bus(interface="socketcan", channel=scratch_vcan.name) as tx:
        try:
            tx.send(frame(1))
            assert bytes(recv_data(bus).data) == bytes(frame(1).data)

            scratch_vcan.down()
            assert bus.recv(RECV_TIMEOUT_S) is None  # the kernel reports ENETDOWN once ...
            assert bus.link_down and bus.is_open and not bus.working  # ... and the socket stays bound
            assert not bus.send(frame(2), budget_s=0.01)  # sending on a down link fails at once
            with pytest.raises(can.CanOperationError) as caught:
                tx.send(frame(2))
            assert caught.value.error_code == errno.ENETDOWN

            scratch_vcan.up()
            for counter in (3, 4, 5):
                tx.send(frame(counter))
            got = [recv_data(bus) for _ in range(3)]
            assert [bytes(m.data) for m in got] == [bytes(frame(c).data) for c in (3, 4, 5)]
            assert bus.working and bus.opens == 1 and bus.losses == 0
        finally:
            bus.close()


def test_row1_a_followers_link_down_ends_when_the_interface_is_up_with_no_frame(scratch_vcan) -> None:
    """A follower sends nothing, and with no other node on the bus no frame comes once the link is
    back: only the interface's flags say so (check_link, from the daemon's housekeeping)."""
    clock = ManualClock()
    bus = ManagedBus(Can(channel=scratch_vcan.name), CanIds(), clock=clock)
    try:
        assert bus.ensure_open()
        scratch_vcan.down()
        assert bus.recv(RECV_TIMEOUT_S) is None and bus.link_down  # the kernel's one ENETDOWN
        bus.check_link()
        assert bus.link_down  # the interface is still down
        scratch_vcan.up()
        clock.now_s += 1.0
        assert bus.recv(0.2) is None  # nothing on the bus
        bus.check_link()
        assert not bus.link_down and bus.working and bus.last_error is None and bus.opens == 1
    finally:
        bus.close()


def test_row2_deleted_interface_is_reopened_with_backoff_when_it_returns(scratch_vcan) -> None:
    clock = ManualClock()
    attempts_s: list[float] = []

    def counting_open_bus(can_cfg: Can, ids: CanIds) -> can.BusABC:
        attempts_s.append(clock.now_s)
        return open_bus(can_cfg, ids)

    bus = ManagedBus(Can(channel=scratch_vcan.name, reopen_max_s=0.4), CanIds(), clock=clock,
                     opener=counting_open_bus)
    try:
        assert bus.ensure_open()
        # a bus that works, then is lost (one lost before it ever worked counts as an open that failed)
        with can.Bus(interface="socketcan", channel=scratch_vcan.name) as tx:
            tx.send(frame(6))
        assert bytes(recv_data(bus).data) == bytes(frame(6).data)
        scratch_vcan.delete()
        assert bus.recv(RECV_TIMEOUT_S) is None  # ENODEV: the socket is unbound, so the bus is closed
        assert not bus.is_open and bus.losses == 1
        assert "no such device" in bus.last_error.lower()

        del attempts_s[:]
        start_s = clock.now_s
        for step in range(1, 81):  # 4 s of manual time in 0.05 s steps, the interface still missing
            clock.now_s = start_s + 0.05 * step
            assert not bus.ensure_open()
        gaps_s = [b - a for a, b in itertools.pairwise(attempts_s)]
        # first retry after 0.1 s, doubling, capped at can.reopen_max_s = 0.4 s; an attempt happens at
        # the first 0.05 s step at or after its time, so each figure may be late by up to one step
        step_s = 0.05 + 1e-9
        assert attempts_s[0] - start_s == pytest.approx(0.1, abs=step_s)
        assert gaps_s == pytest.approx([0.1, 0.2] + [0.4] * (len(gaps_s) - 2), abs=step_s)
        assert 9 <= len(attempts_s) <= 12

        scratch_vcan.create()
        clock.now_s += 0.4
        assert bus.ensure_open() and bus.opens == 2 and bus.last_error is None
        with can.Bus(interface="socketcan", channel=scratch_vcan.name) as tx:
            tx.send(frame(7))
            assert bytes(recv_data(bus).data) == bytes(frame(7).data)
    finally:
        bus.close()


def test_row3_interface_missing_at_start_waits_and_starts_when_it_appears(scratch_vcan) -> None:
    scratch_vcan.delete()
    clock = ManualClock()
    bus = ManagedBus(Can(channel=scratch_vcan.name), CanIds(), clock=clock)
    try:
        assert not bus.ensure_open()
        assert not bus.is_open and bus.opens == 0
        assert scratch_vcan.name in bus.last_error and "no such device" in bus.last_error.lower()

        scratch_vcan.create()
        clock.now_s += 5.0
        assert bus.ensure_open() and bus.opens == 1 and bus.last_error is None
        with can.Bus(interface="socketcan", channel=scratch_vcan.name) as tx:
            tx.send(frame(1))
            assert bytes(recv_data(bus).data) == bytes(frame(1).data)
    finally:
        bus.close()


def test_a_bus_that_opens_and_fails_at_once_is_reopened_with_the_backoff_growing(caplog) -> None:
    """A socket bound to no interface (can.channel '') opens, and each send fails with ENXIO: a bus
    fault, so the bus is closed and reopened. The open reset the backoff, so that it was reopened
    every 0.1 s for ever, with two log lines each time; only a bus that has worked resets it now."""
    clock = ManualClock()
    opened_s: list[float] = []

    def counting_open_bus(can_cfg: Can, ids: CanIds) -> can.BusABC:
        opened_s.append(clock.now_s)
        return open_bus(can_cfg, ids)

    bus = ManagedBus(Can(channel="", reopen_max_s=0.4), CanIds(), clock=clock, opener=counting_open_bus)
    try:
        with caplog.at_level("INFO", logger="ipecd.bus"):
            for _ in range(80):  # 4 s of manual time in 0.05 s steps
                if bus.ensure_open():
                    assert not bus.send(frame(1), budget_s=0.01)
                clock.now_s += 0.05
        gaps_s = [b - a for a, b in itertools.pairwise(opened_s)]
        assert gaps_s == pytest.approx([0.1, 0.2] + [0.4] * (len(gaps_s) - 2), abs=0.05 + 1e-9)
        assert 9 <= len(opened_s) <= 12 and bus.losses == len(opened_s)
        said = [r.getMessage() for r in caplog.records if r.name == "ipecd.bus"]
        said = [m for m in said if "receive buffer" not in m]  # the VM's stock net.core.rmem_max: said once
        assert len(said) == 2 and said[0] == "CAN socketcan  open" and "no such device" in said[1], said
    finally:
        bus.close()


def test_frames_the_kernel_drops_from_a_full_receive_queue_are_counted(scratch_vcan) -> None:
    """A flood while the daemon's socket is not read: CAN_RAW drops what its receive buffer (as large
    as net.core.rmem_max lets it be) cannot hold, and with SO_RXQ_OVFL says how many with the next
    frame it queues (bus.rx_dropped). Before, such frames were counted nowhere."""
    bus = ManagedBus(Can(channel=scratch_vcan.name), CanIds())
    try:
        assert bus.ensure_open() and bus.rx_dropped == 0 and bus.receive_buffer_bytes
        with can.Bus(interface="socketcan", channel=scratch_vcan.name) as tx:
            burst = [frame(k % 256) for k in range(5000)]  # far more than ~0.4 MiB holds
            sent, received = read_after_a_burst(bus, functools.partial(tx.send, timeout=1.0), burst,
                                                codec().encode_sync(7))
        assert bus.rx_dropped > 0 and received > 0 and received + bus.rx_dropped == sent, (sent, received,
                                                                                            bus.rx_dropped)
        assert bus.working and bus.losses == 0  # a full queue is no bus fault
    finally:
        bus.close()
