"""Cost and accuracy of the estimators: CPU microseconds per step, and the comparison table.

    python bench/bench_estimator.py [--repeat N] [--no-accuracy] [--composite]
                                    [--double-faults] [--corners [--offset-m D] [--speeds V,...]]
                                    [--rate HZ] [--observe-counts N]

The step cost is the best of N passes (the least disturbed by the other processes on the machine)
over the samples of random-50m (bumps on all four wheels, so every branch runs), CPU time of this
process divided by the number of samples. Target: one `ipec` step <= 20 us. Then, unless
--no-accuracy, every shipped comparison scenario through every method (docs/estimator.md's table);
--composite adds `ipec-1994` with section 3.4's composite translational correction, which is off in
the daemon (docs/estimator.md says why), as a row of its own. --double-faults: `ipec`'s final error
after the hitch angle and one robot wheel lost together over a window (DOUBLE_FAULTS; docs/estimator.md,
the faults paragraph, has the same windows measured on the code before), and their sum; --rate and
--observe-counts set the SYNC rate and ipec's OBSERVE_COUNTS of those runs. --corners: review AA's
sweep of corners with the same two faults (`_corners` says how its grid is chosen), at --rate, with
hitch.offset_m --offset-m: the summed final position error per lost wheel and the five worst cases.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import time

from ipecd.core.types import WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT

METHODS = ("dead-reckoning", "ipec-1994", "ipec")


def _step_us(cfg, method: str, samples, repeat: int) -> float:
    from ipecd.core import make_estimator

    best = math.inf
    for _ in range(repeat):
        step = make_estimator(cfg, method).step
        t0 = time.process_time()
        for s in samples:
            step(s)
        best = min(best, time.process_time() - t0)
    return best / len(samples) * 1e6


COMPOSITE = "ipec-1994+3.4"  # ipec-1994 with the composite translational correction


def _estimator(cfg, method: str, start):
    from ipecd.core import make_estimator
    from ipecd.core.ipec1994 import Ipec1994

    return Ipec1994(cfg, start, composite=True) if method == COMPOSITE else make_estimator(cfg, method, start=start)


def _accuracy(cfg, composite: bool) -> None:
    from ipecd.cli.simulate import simulate
    from ipecd.world import load_scenario, metrics

    methods = [*METHODS, COMPOSITE] if composite else list(METHODS)
    for name in ("paper-square", "rectangle-7x4", "umbmark", "random-50m"):
        scenario = load_scenario(name, cfg)
        results, _ = simulate(scenario, cfg, methods, factory=_estimator)
        print(f"\n{name} ({len(scenario.runs)} runs)")
        for method, runs in results.items():
            worst = max(r.distance_m for r in runs)
            heading = sum(abs(r.dtheta_rad) for r in runs) / len(runs)
            rms = max(r.rms_m for r in runs)
            line = (f"  {method:15s} worst final {worst * 100:8.2f} cm   mean |heading| "
                    f"{math.degrees(heading):7.3f} deg   worst RMS {rms * 100:8.2f} cm")
            if scenario.report == "umbmark":
                cw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in runs if r.sense == "cw"]
                ccw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in runs if r.sense == "ccw"]
                line += f"   E_max,syst {metrics.umbmark_emax_syst(cw, ccw) * 100:7.2f} cm"
            print(line)


# (name, scenario: shipped or a path/speed spec, hitch offset d, window of both faults in s)
_SLOW = {"cruise_mps": 0.3, "accel_mps2": 0.5, "hold_start_s": 0.2, "hold_end_s": 0.2}
DOUBLE_FAULTS = [
    ("paper-square, corner exit 0.25 s", "paper-square", 0.3, (7.0, 7.25)),
    ("paper-square, corner exit 2 s", "paper-square", 0.3, (7.0, 9.0)),
    ("paper-square, through the corner", "paper-square", 0.3, (5.0, 7.0)),
    ("paper-square, third corner exit 2 s", "paper-square", 0.3, (16.0, 18.0)),
    ("stop and go, 3 x 1 m", {"path": [{"arc": {"radius_m": 3.0, "angle_deg": 10}}] + [{"straight": 1.0}] * 3,
                              "speed": {**_SLOW, "stop_between": True}}, 0.3, (2.5, 30.0)),
    ("90 deg arc of 3 m at 5 cm/s", {"path": [{"straight": 1.0}, {"arc": {"radius_m": 3.0, "angle_deg": 90}},
                                              {"straight": 1.0}], "speed": {**_SLOW, "cruise_mps": 0.05}},
     0.3, (20.2, 115.0)),
    ("reverse, then a turn in place", {"path": [{"straight": 1.0}, {"arc": {"radius_m": 2.0, "angle_deg": 20,
                                                                          "reverse": True}},
                                                {"straight": -0.5}, {"arc": {"radius_m": 0.0, "angle_deg": 45}},
                                                {"straight": 1.0}], "speed": _SLOW}, 0.3, (9.6, 11.5)),
    ("random-50m, 4 s from 12 s", "random-50m", 0.3, (12.0, 16.0)),
    ("random-50m, 4 s from 30 s", "random-50m", 0.3, (30.0, 34.0)),
    ("d = 0.8 m, 1 m corner", {"path": [{"straight": 1.0}, {"arc": {"radius_m": 1.0, "angle_deg": 90}},
                                         {"straight": 1.5}], "speed": {**_SLOW, "cruise_mps": 0.4}}, 0.8,
     (3.1, 3.1 + 1.0 * math.pi / 2 / 0.4 + 2.0)),
    ("d = 0.8 m, 3 m corner", {"path": [{"straight": 1.0}, {"arc": {"radius_m": 3.0, "angle_deg": 90}},
                                         {"straight": 1.5}], "speed": {**_SLOW, "cruise_mps": 0.4}}, 0.8,
     (3.1, 3.1 + 3.0 * math.pi / 2 / 0.4 + 2.0)),
]

WHEEL_BITS = {"left": WHEEL_LEFT_FAULT, "right": WHEEL_RIGHT_FAULT}


def _samples(cfg, scenario) -> list:
    """The (sample, truth) pairs of a shipped scenario, or of a path/speed spec with seed 1."""
    from ipecd.world import WorldSim, load_scenario
    from ipecd.world.scenario import from_mapping

    if isinstance(scenario, dict):
        return list(WorldSim(from_mapping({"seed": 1, **scenario}, cfg), cfg))
    return list(WorldSim(load_scenario(scenario, cfg), cfg))


def _with_offset(cfg, offset_m: float):
    return dataclasses.replace(cfg, hitch=dataclasses.replace(cfg.hitch, offset_m=offset_m))


def _double_fault_error(cfg, run: list, start: float, stop: float, wheel_bit: int):
    """ipec's final error over `run` with the hitch angle and the robot wheel of `wheel_bit` lost in [start, stop)."""
    from ipecd.core import make_estimator
    from ipecd.core.types import JOINT_SENSOR_FAULT
    from ipecd.world import metrics

    est = make_estimator(cfg, "ipec", start=run[0][1].robot)
    pairs = []
    for sample, truth in run:
        if start <= sample.stamp < stop:
            sample = sample._replace(robot=sample.robot._replace(status=wheel_bit),
                                     joint=sample.joint._replace(status=JOINT_SENSOR_FAULT))
        pairs.append((est.step(sample), truth))
    return metrics.final_error(pairs)


def _double_faults(cfg) -> None:
    print(f"\nipec, the hitch angle and one robot wheel lost together, at {cfg.sync.rate_hz:g} Hz: final position / "
          "heading error")
    print(f"  {'case':38s} {'left wheel lost':>22s} {'right wheel lost':>22s}")
    total = 0.0
    for name, scenario, offset, (start, stop) in DOUBLE_FAULTS:
        here = _with_offset(cfg, offset)
        run = _samples(here, scenario)
        line = f"  {name:38s}"
        for bit in WHEEL_BITS.values():
            err = _double_fault_error(here, run, start, stop, bit)
            line += f" {err.distance_m * 100:9.2f} cm {math.degrees(err.dtheta_rad):7.2f} deg"
            total += err.distance_m
        print(line)
    print(f"  sum of the {2 * len(DOUBLE_FAULTS)} final position errors: {total * 100:.1f} cm")


CORNER_RADII_M = (0.0, 0.2, 0.35, 0.53, 0.8, 1.0, 2.0, 5.0)
CORNER_ANGLES_DEG = (45, 90, 180, -45, -90, -180)
CORNER_SPEEDS_MPS = (0.05, 0.2, 0.5, 1.0, 2.0)
NEAR_CIRCLE = (1.0, 1.1, 1.2, 1.33)  # radii added with --offset-m, in units of d^2/k


def _corner_grid(speeds: tuple[float, ...], extra_radii: tuple[float, ...]):
    """(v, R, A) of the sweep. Below 0.1 m/s only R 0, 0.53 and 1 m and no half turns: each run is minutes."""
    for v in speeds:
        for radius in sorted({*CORNER_RADII_M, *extra_radii}):
            for angle in CORNER_ANGLES_DEG:
                if v < 0.1 and (radius not in (0.0, 0.53, 1.0) or abs(angle) == 180):
                    continue
                yield v, radius, angle


def _corners(cfg, speeds: tuple[float, ...], near_circle: bool) -> None:
    """Review AA's corner sweep: straight 1 m, an arc of radius R and angle A, straight 1.5 m, with the
    hitch angle and one robot wheel lost from 0.4 s before the arc to 2 s after its end.

    The grid is review AA's (CORNER_RADII_M x CORNER_ANGLES_DEG x speeds, 204 corners at the default
    speeds). With --offset-m (near_circle) it adds the radii 1, 1.1, 1.2 and 1.33 d^2/k (k half the robot's
    wheelbase): the circle where the observation's two roots meet and the band just outside it, where a
    long hitch offset latches onto the wrong root (R 4.1 to 5 m for d = 0.8 m, 6.5 to 7.1 m for d = 1 m).
    """
    d = cfg.hitch.offset_m
    circle = d * d / (cfg.robot.wheelbase_m / 2)
    extra = tuple(round(f * circle, 2) for f in NEAR_CIRCLE) if near_circle else ()
    print(f"\nipec through corners, the hitch angle and one robot wheel lost, at {cfg.sync.rate_hz:g} Hz, "
          f"d = {d:g} m (d^2/k = {circle:.2f} m): final position error")
    cases = []
    for v, radius, angle in _corner_grid(speeds, extra):
        path = [{"straight": 1.0}, {"arc": {"radius_m": radius, "angle_deg": angle}}, {"straight": 1.5}]
        run = _samples(cfg, {"path": path, "speed": {**_SLOW, "cruise_mps": v}})
        start_heading, end_heading = run[0][1].robot.theta, run[-1][1].robot.theta
        arc_start = next(t.stamp for _, t in run if abs(t.robot.theta - start_heading) > 1e-6)
        arc_end = next(t.stamp for _, t in run if abs(math.remainder(t.robot.theta - end_heading, math.tau)) < 1e-6)
        for wheel, bit in WHEEL_BITS.items():
            cm = _double_fault_error(cfg, run, arc_start - 0.4, arc_end + 2.0, bit).distance_m * 100
            cases.append((cm, v, radius, angle, wheel))
    for wheel in WHEEL_BITS:
        errors = [case[0] for case in cases if case[4] == wheel]
        print(f"  {wheel:5s} wheel lost: {len(errors)} corners, sum {sum(errors):8.1f} cm, "
              f"{sum(cm > 10 for cm in errors)} > 10 cm, {sum(cm > 50 for cm in errors)} > 50 cm")
    print("  five worst:  v m/s   R m   A deg  wheel       cm")
    for cm, v, radius, angle, wheel in sorted(cases, reverse=True)[:5]:
        print(f"             {v:5g} {radius:5g} {angle:7d}  {wheel:5s} {cm:8.1f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes per figure, best kept (default: 5)")
    parser.add_argument("--no-accuracy", action="store_true", help="only the step cost")
    parser.add_argument("--composite", action="store_true",
                        help=f"also the accuracy of {COMPOSITE}: ipec-1994 with section 3.4's composite correction")
    parser.add_argument("--double-faults", action="store_true",
                        help="also ipec through the hitch angle and one robot wheel lost together (DOUBLE_FAULTS)")
    parser.add_argument("--corners", action="store_true",
                        help="also ipec through review AA's sweep of corners with the same two faults lost")
    parser.add_argument("--offset-m", type=float, default=None,
                        help="hitch.offset_m of the --corners runs, whose grid then adds radii near d^2/k "
                             "(default: the configuration's)")
    parser.add_argument("--speeds", type=lambda text: tuple(float(v) for v in text.split(",")),
                        default=CORNER_SPEEDS_MPS, help="cruise speeds of the --corners runs, m/s, comma-separated "
                        f"(default: {','.join(map(str, CORNER_SPEEDS_MPS))})")
    parser.add_argument("--rate", type=float, default=None,
                        help="sync.rate_hz of the --double-faults and --corners runs (default: the configuration's)")
    parser.add_argument("--observe-counts", type=int, default=None,
                        help="ipec's OBSERVE_COUNTS of the --double-faults and --corners runs (default: ipec's)")
    args = parser.parse_args(argv)

    from ipecd import config
    from ipecd.world import WorldSim, load_scenario

    cfg = config.load()
    samples = [s for s, _ in WorldSim(load_scenario("random-50m", cfg), cfg)]
    print(f"python {platform.python_version()} on {platform.machine()}, best of {args.repeat}, CPU time, "
          f"{len(samples)} samples of random-50m")
    for method in METHODS:
        print(f"  {method:15s} {_step_us(cfg, method, samples, args.repeat):6.2f} us per step")
    if not args.no_accuracy:
        _accuracy(cfg, args.composite)
    faulted = cfg if args.rate is None else config.from_mapping({"sync": {"rate_hz": args.rate}})
    if args.observe_counts is not None:
        from ipecd.core import ipec

        ipec.OBSERVE_COUNTS = args.observe_counts  # read by each Ipec when it is made
    if args.double_faults:
        _double_faults(faulted)
    if args.corners:
        _corners(faulted if args.offset_m is None else _with_offset(faulted, args.offset_m), args.speeds,
                 near_circle=args.offset_m is not None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
