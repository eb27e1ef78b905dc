"""The bump model against the paper's Table I and against hand-worked sums."""

import math
import random

import pytest

from ipecd import config
from ipecd.world import WorldSim, load_scenario
from ipecd.world.bumps import Bump, BumpTrack, extra_roll_m, half_span_m, periodic, poisson, table1
from ipecd.world.scenario import from_mapping

COUNTS_PER_M = 8000 / (math.pi * 0.150)  # default wheel: 75 mm radius, 8000 counts per revolution


def test_table1_to_the_printed_digits():
    d_d, dtheta, e_lat = table1(0.075, 0.340, 0.010)
    # by hand: 2Rh = 1.5e-3, 2Rh - h^2 = 1.4e-3; dD = 2 (0.038729833 - 0.037416574) = 2.6265192 mm
    assert d_d == pytest.approx(2.6265192e-3, abs=1e-9)
    assert f"{d_d * 1000:.2f}" == "2.63"
    assert f"{math.degrees(dtheta):.2f}" == "0.44"  # 2.6265 / 340 rad = 0.44261 deg
    assert f"{e_lat * 1000:.0f}" == "77"  # 10 m * sin(0.44261 deg) = 77.250 mm
    assert e_lat == pytest.approx(10 * math.sin(2.6265192e-3 / 0.340), abs=1e-9)


def test_half_span_and_extra_roll_agree_with_the_geometry():
    c = half_span_m(0.075, 0.010)
    assert c == pytest.approx(math.sqrt(1.4e-3))
    # each half of the bump is a path of sqrt(c^2 + h^2) for c of progress
    assert extra_roll_m(0.075, 0.010) == pytest.approx(2 * (math.hypot(c, 0.010) - c))


def test_extra_roll_is_spread_evenly_over_the_span():
    track = BumpTrack([Bump(1.0, 0.010)], 0.075)
    c, d_d = half_span_m(0.075, 0.010), extra_roll_m(0.075, 0.010)
    assert track.extra_at(0.0) == 0.0
    assert track.extra_at(1.0) == 0.0
    assert track.extra_at(1.0 + c / 2) == pytest.approx(d_d / 4)
    assert track.extra_at(1.0 + c) == pytest.approx(d_d / 2)
    assert track.extra_at(1.0 + 2 * c) == pytest.approx(d_d)
    assert track.extra_at(50.0) == pytest.approx(d_d)


def test_overlapping_bumps_add_up():
    c = half_span_m(0.075, 0.010)
    track = BumpTrack([Bump(1.0 + c, 0.010), Bump(1.0, 0.010)], 0.075)
    d_d = extra_roll_m(0.075, 0.010)
    assert track.extra_at(1.0 + 2 * c) == pytest.approx(d_d + d_d / 2)
    assert track.extra_at(2.0) == pytest.approx(2 * d_d)


def test_periodic_bumps_stop_at_count_and_end():
    rng = random.Random(1)
    assert [b.start_m for b in periodic(0.5, 0.5, None, 2.0, 0.01, 0.0, rng)] == [0.5, 1.0, 1.5, 2.0]
    assert [b.start_m for b in periodic(0.5, 0.5, 2, 10.0, 0.01, 0.0, rng)] == [0.5, 1.0]
    jittered = periodic(2.0, 1.0, 10, 100.0, 0.01, 0.2, rng)
    assert all(abs(b.start_m - (1.0 + 2.0 * i)) <= 0.2 for i, b in enumerate(jittered))


def test_random_bumps_have_the_declared_rate_and_heights():
    bumps = poisson(1.0, 0.0, None, 2000.0, 0.002, 0.015, random.Random(42))
    assert 1800 < len(bumps) < 2200  # Poisson, mean 2000, sd 45
    assert all(0.002 <= b.height_m <= 0.015 for b in bumps)
    assert all(0.0 < b.start_m <= 2000.0 for b in bumps)


def test_table1_scenario_over_counts_the_bumped_wheel_by_dd():
    cfg = config.load()
    sim = WorldSim(load_scenario("table1", cfg), cfg)
    *_, (sample, truth) = list(sim)
    assert truth.robot == (pytest.approx(10.4), 0.0, 0.0)
    # right: floor(10.4 m * 16976.527 /m) = floor(176555.88); left also rolls dD = 44.589 counts more
    assert sample.robot.right_ticks == 176555
    assert sample.robot.left_ticks == math.floor((10.4 + 2.6265192e-3) * COUNTS_PER_M) == 176600
    # dead reckoning from these counts believes it turned right by (right - left) / b: -0.4426 deg,
    # give or take the one count (0.0099 deg) of quantisation
    dtheta = (sample.robot.right_ticks - sample.robot.left_ticks) / COUNTS_PER_M / 0.340
    assert math.degrees(dtheta) == pytest.approx(-0.44261, abs=0.0100)
    assert sample.trailer.left_ticks == sample.trailer.right_ticks  # the trailer's wheels saw no bump


def test_towed_trailer_wheel_over_counts_by_dd():
    cfg = config.load()
    sc = from_mapping({"path": [{"straight": 3.0}],
                       "bumps": {"trailer_right": [{"every_m": 1.0, "start_m": 1.0, "count": 2}]}}, cfg)
    *_, (sample, _) = list(WorldSim(sc, cfg))
    assert sample.trailer.left_ticks == math.floor(3.0 * COUNTS_PER_M) == 50929
    assert sample.trailer.right_ticks == math.floor((3.0 + 2 * 2.6265192e-3) * COUNTS_PER_M) == 51018
    assert sample.robot.left_ticks == sample.robot.right_ticks == 50929


def test_bumps_lie_along_the_wheels_own_travel():
    cfg = config.load()
    sim = WorldSim(load_scenario("paper-square", cfg), cfg)
    list(sim)
    left = sim.wheels["robot_left"]
    # the left wheel is the inner one in the four left turns: 14 m + 4 x (1 - 0.17 / (2 / pi)) m
    inner = 14.0 + 4 * (1.0 - 0.170 / (2 / math.pi))
    assert left.travel_m == pytest.approx(inner, abs=1e-6)
    passed = math.floor((inner - 0.5 - 2 * half_span_m(0.075, 0.010)) / 0.5) + 1  # bumps fully rolled over
    assert left.rolled_m - left.signed_m == pytest.approx(passed * extra_roll_m(0.075, 0.010), abs=1e-12)
    assert passed == 33


def test_bump_side_moves_the_bumps_to_that_side():
    cfg = config.load()
    sc = load_scenario("rectangle-7x4", cfg)
    right, left = WorldSim(sc, cfg, run=0), WorldSim(sc, cfg, run=5)
    assert (sc.runs[0].bump_side, sc.runs[5].bump_side) == ("right", "left")
    assert len(right.wheels["robot_right"].bumps.bumps) == 10 and not right.wheels["robot_left"].bumps.bumps
    assert len(left.wheels["robot_left"].bumps.bumps) == 10 and not left.wheels["robot_right"].bumps.bumps
    assert len(left.wheels["trailer_left"].bumps.bumps) == 10 and not left.wheels["trailer_right"].bumps.bumps
