"""The wheels and the truth tell the same story: odometry on the exact (unquantised, bump-free) wheel
travel reproduces the true poses of both vehicles, on random paths."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from ipecd import config
from ipecd.world import WorldSim
from ipecd.world.scenario import from_mapping

CFG = config.load()

straight = st.floats(-2.0, 3.0).filter(lambda x: abs(x) > 0.05).map(lambda x: {"straight": round(x, 3)})
arc = st.builds(lambda r, a, rev: {"arc": {"radius_m": r, "angle_deg": a, "reverse": rev}},
                st.floats(0.6, 5.0), st.floats(-150, 150).filter(lambda a: abs(a) > 1), st.booleans())
turn = st.floats(-120, 120).filter(lambda a: abs(a) > 1).map(lambda a: {"arc": {"radius_m": 0, "angle_deg": a}})
paths = st.lists(st.one_of(straight, straight, arc, arc, turn), min_size=1, max_size=4)


def _odometry(pose, dl, dr, b):
    x, y, theta = pose
    ds, dtheta = (dl + dr) / 2, (dr - dl) / b
    if abs(dtheta) < 1e-12:
        return x + ds * math.cos(theta), y + ds * math.sin(theta), theta
    radius = ds / dtheta
    return (x + radius * (math.sin(theta + dtheta) - math.sin(theta)),
            y - radius * (math.cos(theta + dtheta) - math.cos(theta)), theta + dtheta)


@settings(max_examples=15, deadline=None, derandomize=True)
@given(paths, st.sampled_from([1.0, 1.02]))
def test_odometry_on_true_wheel_travel_reproduces_the_truth(path, e_b):
    sc = from_mapping({"path": path, "systematic": {"robot": {"E_b": e_b}, "trailer": {"E_b": e_b}},
                       "speed": {"cruise_mps": 1.0, "accel_mps2": 2.0}, "rate_hz": 1000}, CFG)
    sim = WorldSim(sc, CFG)
    w = sim.wheels
    first = sim.step()
    assert first is not None
    robot, trailer = first[1].robot, first[1].trailer
    before = {k: v.signed_m for k, v in w.items()}
    truth = first[1]
    for _, truth_now in sim:
        truth = truth_now
        now = {k: v.signed_m for k, v in w.items()}
        robot = _odometry(robot, now["robot_left"] - before["robot_left"], now["robot_right"] - before["robot_right"],
                          CFG.robot.wheelbase_m * e_b)
        trailer = _odometry(trailer, now["trailer_left"] - before["trailer_left"],
                            now["trailer_right"] - before["trailer_right"], CFG.trailer.wheelbase_m * e_b)
        before = now
    # a constant-arc step is exact inside a segment for the robot; it errs by O(ds^2) in the sample
    # that spans a joint between segments, and by O(ds^3) per sample for the trailer, whose
    # curvature changes continuously: at 1 mm per sample, well under a micrometre in all
    assert math.dist(robot[:2], truth.robot[:2]) < 1e-6
    assert abs(math.remainder(robot[2] - truth.robot.theta, 2 * math.pi)) < 1e-9
    assert math.dist(trailer[:2], truth.trailer[:2]) < 1e-6
    assert abs(math.remainder(trailer[2] - truth.trailer.theta, 2 * math.pi)) < 1e-6
