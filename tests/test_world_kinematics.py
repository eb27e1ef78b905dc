"""Robot and trailer truth against values worked out by hand."""

import itertools
import math

import pytest

from ipecd import config
from ipecd.world import WorldSim, load_scenario
from ipecd.world.kinematics import steady_hitch_angle
from ipecd.world.path import Motion, SpeedProfile, plan
from ipecd.world.scenario import from_mapping

CFG = config.load()
COUNTS_PER_M = 8000 / (math.pi * 0.150)


def run(data, cfg=CFG, **kw):
    sim = WorldSim(from_mapping(data, cfg), cfg, **kw)
    return sim, list(sim)


def test_straight_line_counts_and_poses_by_hand():
    _, items = run({"path": [{"straight": 2.0}]})
    sample, truth = items[-1]
    # 2 m / (2 pi 0.075 m) * 8000 = 33953.05 counts
    assert sample.robot == (33953, 33953, 0)
    assert sample.trailer == (33953, 33953, 0)
    assert truth.robot == (2.0, 0.0, 0.0)
    assert truth.trailer == (pytest.approx(2.0 - 0.8), 0.0, 0.0)  # hitch 0.3 m + link 0.5 m behind
    assert truth.phi == 0.0 and sample.joint.angle_raw == 0


def test_trapezoidal_speed_profile_timing():
    # 2 m at 0.5 m/s, 0.5 m/s^2: 1 s up (0.25 m), 3 s cruise (1.5 m), 1 s down: 5 s -> samples 0..500
    sim, items = run({"path": [{"straight": 2.0}]})
    assert sim.duration_s == pytest.approx(5.0)
    assert [s.seq for s, _ in items] == list(range(501))
    assert items[100][1].robot.x == pytest.approx(0.25)
    assert items[300][1].robot.x == pytest.approx(1.25)
    assert all(s.stamp == pytest.approx(s.seq * 0.01) and s.robot.status == 0 for s, _ in items)
    # too short to reach cruise: a triangle with a peak of sqrt(0.5 * 0.2) m/s
    segs = plan([Motion("straight", 0.2, 0.0)], (0.0, 0.0, 0.0), 0.34)
    assert SpeedProfile(segs, 0.5, 0.5).duration_s == pytest.approx(2 * math.sqrt(0.2 / 0.5))


def test_scenario_rate_overrides_the_sync_rate():
    sim, items = run({"rate_hz": 50, "path": [{"straight": 2.0}]})
    assert sim.dt == 0.02 and len(items) == 251


def test_reverse_counts_down():
    _, items = run({"path": [{"straight": -1.0}], "initial_counts": {"robot_left": 20000, "robot_right": 20000}})
    sample, truth = items[-1]
    assert sample.robot.left_ticks == 20000 - math.ceil(COUNTS_PER_M) == 3023  # floor(-16976.53) = -16977
    assert truth.robot == (-1.0, 0.0, 0.0)
    assert truth.trailer.x == pytest.approx(-1.8) and truth.phi == pytest.approx(0.0, abs=1e-12)


def test_circle_of_known_radius_returns_to_start_with_the_expected_counts():
    _, items = run({"path": [{"arc": {"radius_m": 1.0, "angle_deg": 360}}]})
    sample, truth = items[-1]
    # left wheel on radius 1 - 0.17 m, right on 1 + 0.17 m: 2 pi r / (0.15 pi) * 8000 = r * 106666.67
    assert sample.robot.left_ticks == 88533  # 0.83 * 106666.67 = 88533.33
    assert sample.robot.right_ticks == 124800  # 1.17 * 106666.67
    assert truth.robot.x == pytest.approx(0.0, abs=1e-12) and truth.robot.y == pytest.approx(0.0, abs=1e-12)
    assert truth.robot.theta == pytest.approx(0.0, abs=1e-12)
    # a left circle of centre (0, 1): it reaches y = 2 and x = +-1 (samples are 5 mm apart at cruise)
    assert max(t.robot.y for _, t in items) == pytest.approx(2.0, abs=1e-4)
    assert max(t.robot.x for _, t in items) == pytest.approx(1.0, abs=1e-4)
    assert min(t.robot.x for _, t in items) == pytest.approx(-1.0, abs=1e-4)


def test_turn_in_place():
    _, items = run({"path": [{"arc": {"radius_m": 0, "angle_deg": 90}}]})
    sample, truth = items[-1]
    # each wheel travels pi/2 * 0.17 m = 0.26704 m = 4533.33 counts, the left one backwards
    assert sample.robot.right_ticks == 4533
    assert sample.robot.left_ticks == (1 << 24) - 4534
    assert truth.robot == (0.0, 0.0, pytest.approx(math.pi / 2))


def test_mirrored_run_turns_the_other_way():
    sc = from_mapping({"path": [{"straight": 1.0}, {"arc": {"radius_m": 1.0, "angle_deg": 90}}],
                       "runs": [{}, {"mirror": True}]}, CFG)
    end = [list(WorldSim(sc, CFG, run=i))[-1][1] for i in (0, 1)]
    assert end[0].robot == (pytest.approx(2.0), pytest.approx(1.0), pytest.approx(math.pi / 2))
    assert end[1].robot == (pytest.approx(2.0), pytest.approx(-1.0), pytest.approx(-math.pi / 2))


def test_trailer_settles_at_the_analytic_steady_hitch_angle():
    radius = 2.0
    _, items = run({"path": [{"arc": {"radius_m": radius, "angle_deg": 720}}]})
    d, link = 0.3, 0.5
    phi = steady_hitch_angle(radius, d, link)
    # by hand: atan(0.3 / 2) + asin(0.5 / sqrt(4.09)) = 0.148890 + asin(0.247237) = 0.148890 + 0.249824
    assert phi == pytest.approx(0.398715, abs=1e-6)
    _, truth = items[-1]
    assert truth.phi == pytest.approx(phi, abs=1e-7)
    # and the trailer axle circles the arc's centre (0, R) at R_t^2 = R^2 + d^2 - L^2
    r_t = math.hypot(truth.trailer.x, truth.trailer.y - radius)
    assert r_t == pytest.approx(math.sqrt(radius**2 + d**2 - link**2), abs=1e-7)


def test_backing_up_along_the_same_arc_retraces_robot_and_trailer():
    # the trailer's equations depend on the signed distance along the path only, so driving back
    # the way it came returns the trailer (not just the robot) to its start
    _, items = run({"path": [{"straight": 1.0}, {"arc": {"radius_m": 1.5, "angle_deg": 90}},
                             {"arc": {"radius_m": 1.5, "angle_deg": -90, "reverse": True}}, {"straight": -1.0}]})
    sample, truth = items[-1]
    assert max(abs(t.phi) for _, t in items) > 0.3
    assert truth.robot == (pytest.approx(0.0, abs=1e-12), pytest.approx(0.0, abs=1e-12), pytest.approx(0.0))
    assert truth.trailer.x == pytest.approx(-0.8, abs=1e-9) and truth.trailer.y == pytest.approx(0.0, abs=1e-9)
    assert truth.phi == pytest.approx(0.0, abs=1e-9)
    assert sample.robot[:2] == (0, 0) and sample.trailer[:2] == (0, 0)


def test_trailer_does_not_slide_sideways():
    _, items = run({"rate_hz": 1000,
                    "path": [{"straight": 0.5}, {"arc": {"radius_m": 0.8, "angle_deg": 120}}, {"straight": 1.0}]})
    for (_, a), (_, b) in itertools.pairwise(items):
        dx, dy = b.trailer.x - a.trailer.x, b.trailer.y - a.trailer.y
        mid = (a.trailer.theta + b.trailer.theta) / 2
        lateral = -dx * math.sin(mid) + dy * math.cos(mid)
        assert abs(lateral) < 1e-8  # of steps of up to 0.5 mm


def test_truth_is_exact_to_1e9_m_per_metre():
    sc = load_scenario("paper-square", CFG)
    coarse = list(WorldSim(sc, CFG))[-1][1]
    fine = list(WorldSim(sc, CFG, rk4_step_m=0.0005))[-1][1]
    assert math.dist(coarse.trailer[:2], fine.trailer[:2]) < 1e-9 * 18
    assert abs(coarse.phi - fine.phi) < 1e-10


@pytest.mark.parametrize("name,runs", [("paper-square", [0]), ("rectangle-7x4", [0, 5, 10, 15]),
                                       ("umbmark", [0, 5])])
def test_closed_paths_return_to_their_start(name, runs):
    sc = load_scenario(name, CFG)
    for r in runs:
        _, truth = list(WorldSim(sc, CFG, run=r))[-1]
        assert math.hypot(truth.robot.x, truth.robot.y) < 1e-9
        assert abs(truth.robot.theta) < 1e-9


def test_shipped_path_lengths():
    assert WorldSim(load_scenario("paper-square", CFG), CFG).path_length_m == pytest.approx(18.0, abs=1e-6)
    assert WorldSim(load_scenario("rectangle-7x4", CFG), CFG).path_length_m == pytest.approx(18 + 2 * math.pi * 0.5)
    assert 50 <= WorldSim(load_scenario("random-50m", CFG), CFG).path_length_m <= 60


def test_robot_stands_still_at_the_end():
    _, items = run({"path": [{"straight": 1.0}], "speed": {"hold_end_s": 0.5}})
    assert items[-1][0] == items[-50][0]._replace(seq=items[-1][0].seq, stamp=items[-1][0].stamp)


def test_a_60_s_run_simulates_quickly():
    # loose safety bound only; the figure is in bench/bench_world.py
    import time
    sim = WorldSim(from_mapping({"path": [{"straight": 15.0}, {"arc": {"radius_m": 1.0, "angle_deg": 180}},
                                          {"straight": 11.5}]}, CFG), CFG)
    t0 = time.process_time()
    items = list(sim)
    assert len(items) > 6000
    assert time.process_time() - t0 < 10.0
