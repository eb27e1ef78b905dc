"""The pipeline: real protocol v1 frames through the real Codec, Sampler and estimator."""

from __future__ import annotations

import json
import math
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ipecd import config
from ipecd.bus import echoes_own_frames
from ipecd.core import make_estimator
from ipecd.core.types import JointReading, WheelReading
from ipecd.pipeline import Pipeline
from ipecd.protocol import Codec

CFG = config.from_mapping({"estimator": {"method": "dead-reckoning"}})
M_PER_TICK = 2 * math.pi * 0.075 / 8000
PERIOD = 0.01


def pipeline(method: str = "dead-reckoning", own_sync: bool = False) -> Pipeline:
    cfg = config.from_mapping({"estimator": {"method": method}})
    return Pipeline(Codec(cfg.can.ids, cfg.joint.bits), make_estimator(cfg), own_sync=own_sync)


def frames(n: int, left: int = 100, right: int = 100, drop=lambda k, node: False, sync: bool = True):
    """n SYNC periods of constant wheel speeds (ticks per period), each frame stamped."""
    codec = Codec(CFG.can.ids, CFG.joint.bits)
    out = []
    for k in range(n):
        t = 1000.0 + k * PERIOD
        counter = k % 256
        if sync:
            out.append((codec.encode_sync(counter), t))
        for node in ("robot", "trailer"):
            if not drop(k, node):
                out.append((codec.encode_wheels(node, WheelReading((k * left) % 2**24, (k * right) % 2**24),
                                                counter), t + 0.0002))
        if not drop(k, "joint"):
            out.append((codec.encode_joint(JointReading(0), counter), t + 0.0004))
    return out


def run(p: Pipeline, msgs) -> list:
    out = []
    for msg, t in msgs:
        out += p.on_frame(msg, t)
    return out + p.flush()


def test_straight_run_gives_one_estimate_per_sample_in_order_and_the_distance():
    p = pipeline()
    ests = run(p, frames(50))
    assert [e.seq for e in ests] == list(range(50))
    assert ests[-1].robot.x == pytest.approx(49 * 100 * M_PER_TICK, rel=1e-9)
    assert ests[-1].robot.y == pytest.approx(0.0, abs=1e-12)
    assert ests[0].stamp == 1000.0
    c = p.counters()
    assert c["sampler"]["complete"] == 50 and c["decode_errors"] == {} and c["estimates"] == 50
    assert c["frames_by_id"] == {"0x080": 50, "0x181": 50, "0x182": 50, "0x183": 50}


def test_dropped_wheel_frames_lose_no_distance_on_a_constant_curvature_arc():
    clean = run(pipeline(), frames(61, left=90, right=110))[-1]
    lossy_p = pipeline()
    lossy = run(lossy_p, frames(61, left=90, right=110, drop=lambda k, node: k % 7 == 3 and node != "joint"))
    assert lossy_p.sampler.stats.incomplete["robot"] == 9  # k = 3, 10, ..., 59
    last = lossy[-1]
    assert last.seq == clean.seq
    for a, b in zip(last.robot, clean.robot, strict=True):
        assert a == pytest.approx(b, abs=1e-9)


def test_error_frames_are_counted_and_give_the_bus_state_never_decoded():
    p = pipeline()
    passive = can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x10, 0, 0, 0, 0, 0, 0]))
    bus_off = can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8))
    restarted = can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(8))
    overflow = can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes([0, 0x01, 0, 0, 0, 0, 0, 0]))
    assert p.on_frame(passive, 0.0) == []
    assert p.bus_state.state == "error-passive"
    p.on_frame(bus_off, 0.0)
    assert p.bus_state.state == "bus-off"
    p.on_frame(restarted, 0.0)
    p.on_frame(overflow, 0.0)
    b = p.counters()["bus"]
    assert b == {"state": "error-active", "error_frames": 4, "error_passive_seen": 1, "bus_off_seen": 1,
                 "restarts": 1, "link_resets": 0, "controller_overflows": 1}
    assert p.counters()["decode_errors"] == {} and p.frames_by_id == {}


def test_a_bus_off_reported_with_the_passive_bits_is_bus_off():
    """bxCAN keeps its passive flag set in bus-off, and older candleLight firmware reports bus-off as
    CRTL | BUSOFF with the RX/TX passive bits (gs_usb passes it through): it read error-passive, and a
    controller in bus-off showed as stale, not degraded."""
    p = pipeline()
    p.on_frame(can.Message(arbitration_id=0x044, is_error_frame=True, data=bytes([0, 0x30, 0, 0, 0, 0, 0, 0])), 0.0)
    assert p.bus_state.state == "bus-off" and p.bus_state.bus_off_seen == 1
    p.on_frame(can.Message(arbitration_id=0x104, is_error_frame=True, data=bytes([0, 0x40, 0, 0, 0, 0, 0, 0])), 0.0)
    assert p.bus_state.state == "error-active" and p.bus_state.restarts == 1  # a restart ranks above both


def test_a_reset_ends_a_bus_off_and_is_counted_only_when_it_changed_the_state():
    p = pipeline()
    assert p.bus_state.reset() is False and p.bus_state.link_resets == 0
    p.on_frame(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)), 0.0)
    assert p.bus_state.reset() is True
    assert (p.bus_state.state, p.bus_state.link_resets, p.bus_state.bus_off_seen) == ("error-active", 1, 1)


def test_bad_frames_are_counted_by_kind_and_the_good_ones_still_estimate():
    p = pipeline()
    bad = [
        can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(7)),
        can.Message(arbitration_id=0x181, is_extended_id=False, is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x181, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x181, is_extended_id=False, is_fd=True, data=bytes(8)),
        can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)),
    ]
    msgs = frames(10)
    mixed = msgs[:8] + [(m, 1000.0) for m in bad] + msgs[8:]
    ests = run(p, mixed)
    assert [e.seq for e in ests] == list(range(10))
    assert p.counters()["decode_errors"] == {"extended": 1, "fd": 1, "rtr": 1, "unknown_id": 1, "wrong_dlc": 1}


def test_own_sync_opens_samples_and_echoes_or_foreign_syncs_are_not_used():
    p = pipeline(own_sync=True)
    codec = p.codec
    msgs = [m for m in frames(5, sync=False)]
    out = []
    k = 0
    for msg, t in msgs:
        if msg.arbitration_id == 0x181:
            out += p.on_own_sync(k, t - 0.0002)
            out += p.on_frame(codec.encode_sync(k), t)  # our own SYNC looped back (udp_multicast)
            k += 1
        out += p.on_frame(msg, t)
    out += p.on_frame(codec.encode_sync(200), 2000.0)  # another master
    assert [e.seq for e in out] == [0, 1, 2, 3, 4]
    assert p.own_sync_echoes == 5 and p.foreign_syncs == 1 and p.sampler.stats.syncs == 5


def own_sync_pipeline(interface: str, rate_hz: float | None = None) -> Pipeline:
    cfg = CFG if rate_hz is None else config.load(None, {"sync.rate_hz": rate_hz})
    return Pipeline.from_config(cfg, make_estimator(cfg), own_sync=True, own_echo=echoes_own_frames(interface))


def drain(bus: can.BusABC, p: Pipeline, n: int) -> None:
    """Feed the pipeline the next n frames the bus receives, with the bus's own receive stamps."""
    for _ in range(n):
        msg = bus.recv(timeout=2.0)
        assert msg is not None, "a frame sent was not received"
        p.on_frame(msg)


def test_a_second_master_s_syncs_are_all_foreign_where_the_bus_never_echoes_a_send():
    """virtual (as socketcan) never gives a bus its own sends: a second master's SYNCs, here in lockstep
    with ours (the same counters, a moment later), must all be counted, none taken for an echo."""
    p = own_sync_pipeline("virtual")
    codec = p.codec
    with can.Bus(interface="virtual", channel="pipeline-foreign") as ours, \
            can.Bus(interface="virtual", channel="pipeline-foreign") as other:
        for k in range(300):
            ours.send(codec.encode_sync(k % 256))
            p.on_own_sync(k % 256, time.time())
            other.send(codec.encode_sync(k % 256))
            drain(ours, p, 1)
        assert ours.recv(timeout=0.05) is None  # nothing of ours came back
    assert (p.foreign_syncs, p.own_sync_echoes, p.sampler.stats.syncs) == (300, 0, 300)


def test_each_own_sync_is_echoed_once_and_a_second_master_s_are_foreign_where_the_bus_echoes(udp_multicast_channel):
    """udp_multicast loops our sends back: each is one echo; a second master's SYNC carrying a counter we
    sent (the same one just after, or one of three SYNCs ago) is foreign."""
    p = own_sync_pipeline("udp_multicast")
    codec = p.codec
    with can.Bus(**udp_multicast_channel.bus_kwargs) as ours, can.Bus(**udp_multicast_channel.bus_kwargs) as other:
        for k in range(300):
            ours.send(codec.encode_sync(k % 256))
            p.on_own_sync(k % 256, time.time())
            other.send(codec.encode_sync(k % 256))
            other.send(codec.encode_sync((k - 3) % 256))
            drain(ours, p, 3)
    assert (p.own_sync_echoes, p.foreign_syncs, p.sampler.stats.syncs) == (300, 600, 300)


def test_a_sync_with_an_own_counter_long_after_its_send_is_foreign():
    p = own_sync_pipeline("udp_multicast")
    p.on_own_sync(5, 100.0)
    p.on_frame(p.codec.encode_sync(5), 100.0 + 2.0)  # 2 s later: 200 periods, no echo is that late
    p.on_own_sync(6, 100.01)
    p.on_frame(p.codec.encode_sync(6), 100.0099)  # its echo: the kernel stamps it during the send
    assert (p.own_sync_echoes, p.foreign_syncs) == (1, 1)


def test_an_echo_stamped_a_stall_before_its_sends_own_stamp_is_still_an_echo_at_a_high_rate():
    """The send's stamp is taken after the send returns: at 1 kHz a 30 ms stall there is 30 periods, past
    8 periods but within the 50 ms floor. Counted as foreign, it would look like a second master."""
    p = own_sync_pipeline("udp_multicast", rate_hz=1000.0)
    p.on_own_sync(5, 100.030)
    p.on_frame(p.codec.encode_sync(5), 100.0)
    assert (p.own_sync_echoes, p.foreign_syncs) == (1, 0)


def test_a_sample_no_node_answered_gives_no_estimate():
    p = pipeline()
    ests = run(p, frames(6, drop=lambda k, node: k == 2))
    assert [e.seq for e in ests] == [0, 1, 3, 4, 5] and p.empty_samples == 1


def test_missing_joint_means_no_correction_on_ipec():
    p = pipeline("ipec")
    ests = run(p, frames(30, left=95, right=105, drop=lambda k, node: node == "joint" and k >= 5))
    assert all(e.correction_robot == 0.0 and math.isnan(e.phi) for e in ests[5:])


# --- the fault matrix through the emulator (ipecd.emulator at speed 0: synthetic, seeded stamps) -----

def emulated(scenario, channel: str) -> list:
    """Every frame the emulator sends for the whole scenario, as SYNC master, with its stamp."""
    import threading

    from ipecd.emulator import Emulator

    frames: list = []

    class Keep:
        def on_message_received(self, msg):
            frames.append(msg)

    bus = can.Bus(interface="virtual", channel=channel)
    try:
        Emulator(CFG, scenario, bus, produce_sync=True, speed=0, recorder=Keep()).run(threading.Event())
    finally:
        bus.shutdown()
    return frames


def final_pose(frames, method: str):
    p = pipeline(method)
    ests = run(p, [(m, m.timestamp) for m in frames])
    return ests[-1], p


def scenario_with(name: str, **faults):
    import dataclasses

    from ipecd.world import load_scenario
    from ipecd.world.scenario import Drop, Faults

    base = load_scenario(name, CFG)
    if "drop" in faults:
        faults["drop"] = Drop(**faults["drop"])
    return dataclasses.replace(base, faults=Faults(**faults))


def test_dropped_wheel_frames_leave_the_final_pose_unchanged_against_a_clean_run():
    clean, _ = final_pose(emulated(scenario_with("fault-drops"), "pl-clean"), "dead-reckoning")
    lossy, p = final_pose(emulated(scenario_with("fault-drops", drop={"robot": 0.1, "trailer": 0.1}), "pl-drop"),
                          "dead-reckoning")
    assert p.sampler.stats.incomplete["robot"] > 50 and p.sampler.stats.incomplete["trailer"] > 50
    assert lossy.seq == clean.seq
    # the counts are cumulative, so no distance is lost; what remains is that a delta spanning two
    # periods is integrated as one arc where the curvature changed (seen: 2 um over the 6.6 m run)
    for a, b in zip(lossy.robot, clean.robot, strict=True):
        assert a == pytest.approx(b, abs=1e-4)


def test_dropped_joint_frames_keep_ipec_within_bounds_of_a_clean_run():
    clean, _ = final_pose(emulated(scenario_with("fault-drops"), "pl-jclean"), "ipec")
    lossy, p = final_pose(emulated(scenario_with("fault-drops", drop={"joint": 0.1}), "pl-jdrop"), "ipec")
    assert p.sampler.stats.incomplete["joint"] > 50
    # 10 % of the samples get no hitch correction (seen: 23 mm, 0.3 deg apart after 6.6 m)
    assert math.hypot(lossy.robot.x - clean.robot.x, lossy.robot.y - clean.robot.y) < 0.05
    assert abs(math.remainder(lossy.robot.theta - clean.robot.theta, math.tau)) < math.radians(1.0)


def test_reordered_duplicated_and_jittered_answers_change_nothing():
    clean, _ = final_pose(emulated(scenario_with("fault-reorder"), "pl-rclean"), "ipec")
    shaken, p = final_pose(emulated(scenario_with("fault-reorder", reorder=True, jitter_s=0.003, duplicate=0.05),
                                    "pl-reorder"), "ipec")
    s = p.sampler.stats
    assert s.duplicates > 50 and s.complete == s.samples and s.late == 0
    assert shaken.seq == clean.seq
    for a, b in zip(shaken.robot, clean.robot, strict=True):
        assert a == pytest.approx(b, abs=1e-9)


def test_ticks_wrapping_at_2_pow_24_cost_nothing():
    start = 2**24 - 2500  # wraps after 25 samples

    def shifted(msgs):
        out = []
        codec = Codec(CFG.can.ids, CFG.joint.bits)
        for msg, t in msgs:
            frame = codec.decode(msg)
            if getattr(frame, "node", None) in ("robot", "trailer"):
                r = frame.reading
                msg = codec.encode_wheels(frame.node, WheelReading((r.left_ticks + start) % 2**24,
                                                                   (r.right_ticks + start) % 2**24), frame.counter)
            out.append((msg, t))
        return out

    plain = run(pipeline(), frames(60, left=90, right=110))[-1]
    wrapped = run(pipeline(), shifted(frames(60, left=90, right=110)))[-1]
    assert wrapped.robot == pytest.approx(plain.robot, abs=1e-12)


def test_reserved_bits_are_rejected_and_counted():
    p = pipeline()
    codec = p.codec
    lay = codec.layouts["robot"]
    bit = (lay.reserved_mask & -lay.reserved_mask).bit_length() - 1  # the lowest reserved bit
    raw = int.from_bytes(codec.encode_wheels("robot", WheelReading(5, 5), 0).data, "little") | (1 << bit)
    msg = can.Message(arbitration_id=lay.frame_id, is_extended_id=False, data=raw.to_bytes(lay.dlc, "little"))
    assert p.on_frame(msg, 0.0) == []
    assert p.decode_errors == {"reserved_bits": 1}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0x080, 0x181, 0x182, 0x183, 0x000, 0x7FF]), st.binary(max_size=8),
                          st.booleans(), st.booleans()), max_size=200))
def test_fuzz_random_frames_never_raise(records):
    # random bytes are almost all refused by the decoder (reserved bits, DLC, counters): they test the
    # decoder and the sampler, and hardly ever reach the estimator; the next test feeds it
    p = pipeline("ipec")
    ests = []
    for i, (arb, data, error, remote) in enumerate(records):
        msg = can.Message(arbitration_id=arb, is_extended_id=False, data=data, is_error_frame=error,
                          is_remote_frame=remote and not error, dlc=len(data))
        ests += p.on_frame(msg, 1000.0 + 0.01 * i)
    ests += p.flush()
    # the pipeline drops a non-finite estimate and counts it: the count is what shows the estimator made one
    assert p.nonfinite_estimates == 0
    c = p.counters()
    assert c["estimates"] == len(ests)


_WHEELS = st.tuples(st.integers(0, 2**24 - 1), st.integers(0, 2**24 - 1), st.sampled_from([0, 1, 2, 3, 0x80, 0x81]))
_PERIOD = st.tuples(st.one_of(st.floats(0.0, 0.05), st.sampled_from([math.inf, math.nan, 1e300, -1.0, 0.0])),
                    st.one_of(st.none(), _WHEELS), st.one_of(st.none(), _WHEELS),
                    st.one_of(st.none(), st.tuples(st.integers(0, 2**16 - 1), st.sampled_from([0, 1]))))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["dead-reckoning", "ipec-1994", "ipec"]), st.lists(_PERIOD, min_size=2, max_size=60))
def test_fuzz_well_formed_frames_with_any_contents_never_give_a_nan_pose(method, periods):
    # random bytes (above) almost never decode into a sample; these do: SYNCs with any stamp step (or
    # inf, nan, 1e300, negative, zero), wheel counts anywhere in 2^24 with any status, any joint code,
    # any node silent. The estimator must never produce a non-finite pose (the pipeline would drop it and
    # count it; an estimator that makes one NaN pose fails this test, and passes the one above)
    p = pipeline(method)
    codec = p.codec
    t, ests = 1000.0, []
    for k, (step, robot, trailer, joint) in enumerate(periods):
        t = t + step if math.isfinite(step) and step >= 0.0 else t
        sync_t = t if math.isfinite(step) and step >= 0.0 else step
        ests += p.on_frame(codec.encode_sync(k % 256), sync_t)
        for node, reading in (("robot", robot), ("trailer", trailer)):
            if reading is not None:
                ests += p.on_frame(codec.encode_wheels(node, WheelReading(*reading), k % 256), t)
        if joint is not None:
            ests += p.on_frame(codec.encode_joint(JointReading(*joint), k % 256), t)
    ests += p.flush()
    assert p.nonfinite_estimates == 0
    assert p.estimates == len(ests) == sum(1 for _, r, tr, j in periods if (r, tr, j) != (None, None, None))


class NanCorrection:
    """An estimator whose poses are finite but whose correction (or covariance) is not: a fake, as no
    input makes the shipped ones do that; what the pipeline must drop if one ever does."""

    def __init__(self, field: str) -> None:
        cfg = config.from_mapping({"estimator": {"method": "ipec"}})
        self.inner, self.field = make_estimator(cfg), field
        self.method, self.stats = "ipec", self.inner.stats

    def step(self, sample):
        est = self.inner.step(sample)
        if sample.seq != 3:
            return est
        return est._replace(**{self.field: math.nan if self.field != "covariance" else (math.inf,) * 9})


@pytest.mark.parametrize("field", ["correction_robot", "correction_trailer", "covariance"])
def test_an_estimate_with_a_non_finite_correction_or_covariance_is_dropped_and_the_counters_stay_json(field):
    """Review N: only the poses were checked. A NaN correction with finite poses failed its pose line
    (pose.dumps refuses NaN), and kept in the correction sums it failed every later status for good."""
    p = Pipeline(Codec(CFG.can.ids, CFG.joint.bits), NanCorrection(field))
    ests = run(p, frames(6))
    assert [e.seq for e in ests] == [0, 1, 2, 4, 5] and p.nonfinite_estimates == 1
    json.dumps(p.counters(), allow_nan=False)  # the status: no NaN in it


def test_a_29_bit_frame_is_counted_apart_from_the_11_bit_id_it_resembles() -> None:
    p = pipeline()
    p.on_frame(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True, timestamp=1.0))
    p.on_frame(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False, timestamp=1.0))
    p.on_frame(can.Message(arbitration_id=0x1ABCDE00, data=bytes(2), is_extended_id=True, timestamp=1.0))
    c = p.counters()
    assert c["frames_by_id"] == {"0x181": 1, "0x00000181": 1, "0x1ABCDE00": 1}
    assert c["decode_errors"] == {"extended": 2}


def test_a_bus_with_thousands_of_identifiers_keeps_the_counts_bounded_and_the_protocol_s_own() -> None:
    """Interfaces without kernel filters (all but socketcan) hand the daemon every frame on the bus: one
    key per identifier grew the status without bound (200 000 keys, 3.4 MB of JSON, a second per
    status in the loop). The protocol's identifiers are counted one by one even when they come last."""
    p = pipeline()
    for ident in range(0x1000000, 0x1000000 + 5000):
        p.on_frame(can.Message(arbitration_id=ident, data=bytes(8), is_extended_id=True, timestamp=1.0))
    for msg, stamp in frames(10):
        p.on_frame(msg, stamp)
    c = p.counters()
    assert len(c["frames_by_id"]) == 64 + 4
    assert {k: c["frames_by_id"][k] for k in ("0x080", "0x181", "0x182", "0x183")} == \
        {"0x080": 10, "0x181": 10, "0x182": 10, "0x183": 10}
    assert c["frames_of_other_ids"] == 5000 - 64
    assert sum(c["frames_by_id"].values()) + c["frames_of_other_ids"] == 5000 + 40
