"""The comparison against the paper on the shipped scenarios, through `ipecd simulate`'s own code.

Loose safety bounds only; the benchmark figures (docs/estimator.md) are tighter: paper-square ipec
0.4 cm / 0.08 deg, rectangle-7x4 worst 0.3 cm / 0.05 deg average, UMBmark 640-fold, random-50m 3.6 cm.
"""

from __future__ import annotations

import math
import re

import pytest
import yaml

from ipecd import config
from ipecd.cli import main
from ipecd.cli.simulate import imperfect, simulate
from ipecd.errors import ConfigError
from ipecd.world import WorldSim, load_scenario, metrics
from ipecd.world.scenario import from_mapping, resolve

CFG = config.Config()
METHODS = ["dead-reckoning", "ipec-1994", "ipec"]


@pytest.fixture(scope="module")
def results():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = simulate(load_scenario(name, CFG), CFG, METHODS)[0]
        return cache[name]

    return get


def test_table1_is_printed_to_the_papers_digits(capsys):
    assert main(["simulate", "--scenario", "table1"]) == 0
    out = capsys.readouterr().out
    # the computed column, not the "(paper: ...)" one printed beside it
    assert re.search(r"dD\s+2\.63 mm", out) and re.search(r"dtheta_a\s+0\.44 deg", out), out
    assert re.search(r"e_lat\(10 m\)\s+7[67] mm", out), out
    # and dead reckoning over that bump then 10 m straight really is 77 mm off sideways
    dr_line = next(line for line in out.splitlines() if line.strip().startswith("dead-reckoning"))
    assert 76.0 < abs(float(dr_line.split()[2])) < 79.0


def test_paper_square(results):
    r = {m: runs[0] for m, runs in results("paper-square").items()}
    assert r["ipec"].distance_m < 0.02 and abs(r["ipec"].dtheta_rad) < math.radians(0.2)  # target 1 cm, 0.1 deg
    assert r["dead-reckoning"].distance_m > 0.3  # the bumps really do hurt
    assert r["ipec"].distance_m < r["ipec-1994"].distance_m < r["dead-reckoning"].distance_m
    assert abs(r["ipec"].dtheta_rad) < abs(r["ipec-1994"].dtheta_rad)


def _drive(method, data, cfg=CFG):
    from ipecd.core import make_estimator

    est = make_estimator(cfg, method, start=data[0][1].robot)
    return est, [(est.step(sample), truth) for sample, truth in data]


def test_ipec_1994_holds_the_link_and_comes_near_the_papers_fig5():
    # the paper's two axles are "kinematically related ... so that the dead-reckoning information from
    # one axle could be used to compute the position of the other": the dead-reckoned trailer axle stays
    # L behind the hitch (within the d x one code the robot's heading may lag psi + phi). Without that,
    # the odometers' along-track difference (33 uncorrected over-counts of the left wheel) tilted psi in
    # every corner and the corrections forced it onto both headings: 26.3 cm / 5.95 deg, the link up to
    # 2.4 cm too long; the paper's Fig. 5 has 4.2, 4.8 cm / 1.0 deg, the link held gives 1.9 cm / 0.49 deg
    from ipecd.core.geometry import hitch_point

    _, pairs = _drive("ipec-1994", list(WorldSim(load_scenario("paper-square", CFG), CFG)))
    link = [math.dist(hitch_point(e.robot, CFG.hitch.offset_m), e.trailer[:2]) for e, _ in pairs]
    assert max(abs(n - CFG.hitch.link_length_m) for n in link) < 1e-3
    err = metrics.final_error(pairs)
    assert err.distance_m < 0.06 and abs(err.dtheta_rad) < math.radians(1.5)


def test_ipec_1994_does_not_turn_a_robot_scale_error_into_a_heading_error():
    # paper-square without bumps, the robot's wheels 0.5 % small: dead reckoning ends 7.6 cm / 1.8 deg off
    # (the distance error only). The two odometers then disagree along the track by 0.5 % of the distance,
    # which, unheld, tilted psi by delta sin(phi) / L in every corner: 53.8 cm / 12.0 deg. Held: 5.1 cm
    raw = yaml.safe_load(resolve("paper-square").read_text())
    raw = {**{k: v for k, v in raw.items() if k != "bumps"}, "robot": {"wheel_radius_m": 0.075 * 0.995}}
    data = list(WorldSim(from_mapping(raw, CFG), CFG))
    dr = metrics.final_error(_drive("dead-reckoning", data)[1])
    held = metrics.final_error(_drive("ipec-1994", data)[1])
    assert dr.distance_m > 0.05  # the scale error is there
    assert held.distance_m < dr.distance_m and abs(held.dtheta_rad) < abs(dr.dtheta_rad)


def test_ipec_1994_takes_psi_from_the_centres_so_a_robot_bump_never_corrects_the_trailer():
    # d = 0.3: the hitch point computed from the robot's heading moves with that heading's error, so a psi
    # taken from it turned by -(d/L) x the robot's error, and the trailer was corrected by that: 8 spurious
    # trailer corrections after one 10 mm bump under the robot on a straight. psi from the two centres and
    # phi does not use the robot's heading
    sc = from_mapping({"path": [{"straight": 6.0}],
                       "bumps": {"robot_left": [{"every_m": 100.0, "start_m": 1.0, "height_m": 0.010}]}}, CFG)
    est, pairs = _drive("ipec-1994", list(WorldSim(sc, CFG)))
    assert est.stats.corrections > 0  # the robot's heading was corrected
    assert all(e.correction_trailer == 0.0 for e, _ in pairs)
    assert max(abs(math.remainder(e.trailer.theta - t.trailer.theta, math.tau)) for e, t in pairs) < 1e-9


def test_ipec_1994s_composite_correction_takes_back_a_bumps_over_count():
    # section 3.4: the left wheel's bump over-counted its distance, so the centre went b |correction| / 2
    # less far than dead-reckoned: off, the heading is corrected and that 1.3 mm stays; on, the robot is
    # moved back by it (0.2 mm left). Off is the default (make_estimator), as docs/estimator.md says why
    from ipecd.core.ipec1994 import Ipec1994

    sc = from_mapping({"path": [{"straight": 6.0}],
                       "bumps": {"robot_left": [{"every_m": 100.0, "start_m": 1.0, "height_m": 0.010}]}}, CFG)
    data = list(WorldSim(sc, CFG))
    default = metrics.final_error(_drive("ipec-1994", data)[1])
    errors = {}
    for composite in (False, True):
        est = Ipec1994(CFG, data[0][1].robot, composite=composite)
        errors[composite] = metrics.final_error([(est.step(sample), truth) for sample, truth in data])
    assert default == errors[False]
    assert errors[False].dx_m > 1e-3  # the over-count, along the straight (x)
    assert abs(errors[True].dx_m) < 0.2 * errors[False].dx_m
    assert errors[True].dtheta_rad == pytest.approx(errors[False].dtheta_rad, abs=1e-6)


def test_the_benchmarks_composite_row_is_the_composite_estimator():
    """bench/bench_estimator.py --composite gives docs/estimator.md's "on" column through simulate's factory."""
    from ipecd.core.ipec1994 import Ipec1994

    def factory(cfg, method, start):
        return Ipec1994(cfg, start, composite=method == "on")

    scenario = load_scenario("paper-square", CFG)
    results = simulate(scenario, CFG, ["off", "on"], factory=factory)[0]
    off, on = results["off"][0], results["on"][0]
    assert off.distance_m == pytest.approx(simulate(scenario, CFG, ["ipec-1994"])[0]["ipec-1994"][0].distance_m)
    assert on.distance_m < 0.2 * off.distance_m  # bumps only: 0.09 against 1.86 cm


def test_repeat_drives_the_square_again_dead_reckoning_drifts_with_every_lap_ipec_does_not():
    data = yaml.safe_load(resolve("paper-square").read_text())
    for laps in (1, 2, 3):
        sc = from_mapping({**data, "repeat": laps}, CFG, name=f"paper-square-x{laps}")
        sim = WorldSim(sc, CFG)
        truth = [t for _, t in sim]
        start, end = truth[0].robot, truth[-1].robot
        assert sim.path_length_m == pytest.approx(18.0 * laps, abs=1e-6)
        assert math.hypot(end.x - start.x, end.y - start.y) < 1e-6  # the path closes, lap after lap
        assert abs(math.remainder(end.theta - start.theta, math.tau)) < 1e-9
        r = {m: runs[0] for m, runs in simulate(sc, CFG, ["dead-reckoning", "ipec"])[0].items()}
        # seen: dead reckoning 14.6, 29.7, 44.7 deg (33 bumps a lap); ipec 0.08, 0.18, 0.27 deg, 0.4-1.2 cm
        assert 13.5 * laps < abs(math.degrees(r["dead-reckoning"].dtheta_rad)) < 16.0 * laps
        assert r["dead-reckoning"].distance_m > 0.5 * laps
        assert abs(math.degrees(r["ipec"].dtheta_rad)) < 0.5 and r["ipec"].distance_m < 0.02


def test_simulate_can_make_the_true_link_longer_and_the_joint_noisy(capsys):
    # the shipped scenarios take the true geometry as the nominal and the joint as noiseless; these
    # flags measure what that costs (docs/estimator.md, Sensitivity: 1.62 cm / 0.387 deg for 1 mm)
    assert main(["simulate", "--scenario", "paper-square", "--estimator", "ipec", "--link-error-m", "0.001"]) == 0
    out = capsys.readouterr().out
    assert "true link 0.501 m (the estimator's 0.5 m), joint noise 0 rad" in out
    heading = float(re.search(r"^ipec .* ([-\d.]+) deg", out, re.M).group(1))
    assert 0.3 < heading < 0.5
    sc = load_scenario("paper-square", CFG)
    noisy = imperfect(sc, None, 0.002)
    assert (noisy.joint.noise_rad, noisy.hitch) == (0.002, sc.hitch)
    assert imperfect(sc, None, None) is sc
    with pytest.raises(ConfigError, match=r"^--link-error-m: the true link would be -0.1 m"):
        imperfect(sc, -0.6, None)
    with pytest.raises(ConfigError, match=r"^--joint-noise-rad: -1 is not in"):
        imperfect(sc, None, -1.0)


def test_simulate_says_how_far_the_true_hitch_angle_swung_and_warns_past_a_right_angle(capsys):
    """Review M: the world follows the link past any angle a real trailer reaches (umbmark's turns in
    place take it to 111 deg), and nothing said so."""
    assert main(["simulate", "--scenario", "umbmark", "--estimator", "dead-reckoning"]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert re.fullmatch(r"true hitch angle up to 11\d\.\d deg \(run cw-1\): beyond 90 deg .*", line), line
    assert main(["simulate", "--scenario", "paper-square", "--estimator", "dead-reckoning"]) == 0
    last = capsys.readouterr().out.splitlines()[-1]  # no warning below a right angle; its corners swing it
    swing = re.fullmatch(r"true hitch angle up to (\d+\.\d) deg \(run run0\)", last)  # well over 10 deg
    assert swing and 10.0 < float(swing[1]) < 90.0, last


def test_simulate_can_mount_the_true_hitch_encoder_off_its_zero(capsys):
    """The encoder's zero is the reference of every heading the kinematics give: a bias of one code
    turns the trailer by bias x distance / L and costs far more than a code of noise (docs/estimator.md)."""
    assert main(["simulate", "--scenario", "random-50m", "--estimator", "ipec", "--joint-bias-rad", "0.0017"]) == 0
    out = capsys.readouterr().out
    assert "joint noise 0 rad, joint bias 0.0017 rad" in out
    final_m = float(re.search(r"^ipec .* ([-\d.]+) cm .* deg", out, re.M).group(1)) / 100
    assert final_m > 0.5  # 1.8 m on 2026-12-18, where the exact zero gives 3.6 cm
    sc = load_scenario("paper-square", CFG)
    assert imperfect(sc, None, None, -0.001).joint.bias_rad == -0.001
    with pytest.raises(ConfigError, match=r"^--joint-bias-rad: 0.2 is not in \[-0.1, 0.1\]"):
        imperfect(sc, None, None, 0.2)


def test_rectangle_return_errors(results):
    runs = results("rectangle-7x4")
    assert len(runs["ipec"]) == 20
    assert max(r.distance_m for r in runs["ipec"]) < 0.03  # target 2 cm
    avg = {m: sum(abs(r.dtheta_rad) for r in rs) / len(rs) for m, rs in runs.items()}
    assert avg["ipec"] < math.radians(0.2)  # target 0.1 deg
    assert avg["dead-reckoning"] > 20 * avg["ipec"]  # the paper's "more than 20-fold"
    assert avg["ipec"] <= avg["ipec-1994"]
    assert max(r.distance_m for r in runs["ipec"]) <= max(r.distance_m for r in runs["ipec-1994"])


def test_umbmark(results):
    runs = results("umbmark")

    def emax(rs):
        cw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in rs if r.sense == "cw"]
        ccw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in rs if r.sense == "ccw"]
        return metrics.umbmark_emax_syst(cw, ccw)

    e = {m: emax(rs) for m, rs in runs.items()}
    assert e["dead-reckoning"] > 20 * e["ipec"]
    assert e["ipec"] <= e["ipec-1994"]


def test_random_50m_with_bumps_on_all_four_wheels(results):
    r = {m: runs[0] for m, runs in results("random-50m").items()}
    dr, old, new = r["dead-reckoning"], r["ipec-1994"], r["ipec"]
    assert dr.rms_m > 10 * new.rms_m
    assert abs(dr.dtheta_rad) > 20 * abs(new.dtheta_rad)
    # ipec-1994 with its link held ends nearer than ipec here (2.65 cm against 3.95 cm; before the link
    # was held 64.1 cm), so the final position is no longer compared. The RMS is a tie since the
    # calibration regresses on the wheels' difference (review V: 1.78 against 1.77 cm, where it was 1.62;
    # one of 90 bump episodes fewer; seeds 1-8 moved by 0.15 cm at most): compared within 2 %. The
    # heading (0.011 against 0.189 deg) is compared as it is
    assert new.rms_m <= 1.02 * old.rms_m
    assert abs(new.dtheta_rad) <= abs(old.dtheta_rad)


def test_ipec_learns_the_robots_systematic_errors_on_umbmark():
    # UMBmark's robot: E_d = 1.01 (D_R / D_L, mean kept), E_b = 1.02. The wheel difference then reads
    # alpha = -(E_d - 1/E_d)/2 = -0.00995 per metre driven and beta = E_b - 1 = 0.02 per b*dtheta
    from ipecd.core import make_estimator
    from ipecd.world import WorldSim

    scenario = load_scenario("umbmark", CFG)
    data = list(WorldSim(scenario, CFG, run=0))
    est = make_estimator(CFG, "ipec", start=data[0][1].robot)
    for sample, _ in data:
        est.step(sample)
    alpha, beta = est.learned_systematic
    assert alpha == pytest.approx(-(1.01 - 1 / 1.01) / 2, abs=5e-4)
    assert beta == pytest.approx(0.02, abs=2e-3)
