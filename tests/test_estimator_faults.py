"""The estimators on what goes wrong on a real bus: wrap, restarts, faults, lost frames, corrupt counts.

The readings come from the simulated world (paper-square, 10 mm bumps every 0.5 m under the robot's
left wheel) and are then altered the way the nodes or the bus would alter them; nothing is mocked.
"""

from __future__ import annotations

import math
import random

import pytest

from ipecd import config
from ipecd.core import make_estimator
from ipecd.core.types import (
    JOINT_SENSOR_FAULT,
    NODE_RESTARTED,
    TICKS_MODULUS,
    WHEEL_LEFT_FAULT,
    WHEEL_RIGHT_FAULT,
    JointReading,
    Pose2D,
    Sample,
    WheelReading,
)
from ipecd.world import WorldSim, load_scenario, metrics
from ipecd.world.scenario import from_mapping as scenario_from_mapping

CFG = config.Config()


@pytest.fixture(scope="module")
def square():
    return list(WorldSim(load_scenario("paper-square", CFG), CFG))


def drive(method, data, truth):
    est = make_estimator(CFG, method, start=truth[0].robot)
    pairs = [(est.step(s), t) for s, t in zip(data, truth, strict=True)]
    return est, pairs, metrics.final_error(pairs)


def split(square):
    return [s for s, _ in square], [t for _, t in square]


def test_counts_from_anywhere_and_through_the_2_24_wrap_give_identical_poses(square):
    samples, truth = split(square)
    offsets = (TICKS_MODULUS - 20000, 123, TICKS_MODULUS - 1, 9_000_000)  # the robot's wrap early on

    def shift(r: WheelReading, a: int, b: int) -> WheelReading:
        return WheelReading((r.left_ticks + a) % TICKS_MODULUS, (r.right_ticks + b) % TICKS_MODULUS, r.status)

    shifted = [s._replace(robot=shift(s.robot, *offsets[:2]), trailer=shift(s.trailer, *offsets[2:])) for s in samples]
    for method in ("dead-reckoning", "ipec-1994", "ipec"):
        _, a, _ = drive(method, samples, truth)
        _, b, _ = drive(method, shifted, truth)
        assert [e.robot for e, _ in a] == [e.robot for e, _ in b]


def pose_gap(a, b):
    """(position m, heading rad) between two estimates' robot poses."""
    return math.hypot(a.robot.x - b.robot.x, a.robot.y - b.robot.y), abs(a.robot.theta - b.robot.theta)


@pytest.mark.parametrize("method", ["dead-reckoning", "ipec-1994", "ipec"])
def test_lost_robot_frames_lose_no_distance(square, method):
    samples, truth = split(square)
    lossy = [s._replace(robot=None) if s.seq % 7 == 3 else s for s in samples]
    _, clean_pairs, clean = drive(method, samples, truth)
    est, pairs, lost = drive(method, lossy, truth)
    assert est.stats.deferred_samples == sum(1 for s in samples if s.seq % 7 == 3)
    assert abs(lost.distance_m - clean.distance_m) < 0.01
    # the deferred samples' motion arrives with the next ones: the end is where the clean run ends
    # (ipec-1994 0.07 cm / 0.017 deg; when its trailer advanced alone and was compared with a robot a
    # sample behind, 0.9 cm / 0.20 deg)
    dist, dth = pose_gap(pairs[-1][0], clean_pairs[-1][0])
    assert dist < 0.003 and dth < math.radians(0.05)


@pytest.mark.parametrize("node", ["robot", "trailer"])
@pytest.mark.parametrize(("at", "max_m", "max_deg"), [(1000, 0.01, 0.2), (600, 0.12, 1.5)], ids=["straight", "corner"])
def test_ipec_1994_corrects_nothing_against_a_vehicle_that_did_not_advance(square, node, at, max_m, max_deg):
    # one node silent for a second. The other's dead reckoning must not be pulled to a psi computed from
    # a pose that stopped: the lagging one catches up with its next delta, and only then is psi compared.
    # Before, a silent robot on the straight ended 221 cm / 41 deg from the clean run, in the corner
    # 113 cm / 14 deg; a silent trailer 7.1 cm / 1.0 deg and 80 cm / 7.0 deg. Then: 0.13 cm / 0.04 deg,
    # 9.2 cm / 0.70 deg (the corner's second is then integrated as one arc), 0.11 cm, 9.0 cm / 0.65 deg.
    # With the link held (the clean run now 1.9 cm / 0.49 deg from the truth, was 26.3 cm / 5.95 deg):
    # 0.14 cm / 0.03 deg, 5.0 cm / 1.09 deg, 0.15 cm / 0.003 deg, 5.1 cm / 1.10 deg; the corner's lossy
    # runs end 4.9 cm / 0.60 deg from the truth, the heading gap is the one-arc second's, on the other side
    samples, truth = split(square)
    lossy = [s._replace(**{node: None}) if at <= s.seq < at + 100 else s for s in samples]
    _, clean_pairs, _ = drive("ipec-1994", samples, truth)
    est, pairs, _ = drive("ipec-1994", lossy, truth)
    assert est.stats.deferred_samples == (100 if node == "robot" else 0)
    if node == "robot":  # a deferred sample repeats the last estimate: neither vehicle moved
        assert all(pairs[k][0].robot == pairs[at - 1][0].robot and pairs[k][0].trailer == pairs[at - 1][0].trailer
                   for k in range(at, at + 100))
    dist, dth = pose_gap(pairs[-1][0], clean_pairs[-1][0])
    assert dist < max_m and dth < math.radians(max_deg)


def test_ipec_through_lost_trailer_and_joint_frames(square):
    samples, truth = split(square)
    lossy = [s._replace(trailer=None if s.seq % 5 == 0 else s.trailer, joint=None if s.seq % 11 == 0 else s.joint)
             for s in samples]
    _, _, err = drive("ipec", lossy, truth)
    assert err.distance_m < 0.02 and abs(err.dtheta_rad) < math.radians(0.3)


def test_ipec_carries_the_heading_on_calibrated_wheels_while_the_joint_is_faulted(square):
    samples, truth = split(square)
    faulted = [s._replace(joint=JointReading(s.joint.angle_raw, JOINT_SENSOR_FAULT)) if 1500 <= s.seq < 1700 else s
               for s in samples]
    est, pairs, err = drive("ipec", faulted, truth)
    assert est.stats.joint_faults == 200
    assert all(math.isnan(e.phi) for e, _ in pairs[1500:1700])
    # two seconds on the robot's own wheels, over about two bumps: the paper's tolerance, not worse
    assert err.distance_m < 0.05 and abs(err.dtheta_rad) < math.radians(1.0)


def test_wheel_fault_bit_freezes_one_wheel_and_ipec_does_not_notice(square):
    samples, truth = split(square)
    frozen = samples[1000].robot.left_ticks
    faulted = [s._replace(robot=WheelReading(frozen, s.robot.right_ticks, WHEEL_LEFT_FAULT))
               if 1000 <= s.seq < 1100 else s for s in samples]
    est, _, err = drive("ipec", faulted, truth)
    assert est.stats.wheel_faults == 1
    assert err.distance_m < 0.02 and abs(err.dtheta_rad) < math.radians(0.3)


def test_restart_rebaselines_without_a_jump(square):
    samples, truth = split(square)
    at = 2000
    base_l, base_r = samples[at - 1].robot.left_ticks, samples[at - 1].robot.right_ticks

    def restarted(s: Sample) -> Sample:
        if s.seq < at:
            return s
        # the node came back with counters from 0; the bit stays set (the level, not an edge, is sent)
        r = WheelReading((s.robot.left_ticks - base_l - 37) % TICKS_MODULUS,
                         (s.robot.right_ticks - base_r - 41) % TICKS_MODULUS, NODE_RESTARTED)
        return s._replace(robot=r)

    # one sample of the robot's motion, ~5 mm, is lost; ipec-1994's trailer did not lose it, and the
    # 5 mm between the two dead-reckoned positions turns psi in the corners after it: 4.2 cm at the end
    for method, bound_m in (("dead-reckoning", 0.01), ("ipec-1994", 0.05), ("ipec", 0.01)):
        _, _, clean = drive(method, samples, truth)
        est, _, err = drive(method, [restarted(s) for s in samples], truth)
        assert est.stats.restarts == 1
        assert abs(err.distance_m - clean.distance_m) < bound_m


def test_implausible_jump_is_rejected_and_costs_nothing_more(square):
    samples, truth = split(square)
    at = 1234

    def corrupt(s: Sample) -> Sample:
        if s.seq != at:
            return s
        return s._replace(robot=s.robot._replace(left_ticks=(s.robot.left_ticks + 200_000) % TICKS_MODULUS))

    for method in ("dead-reckoning", "ipec-1994", "ipec"):
        _, _, clean = drive(method, samples, truth)
        est, _, err = drive(method, [corrupt(s) for s in samples], truth)
        assert est.stats.rejected_deltas == 2  # the jump, and the jump back to the true count
        assert abs(err.distance_m - clean.distance_m) < 0.01


def test_plausibility_gate_uses_seq_times_the_period_when_stamps_are_missing():
    # stamps all zero: dt falls back to seq difference / sync.rate_hz (100 Hz), so 3 m/s allows 30 mm
    est = make_estimator(CFG, "dead-reckoning")
    per_count = 2 * math.pi * 0.075 / 8000
    counts = [0, 400, 800, 800 + 1000]  # 23.6 mm, 23.6 mm, then 58.9 mm in one sample
    for k, c in enumerate(counts):
        est.step(Sample(k, 0.0, WheelReading(c, c), None, None))
    assert est.stats.rejected_deltas == 2  # both wheels of the last sample
    # a lost SYNC doubles the allowed distance
    est.step(Sample(6, 0.0, WheelReading(1800 + 800, 1800 + 800), None, None))
    assert est.stats.rejected_deltas == 2
    assert est.step(Sample(7, 0.0, WheelReading(2600, 2600), None, None)).robot.x == pytest.approx(
        1600 * per_count, abs=1e-12)


def test_sync_jitter_never_makes_a_normal_delta_implausible():
    # a SYNC sent 9 ms late, the next one on time: stamps 1 ms apart, but the wheel moved for a period.
    # 23.6 mm in a period is 2.4 m/s at 100 Hz (under 3 m/s); over 1 ms it would look like 24 m/s.
    est = make_estimator(CFG, "dead-reckoning")
    stamps = [0.010, 0.029, 0.030, 0.040]
    for k, (stamp, c) in enumerate(zip(stamps, [0, 400, 800, 1200], strict=True)):
        est.step(Sample(k + 1, stamp, WheelReading(c, c), None, None))
    assert est.stats.rejected_deltas == 0
    # a corrupt count is still caught: 200000 counts (11.8 m) in one period
    est.step(Sample(5, 0.050, WheelReading(201200, 201200), None, None))
    assert est.stats.rejected_deltas == 2


def test_implausible_hitch_angle_jump_is_not_used(square):
    samples, truth = split(square)
    corrupt = [s._replace(joint=JointReading((s.joint.angle_raw + 4000) % 16384)) if s.seq == 900 else s
               for s in samples]
    est, pairs, err = drive("ipec", corrupt, truth)
    assert est.stats.rejected_joint == 1 and math.isnan(pairs[900][0].phi)
    assert err.distance_m < 0.02


def both_wheels_faulted(s: Sample, start: int, stop: int, bits: int = WHEEL_LEFT_FAULT | WHEEL_RIGHT_FAULT) -> Sample:
    return s._replace(robot=s.robot._replace(status=bits)) if start <= s.seq < stop else s


def test_ipec_through_both_robot_wheels_faulted_in_a_corner(square):
    # 4 s with neither robot wheel trusted, over the first corner (|phi| up to 1.04 rad): ds comes from
    # the trailer's wheels through the link, solved with the kinematic heading. Without the d w sin(phi)
    # term the end was 92.7 cm / 26.7 deg off; now 0.35 cm / 0.06 deg, as without the fault (0.38 cm)
    samples, truth = split(square)
    est, _, err = drive("ipec", [both_wheels_faulted(s, 500, 900) for s in samples], truth)
    assert est.stats.wheel_faults == 2
    assert err.distance_m < 0.01 and abs(err.dtheta_rad) < math.radians(0.15)


def trailer_only_run(cfg, joint_raw: int, steps: int = 10, counts: int = 100):
    """The robot's wheels faulted, the hitch held at `joint_raw`, the trailer's wheels each `counts` a sample."""
    est = make_estimator(cfg, "ipec", start=Pose2D(0.0, 0.0, 0.0))
    fault = WHEEL_LEFT_FAULT | WHEEL_RIGHT_FAULT
    out = [est.step(Sample(k, 0.01 * k, WheelReading(0, 0, fault), WheelReading(counts * k, counts * k),
                           JointReading(joint_raw))) for k in range(steps + 1)]
    return est, out


def test_ipec_distance_from_the_trailer_wheels_at_a_hitch_angle_beyond_a_right_angle():
    # phi about 100 deg, d 0.3, L 0.5: cos(phi) -0.17. v_t = v cos(phi) + d w sin(phi) with
    # w = v sin(phi)/(L + d cos(phi)) (phi held): ds = t (L + d c) / (L c + d), by hand, and the robot
    # turns by ds sin(phi)/(L + d c) a sample. (The old cut at |cos(phi)| <= 0.2 gave ds = 0.)
    cfg = config.Config()
    raw = 4551
    phi = raw * 2 * math.pi / 16384
    c, s = math.cos(phi), math.sin(phi)
    lever, t = 0.5 + 0.3 * c, 100 * 2 * math.pi * 0.075 / 8000
    ds = t * lever / (0.5 * c + 0.3)
    dth = ds * s / lever
    _, out = trailer_only_run(cfg, raw)
    end = out[-1].robot
    assert end.theta == pytest.approx(10 * dth, rel=1e-9)
    assert math.hypot(end.x, end.y) == pytest.approx(2 * (ds / dth) * math.sin(5 * dth), rel=1e-9)


def test_ipec_distance_from_the_trailer_wheels_is_not_used_where_they_cannot_see_it():
    # L cos(phi) + d = 0 (phi = acos(-d/L), 126.9 deg): the trailer's axle pivots, its wheels' distance does not
    # depend on the robot's; the solve would divide by ~0. The robot stays put, nothing raises.
    cfg = config.Config()
    raw = round(math.acos(-0.3 / 0.5) / (2 * math.pi) * 16384)
    _, out = trailer_only_run(cfg, raw)
    assert all(math.isfinite(v) for e in out for v in (*e.robot, *e.trailer))
    assert math.hypot(out[-1].robot.x, out[-1].robot.y) < 1e-3  # the old ds = t / cos(phi) drove it 9.8 cm


@pytest.mark.parametrize(("bit", "max_m", "max_deg"), [(WHEEL_LEFT_FAULT, 0.01, 0.15), (WHEEL_RIGHT_FAULT, 0.02, 0.6)],
                         ids=["left", "right"])
def test_ipec_through_one_robot_wheel_faulted_in_a_corner(square, bit, max_m, max_deg):
    # 4 s on one robot wheel over the first corner: ds and the kinematic heading solved together. One
    # fixed-point refinement left 8.21 cm / 2.40 deg (left faulted), 6.95 cm / 1.99 deg (right); solved:
    # 0.35 cm / 0.06 deg and 1.14 cm / 0.36 deg (the bumps are under the left wheel: with the right one
    # out, nothing sees them)
    samples, truth = split(square)
    est, _, err = drive("ipec", [both_wheels_faulted(s, 500, 900, bit) for s in samples], truth)
    assert est.stats.wheel_faults == 1
    assert err.distance_m < max_m and abs(err.dtheta_rad) < math.radians(max_deg)


@pytest.mark.parametrize(("bit", "until", "max_m", "max_deg"),
                         [(WHEEL_LEFT_FAULT, 7.25, 0.01, 0.2), (WHEEL_RIGHT_FAULT, 7.25, 0.01, 0.2),
                          (WHEEL_LEFT_FAULT, 9.0, 0.01, 0.2), (WHEEL_RIGHT_FAULT, 9.0, 0.15, 3.0)],
                         ids=["left-0.25s", "right-0.25s", "left-2s", "right-2s"])
def test_ipec_through_the_joint_and_one_robot_wheel_lost_together_at_a_corner_exit(square, bit, until, max_m,
                                                                                    max_deg):
    """Review V, finding 2: without the hitch angle and one robot wheel from 7 s, just after the first
    corner, where the trailer swings back while the robot drives straight. The trailer's own turn was
    taken as the robot's: 57.4 cm / 11.3 deg at the end after 0.25 s (left wheel lost), 249 cm / 51 deg
    after 2 s. A hitch angle carried on by the turns into the linear pair alone (review W) diverged after
    1.5 s with the left wheel lost: 471 cm / 103 deg. With the observed turn: 0.37 cm / 0.1 deg and
    0.31 cm / 0.1 deg; with the right wheel lost (the left, which is good, rolls the bumps and nothing
    sees them) 0.41 cm / 0.1 deg and 9.7 cm / 2.0 deg. Observed over windows of OBSERVE_COUNTS of the
    hitch's travel: 0.36 and 0.57 cm (left), 0.39 and 9.6 cm (right)."""
    samples, truth = split(square)
    lost = [s._replace(robot=s.robot._replace(status=bit), joint=s.joint._replace(status=JOINT_SENSOR_FAULT))
            if 7.0 <= s.stamp < until else s for s in samples]
    est, _, err = drive("ipec", lost, truth)
    assert est.stats.joint_faults == round((until - 7.0) * 100) and est.stats.wheel_faults == 1
    assert err.distance_m < max_m and abs(err.dtheta_rad) < math.radians(max_deg)


SLOW_PATHS = {  # review X's: where the observed turn alone latched onto the wrong root of its quadratic
    "stop-and-go": ({"path": [{"arc": {"radius_m": 3.0, "angle_deg": 10}}, {"straight": 1.0}, {"straight": 1.0},
                              {"straight": 1.0}],
                     "speed": {"cruise_mps": 0.3, "accel_mps2": 0.5, "stop_between": True, "hold_start_s": 0.2,
                               "hold_end_s": 0.2}}, 2.5, 30.0),
    "slow-arc": ({"path": [{"straight": 1.0}, {"arc": {"radius_m": 3.0, "angle_deg": 90}}, {"straight": 1.0}],
                  "speed": {"cruise_mps": 0.05, "accel_mps2": 0.5, "hold_start_s": 0.2, "hold_end_s": 0.2}},
                 20.2, 115.0),
    "reverse-then-spin": ({"path": [{"straight": 1.0}, {"arc": {"radius_m": 2.0, "angle_deg": 20, "reverse": True}},
                                    {"straight": -0.5}, {"arc": {"radius_m": 0.0, "angle_deg": 45}},
                                    {"straight": 1.0}],
                           "speed": {"cruise_mps": 0.3, "accel_mps2": 0.5, "hold_start_s": 0.2,
                                     "hold_end_s": 0.2}}, 9.6, 11.5),
}


@pytest.mark.parametrize("bit", [WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT], ids=["left", "right"])
@pytest.mark.parametrize("name", list(SLOW_PATHS))
def test_ipec_through_the_joint_and_one_robot_wheel_lost_while_slowing_stopping_or_spinning(tmp_path, name, bit):
    """Review X: the observed turn alone, its root picked by the last phi, took the wrong one of its
    quadratic as the robot slowed (the hitch's travel a few counts a sample) and kept it: stop-and-go
    209.7 / 102.0 cm (left / right wheel lost), the slow arc 471.8 / 291.0 cm, reverse-then-spin 91.0 /
    0.2 cm. The root nearer the linear pair's turn, and no observation where the hitch moves less than
    OBSERVE_COUNTS: 0.20 / 0.11, 0.02 / 0.03, 0.19 / 0.69 cm; over windows of OBSERVE_COUNTS of the
    hitch's travel: 0.12 / 0.13, 0.02 / 0.01, 0.23 / 0.07 cm."""
    import yaml

    spec, start, stop = SLOW_PATHS[name]
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"description": name, "seed": 1, **spec}))
    samples, truth = split(list(WorldSim(load_scenario(str(path), CFG), CFG)))
    lost = [s._replace(robot=s.robot._replace(status=bit), joint=s.joint._replace(status=JOINT_SENSOR_FAULT))
            if start <= s.stamp < stop else s for s in samples]
    _, _, err = drive("ipec", lost, truth)
    assert err.distance_m < 0.02 and abs(err.dtheta_rad) < math.radians(1.0)


@pytest.mark.parametrize(("speed", "radius"), [(0.3, 0.9), (0.2, 1.2)])
def test_ipec_through_the_joint_and_the_left_wheel_lost_in_a_left_turn_keeps_the_right_root(tmp_path, speed, radius):
    """Review Y: in a turn towards the faulted wheel the hitch angle crosses atan(k/d), where the linear
    pair has no solution; the observation took the wrong root there, its phi pulled the carried one
    over, and the linear turn made from it then chose the same wrong root: the robot kept turning
    48 deg/s on the straight after the corner, 180 cm / 107 deg and 174 cm / 95 deg off (the trailer's
    turn before b330dd9: 131 and 132 cm). An observed phi more than 8 deg from the carried one is not
    used: 4.7 and 1.5 cm (observed over windows: 0.62 and 1.3 cm)."""
    import yaml

    path = tmp_path / "corner.yaml"
    path.write_text(yaml.safe_dump({
        "description": "left corner", "seed": 1,
        "path": [{"straight": 1.0}, {"arc": {"radius_m": radius, "angle_deg": 90}}, {"straight": 1.0}],
        "speed": {"cruise_mps": speed, "accel_mps2": 0.5, "hold_start_s": 0.2, "hold_end_s": 0.2}}))
    samples, truth = split(list(WorldSim(load_scenario(str(path), CFG), CFG)))
    arc_at = 0.2 + speed / 0.5 + (1.0 - speed * speed) / speed  # accelerated at 0.5 m/s^2, then cruising
    start, stop = arc_at - 0.3, arc_at + radius * math.pi / 2 / speed + 1.0
    lost = [s._replace(robot=s.robot._replace(status=WHEEL_LEFT_FAULT),
                       joint=s.joint._replace(status=JOINT_SENSOR_FAULT)) if start <= s.stamp < stop else s
            for s in samples]
    _, _, err = drive("ipec", lost, truth)
    assert err.distance_m < 0.1 and abs(err.dtheta_rad) < math.radians(3.0)


def _lost_together(cfg, data, start, stop, bit=WHEEL_LEFT_FAULT):
    """The final error of `ipec` on `data` (the world's (sample, truth) pairs) with the hitch angle and
    the robot wheel `bit` lost together from `start` to `stop` s."""
    est = make_estimator(cfg, "ipec", start=data[0][1].robot)
    pairs = [(est.step(s._replace(robot=s.robot._replace(status=bit), joint=s.joint._replace(status=JOINT_SENSOR_FAULT))
                       if start <= s.stamp < stop else s), t) for s, t in data]
    return metrics.final_error(pairs)


CFG_1KHZ = config.from_mapping({"sync": {"rate_hz": 1000}})


@pytest.fixture(scope="module")
def square_1khz():
    return list(WorldSim(load_scenario("paper-square", CFG_1KHZ), CFG_1KHZ))


@pytest.mark.parametrize(("start", "stop"), [(7.0, 9.0), (5.0, 7.0), (16.0, 18.0)],
                         ids=["corner-exit-2s", "through-the-corner", "third-corner-exit-2s"])
def test_ipec_through_the_joint_and_the_left_wheel_lost_at_1_khz_observes_as_at_100_hz(square_1khz, start, stop):
    """The observation of the hitch's travel was per sample, beyond 20 counts of the trailer's wheel:
    0.12 m/s at 100 Hz but 1.2 m/s at 1 kHz, so at 1 kHz the turn was the linear pair's and its carried
    phi's feedback diverged: paper-square's corner exit 2 s 138 cm / 26 deg (0.31 cm at 100 Hz),
    through the first corner 158 cm, the third corner's exit 233 cm. Observed over a window of
    samples until the hitch has moved OBSERVE_COUNTS: 0.6, 0.5 and 0.4 cm (0.6, 2.0, 0.3 at 100 Hz)."""
    err = _lost_together(CFG_1KHZ, square_1khz, start, stop)
    assert err.distance_m < 0.03 and abs(err.dtheta_rad) < math.radians(0.5)


@pytest.mark.parametrize("data", ["square", "square_1khz"])
@pytest.mark.parametrize("glitch", ["the faulted wheel good two samples in five", "5 % of the trailer's frames lost"])
def test_ipec_through_the_joint_and_the_left_wheel_lost_keeps_its_window_through_a_glitch(request, data, glitch):
    """Review AA: a sample with both robot wheels good (a fault bit that flickers) or without the trailer's
    frame reset the observation's window, and at 1 kHz a window is ~100 samples: paper-square's 2 s corner
    exit ended 111 / 110 cm off (100 Hz / 1 kHz) with the fault bit clear two samples in five (the first
    rebaselines the wheel, the second has both wheels), and 3.0 / 123 cm with 5 % of the trailer's frames
    lost. The window now goes on through the both-wheels sample, and defers a sample without the
    trailer's frame: 0.46 / 0.53 and 0.58 / 0.63 cm."""
    data = request.getfixturevalue(data)
    rng = random.Random(7)

    def glitched(i, s):
        if not 7.0 <= s.stamp < 9.0:
            return s
        joint = s.joint._replace(status=JOINT_SENSOR_FAULT)
        if glitch.startswith("the faulted wheel") and i % 5 in (0, 1):  # the first good reading rebaselines it
            return s._replace(joint=joint)
        s = s._replace(robot=s.robot._replace(status=WHEEL_LEFT_FAULT), joint=joint)
        return s._replace(trailer=None) if glitch.startswith("5 %") and rng.random() < 0.05 else s

    cfg = CFG if data[1][0].stamp - data[0][0].stamp > 5e-3 else CFG_1KHZ
    est = make_estimator(cfg, "ipec", start=data[0][1].robot)
    err = metrics.final_error([(est.step(glitched(i, s)), t) for i, (s, t) in enumerate(data)])
    assert err.distance_m < 0.03 and abs(err.dtheta_rad) < math.radians(0.5)


def test_ipec_defers_a_few_samples_without_the_trailers_frame_in_a_window_and_not_a_trailer_gone():
    """A trailer node gone in the double fault: the window ends after MAX_WINDOW_DEFERRALS samples in a row,
    and the robot goes on on its good wheel, the heading held (it must not be held where it was)."""
    samples, truth = split(list(WorldSim(load_scenario("paper-square", CFG), CFG)))
    lost = [s._replace(robot=s.robot._replace(status=WHEEL_LEFT_FAULT), trailer=None if s.stamp >= 2.5 else s.trailer,
                       joint=s.joint._replace(status=JOINT_SENSOR_FAULT)) if 2.0 <= s.stamp < 4.0 else s
            for s in samples]
    est, pairs, _ = drive("ipec", lost, truth)
    gone = [i for i, s in enumerate(samples) if 2.5 <= s.stamp < 4.0]
    first, last = gone[0], gone[-1]
    moved = math.dist(pairs[last][0].robot[:2], pairs[first][0].robot[:2])
    truly = math.dist(truth[last].robot[:2], truth[first].robot[:2])
    assert truly > 0.3 and moved == pytest.approx(truly, rel=0.02)
    assert est.stats.deferred_samples <= 3


@pytest.mark.parametrize(("radius", "max_m"), [(1.0, 0.03), (3.0, 0.1)])
@pytest.mark.parametrize("rate", [100, 1000])
def test_ipec_through_the_joint_and_the_left_wheel_lost_in_a_corner_with_a_long_hitch_offset(rate, radius, max_m):
    """d = 0.8 m, a 90 deg corner at 0.4 m/s, the hitch angle and the left wheel lost from 0.4 s before
    it to 2 s after (bench/bench_estimator.py's DOUBLE_FAULTS). Observed per sample: 0.94 / 136 cm
    (100 Hz / 1 kHz) for a radius of 1 m, 92 / 99 cm for 3 m (at 100 Hz the hitch moved 68 counts a
    sample, each sample observed). Over windows of OBSERVE_COUNTS: 0.75 / 0.8 cm, 0.5 / 4.8 cm
    (the first case was already bounded at 100 Hz: it guards the window there)."""
    cfg = config.from_mapping({"sync": {"rate_hz": rate}, "hitch": {"offset_m": 0.8}})
    path = [{"straight": 1.0}, {"arc": {"radius_m": radius, "angle_deg": 90}}, {"straight": 1.5}]
    speed = {"cruise_mps": 0.4, "accel_mps2": 0.5, "hold_start_s": 0.2, "hold_end_s": 0.2}
    sc = scenario_from_mapping({"seed": 1, "path": path, "speed": speed}, cfg)
    err = _lost_together(cfg, list(WorldSim(sc, cfg)), 3.1, 3.1 + radius * math.pi / 2 / 0.4 + 2.0)
    assert err.distance_m < max_m and abs(err.dtheta_rad) < math.radians(2.0)


@pytest.mark.parametrize(("start", "max_m"), [(12.0, 0.3), (30.0, 0.3)])
def test_ipec_through_the_joint_and_the_right_wheel_lost_on_random_50m_uses_the_learned_wheel_errors(start, max_m):
    """4 s without the hitch angle and the right robot wheel on random-50m, whose robot has E_d 1.01 and
    E_b 1.03: the left wheel and its lever b/2, taken as they read, turned the robot 3 % wrong. With the
    learned alpha and beta 17.6 cm and 15.7 cm at the end, 137 cm and 222 cm without (479 cm and 107 cm
    with the trailer's turn taken as the robot's)."""
    scenario = list(WorldSim(load_scenario("random-50m", CFG), CFG))
    samples, truth = split(scenario)
    lost = [s._replace(robot=s.robot._replace(status=WHEEL_RIGHT_FAULT),
                       joint=s.joint._replace(status=JOINT_SENSOR_FAULT)) if start <= s.stamp < start + 4.0 else s
            for s in samples]
    _, _, err = drive("ipec", lost, truth)
    assert err.distance_m < max_m


@pytest.fixture(scope="module")
def umbmark():
    """UMBmark's square (E_d 1.01, E_b 1.02, no bumps), its first clockwise and first counter-clockwise run."""
    scenario = load_scenario("umbmark", CFG)
    return {sense: list(WorldSim(scenario, CFG, run=run)) for sense, run in (("cw", 0), ("ccw", 5))}


@pytest.mark.parametrize("bit", [WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT], ids=["left", "right"])
@pytest.mark.parametrize("sense", ["cw", "ccw"])
def test_ipec_one_robot_wheel_out_with_the_hitch_angle_uses_the_learned_wheel_errors(umbmark, sense, bit):
    """30 s from 20 s on one robot wheel, the hitch angle good (ds solved with the kinematic heading), over
    two turns in place, alpha and beta learned by then. The good wheel and its lever b/2 taken as they
    read: 14.8 / 10.4 cm, 2.5 / 2.0 deg (left / right wheel out) clockwise, 1.5 / 4.7 cm
    counter-clockwise; calibrated: 0.5 / 0.1 and 0.1 / 0.5 cm, 0.04 deg (0.24 cm without the fault)."""
    samples, truth = split(umbmark[sense])
    _, _, err = drive("ipec", [s._replace(robot=s.robot._replace(status=bit)) if 20.0 <= s.stamp < 50.0 else s
                               for s in samples], truth)
    assert err.distance_m < 0.01 and abs(err.dtheta_rad) < math.radians(0.2)


@pytest.mark.parametrize("bit", [WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT], ids=["left", "right"])
def test_ipec_one_robot_wheel_out_without_hitch_angle_or_trailer_uses_the_learned_wheel_diameters(umbmark, bit):
    """2 s of UMBmark's first straight with one robot wheel, no hitch angle and no trailer frames: the
    heading held, ds the good wheel alone. Taken as it reads (E_d 1.01: 0.5 % off) the end was 4.0 mm from
    the clean run's; calibrated by the learned alpha, 0.07 mm."""
    samples, truth = split(umbmark["cw"])
    _, clean, _ = drive("ipec", samples, truth)
    lost = [s._replace(robot=s.robot._replace(status=bit), trailer=None,
                       joint=s.joint._replace(status=JOINT_SENSOR_FAULT)) if 8.0 <= s.stamp < 10.0 else s
            for s in samples]
    _, pairs, _ = drive("ipec", lost, truth)
    dist, dth = pose_gap(pairs[-1][0], clean[-1][0])
    assert dist < 0.001 and dth < math.radians(0.01)


def test_ipec_one_wheel_distance_falls_back_where_that_wheel_cannot_see_it():
    # b 1 m, d 0, L 0.5: at phi = 90 deg, phi held, the robot pivots about its inner wheel (v - b/2 w = 0,
    # w = v / L): 1 - k gain = 0, and the trailer's axle pivots too (L cos(phi) + d = 0). Nothing raises, ds is 0.
    # At phi = 60 deg the left wheel still sees only 13 % of ds (below 0.2): the trailer's wheels give it,
    # ds = t (L + d c) / (L c + d) = t / cos(phi), whatever the left wheel says.
    cfg = config.from_mapping({"robot": {"wheelbase_m": 1.0}, "hitch": {"offset_m": 0.0, "link_length_m": 0.5}})
    t = 100 * 2 * math.pi * 0.075 / 8000
    for raw, expect in ((4096, 0.0), (2731, t / math.cos(2731 * 2 * math.pi / 16384))):
        est = make_estimator(cfg, "ipec", start=Pose2D(0.0, 0.0, 0.0))
        for k in range(2):
            e = est.step(Sample(k, 0.01 * k, WheelReading(0, 0, WHEEL_RIGHT_FAULT), WheelReading(100 * k, 100 * k),
                                JointReading(raw)))
        dth = expect * math.sin(raw * 2 * math.pi / 16384) / 0.5
        chord = 2 * expect / dth * math.sin(dth / 2) if dth else 0.0
        assert math.hypot(e.robot.x, e.robot.y) == pytest.approx(chord, abs=1e-12)


@pytest.mark.parametrize("bad", [math.inf, 1e300, math.nan, 1e6])
@pytest.mark.parametrize("at", [0, 500])
def test_one_absurd_stamp_does_not_stop_the_clock(square, bad, at):
    # a SYNC stamped inf (a candump line "(inf)"), 1e300 or a million seconds ahead. Taken as the clock,
    # inf and 1e300 froze it: every later delta failed the gate (13200 rejected, the robot stopped 2 m short)
    samples, truth = split(square)
    _, clean_pairs, _ = drive("ipec", samples, truth)
    est, pairs, _ = drive("ipec", [s._replace(stamp=bad) if s.seq == at else s for s in samples], truth)
    assert est.stats.rejected_deltas == 0
    assert pose_gap(pairs[-1][0], clean_pairs[-1][0]) == (0.0, 0.0)


def test_a_step_of_the_stamps_clock_is_taken():
    # from sample 50 on every stamp is an hour later (the clock that stamps the SYNCs stepped): taken, and a
    # real stall after that, 2 s with the wheels moving 1 m, passes the gate on the stamps (3 m/s x 2 s)
    est = make_estimator(CFG, "dead-reckoning")
    per_m = round(1 / (2 * math.pi * 0.075 / 8000))
    stamps = [0.01 * k + (3600.0 if k >= 50 else 0.0) for k in range(60)] + [3602.6]
    counts = [100 * k for k in range(60)] + [100 * 59 + per_m]
    for k, (stamp, c) in enumerate(zip(stamps, counts, strict=True)):
        e = est.step(Sample(k, stamp, WheelReading(c, c), None, None))
    assert est.stats.rejected_deltas == 0
    assert e.robot.x == pytest.approx((100 * 59 + per_m) * 2 * math.pi * 0.075 / 8000, abs=1e-9)


@pytest.mark.parametrize("method", ["dead-reckoning", "ipec-1994", "ipec"])
def test_the_distance_driven_through_a_15_s_outage_is_kept(method):
    """A link down or a stalled daemon for 15 s while the robot drives on at 0.5 m/s: the daemon's own
    SYNC counter steps by one (it counts only the SYNCs sent), the stamp by 15 s. Refusing stamps more
    than 10 s ahead, tried on the way, rejected that delta: 1.49 m at the end of 9.0 m."""
    m_per_tick = 2 * math.pi * 0.075 / 8000
    est = make_estimator(CFG, method, start=Pose2D(0.0, 0.0, 0.0))
    t, x = 1.7e9, 0.0
    for k in range(300):
        dt = 15.0 if k == 150 else 0.01
        t, x = t + dt, x + 0.5 * dt
        ticks = round(x / m_per_tick)
        e = est.step(Sample(k, t, WheelReading(ticks, ticks), WheelReading(ticks, ticks), JointReading(CFG.joint.zero)))
    assert est.stats.rejected_deltas == 0
    assert e.robot.x == pytest.approx(x - 0.5 * 0.01, abs=1e-3)  # from the first sample, which sets the baselines


def _spin(angle_deg: float):
    """0.5 m straight, a turn in place, 0.5 m straight; and the samples of the turn itself."""
    from ipecd.world.scenario import from_mapping

    sc = from_mapping({"path": [{"straight": 0.5}, {"arc": {"radius_m": 0, "angle_deg": angle_deg}}, {"straight": 0.5}],
                       "speed": {"cruise_mps": 0.5, "accel_mps2": 0.5}}, CFG)
    data = list(WorldSim(sc, CFG))
    spin = [i for i in range(1, len(data)) if abs(data[i][1].robot.theta - data[i - 1][1].robot.theta) > 1e-4
            and math.dist(data[i][1].robot[:2], data[i - 1][1].robot[:2]) < 1e-6]
    return [s for s, _ in data], [t for _, t in data], range(spin[0], spin[-1] + 1)


@pytest.mark.parametrize("angle_deg", [90, 180])
def test_ipec_keeps_the_heading_of_a_turn_in_place_through_which_the_hitch_angle_was_lost(angle_deg):
    """Review L: the gap was measured by the centre's travel, ~0 in a turn in place, so a spin of any
    size was 'bridged' by the kinematics at one mid-gap phi (7.2 deg off after 90, 32.6 after 180), and
    the heading's variance, grown per metre of that travel, said all was well."""
    data, truth, spin = _spin(angle_deg)
    data = [s._replace(joint=None) if i in spin else s for i, s in enumerate(data)]
    est = make_estimator(CFG, "ipec", start=truth[0].robot)
    pairs = [(est.step(s), t) for s, t in zip(data, truth, strict=True)]
    err = metrics.final_error(pairs)
    assert err.distance_m < 0.01 and abs(math.degrees(err.dtheta_rad)) < 0.5
    sigma_deg = math.degrees(math.sqrt(pairs[spin[-1]][0].covariance[8]))
    assert sigma_deg > 0.2  # a quarter turn on wheels alone: no longer the hitch encoder's 0.04 deg


def test_set_pose_in_a_hitch_angle_gap_does_not_bridge_the_turn_from_before_it():
    """Review L: set_pose kept the gap's sums, and the bridge at the next phi added the turn driven
    before the new pose to a trailer heading rebuilt from it: a no-op set_pose mid-gap on a 1 m
    circle put the heading 0.58 deg off by the end of the quarter turn."""
    from ipecd.world.scenario import from_mapping

    sc = from_mapping({"path": [{"straight": 0.3}, {"arc": {"radius_m": 1.0, "angle_deg": 90}}],
                       "speed": {"cruise_mps": 0.5, "accel_mps2": 0.5}}, CFG)
    data = list(WorldSim(sc, CFG))
    gap = range(len(data) - 30, len(data) - 16)  # 14 samples in the circle: ~7 cm, a short gap
    headings = []
    for reset in (False, True):
        est = make_estimator(CFG, "ipec", start=data[0][1].robot)
        for i, (s, _) in enumerate(data):
            out = est.step(s._replace(joint=None) if i in gap else s)
            if reset and i == gap[7]:
                est.set_pose(out.robot)
        headings.append(out.robot.theta)
    assert abs(headings[1] - headings[0]) < 1e-3 and abs(headings[0] - data[-1][1].robot.theta) < 1e-3


def _trailer_event_while_robot_missing(method: str, event: str, robot_missing: bool = True):
    """Straight ahead at 85 counts a sample; from sample 2 the robot's answers are missing for 100 SYNCs,
    and meanwhile the trailer node reboots (counts from 0, the bit in its first 3 answers) or its left
    encoder faults (frozen, bit set) for 20 samples. Returns the estimator and its last estimate."""
    est = make_estimator(CFG, method)
    robot, trailer, frozen = 0, 29_915, None
    last = None
    for k in range(103):
        robot += 85
        trailer += 85
        status = 0
        if event == "restart" and k == 2:
            trailer = 85
        if event == "restart" and 2 <= k < 5:
            status = NODE_RESTARTED
        left = trailer
        if event == "fault" and 2 <= k < 22:
            frozen = trailer if frozen is None else frozen
            left, status = frozen, WHEEL_LEFT_FAULT
        missing = robot_missing and 2 <= k < 102
        last = est.step(Sample(k, 1000 + k * 0.01, None if missing else WheelReading(robot, robot),
                               WheelReading(left, trailer, status), JointReading(0)))
    return est, last


@pytest.mark.parametrize("method", ["ipec-1994", "ipec"])
def test_a_trailer_restart_or_fault_in_samples_without_the_robot_is_seen(method):
    """The samples without the robot's reading are deferred, and the trailer's readings in them were
    not looked at: a restart seen only there went unnoticed and the next delta was taken across it
    (-1.27 m accepted, the gate having 1 s of room), a fault's frozen count was used (review R)."""
    est, last = _trailer_event_while_robot_missing(method, "restart")
    assert est.stats.restarts == 1 and est.stats.rejected_deltas == 0
    _, clean = _trailer_event_while_robot_missing(method, "restart", robot_missing=False)
    assert math.hypot(last.trailer.x - clean.trailer.x, last.trailer.y - clean.trailer.y) < 0.01
    assert pose_gap(last, clean)[0] < 0.01
    est, last = _trailer_event_while_robot_missing(method, "fault")
    assert est.stats.wheel_faults == 1 and est.stats.rejected_deltas == 0
    _, clean = _trailer_event_while_robot_missing(method, "fault", robot_missing=False)
    assert abs(last.trailer.theta - clean.trailer.theta) < math.radians(0.5), (last.trailer, clean.trailer)


def test_ipec_a_trailer_answer_lost_then_a_robot_answer_gives_no_short_trailer_delta():
    """A steady turn. Trailer lost at sample 5 (its baselines dropped: only the robot's deltas cover it),
    the robot lost at 6, both back at 7: the trailer's reading at 6 must not start a delta over one
    period against the robot's two, which read as a trailer heading error: a false correction of
    1.1 mrad where the clean run has 0.07 (review T)."""
    from ipecd.core.geometry import phi_from_raw

    raw = 600
    phi = phi_from_raw(raw, CFG.joint.bits, CFG.joint.zero, CFG.joint.direction)
    d, link, br, bt = CFG.hitch.offset_m, CFG.hitch.link_length_m, CFG.robot.wheelbase_m, CFG.trailer.wheelbase_m
    mr = 2 * math.pi * CFG.robot.wheel_radius_m / CFG.robot.ticks_per_rev
    mt = 2 * math.pi * CFG.trailer.wheel_radius_m / CFG.trailer.ticks_per_rev
    ds = 0.004
    w = ds * math.sin(phi) / (link + d * math.cos(phi))  # steady: both headings turn by w a sample
    vt = ds * math.cos(phi) + d * w * math.sin(phi)

    def run(lose: bool) -> list[float]:
        est = make_estimator(CFG, "ipec")
        out = []
        for k in range(12):
            n = k + 1
            robot = WheelReading(round(n * (ds - br / 2 * w) / mr), round(n * (ds + br / 2 * w) / mr))
            trailer = WheelReading(round(n * (vt - bt / 2 * w) / mt), round(n * (vt + bt / 2 * w) / mt))
            out.append(est.step(Sample(k, 1000 + 0.01 * k, None if lose and k == 6 else robot,
                                       None if lose and k == 5 else trailer, JointReading(raw))).correction_trailer)
        return out

    lossy, clean = run(True), run(False)
    assert max(abs(c) for c in lossy) <= 2 * max(abs(c) for c in clean), (lossy, clean)
