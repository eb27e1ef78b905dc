"""The sample assembler: ordering, duplicates, gaps, counter wrap, orphans, late frames, incomplete."""

from __future__ import annotations

from typing import NamedTuple

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipecd.core.types import JointReading, WheelReading
from ipecd.sampler import NODES, Sampler


class Frame(NamedTuple):
    """Shaped like protocol.NodeFrame; the sampler only reads these three fields."""

    node: str
    counter: int
    reading: object


def reading(node: str, value: int) -> object:
    return JointReading(value) if node == "joint" else WheelReading(value, value + 1)


def answer(sampler: Sampler, counter: int, nodes=NODES, value: int = 0) -> list:
    out = []
    for node in nodes:
        out += sampler.on_node(Frame(node, counter, reading(node, value)), 0.0)
    return out


def test_complete_sample_is_emitted_at_once_with_the_sync_stamp():
    s = Sampler()
    assert s.on_sync(7, 1.25) == []
    assert answer(s, 7, ("robot", "trailer")) == []
    (sample,) = answer(s, 7, ("joint",), value=42)
    assert sample.seq == 7 and sample.stamp == 1.25
    assert sample.robot == WheelReading(0, 1) and sample.joint == JointReading(42)
    assert s.stats.complete == 1 and s.stats.used == 3


def test_frames_in_any_order_within_a_sample():
    s = Sampler()
    s.on_sync(0, 0.0)
    out = answer(s, 0, ("joint", "trailer", "robot"))
    assert [x.seq for x in out] == [0]


def test_counter_wraps_at_255_without_a_gap():
    s = Sampler()
    seqs = []
    for k in range(250, 262):
        s.on_sync(k % 256, k * 0.01)
        seqs += [x.seq for x in answer(s, k % 256)]
    assert seqs == list(range(250, 262))
    assert s.stats.counter_gaps == 0


def test_lost_syncs_are_counted_as_gaps_and_seq_jumps():
    s = Sampler()
    s.on_sync(254, 0.0)
    answer(s, 254)
    s.on_sync(2, 0.04)  # 255, 0, 1 lost
    (x,) = answer(s, 2)
    assert x.seq == 258 and s.stats.counter_gaps == 3


def test_duplicate_sync_is_ignored_and_counted():
    s = Sampler()
    s.on_sync(5, 0.0)
    s.on_sync(5, 0.001)
    (x,) = answer(s, 5)
    assert x.stamp == 0.0 and s.stats.sync_duplicates == 1 and s.stats.syncs == 2


def test_duplicate_node_frame_keeps_the_first():
    s = Sampler()
    s.on_sync(1, 0.0)
    s.on_node(Frame("robot", 1, WheelReading(10, 10)), 0.0)
    s.on_node(Frame("robot", 1, WheelReading(99, 99)), 0.0)
    (x,) = answer(s, 1, ("trailer", "joint"))
    assert x.robot == WheelReading(10, 10)
    assert s.stats.duplicates == 1
    answer(s, 1, ("joint",))  # after emission: a second joint frame is a duplicate too
    assert s.stats.duplicates == 2 and s.stats.late == 0


def test_incomplete_sample_is_forced_out_in_order_when_a_newer_one_completes():
    s = Sampler()
    s.on_sync(1, 0.0)
    answer(s, 1, ("robot", "trailer"))  # joint missing
    s.on_sync(2, 0.01)
    out = answer(s, 2)
    assert [x.seq for x in out] == [1, 2]
    assert out[0].joint is None and out[0].robot is not None
    assert s.stats.incomplete == {"robot": 0, "trailer": 0, "joint": 1}


def test_late_frame_for_an_emitted_sample_is_counted_not_used():
    s = Sampler()
    s.on_sync(1, 0.0)
    answer(s, 1, ("robot", "trailer"))
    s.on_sync(2, 0.01)
    answer(s, 2)
    assert answer(s, 1, ("joint",)) == []
    assert s.stats.late == 1 and s.stats.used == 5


def test_a_copy_of_a_late_frame_is_a_duplicate_not_a_second_late_frame():
    """Review K: the emitted sample's record never learnt of its late frame, so the frame's copy (a
    retransmission) was counted late again: `duplicates` (docs/status.md) missed it."""
    s = Sampler()
    s.on_sync(1, 0.0)
    answer(s, 1, ("robot", "trailer"))
    s.on_sync(2, 0.01)
    answer(s, 2)
    answer(s, 1, ("joint", "joint"))
    assert (s.stats.late, s.stats.duplicates, s.stats.used) == (1, 1, 5)


def test_sample_older_than_the_window_is_emitted_incomplete_by_a_sync():
    s = Sampler(window_syncs=3)
    s.on_sync(10, 0.0)
    answer(s, 10, ("robot",))
    assert s.on_sync(11, 0.01) == [] and s.on_sync(12, 0.02) == []
    (x,) = s.on_sync(13, 0.03)
    assert x.seq == 10 and x.robot is not None and x.trailer is None and x.joint is None


def test_frame_with_a_counter_of_no_recent_sync_is_an_orphan():
    s = Sampler()
    assert answer(s, 9) == []  # before any SYNC
    s.on_sync(20, 0.0)
    answer(s, 21, ("robot",))
    assert s.stats.orphans == 4


def test_backwards_counter_is_a_master_restart_and_seq_keeps_increasing():
    s = Sampler()
    s.on_sync(100, 0.0)
    answer(s, 100, ("robot",))
    out = s.on_sync(0, 0.01)  # 100 -> 0 is a step of 156: backwards
    assert [x.seq for x in out] == [100]
    (x,) = answer(s, 0)
    assert x.seq == 101 and s.stats.sync_jumps == 1 and s.stats.counter_gaps == 0


def test_flush_emits_what_is_open():
    s = Sampler()
    s.on_sync(3, 0.0)
    s.on_sync(4, 0.01)
    answer(s, 4, ("joint",))
    assert [x.seq for x in s.flush()] == [3, 4]
    assert s.flush() == []


def test_window_bounds_are_checked():
    with pytest.raises(ValueError):
        Sampler(window_syncs=0)


events = st.lists(
    st.one_of(
        st.tuples(st.just("sync"), st.integers(0, 255)),
        st.tuples(st.sampled_from(NODES), st.integers(0, 255)),
    ),
    max_size=300,
)


@settings(max_examples=300, deadline=None)
@given(events)
def test_fuzz_every_frame_is_accounted_for_and_samples_leave_in_order(evs):
    s = Sampler()
    samples = []
    for i, (kind, counter) in enumerate(evs):
        if kind == "sync":
            samples += s.on_sync(counter, float(i))
        else:
            samples += s.on_node(Frame(kind, counter, reading(kind, i)), float(i))
    samples += s.flush()
    st_ = s.stats
    assert st_.node_frames == sum(1 for k, _ in evs if k != "sync")
    assert st_.node_frames == st_.used + st_.duplicates + st_.late + st_.orphans
    assert st_.used == sum((x.robot is not None) + (x.trailer is not None) + (x.joint is not None) for x in samples)
    seqs = [x.seq for x in samples]
    assert seqs == sorted(set(seqs))
    assert st_.samples == len(samples) == st_.syncs - st_.sync_duplicates
    assert st_.complete == sum(1 for x in samples if None not in (x.robot, x.trailer, x.joint))


def test_unused_frames_are_counted_per_node_and_add_up_to_the_totals():
    s = Sampler(window_syncs=3, recent_syncs=32)
    s.on_sync(0, 0.0)
    answer(s, 0, ("robot", "robot", "trailer"))  # robot twice: a duplicate in an open sample
    for counter in (1, 2, 3):  # sample 0 is forced out without its joint answer
        s.on_sync(counter, 0.0)
    answer(s, 0, ("joint", "trailer"))  # joint late; trailer again: a duplicate of an emitted sample
    answer(s, 200, ("joint",))  # a counter never seen: an orphan
    st = s.stats
    assert st.duplicates_by_node == {"robot": 1, "trailer": 1, "joint": 0}
    assert st.late_by_node == {"robot": 0, "trailer": 0, "joint": 1}
    assert st.orphans_by_node == {"robot": 0, "trailer": 0, "joint": 1}
    assert st.incomplete == {"robot": 0, "trailer": 0, "joint": 1}
    assert (st.duplicates, st.late, st.orphans) == (2, 1, 1)
    assert st.node_frames == st.used + st.duplicates + st.late + st.orphans
