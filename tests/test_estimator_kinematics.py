"""The estimation core against values worked out by hand: geometry, odometry, the three methods.

Counts are written out sample by sample; one count is 2*pi*0.075/8000 = 5.890486e-5 m of wheel travel
with the default geometry (R = 75 mm, 8000 counts per revolution, b = 340 mm, d = 0.3 m, L = 0.5 m).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from ipecd import config
from ipecd.core import make_estimator
from ipecd.core.geometry import hitch_point, phi_from_raw, trailer_from_robot, wrap_angle
from ipecd.core.odometry import integrate_arc, tick_delta
from ipecd.core.types import JointReading, Pose2D, Sample, WheelReading
from ipecd.errors import ConfigError

M_PER_COUNT = 2 * math.pi * 0.075 / 8000  # 5.890486225e-5 m
LSB14 = 2 * math.pi / 16384  # 3.8349519697e-4 rad
METHODS = ("dead-reckoning", "ipec-1994", "ipec")


def samples(robot: list[tuple[int, int]], trailer: list[tuple[int, int]] | None = None,
            joint: list[int] | int = 0, period_s: float = 0.1) -> list[Sample]:
    trailer = trailer if trailer is not None else robot
    joints = joint if isinstance(joint, list) else [joint] * len(robot)
    return [Sample(k, k * period_s, WheelReading(*r), WheelReading(*t), JointReading(j))
            for k, (r, t, j) in enumerate(zip(robot, trailer, joints, strict=True))]


def run(method: str, data: list[Sample], cfg: config.Config | None = None, start: Pose2D | None = None):
    est = make_estimator(cfg or config.Config(), method, start=start)
    return est, [est.step(s) for s in data]


# -- geometry -------------------------------------------------------------------------------------
@pytest.mark.parametrize("angle, wrapped", [(0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi),
                                            (3 * math.pi, math.pi), (2 * math.pi, 0.0),
                                            (-1.5 * math.pi, 0.5 * math.pi), (7.0, 7.0 - 2 * math.pi)])
def test_wrap_angle_is_in_minus_pi_exclusive_to_pi_inclusive(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


@pytest.mark.parametrize("raw, zero, direction, phi", [
    (0, 0, 1, 0.0),
    (1, 0, 1, LSB14),
    (16383, 0, 1, -LSB14),
    (8192, 0, 1, math.pi),  # the half-turn code is +pi, never -pi
    (8193, 0, 1, -math.pi + LSB14),
    (0xC001, 0, 1, LSB14),  # bits above the 14 significant ones are ignored
    (1, 0, -1, -LSB14),
    (8192, 0, -1, math.pi),
    (100, 100, 1, 0.0),
    (99, 100, 1, -LSB14),
    (10, 16000, 1, 394 * LSB14),  # (10 - 16000) mod 16384 = 394
    (4096, 0, 1, math.pi / 2),
    (4096, 0, -1, -math.pi / 2),
])
def test_phi_from_raw(raw, zero, direction, phi):
    assert phi_from_raw(raw, 14, zero, direction) == pytest.approx(phi, abs=1e-12)


def test_trailer_is_placed_from_robot_pose_and_hitch_angle():
    # aligned: hitch 0.3 m behind the centre, axle 0.5 m further back
    assert trailer_from_robot(Pose2D(0, 0, 0), 0.0, 0.3, 0.5) == pytest.approx((-0.8, 0.0, 0.0))
    # phi = +90 deg: the trailer points to -90 deg, so its axle is 0.5 m to the LEFT of the hitch
    assert trailer_from_robot(Pose2D(0, 0, 0), math.pi / 2, 0.3, 0.5) == pytest.approx((-0.3, 0.5, -math.pi / 2))
    assert hitch_point(Pose2D(1.0, 2.0, math.pi / 2), 0.3) == pytest.approx((1.0, 1.7))


# -- odometry -------------------------------------------------------------------------------------
@pytest.mark.parametrize("now, before, delta", [(5, 3, 2), (3, 5, -2), (2, (1 << 24) - 3, 5),
                                                ((1 << 24) - 3, 2, -5), ((1 << 23) - 1, 0, (1 << 23) - 1),
                                                (1 << 23, 0, -(1 << 23))])
def test_tick_delta_is_signed_modulo_2_24(now, before, delta):
    assert tick_delta(now, before) == delta


def test_arc_integration_quarter_circle_and_straight_fallback():
    # a quarter circle of radius 1 m to the left, in one step: exact
    x, y, th = integrate_arc(0.0, 0.0, 0.0, math.pi / 2, math.pi / 2)
    assert (x, y, th) == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-12)
    # below 1e-6 rad of turn the midpoint formula is used: straight to within the turn's second order
    x, y, th = integrate_arc(0.0, 0.0, 0.0, 2.0, 1e-9)
    assert (x, y, th) == pytest.approx((2.0, 1e-9, 1e-9), abs=1e-15)


@pytest.mark.parametrize("method", METHODS)
def test_straight_line(method):
    # 10 samples of 800 counts on all four wheels, hitch straight: 8000 counts = 0.4712389 m
    counts = [(1000 + 800 * k, 5000 + 800 * k) for k in range(11)]
    _, out = run(method, samples(counts))
    assert out[0].robot == (0.0, 0.0, 0.0)  # the first sample only sets the baseline
    assert out[-1].robot == pytest.approx((0.47123889803846897, 0.0, 0.0), abs=1e-12)
    assert out[-1].trailer == pytest.approx((0.47123889803846897 - 0.8, 0.0, 0.0), abs=1e-12)


def test_pure_rotation_dead_reckoning():
    # left -400, right +400 counts per sample for 10 samples: dtheta = 2*4000*M/0.34 = 1.3859968 rad
    counts = [(-400 * k % (1 << 24), 400 * k) for k in range(11)]
    _, out = run("dead-reckoning", samples(counts))
    assert out[-1].robot == pytest.approx((0.0, 0.0, 1.3859967589366733), abs=1e-12)


def test_circle_of_known_radius_dead_reckoning():
    # radius 1 m to the left in 1000 samples: left wheel 0.83 * 2 pi m, right 1.17 * 2 pi m
    n = 1000
    left, right = 0.83 * 2 * math.pi / M_PER_COUNT, 1.17 * 2 * math.pi / M_PER_COUNT
    counts = [(round(left * k / n), round(right * k / n)) for k in range(n + 1)]
    _, out = run("dead-reckoning", samples(counts, period_s=0.01))
    half = out[n // 2].robot
    assert (half.x, half.y) == pytest.approx((0.0, 2.0), abs=1e-3)
    assert abs(wrap_angle(half.theta - math.pi)) < 1e-4
    assert out[-1].robot == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)


def test_ipec_steady_circle_from_the_hitch_kinematics():
    # On a circle of radius R the towed trailer settles where its turn rate equals the robot's:
    # R sin(phi) - d cos(phi) = L, so phi = atan(d/R) + asin(L / sqrt(R^2 + d^2)) = 0.7908730 rad for
    # R = 1, d = 0.3, L = 0.5. Holding that angle, ipec's heading must turn exactly as the robot does.
    cfg = dataclasses.replace(config.Config(), joint=config.Joint(bits=16))
    phi = math.atan(0.3) + math.asin(0.5 / math.hypot(1.0, 0.3))
    assert phi == pytest.approx(0.7908730154109799, abs=1e-12)
    raw = round(phi / (2 * math.pi) * 65536)
    n = 1000
    left, right = 0.83 * 2 * math.pi / M_PER_COUNT, 1.17 * 2 * math.pi / M_PER_COUNT
    counts = [(round(left * k / n), round(right * k / n)) for k in range(n + 1)]
    _, out = run("ipec", samples(counts, joint=raw, period_s=0.01), cfg)
    half = out[n // 2].robot
    assert (half.x, half.y) == pytest.approx((0.0, 2.0), abs=5e-3)
    assert abs(wrap_angle(half.theta - math.pi)) < 1e-3
    assert out[-1].robot == pytest.approx((0.0, 0.0, 0.0), abs=5e-3)


@pytest.mark.parametrize("direction", [1, -1])
def test_ipec_hitch_angle_toggling_across_its_plus_minus_pi_code_boundary(direction):
    # d = 0 (the paper's 3.1 linkage) lets phi reach +-pi: the joint reads +pi (code 8192) and
    # -pi + 1 code (8193) in turn while the robot drives 1.0014 m straight. theta_t + phi - theta_r then
    # jumps by 2 pi: unwrapped, each such sample drove a full circle (the robot ended 0.1 mm from the
    # start) and published correction_robot = 2 pi
    cfg = config.from_mapping({"hitch": {"offset_m": 0.0, "link_length_m": 0.5}})
    counts = [((direction * 170 * k) % (1 << 24),) * 2 for k in range(101)]
    _, out = run("ipec", samples(counts, joint=[(8192, 8193)[k % 2] for k in range(101)], period_s=0.01), cfg)
    assert out[-1].robot.x == pytest.approx(direction * 100 * 170 * M_PER_COUNT, abs=1e-6)
    assert abs(out[-1].robot.y) < 1e-3 and abs(out[-1].robot.theta) < 1e-3
    assert max(abs(e.correction_robot) for e in out) < 1e-3


def test_ipec_turning_in_place_with_the_hitch_on_the_axle_keeps_phi_across_pi():
    # the simulated world: d = 0, turns in place by 270 deg each way, so phi sweeps through +-pi twice.
    # Unwrapped, two samples published correction_robot = -2 pi and +2 pi (and lost their distance)
    from ipecd.world import WorldSim, metrics
    from ipecd.world.scenario import from_mapping

    cfg = config.from_mapping({"hitch": {"offset_m": 0.0, "link_length_m": 0.5}})
    sc = from_mapping({"path": [{"straight": 1.0}, {"arc": {"radius_m": 0, "angle_deg": 270}}, {"straight": 1.0},
                                {"arc": {"radius_m": 0, "angle_deg": -270}}, {"straight": 1.0}]}, cfg)
    data = list(WorldSim(sc, cfg))
    assert max(t.phi for _, t in data) > 3.1 and min(t.phi for _, t in data) < -3.1
    est, out = run("ipec", [s for s, _ in data], cfg, start=data[0][1].robot)
    assert max(abs(e.correction_robot) for e in out) < 0.1
    assert max(metrics.pose_error(e, t).distance_m for e, (_, t) in zip(out, data, strict=True)) < 0.002


def test_ipec_heading_ignores_a_wrong_wheel_diameter():
    # left wheel reads 1 % long: dead reckoning turns right by 0.01 * 5 m / 0.34 m = 0.14706 rad over
    # 5 m; ipec takes its heading from the (straight) hitch, not from the wheel difference
    n = 100
    per = 5.0 / M_PER_COUNT / n
    counts = [(round(1.01 * per * k), round(per * k)) for k in range(n + 1)]
    data = samples(counts)
    _, dr = run("dead-reckoning", data)
    _, ipec = run("ipec", data)
    assert dr[-1].robot.theta == pytest.approx(-0.01 * 5.0 / 0.34, rel=1e-3)
    assert ipec[-1].robot.theta == 0.0 and ipec[-1].robot.y == 0.0
    # the mean of the two wheels, to 5 mm: before the E_d is learned, the first metres look like bumps
    assert ipec[-1].robot.x == pytest.approx(5.025, abs=5e-3)


@pytest.mark.parametrize("off_deg", [0.0, 0.05, -0.05])
def test_ipec_with_a_hitch_offset_longer_than_the_link_survives_the_jackknife_where_its_lever_is_zero(off_deg):
    """d = 0.6 m > L = 0.5 m: at cos(phi) = -L/d (146.4 deg) the lever L + d cos(phi) of the link's
    kinematics is 0, and the trailer's heading rate ds sin(phi) / lever unbounded. The robot's own
    wheels carry the heading there: driving straight, it stays on its line (before: 0.9 m off)."""
    cfg = config.from_mapping({"hitch": {"offset_m": 0.6, "link_length_m": 0.5}})
    phi = math.acos(-0.5 / 0.6) + math.radians(off_deg)
    raw = round(phi / LSB14) % 16384
    _, out = run("ipec", samples([(10 * k, 10 * k) for k in range(200)], joint=raw), cfg)
    assert out[-1].robot == pytest.approx(Pose2D(199 * 10 * M_PER_COUNT, 0.0, 0.0), abs=1e-9)
    assert all(math.isfinite(v) for e in out for v in e.trailer)


@pytest.mark.parametrize("method", METHODS)
def test_first_sample_sets_the_baseline_at_the_start_pose(method):
    start = Pose2D(1.0, 2.0, 0.5)
    data = [Sample(0, 7.0, WheelReading(1234567, 7654321), WheelReading(42, 16777000), JointReading(0))]
    _, out = run(method, data, start=start)
    assert out[0].robot == start
    assert out[0].trailer == pytest.approx(trailer_from_robot(start, 0.0, 0.3, 0.5))


@pytest.mark.parametrize("method", METHODS)
def test_set_pose_moves_the_robot_and_the_trailer_follows(method):
    counts = [(800 * k, 800 * k) for k in range(4)]
    est, _ = run(method, samples(counts, joint=4096))  # phi = +90 deg
    est.set_pose(Pose2D(5.0, -1.0, 0.0))
    out = est.step(Sample(4, 0.4, WheelReading(3 * 800, 3 * 800), WheelReading(3 * 800, 3 * 800), JointReading(4096)))
    assert out.robot == pytest.approx((5.0, -1.0, 0.0), abs=1e-9)
    assert out.trailer == pytest.approx((4.7, -0.5, -math.pi / 2), abs=1e-9)


def test_make_estimator_uses_the_configured_method_and_rejects_unknown_ones():
    cfg = config.Config()
    assert make_estimator(cfg).method == "ipec"
    assert make_estimator(cfg, "dead-reckoning").method == "dead-reckoning"
    with pytest.raises(ConfigError, match="'kalman' is not one of"):
        make_estimator(cfg, "kalman")


def test_ipec_publishes_a_positive_semidefinite_growing_covariance():
    counts = [(800 * k, 800 * k) for k in range(21)]
    _, out = run("ipec", samples(counts))
    cov = [o.covariance for o in out]
    assert all(c is not None and len(c) == 9 for c in cov)
    c = cov[-1]
    assert c[0] > cov[1][0] > 0 and c[8] > 0  # along-track variance grows with distance
    # the model's values (docs/estimator.md), worked out for 20 steps straight along x, s = 16 000 counts:
    # along-track random walk 1 mm^2 per metre; heading random walk (half an LSB over L + d)^2 per metre,
    # plus the hitch encoder's own quantisation LSB^2 / 12 on theta (review AC: only the shape was checked)
    s = 20 * 800 * M_PER_COUNT
    assert c[0] == pytest.approx(s * 1e-6, rel=1e-9)
    assert c[8] == pytest.approx(s * (0.5 * LSB14 / (0.5 + 0.3)) ** 2 + LSB14 ** 2 / 12, rel=1e-9)
    assert c[1] == c[3] == c[2] == c[6] == 0.0  # x is uncorrelated with y and theta on a straight along x
    assert run("dead-reckoning", samples(counts))[1][-1].covariance is None  # only ipec has one (README)
    # a circle of 1 m radius with the joint lost (the heading variance grows fast, and x, y and theta
    # become strongly correlated): every published P is a covariance, no eigenvalue below zero beyond
    # rounding; a wrong sign in most terms of the expanded F P F^T breaks this (a consistently wrong F
    # would not: it still gives a covariance)
    n = 1000
    left, right = 0.83 * 2 * math.pi / M_PER_COUNT, 1.17 * 2 * math.pi / M_PER_COUNT
    turn = [Sample(k, 0.01 * k, WheelReading(round(left * k / n), round(right * k / n)), None, None)
            for k in range(n + 1)]
    _, out = run("ipec", turn)
    for o in out[1:]:
        eig = np.linalg.eigvalsh(np.array(o.covariance).reshape(3, 3))
        assert eig.min() >= -1e-12 * eig.max() and eig.max() > 0


def test_the_core_imports_nothing_beyond_the_standard_library():
    """The estimators are pure: no bus, no file format, no network. Each method module imported
    ipecd.config (and so yaml) for an annotation only."""
    code = ("import sys, ipecd.core, ipecd.core.ipec, ipecd.core.ipec1994, ipecd.core.dead_reckoning; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('yaml', 'can', 'cantools', 'zenoh', 'orjson', 'numpy') or m == 'ipecd.config'))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.strip() == "[]"


def test_bump_episodes_that_the_detector_distrusts_remove_no_distance():
    """Episodes opening back to back mean the calibration is off, not bumps (docs/estimator.md): the
    detector learns through them, and (review L) no longer takes half their residual off the distance
    as if a wheel had over-counted. Here the right wheel is 2 % larger from the first metre."""
    from ipecd.core.bump_detector import SUSPECT_STREAK, BumpDetector

    bd = BumpDetector(0.34, M_PER_COUNT, LSB14)
    corrections = [(bd.episodes, bd.update(0.005, 0.005 * 1.02, 0.0)) for _ in range(2000)]  # 10 m straight
    assert bd.episodes > SUSPECT_STREAK and bd.alpha == pytest.approx(0.02, rel=0.02)
    assert any(c for n, c in corrections if n <= SUSPECT_STREAK)  # the first ones looked like bumps
    assert [c for n, c in corrections if n > SUSPECT_STREAK] == [0.0] * sum(n > SUSPECT_STREAK for n, _ in corrections)


def _noisy_joint(rng, sigma_rad: float, bits: int = 14) -> JointReading:
    return JointReading(round(rng.gauss(0.0, sigma_rad) / (2 * math.pi / 2**bits)) % 2**bits)


def test_ipec_learns_no_wheelbase_error_from_a_noisy_joint_while_the_robot_is_parked():
    """Review V, finding 1: the calibration regressed the wheel residual on the kinematic turn b*dtheta,
    which holds the hitch encoder's noise, and closed blocks on that turn while the wheels stood still,
    so a parked robot learned beta towards -1 (-0.235 after these ten minutes). The regressor is the
    wheels' own difference now, and a parked robot closes no block."""
    import random

    rng = random.Random(2)
    est = make_estimator(config.Config(), "ipec")
    for k in range(60_000):  # 10 min at 100 Hz, the wheels still, the joint noisy (1e-3 rad, ~2.6 codes)
        est.step(Sample(k, k * 0.01, WheelReading(1000, 1000), WheelReading(500, 500), _noisy_joint(rng, 1e-3)))
    assert est.learned_systematic == (0.0, 0.0)


def test_ipec_learns_a_wheelbase_error_in_turns_without_a_bias_from_joint_noise():
    """The same regression while driving: circles of 1 m radius, both ways, with the robot's wheelbase
    2 % longer than configured and the joint noisy. Regressed on the noisy b*dtheta, beta was pulled
    towards -1 by the noise; on the wheels' difference it is the true 0.02."""
    import random

    from ipecd.core.bump_detector import BumpDetector

    rng = random.Random(3)
    b, lsb = 0.34, LSB14
    bd = BumpDetector(b, M_PER_COUNT, lsb)
    true_b = b * 1.02
    noise = 0.0
    for lap in range(20):
        sign = 1.0 if lap % 2 == 0 else -1.0
        for _ in range(1250):  # 2 pi m of arc at 5 mm a sample
            dtheta = sign * 0.005  # 1 m radius
            dl, dr = 0.005 - 0.5 * true_b * dtheta, 0.005 + 0.5 * true_b * dtheta
            before, noise = noise, rng.gauss(0.0, 1e-3)  # the joint's noise, through dphi (it telescopes)
            bd.update(dl, dr, dtheta + (noise - before) * 0.6)  # 0.6: about L / (L + d cos phi)
    assert bd.beta == pytest.approx(0.02, abs=0.002)
    assert abs(bd.alpha) < 0.002
