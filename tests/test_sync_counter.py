"""The SYNC counter read with the time: the readings 8 bits leave open, settled by the stamps
(ipecd/sync_counter.py has the rule: the reading that loses no sample)."""

from __future__ import annotations

import pytest

from ipecd.core.types import JointReading, WheelReading
from ipecd.protocol import NodeFrame
from ipecd.sampler import NODES, Sampler
from ipecd.sync_counter import JUMP, LEARN_SYNCS, SyncCounter

P = 0.01  # 100 Hz


def run(counter: SyncCounter, steps: list[tuple[int, float]]) -> list[int]:
    return [counter.step(c, t) for c, t in steps]


def steady(n: int, period: float = P, first: int = 0) -> list[tuple[int, float]]:
    return [((first + k) % 256, k * period) for k in range(n)]


def test_after_a_short_silence_the_counter_decides_as_it_always_did() -> None:
    c = SyncCounter(P)
    assert run(c, [(10, 0.0), (11, P), (11, P + 1e-4), (14, 4 * P), (200, 5 * P)]) == [1, 1, 0, 3, JUMP]
    assert run(c, [(0, 6 * P)]) == [56]  # a restart to a counter ahead of the last: read as a gap (loses no sample)


@pytest.mark.parametrize(("lost", "reading"), [
    (199, 200),    # a step back of 200: the counter alone read a restart
    (127, 128),
    (255, 256),    # the same counter again: the counter alone read a duplicate and dropped the SYNC
    (299, 44),     # 256 or more: modulo 256, as a master that paused would read (both lose nothing)
])
def test_after_an_outage_the_time_says_how_many_syncs_it_had_room_for(lost: int, reading: int) -> None:
    c = SyncCounter(P)
    run(c, steady(10))
    last = 9 * P
    assert c.step((9 + lost + 1) % 256, last + (lost + 1) * P) == reading


def test_a_repeated_counter_after_a_silence_too_short_for_256_syncs_is_a_restart() -> None:
    c = SyncCounter(P)
    run(c, steady(10))
    assert c.step(9, 9 * P + 150 * P) == JUMP


def test_a_master_that_paused_goes_on_from_its_next_counter_without_a_gap() -> None:
    """ipecd's own timer sends nothing while the link is down, then its next counter (docs/sync-timer.md)."""
    c = SyncCounter(P)
    run(c, steady(10))
    assert c.step(10, 9 * P + 300 * P) == 1


def test_without_usable_stamps_the_counter_alone_decides() -> None:
    for stamp in (0.0, float("nan")):
        c = SyncCounter(P)
        assert run(c, [(10, stamp), (10, stamp), (210, stamp), (5, stamp)]) == [1, 0, JUMP, 51]
    c = SyncCounter(None)  # no period known yet (a bare Sampler()): only the counter
    assert run(c, [(10, 0.0), (210, 100.0), (210, 200.0)]) == [1, JUMP, 0]


def test_the_period_is_the_masters_own_learnt_from_its_syncs_not_the_configured_one() -> None:
    c = SyncCounter(P)  # configured 100 Hz; the master runs at 1 kHz
    run(c, steady(LEARN_SYNCS + 1, period=0.001))
    assert c.period_s == pytest.approx(0.001)
    last = LEARN_SYNCS * 0.001
    # 200 SYNCs lost in 0.2 s: 20 periods of the configured rate, too few; 200 of the master's
    assert c.step((LEARN_SYNCS + 201) % 256, last + 0.201) == 201


def frame(node: str, counter: int) -> NodeFrame:
    return NodeFrame(node, counter, JointReading(0) if node == "joint" else WheelReading(0, 0))


def test_the_sampler_keeps_the_first_sample_after_an_outage_of_exactly_256_syncs() -> None:
    """Review K: the SYNC was dropped as a duplicate, its three answers counted as duplicates, and the
    sample left open before the outage (same counter) would have been overwritten unseen."""
    s = Sampler.for_rate(1000.0)
    out = []
    for k in range(20):
        out += s.on_sync(k, k * 0.001)
        out += [x for node in NODES for x in s.on_node(frame(node, k), k * 0.001)]
    out += s.on_sync(20, 0.020)
    out += s.on_node(frame("robot", 20), 0.020)  # then the link goes: sample 20 is left without two answers
    out += s.on_sync(20, 0.020 + 0.256)
    out += [x for node in NODES for x in s.on_node(frame(node, 20), 0.2761)]
    assert [x.seq for x in out[-2:]] == [20, 276]
    assert out[-2].trailer is None and out[-1].trailer is not None
    st = s.stats
    assert (st.counter_gaps, st.sync_duplicates, st.duplicates, st.used, st.incomplete["joint"]) == (255, 0, 0, 64, 1)


def test_the_sampler_reads_an_outage_of_200_syncs_as_lost_syncs_not_a_restart() -> None:
    s = Sampler.for_rate(100.0)
    for k in range(10):
        s.on_sync(k, k * P)
        for node in NODES:
            s.on_node(frame(node, k), k * P)
    s.on_sync(209 % 256, 9 * P + 200 * P)
    (x,) = [x for node in NODES for x in s.on_node(frame(node, 209), 2.1)]
    assert x.seq == 209 and s.stats.counter_gaps == 199 and s.stats.sync_jumps == 0
