"""Cost and accuracy of the estimators: CPU microseconds per step, and the comparison table.

    python bench/bench_estimator.py [--repeat N] [--no-accuracy] [--composite]

The step cost is the best of N passes (the least disturbed by the other processes on the machine)
over the samples of random-50m (bumps on all four wheels, so every branch runs), CPU time of this
process divided by the number of samples. Target: one `ipec` step <= 20 us. Then, unless
--no-accuracy, every shipped comparison scenario through every method (docs/estimator.md's table);
--composite adds `ipec-1994` with section 3.4's composite translational correction, which is off in
the daemon (docs/estimator.md says why), as a row of its own.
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="passes per figure, best kept (default: 5)")
    parser.add_argument("--no-accuracy", action="store_true", help="only the step cost")
    parser.add_argument("--composite", action="store_true",
                        help=f"also the accuracy of {COMPOSITE}: ipec-1994 with section 3.4's composite correction")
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
