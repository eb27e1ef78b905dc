"""Cost of the simulated world: CPU seconds to simulate a 60 s run at 100 Hz, and per shipped scenario.

    python bench/bench_world.py [--repeat N]

Each figure is the best of N runs (the least disturbed by the other processes on the machine), CPU
time of this process. The target: a 60 s run at 100 Hz in well under a second.
"""

from __future__ import annotations

import argparse
import platform
import time


def _best_cpu_s(make, repeat: int) -> tuple[float, int]:
    best, samples = float("inf"), 0
    for _ in range(repeat):
        sim = make()
        t0 = time.process_time()
        samples = sum(1 for _ in sim)
        best = min(best, time.process_time() - t0)
    return best, samples


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure, best kept (default: 3)")
    args = parser.parse_args(argv)

    from ipecd import config
    from ipecd.world import WorldSim, load_scenario
    from ipecd.world.scenario import available, from_mapping

    cfg = config.load()
    print(f"python {platform.python_version()} on {platform.machine()}, best of {args.repeat}, CPU time")
    sixty = from_mapping({"path": [{"straight": 15.0}, {"arc": {"radius_m": 1.0, "angle_deg": 180}},
                                   {"straight": 11.5}],
                          "bumps": {w: [{"per_m": 1.0}] for w in ("robot_left", "robot_right", "trailer_left",
                                                                  "trailer_right")}}, cfg)
    cpu, n = _best_cpu_s(lambda: WorldSim(sixty, cfg), args.repeat)
    print(f"{'60 s run, 100 Hz, random bumps':34s} {n:6d} samples  {cpu:6.3f} s  {cpu / n * 1e6:6.1f} us/sample")
    for name in available():
        sc = load_scenario(name, cfg)
        cpu, n = _best_cpu_s(lambda sc=sc: WorldSim(sc, cfg), args.repeat)
        print(f"{name + ' (run 0)':34s} {n:6d} samples  {cpu:6.3f} s  {cpu / n * 1e6:6.1f} us/sample")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
