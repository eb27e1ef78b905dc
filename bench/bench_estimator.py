"""Cost and accuracy of the estimators: CPU microseconds per step, and the comparison table.

    python bench/bench_estimator.py [--repeat N] [--no-accuracy] [--composite]
                                    [--double-faults [--rate HZ] [--observe-counts N]]

The step cost is the best of N passes (the least disturbed by the other processes on the machine)
over the samples of random-50m (bumps on all four wheels, so every branch runs), CPU time of this
process divided by the number of samples. Target: one `ipec` step <= 20 us. Then, unless
--no-accuracy, every shipped comparison scenario through every method (docs/estimator.md's table);
--composite adds `ipec-1994` with section 3.4's composite translational correction, which is off in
the daemon (docs/estimator.md says why), as a row of its own. --double-faults: `ipec`'s final error
after the hitch angle and one robot wheel lost together over a window (DOUBLE_FAULTS; docs/estimator.md,
the faults paragraph, has the same windows measured on the code before), and their sum; --rate and
--observe-counts set the SYNC rate and ipec's OBSERVE_COUNTS of those runs.
"""

from __future__ import annotations

import argparse
import math
import platform
import time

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


def _double_faults(cfg) -> None:
    import dataclasses
    import tempfile
    from pathlib import Path

    import yaml

    from ipecd.core import make_estimator
    from ipecd.core.types import JOINT_SENSOR_FAULT, WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT
    from ipecd.world import WorldSim, load_scenario, metrics

    print(f"\nipec, the hitch angle and one robot wheel lost together, at {cfg.sync.rate_hz:g} Hz: final position / "
          "heading error")
    print(f"  {'case':38s} {'left wheel lost':>22s} {'right wheel lost':>22s}")
    total = 0.0
    with tempfile.TemporaryDirectory() as scratch:
        for name, scenario, offset, (start, stop) in DOUBLE_FAULTS:
            here = dataclasses.replace(cfg, hitch=dataclasses.replace(cfg.hitch, offset_m=offset))
            if isinstance(scenario, dict):
                path = Path(scratch) / "case.yaml"
                path.write_text(yaml.safe_dump({"description": name, "seed": 1, **scenario}))
                scenario = str(path)
            run = list(WorldSim(load_scenario(scenario, here), here))
            line = f"  {name:38s}"
            for bit in (WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT):
                est = make_estimator(here, "ipec", start=run[0][1].robot)
                pairs = []
                for sample, truth in run:
                    if start <= sample.stamp < stop:
                        sample = sample._replace(robot=sample.robot._replace(status=bit),
                                                 joint=sample.joint._replace(status=JOINT_SENSOR_FAULT))
                    pairs.append((est.step(sample), truth))
                err = metrics.final_error(pairs)
                line += f" {err.distance_m * 100:9.2f} cm {math.degrees(err.dtheta_rad):7.2f} deg"
                total += err.distance_m
            print(line)
    print(f"  sum of the {2 * len(DOUBLE_FAULTS)} final position errors: {total * 100:.1f} cm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes per figure, best kept (default: 5)")
    parser.add_argument("--no-accuracy", action="store_true", help="only the step cost")
    parser.add_argument("--composite", action="store_true",
                        help=f"also the accuracy of {COMPOSITE}: ipec-1994 with section 3.4's composite correction")
    parser.add_argument("--double-faults", action="store_true",
                        help="also ipec through the hitch angle and one robot wheel lost together (DOUBLE_FAULTS)")
    parser.add_argument("--rate", type=float, default=None,
                        help="sync.rate_hz of the --double-faults runs (default: the configuration's, 100)")
    parser.add_argument("--observe-counts", type=int, default=None,
                        help="ipec's OBSERVE_COUNTS in the --double-faults runs (default: the estimator's)")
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
    if args.double_faults:
        if args.observe_counts is not None:
            from ipecd.core import ipec

            ipec.OBSERVE_COUNTS = args.observe_counts  # read by each Ipec when it is made
        _double_faults(cfg if args.rate is None else config.from_mapping({"sync": {"rate_hz": args.rate}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
