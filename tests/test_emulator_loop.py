"""`ipecd emulate --loop` keeps the trailer's hitch angle across laps, and `start.hitch_deg` sets it at the start.

A real robot that stops mid-turn and drives the path again starts the new lap with the trailer where
it was: the truth trailer pose, the joint reading and the counts all continue at the lap boundary.
"""

from __future__ import annotations

import math
import threading
from itertools import combinations, pairwise
from pathlib import Path
from typing import Any

import can
import pytest

from ipecd import config
from ipecd.core.geometry import phi_from_raw, trailer_from_robot
from ipecd.core.types import Pose2D, Truth
from ipecd.emulator import Emulator
from ipecd.errors import ConfigError
from ipecd.protocol import Codec, NodeFrame
from ipecd.world import WorldSim, load_scenario

CFG = config.load()
CODEC = Codec(CFG.can.ids)
D_M, L_M = 0.3, 0.5
# ends at rest halfway through a left turn: the trailer is still swung out, phi well away from 0
ENDS_MID_TURN = f"""\
seed: 5
rate_hz: 100
hitch: {{offset_m: {D_M}, link_length_m: {L_M}}}
path: [{{straight: 0.5}}, {{arc: {{radius_m: 0.8, angle_deg: 60}}}}]
speed: {{cruise_mps: 0.5, accel_mps2: 1.0}}
"""
STRAIGHT_AT_20 = f"""\
seed: 5
rate_hz: 100
hitch: {{offset_m: {D_M}, link_length_m: {L_M}}}
start: {{hitch_deg: 20}}
path: [{{straight: 2.0}}]
"""


# a closed lap, no bumps: the robot's wheels roll the same every lap, and end it between two counts
# (robot left 0.707 of a count past one, right 0.374)
CLOSED_LAP = """\
seed: 5
rate_hz: 100
path:
  - straight: 1.05
  - arc: {radius_m: 0.5, angle_deg: 180}
  - straight: 1.05
  - arc: {radius_m: 0.5, angle_deg: 180}
speed: {cruise_mps: 1.0, accel_mps2: 2.0}
"""


def scenario(tmp_path: Path, text: str, name: str = "s") -> Any:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return load_scenario(path, CFG)


class Frames(can.Listener):
    def __init__(self) -> None:
        self.msgs: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.msgs.append(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False))


def readings(frames: Frames, node: str) -> list[Any]:
    decoded = (CODEC.decode(m) for m in frames.msgs)
    return [f.reading for f in decoded if isinstance(f, NodeFrame) and f.node == node]


def run_laps(sc: Any, laps: int) -> tuple[list[Truth], Frames, Any]:
    """The emulator as SYNC master, as fast as possible, on a virtual bus, for `laps` laps of `sc`."""
    n = WorldSim(sc, CFG).n_samples
    truths: list[Truth] = []
    stop = threading.Event()

    def sink(t: Truth) -> None:
        truths.append(t)
        if len(truths) == laps * n:
            stop.set()

    rec = Frames()
    with can.Bus(interface="virtual", channel="h11-loop") as bus:
        summary = Emulator(CFG, sc, bus, produce_sync=True, speed=0, recorder=rec, truth_sink=sink,
                           loop=True).run(stop)
    assert len(truths) == laps * n and summary.loops == laps - 1
    return truths, rec, summary


def step_m(a: Pose2D, b: Pose2D) -> float:
    return math.hypot(b.x - a.x, b.y - a.y)


def test_a_lap_that_ends_mid_turn_starts_the_next_with_the_trailer_where_it_was(tmp_path: Path) -> None:
    sc = scenario(tmp_path, ENDS_MID_TURN)
    n = WorldSim(sc, CFG).n_samples
    truths, rec, _ = run_laps(sc, 2)
    end, start = truths[n - 1], truths[n]
    assert math.degrees(end.phi) > 10  # the case that matters: a fresh, straight trailer would jump
    assert start.phi == end.phi

    # truth: no jump at the boundary (the robot is at rest there), against the largest step of a lap
    largest = max(step_m(a.trailer, b.trailer) for a, b in pairwise(truths[:n]))
    assert largest > 0.002
    assert step_m(end.trailer, start.trailer) < 1e-9 < largest
    assert start.trailer.theta == pytest.approx(end.trailer.theta, abs=1e-12)
    # without the fix the trailer would have moved by about L * phi sideways
    straight_behind = trailer_from_robot(start.robot, 0.0, D_M, L_M)
    assert step_m(end.trailer, straight_behind) > 0.1

    # the trailer is where the rigid link and phi put it, in both laps
    for t in truths:
        expected = trailer_from_robot(t.robot, t.phi, D_M, L_M)
        assert (t.trailer.x, t.trailer.y) == (pytest.approx(expected.x, abs=1e-9), pytest.approx(expected.y, abs=1e-9))

    # the second lap is the world started at the first lap's final hitch angle, moved to where it
    # stopped, its wheels going on from what the first lap's rolled
    lap1 = WorldSim(sc, CFG)
    list(lap1)
    lap2 = list(WorldSim(sc, CFG, hitch_rad=end.phi, follows=lap1))
    assert [t.phi for t in truths[n:]] == [t.phi for _, t in lap2]

    # the joint reading continues, and is phi
    joint = readings(rec, "joint")
    assert len(joint) == 2 * n
    assert joint[n] == joint[n - 1]
    lsb = 2 * math.pi / (1 << CFG.joint.bits)
    for r, t in zip(joint, truths, strict=True):
        assert phi_from_raw(r.angle_raw, CFG.joint.bits, CFG.joint.zero, CFG.joint.direction) == \
            pytest.approx(t.phi, abs=lsb / 2 + 1e-12)

    # the counts continue: unchanged across the boundary (at rest), then lap 2's
    for node in ("robot", "trailer"):
        got = readings(rec, node)
        assert got[n] == got[n - 1], node
        assert got[n:] == [getattr(s, node) for s, _ in lap2], node


def test_start_hitch_deg_sets_the_hitch_angle_in_truth_and_in_the_joint_frame(tmp_path: Path) -> None:
    sc = scenario(tmp_path, STRAIGHT_AT_20)
    world = list(WorldSim(sc, CFG))
    sample, truth = world[0]
    assert truth.phi == pytest.approx(math.radians(20), abs=1e-15)
    # worked by hand: robot at the origin heading 0, trailer heading -20 deg,
    # T = H - L e_t = (-0.3 - 0.5 cos 20deg, 0.5 sin 20deg) = (-0.769846, 0.171010)
    assert (truth.trailer.x, truth.trailer.y, truth.trailer.theta) == (
        pytest.approx(-0.3 - 0.5 * 0.9396926208, abs=1e-9), pytest.approx(0.5 * 0.3420201433, abs=1e-9),
        pytest.approx(math.radians(-20), abs=1e-15))
    # 20 deg of 2^14 codes: round(20 / 360 * 16384) = round(910.22) = 910 (default joint.zero 0, direction +1)
    assert (CFG.joint.bits, CFG.joint.zero, CFG.joint.direction) == (14, 0, 1)
    assert sample.joint is not None and sample.joint.angle_raw == 910
    # driving straight the trailer swings in behind, never past: phi falls monotonically toward 0
    phis = [t.phi for _, t in world]
    assert all(b <= a + 1e-15 for a, b in pairwise(phis))
    assert 0 < phis[-1] < math.radians(2)

    # the emulator's first JOINT_ANGLE frame carries it too
    truths, rec, _ = run_laps(sc, 1)
    assert readings(rec, "joint")[0].angle_raw == 910
    assert truths[0].phi == truth.phi


def test_a_mirrored_run_mirrors_the_start_hitch_angle(tmp_path: Path) -> None:
    sc = scenario(tmp_path, STRAIGHT_AT_20 + "runs: [{}, {mirror: true}]\n")
    assert next(iter(WorldSim(sc, CFG, run=1)))[1].phi == pytest.approx(math.radians(-20), abs=1e-15)


def test_no_start_hitch_angle_is_exactly_the_straight_trailer_of_before(tmp_path: Path) -> None:
    plain = list(WorldSim(scenario(tmp_path, ENDS_MID_TURN, "a"), CFG))
    zero = list(WorldSim(scenario(tmp_path, ENDS_MID_TURN + "start: {hitch_deg: 0}\n", "b"), CFG))
    assert plain == zero
    assert plain[0][1].phi == 0.0 and plain[0][1].trailer == Pose2D(-D_M - L_M, 0.0, 0.0)


@pytest.mark.parametrize("value, message", [
    ("120", r"start\.hitch_deg: 120(\.0)? is not <= 90"),
    ("-90.5", r"start\.hitch_deg: -90\.5 is not >= -90"),
    ("left", r"start\.hitch_deg"),
])
def test_a_bad_start_hitch_angle_is_a_clear_config_error(tmp_path: Path, value: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        scenario(tmp_path, f"path: [{{straight: 1.0}}]\nstart: {{hitch_deg: {value}}}\n", "bad")


def test_the_counters_go_on_across_laps_as_in_one_long_run(tmp_path: Path) -> None:
    # a fresh counter every lap dropped the fraction of a count the last lap ended with: the same
    # bias every lap (the review: 0.0037 deg of robot heading a lap on the soak loop)
    sc = scenario(tmp_path, CLOSED_LAP)
    one = WorldSim(sc, CFG)
    list(one)
    n = one.n_samples
    counts_per_m = CFG.robot.ticks_per_rev / (2 * math.pi * CFG.robot.wheel_radius_m)
    _, rec, _ = run_laps(sc, 4)
    robot = readings(rec, "robot")
    for lap in range(1, 5):
        for side in ("left", "right"):
            continuous = lap * one.wheels[f"robot_{side}"].rolled_m * counts_per_m  # k laps' rolling
            assert getattr(robot[lap * n - 1], f"{side}_ticks") == math.floor(continuous), (lap, side)


def test_every_lap_has_bumps_of_its_own_the_same_from_run_to_run(tmp_path: Path) -> None:
    # every lap reseeded with the run's seed put the same random bumps under it: a disturbance that
    # repeats exactly lap after lap is a systematic error, not a random one
    sc = scenario(tmp_path, CLOSED_LAP + "bumps: {robot_left: [{per_m: 2.0}]}\n")
    n = WorldSim(sc, CFG).n_samples
    first = [r.left_ticks for r in readings(run_laps(sc, 4)[1], "robot")]
    again = [r.left_ticks for r in readings(run_laps(sc, 4)[1], "robot")]
    assert first == again
    assert first[:n] == [s.robot.left_ticks for s, _ in WorldSim(sc, CFG)]  # lap 1: the scenario's own
    per_lap = [first[(k + 1) * n - 1] - first[k * n] for k in range(4)]
    assert min(abs(a - b) for a, b in combinations(per_lap, 2)) > 5  # tens of counts of bumps apart


def test_a_heading_composed_across_a_lap_boundary_is_in_minus_pi_to_pi() -> None:
    # atan2(sin, cos) gave -pi for a heading of -pi (a lap ending at -90 deg, the robot turned a
    # further -90 deg into it): outside the (-pi, pi] every published heading is in (REP 103)
    from ipecd.emulator import _compose, _relative

    assert _compose(Pose2D(0.0, 0.0, -math.pi / 2), Pose2D(1.0, 0.0, -math.pi / 2)).theta == math.pi
    assert _relative(Pose2D(0.0, 0.0, math.pi / 2), Pose2D(1.0, 0.0, -math.pi / 2)).theta == math.pi
    back = _compose(Pose2D(2.0, 1.0, 3.0), _relative(Pose2D(2.0, 1.0, 3.0), Pose2D(0.5, -1.0, -2.5)))
    assert (back.x, back.y, back.theta) == (pytest.approx(0.5), pytest.approx(-1.0), pytest.approx(-2.5))
