"""Encoder counts, the 2^24 wrap, the joint encoder and the systematic errors, by hand."""

import math
import random

import pytest

from ipecd import config
from ipecd.world import WorldSim, load_scenario
from ipecd.world.scenario import from_mapping
from ipecd.world.sensors import JointEncoder, wheel_diameters_m

CFG = config.load()
WRAP = 1 << 24


def last(data, cfg=CFG, run=0):
    return list(WorldSim(from_mapping(data, cfg), cfg, run=run))[-1]


def test_counts_wrap_at_2_24_from_their_initial_values():
    sample, _ = last({"path": [{"straight": 2.0}],
                      "initial_counts": {"robot_left": 16_777_000, "robot_right": WRAP - 1,
                                         "trailer_left": 5, "trailer_right": 0}})
    # 2 m = 33953 counts: (16777000 + 33953) mod 2^24 = 33737; (2^24 - 1 + 33953) mod 2^24 = 33952
    assert sample.robot == (33737, 33952, 0)
    assert sample.trailer == (33958, 33953, 0)


def test_counts_wrap_downwards_in_reverse():
    sample, _ = last({"path": [{"straight": -0.5}], "initial_counts": {"robot_left": 300}})
    # -0.5 m = -8488.26 counts, floor -8489: 300 - 8489 + 2^24
    assert sample.robot.left_ticks == 300 - 8489 + WRAP == 16_769_027
    assert sample.robot.right_ticks == WRAP - 8489


def test_every_counter_wraps_in_the_wrap_scenario():
    sim = WorldSim(load_scenario("fault-wrap", CFG), CFG)
    first, *_, end = [s for s, _ in sim]
    assert first.robot == (16_777_000, 16_776_900, 0) and first.trailer == (16_777_100, 300, 0)
    assert end.robot.left_ticks < 1_000_000 and end.trailer.right_ticks < 1_000_000  # went round


def test_joint_quantisation_zero_and_direction():
    enc = JointEncoder(bits=14, zero=1000, direction=-1, noise_rad=0.0, rng=random.Random(0))
    # 0.1 rad * 16384 / 2 pi = 260.76 -> code 261; raw = 1000 - 261
    assert enc.raw(0.1) == 739
    assert enc.raw(-0.1) == 1261
    assert enc.raw(0.0) == 1000
    assert JointEncoder(14, 0, 1, 0.0, random.Random(0)).raw(-0.1) == 16384 - 261
    assert JointEncoder(12, 0, 1, 0.0, random.Random(0)).raw(math.pi / 2) == 1024
    assert JointEncoder(12, 0, 1, 0.0, random.Random(0), bias_rad=2 * math.pi / 4096).raw(math.pi / 2) == 1025


def test_joint_reading_decodes_to_the_true_angle_within_half_a_code():
    cfg = config.from_mapping({"joint": {"bits": 12, "zero": 3000, "direction": -1}})
    sim = WorldSim(from_mapping({"path": [{"arc": {"radius_m": 0.6, "angle_deg": 120}}]}, cfg), cfg)
    lsb = 2 * math.pi / 4096
    for sample, truth in sim:
        phi = math.remainder(-1 * (sample.joint.angle_raw - 3000) * lsb, 2 * math.pi)
        assert abs(phi - truth.phi) <= lsb / 2 + 1e-12


def test_joint_noise_is_gaussian_and_seeded():
    data = {"path": [{"straight": 1.0}], "joint": {"noise_rad": 0.01}}
    a = [s.joint.angle_raw for s, _ in WorldSim(from_mapping(data, CFG), CFG)]
    b = [s.joint.angle_raw for s, _ in WorldSim(from_mapping(data, CFG), CFG)]
    assert a == b
    codes = [r - 16384 if r > 8192 else r for r in a]  # phi is 0: the codes are the noise
    sd = math.sqrt(sum(c * c for c in codes) / len(codes)) * 2 * math.pi / 16384
    assert 0.008 < sd < 0.012


def test_unequal_wheel_diameters_as_umbmark_defines_them():
    left_d, right_d = wheel_diameters_m(0.075, 1.01)
    assert left_d == pytest.approx(2 / 2.01 * 0.15) and right_d == pytest.approx(2 / (1 / 1.01 + 1) * 0.15)
    assert right_d / left_d == pytest.approx(1.01) and (left_d + right_d) / 2 == pytest.approx(0.15)
    sample, _ = last({"path": [{"straight": 2.0}], "systematic": {"robot": {"E_d": 1.01}}})
    # 2 m / (pi * 0.1492537 m) * 8000 = 34122.82; 2 m / (pi * 0.1507463 m) * 8000 = 33784.96
    assert sample.robot[:2] == (34122, 33784)
    assert sample.trailer[:2] == (33953, 33953)


def test_wheelbase_error_scales_the_turning_counts():
    sample, truth = last({"path": [{"arc": {"radius_m": 0, "angle_deg": 90}}], "systematic": {"robot": {"E_b": 1.02}}})
    # true wheelbase 0.3468 m: each wheel travels pi/2 * 0.1734 m = 4624 counts for a true 90 deg
    assert sample.robot.right_ticks == 4624 and sample.robot.left_ticks == WRAP - 4624
    assert truth.robot.theta == pytest.approx(math.pi / 2)
    arc, _ = last({"path": [{"arc": {"radius_m": 1.0, "angle_deg": 360}}], "systematic": {"trailer": {"E_b": 1.1}}})
    plain, _ = last({"path": [{"arc": {"radius_m": 1.0, "angle_deg": 360}}]})
    assert arc.robot == plain.robot
    turned = (arc.trailer.right_ticks - arc.trailer.left_ticks) / (plain.trailer.right_ticks - plain.trailer.left_ticks)
    assert turned == pytest.approx(1.1, abs=1e-3)


def test_geometry_overrides_change_the_true_vehicle_only():
    sc = from_mapping({"path": [{"straight": 1.0}], "robot": {"wheel_radius_m": 0.08}, "hitch": {"offset_m": 0.1}},
                      CFG)
    assert sc.robot.wheel_radius_m == 0.08 and sc.robot.wheelbase_m == CFG.robot.wheelbase_m
    assert sc.hitch.offset_m == 0.1 and sc.hitch.link_length_m == CFG.hitch.link_length_m
    sample, truth = list(WorldSim(sc, CFG))[-1]
    assert sample.robot.left_ticks == math.floor(1.0 / (2 * math.pi * 0.08) * 8000) == 15915
    assert truth.trailer.x == pytest.approx(1.0 - 0.1 - 0.5)


def test_determinism_for_a_seed():
    sc = load_scenario("random-50m", CFG)
    a = [s for s, _ in WorldSim(sc, CFG)]
    b = [s for s, _ in WorldSim(sc, CFG)]
    assert a == b
    other = from_mapping({**_raw("random-50m"), "seed": 51}, CFG)
    assert [s for s, _ in WorldSim(other, CFG)] != a


def test_runs_differ_by_seed():
    sc = load_scenario("rectangle-7x4", CFG)
    assert len({r.seed for r in sc.runs}) == 20
    a, b = ([s for s, _ in WorldSim(sc, CFG, run=i)] for i in (0, 1))
    assert a != b  # jittered bump positions: the same total over-count, at other places
    assert a[-1] == b[-1]


def _raw(name):
    import yaml

    from ipecd.resources import scenarios_dir
    return yaml.safe_load((scenarios_dir() / f"{name}.yaml").read_text())
