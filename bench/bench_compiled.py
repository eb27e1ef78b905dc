"""What a compiled per-sample path would buy: the same modules built with mypyc, measured beside the
interpreted ones.

    python bench/bench_compiled.py [--short]

docs/performance.md finds the 100 Hz CPU target missed by what the machine charges around a sample
(two wake-ups, the SYNC send, the pose put), not by ipecd's own work. This bench measures the one
way out left in the code: it copies the installed ipecd package into a temporary directory, compiles
the pure modules of the per-sample path (COMPILED) with mypyc, and runs the same measurements in two
child processes, one importing the installed package and one the compiled copy:
- one `ipec` and one dead-reckoning step (bench_estimator's loop, warm),
- one sample's work (4 frames, estimate, pose JSON) back to back and paced 1 ms and 10 ms
  (bench_cold's `sample_cost_us`, the cold figure the 100 Hz sample is made of),
- the pose lines of the short replay log, which must be the same bytes in both: otherwise the
  compiled figures are those of another program, and the bench fails.

It is a measurement, not a build option: mypyc's classes differ from CPython's where ipecd relies on
them off the hot path (the exception types' class attributes, for one), so the compiled copy fails
some tests. Needs mypy (it carries mypyc), setuptools and a C compiler; `pip install '.[test]'`
brings the first two.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_cold, bench_replay (python -P drops it)

COMPILED = ("core/types.py", "core/geometry.py", "core/odometry.py", "core/base.py", "core/bump_detector.py",
            "core/ipec.py", "core/ipec1994.py", "core/dead_reckoning.py", "sampler.py", "protocol.py",
            "pipeline.py", "pose.py")  # the per-sample path's pure modules; mypyc needs a subclass's base too


def build(where: Path) -> None:
    """A copy of the installed package, with its data files, and COMPILED built next to their sources."""
    import ipecd
    from ipecd import resources

    package = where / "ipecd"
    shutil.copytree(Path(ipecd.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    data = package / "data"
    if not data.exists():  # an editable checkout: the data is at the top level (ipecd/resources.py)
        data.mkdir()
        shutil.copy(resources.dbc_path(), data)
        shutil.copy(resources.default_config_path(), data)
        shutil.copytree(resources.scenarios_dir(), data / "scenarios")
    # --ignore-missing-imports: pyproject.toml's [tool.mypy], which the copy has not (PyYAML ships no stubs)
    done = subprocess.run([sys.executable, "-m", "mypyc", "--ignore-missing-imports",
                           *(f"ipecd/{m}" for m in COMPILED)], cwd=where, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench_compiled: mypyc failed (it needs mypy, setuptools and a C compiler):\n"
                         f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")


def measure(short: bool) -> dict[str, object]:
    """The figures of the ipecd this process imports (run in a child, once per copy)."""
    import bench_cold
    import bench_estimator
    import bench_replay

    from ipecd import candump_log, config, pose
    from ipecd.core import ipec, make_estimator
    from ipecd.pipeline import Pipeline
    from ipecd.world import WorldSim, load_scenario

    cfg = config.load()
    samples = [s for s, _ in WorldSim(load_scenario("paper-square" if short else "random-50m", cfg), cfg)]
    repeat, paced = (1, 50) if short else (5, 500)
    out: dict[str, object] = {"compiled": ipec.__file__.endswith(".so")}
    for method in ("ipec", "dead-reckoning"):
        out[f"{method} step"] = bench_estimator._step_us(cfg, method, samples, repeat)
    for pace in (0.0, 0.001, 0.01):
        label = "back to back" if not pace else f"paced {pace * 1e3:g} ms"
        out[f"a sample's work, {label}"] = bench_cold.sample_cost_us(pace, paced)
    digest, lines = hashlib.sha256(), 0
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg))
    frames: list[Any] = list(candump_log.frames(bench_replay.make_log(*bench_replay.SHORT)))  # Frame tuples,
    for frame in frames:  # which Pipeline.on_frame takes as it takes a Message
        for est in pipeline.on_frame(frame):
            digest.update(pose.dumps(pose.estimate_message(est)).encode())
            lines += 1
    out["poses"], out["digest"] = lines, digest.hexdigest()
    return out


def child(python_path: str | None, short: bool) -> dict[str, object]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if python_path:
        env["PYTHONPATH"] = python_path
    cmd = [sys.executable, "-P", __file__, "--child", *(["--short"] if short else [])]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench_compiled: the child failed:\n{done.stderr[-3000:]}")
    result: dict[str, object] = json.loads(done.stdout.splitlines()[-1])
    return result


def compare(short: bool) -> tuple[dict[str, object], dict[str, object], float]:
    """(interpreted figures, compiled figures, build seconds); SystemExit if the poses differ."""
    with tempfile.TemporaryDirectory(prefix="ipecd-compiled-") as tmp:
        t0 = time.monotonic()
        build(Path(tmp))
        built_s = time.monotonic() - t0
        interpreted = child(None, short)
        compiled = child(tmp, short)
    if interpreted["compiled"] or not compiled["compiled"]:
        raise SystemExit(f"bench_compiled: the children did not import the copies meant: {interpreted}, {compiled}")
    if (interpreted["poses"], interpreted["digest"]) != (compiled["poses"], compiled["digest"]):
        raise SystemExit(f"bench_compiled: the compiled copy wrote other poses ({compiled['poses']} lines) than "
                         f"the interpreted one ({interpreted['poses']}): its figures would be another program's")
    return interpreted, compiled, built_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="a few samples per figure (CI); the build stays")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.short)))
        return 0
    interpreted, compiled, built_s = compare(args.short)
    print(f"compiled per-sample path: CPython {platform.python_version()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; mypyc build of {len(COMPILED)} modules in {built_s:.0f} s; CPU time, µs")
    print(f"{'figure':34} {'interpreted':>11} {'compiled':>9} {'saved':>7}")
    for key, value in interpreted.items():
        other = compiled[key]
        if isinstance(value, float) and isinstance(other, float):
            print(f"{key:34} {value:11.1f} {other:9.1f} {value - other:7.1f}")
    print(f"pose lines of the short replay log: {interpreted['poses']} in both, the same bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
