"""The emulator's pure part: what the three nodes answer to a SYNC, with each fault, by hand-worked values."""

from __future__ import annotations

import pytest

from ipecd import config
from ipecd.core.types import JointReading, Sample, WheelReading
from ipecd.emulated_nodes import RESTART_FLAG_FRAMES, NodeFirmware
from ipecd.errors import ProtocolError
from ipecd.protocol import Codec, NodeFrame
from ipecd.world.scenario import Drop, EncoderFault, Faults, Implausible, Interval, Restart, Silence

PERIOD_S = 0.01
IDS = config.CanIds()
CODEC = Codec(IDS)
NO_FAULTS = Faults()


def firmware(faults: Faults = NO_FAULTS, *, error_frames: bool = True, seed: str = "7:0",
             period_s: float = PERIOD_S) -> NodeFirmware:
    return NodeFirmware(CODEC, faults, joint_bits=14, period_s=period_s, seed_text=seed, ids=IDS,
                        error_frames=error_frames)


def sample(k: int, robot: tuple[int, int] | None = None, trailer: tuple[int, int] | None = None,
           angle_raw: int = 1000) -> Sample:
    """Sample k: every wheel counts 100 per period unless given."""
    robot = robot or (100 * k, 100 * k)
    trailer = trailer or (100 * k, 100 * k)
    return Sample(k, k * PERIOD_S, WheelReading(*robot), WheelReading(*trailer), JointReading(angle_raw))


def decoded(fw: NodeFirmware, k: int, s: Sample | None = None) -> list[NodeFrame]:
    return [CODEC.decode(p.msg) for p in fw.answer(k * PERIOD_S, s or sample(k), k % 256)]


def by_node(frames: list[NodeFrame]) -> dict[str, NodeFrame]:
    return {f.node: f for f in frames}


def test_clean_answers_carry_the_latched_counts_and_the_sync_counter_in_id_order() -> None:
    fw = firmware()
    s = Sample(3, 0.03, WheelReading(11, 22), WheelReading(33, 44), JointReading(555))
    planned = fw.answer(0.03, s, 3)
    assert [p.kind for p in planned] == ["robot", "trailer", "joint"]
    frames = [CODEC.decode(p.msg) for p in planned]
    assert frames == [NodeFrame("robot", 3, WheelReading(11, 22, 0)), NodeFrame("trailer", 3, WheelReading(33, 44, 0)),
                      NodeFrame("joint", 3, JointReading(555, 0))]
    offsets = [p.offset_s for p in planned]
    assert offsets == sorted(offsets)
    gaps = [b - a for a, b in zip([0.0, *offsets[:-1]], offsets, strict=True)]
    assert all(50e-6 <= g <= 300e-6 for g in gaps), gaps
    assert fw.injected == {}


def test_answer_gaps_shrink_to_fit_a_short_period() -> None:
    fw = firmware(period_s=1 / 5000)  # 200 us: the three answers must fit in 80 % of it
    for k in range(50):
        assert fw.answer(k * 0.0002, sample(k), k)[-1].offset_s <= 0.8 * 0.0002


def test_a_restarted_node_counts_from_zero_and_flags_its_first_answers() -> None:
    fw = firmware(Faults(restarts=[Restart(node="trailer", at_s=0.02)]))
    trailer = [by_node(decoded(fw, k))["trailer"].reading for k in range(6)]
    # raw counts 0, 100, ..., 500; the node reboots at sample 2 (raw 200): 0 from there
    assert [r.left_ticks for r in trailer] == [0, 100, 0, 100, 200, 300]
    assert [r.status for r in trailer] == [0, 0] + [0x80] * RESTART_FLAG_FRAMES + [0]
    assert fw.injected == {"restart_trailer": 1}


def test_a_node_silent_while_it_reboots_flags_its_first_answers_after_the_silence() -> None:
    """A reboot is silent for a while: the restarted bit goes in the first answers it sends, as the C
    node (firmware_proto/ipecd_node.c) sets it only in answers it builds. It was used up unsent."""
    fw = firmware(Faults(restarts=[Restart(node="trailer", at_s=0.02)],
                         silent=[Silence(node="trailer", from_s=0.02, to_s=0.04)]))
    trailer = [by_node(decoded(fw, k)).get("trailer") for k in range(8)]
    assert [t is None for t in trailer] == [False, False, True, True, False, False, False, False]
    sent = [t.reading for t in trailer if t is not None]
    assert [r.left_ticks for r in sent] == [0, 100, 200, 300, 400, 500]  # 0 from the reboot at raw 200
    assert [r.status for r in sent] == [0, 0] + [0x80] * RESTART_FLAG_FRAMES + [0]
    assert fw.injected == {"restart_trailer": 1, "silent_trailer": 2}


def test_faults_in_frames_a_silent_node_never_sent_are_not_counted() -> None:
    fw = firmware(Faults(silent=[Silence(node="robot", from_s=0.0, to_s=0.05)],
                         encoder_faults=[EncoderFault(node="robot", wheel="left", from_s=0.01, to_s=0.03)],
                         implausible=[Implausible(node="robot", at_s=0.02, ticks=5000)]))
    for k in range(6):
        decoded(fw, k)
    assert fw.injected == {"silent_robot": 5}


def test_a_faulty_encoder_sets_its_bit_and_freezes_its_count_the_travel_meanwhile_is_lost() -> None:
    fw = firmware(Faults(encoder_faults=[EncoderFault(node="robot", wheel="left", from_s=0.01, to_s=0.03)]))
    robot = [by_node(decoded(fw, k))["robot"].reading for k in range(5)]
    # frozen at its value when the fault began (100); counting again from 300 when it ends: 200 lost
    assert [r.left_ticks for r in robot] == [0, 100, 100, 100, 200]
    assert [r.right_ticks for r in robot] == [0, 100, 200, 300, 400]
    assert [r.status for r in robot] == [0, 0x01, 0x01, 0, 0]


def test_an_implausible_jump_lasts_one_sample_and_wraps_modulo_2_24() -> None:
    near_wrap = (1 << 24) - 10
    fw = firmware(Faults(implausible=[Implausible(node="robot", at_s=0.01, ticks=200_000)]))
    r0 = by_node(decoded(fw, 0, sample(0, robot=(near_wrap, 5))))["robot"].reading
    r1 = by_node(decoded(fw, 1, sample(1, robot=(near_wrap, 5))))["robot"].reading
    r2 = by_node(decoded(fw, 2, sample(2, robot=(near_wrap, 5))))["robot"].reading
    assert (r0.left_ticks, r0.right_ticks) == (near_wrap, 5)
    assert (r1.left_ticks, r1.right_ticks) == (199_990, 200_005)
    assert (r2.left_ticks, r2.right_ticks) == (near_wrap, 5)
    assert fw.injected == {"implausible_robot": 1}


@pytest.mark.parametrize("node", ["robot", "trailer", "joint"])
def test_a_certain_drop_removes_that_node_only(node: str) -> None:
    fw = firmware(Faults(drop=Drop(**{node: 1.0})))
    for k in range(10):
        assert sorted(by_node(decoded(fw, k))) == sorted({"robot", "trailer", "joint"} - {node})
    assert fw.injected == {f"drop_{node}": 10}


def test_drop_rate_is_seeded_and_near_its_probability() -> None:
    def dropped(seed: str) -> list[int]:
        fw = firmware(Faults(drop=Drop(robot=0.2)), seed=seed)
        return [k for k in range(1000) if "robot" not in by_node(decoded(fw, k))]

    assert dropped("a") == dropped("a")
    assert dropped("a") != dropped("b")
    assert 150 < len(dropped("a")) < 250


def test_a_lost_sync_is_drawn_from_the_seed() -> None:
    fw = firmware(Faults(drop=Drop(sync=1.0)))
    assert fw.sync_lost() and fw.injected == {"drop_sync": 1}
    assert not firmware().sync_lost()


def test_duplicates_repeat_a_frame_byte_for_byte() -> None:
    fw = firmware(Faults(duplicate=1.0))
    planned = fw.answer(0.0, sample(4), 4)
    assert [p.kind for p in planned] == ["robot", "robot", "trailer", "trailer", "joint", "joint"]
    assert planned[0].msg is not planned[1].msg and bytes(planned[0].msg.data) == bytes(planned[1].msg.data)
    assert fw.injected == {"duplicate": 3}


def test_reorder_shuffles_the_answers_of_a_sample_and_counts_it() -> None:
    fw = firmware(Faults(reorder=True))
    orders = {tuple(p.kind for p in fw.answer(k * PERIOD_S, sample(k), k)) for k in range(60)}
    assert len(orders) == 6  # all 3! orders of robot, trailer, joint appear
    assert 0 < fw.injected["reorder"] < 60


def test_jitter_delays_answers_up_to_its_bound() -> None:
    fw = firmware(Faults(jitter_s=0.005))
    offsets = [p.offset_s for k in range(100) for p in fw.answer(k * PERIOD_S, sample(k), k)]
    assert max(offsets) <= 0.005 + 3 * 300e-6
    assert max(offsets) > 0.003


def test_a_silent_node_sends_nothing_within_its_window() -> None:
    fw = firmware(Faults(silent=[Silence(node="joint", from_s=0.02, to_s=0.04)]))
    present = ["joint" in by_node(decoded(fw, k)) for k in range(6)]
    assert present == [True, True, False, False, True, True]
    assert fw.injected == {"silent_joint": 2}


def test_a_joint_sensor_fault_sets_bit_0_and_the_angle_is_garbage() -> None:
    fw = firmware(Faults(joint_faults=[Interval(from_s=0.01, to_s=0.02)]))
    joints = [by_node(decoded(fw, k))["joint"].reading for k in range(3)]
    assert [j.status for j in joints] == [0, 0x01, 0]
    assert joints[0].angle_raw == joints[2].angle_raw == 1000
    assert fw.injected == {"joint_fault_frames": 1}


def test_garbage_frames_come_at_their_rate_and_each_is_rejected_by_the_decoder_with_its_kind() -> None:
    fw = firmware(Faults(garbage_hz=100.0))  # one per 10 ms period
    kinds = []
    for _ in range(40):
        (extra,) = fw.extras()
        assert 0.0 <= extra.offset_s < PERIOD_S
        with pytest.raises(ProtocolError) as err:
            CODEC.decode(extra.msg)
        kinds.append(err.value.kind)
    assert set(kinds) == {"wrong_dlc", "unknown_id", "rtr", "extended"}
    assert sum(v for k, v in fw.injected.items() if k.startswith("garbage_")) == 40


def test_error_frames_where_the_interface_carries_them_else_counted_as_unsupported() -> None:
    fw = firmware(Faults(error_frames_hz=50.0))  # one every other period
    extras = [e for _ in range(10) for e in fw.extras()]
    assert len(extras) == 5 and all(e.msg.is_error_frame for e in extras)
    with pytest.raises(ProtocolError) as err:
        CODEC.decode(extras[0].msg)
    assert err.value.kind == "error_frame"
    mute = firmware(Faults(error_frames_hz=50.0), error_frames=False)
    assert [e for _ in range(10) for e in mute.extras()] == []
    assert mute.injected == {"error_frame_unsupported": 5}
