"""Replay throughput: `ipecd replay` against the cost of reading the log, and against a naive pipeline.

    python bench/bench_replay.py [--short] [--repeat N]

One seeded emulator log (`random-50m` driven 7 times, 310 620 frames, written by
`ipecd emulate --interface virtual --sync --speed 0 --record`; `--short`: `paper-square` once,
~15 000 frames) is cached under $TMPDIR/ipecd-bench/. Over that same file, in this one run, it
measures frames per CPU-second (CPU time of this process, best of N: the machine is shared, so wall
time says more about the neighbours than about the code) of:

- `LogReader loop`: `for msg in can.LogReader(path): pass`, the cost of reading the file alone;
- `ipecd.candump_log loop`: the same file through ipecd's own candump reader, which `ipecd replay`
  uses for `.log` files (python-can's reader for every other format);
- `ipecd replay`: the function the subcommand runs (`ipecd.cli.replay.replay`: the daemon's
  Pipeline, the estimator, one pose JSON line per sample written to a file);
- `naive`: what a user might write by hand: `db.decode_message` per frame, samples grouped by SYNC
  counter in dicts, then the same estimator and the same JSON lines;

and the stages in between (on ipecd's reader: decode only, + sampler, + estimator), so that the cost of each layer is
the difference of two rows; then `ipecd replay` once as a subprocess, start-up included. (The
estimator's own cost per step is bench/bench_estimator.py's.)

Targets (issue 7): replay >= 0.5 x the LogReader loop, and faster than the naive pipeline.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
FULL = ("random-50m", 7)  # 310 620 frames
SHORT = ("paper-square", 1)
REPLAY_TARGET = 0.5
POSE_WRITERS = ("ipecd replay (+ JSON out)", "naive (cantools, dicts)")  # must write the same poses


def cache_dir() -> Path:
    path = Path(os.environ.get("IPECD_BENCH_CACHE", Path(tempfile.gettempdir()) / "ipecd-bench"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def sources(repo: Path = REPO) -> bytes:
    """Every file a change of which may change the log, with its path: all of ipecd (the world, the
    protocol, the emulator) and config/ (the default configuration, the scenarios)."""
    files = sorted([*(repo / "ipecd").rglob("*.py"), *(p for p in (repo / "config").rglob("*") if p.is_file())])
    return b"".join(str(p.relative_to(repo)).encode() + b"\0" + p.read_bytes() for p in files)


def make_log(scenario: str, repeat: int) -> Path:
    """The emulator's log of `scenario` driven `repeat` times, made once per scenario text and ipecd source."""
    from ipecd import resources

    text = (resources.scenarios_dir() / f"{scenario}.yaml").read_text(encoding="utf-8")
    text += f"\nrepeat: {repeat}\n"
    digest = hashlib.sha256(text.encode() + sources()).hexdigest()[:12]
    log = cache_dir() / f"replay-{scenario}-x{repeat}-{digest}.log"
    if log.exists():
        return log
    scenario_file = cache_dir() / f"replay-{scenario}-x{repeat}-{digest}.yaml"
    scenario_file.write_text(text, encoding="utf-8")
    partial = log.with_suffix(".partial.log")
    done = subprocess.run([sys.executable, "-m", "ipecd", "--log-level", "warning", "emulate", "--interface",
                           "virtual", "--iface", f"bench-replay-{os.getpid()}", "--sync", "--speed", "0",
                           "--record", str(partial), "--scenario", str(scenario_file), "--no-zenoh"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"bench_replay: ipecd emulate failed:\n{done.stderr}")
    partial.rename(log)
    return log


# --- the contenders: each sets up (untimed) and returns a run() that goes through the log -----------

Run = Callable[[], int]  # returns the number of frames it went through


def bare_loop(path: Path, out: Path) -> Run:
    import can

    def run() -> int:
        frames = 0
        for _msg in can.LogReader(str(path)):
            frames += 1
        return frames

    return run


def fast_loop(path: Path, out: Path) -> Run:
    from ipecd import candump_log

    def run() -> int:
        frames = 0
        for _frame in candump_log.frames(path):
            frames += 1
        return frames

    return run


def decode_only(path: Path, out: Path) -> Run:
    from ipecd import candump_log
    from ipecd.protocol import Codec

    decode = Codec().decode

    def run() -> int:
        frames = 0
        for msg in candump_log.frames(path):
            decode(msg)
            frames += 1
        return frames

    return run


def decode_and_sample(path: Path, out: Path) -> Run:
    from ipecd import candump_log
    from ipecd.protocol import Codec, SyncFrame
    from ipecd.sampler import Sampler

    decode: Any = Codec().decode
    sampler = Sampler()

    def run() -> int:
        frames = 0
        for msg in candump_log.frames(path):
            frame = decode(msg)
            if isinstance(frame, SyncFrame):
                sampler.on_sync(frame.counter, msg.timestamp)
            else:
                sampler.on_node(frame, msg.timestamp)
            frames += 1
        return frames

    return run


def pipeline_only(path: Path, out: Path) -> Run:
    from ipecd import candump_log, config
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    cfg = config.load()
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg), own_sync=False)  # as ipecd/cli/replay.py builds it

    def run() -> int:
        frames = 0
        for msg in candump_log.frames(path):
            pipeline.on_frame(msg)
            frames += 1
        pipeline.flush()
        return frames

    return run


def ipecd_replay(path: Path, out: Path) -> Run:
    """Exactly what `ipecd replay LOG --output FILE` runs after parsing its arguments (its Pipeline built
    as the command builds it, from the configuration); in this process, its start-up excluded."""
    from ipecd import config
    from ipecd.cli.replay import Log, replay
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    cfg = config.load()
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg), own_sync=False)  # as ipecd/cli/replay.py builds it

    def run() -> int:
        log = Log(str(path))  # a candump .log: ipecd.candump_log, as the command reads it
        with out.open("w", encoding="utf-8") as sink:
            frames, _poses = replay(log.frames, pipeline, sink)
        log.close()
        return frames

    return run


def naive(path: Path, out: Path) -> Run:
    """A hand-written pipeline: cantools per frame, dicts per sample, the same estimator and JSON."""
    import can
    import cantools

    from ipecd import config, pose, resources
    from ipecd.core import make_estimator
    from ipecd.core.types import JointReading, Sample, WheelReading

    cfg = config.load()
    db: Any = cantools.database.load_file(str(resources.dbc_path()))
    estimator: Any = make_estimator(cfg)
    names = {m.frame_id: m.name for m in db.messages}

    def wheels(d: dict[str, Any]) -> WheelReading:
        return WheelReading(d["left_ticks"], d["right_ticks"],
                            d["left_fault"] | d["right_fault"] << 1 | d["restarted"] << 7)

    def run() -> int:
        open_samples: dict[int, dict[str, Any]] = {}
        seq, last_counter = -1, None
        frames = 0
        with out.open("w", encoding="utf-8") as sink:
            for msg in can.LogReader(str(path)):
                frames += 1
                signals: dict[str, Any] = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
                name = names[msg.arbitration_id]
                if name == "SYNC":
                    counter = signals["counter"]
                    seq = counter if last_counter is None else seq + (counter - last_counter) % 256
                    last_counter = counter
                    open_samples[counter] = {"seq": seq, "stamp": msg.timestamp}
                    continue
                sample = open_samples.get(signals["sync_counter"])
                if sample is None:
                    continue
                sample[name] = signals
                if len(sample) < 5:
                    continue
                del open_samples[signals["sync_counter"]]
                j = sample["JOINT_ANGLE"]
                joint = JointReading(j["angle_raw"], j["sensor_fault"] | j["restarted"] << 7)
                est = estimator.step(Sample(sample["seq"], sample["stamp"], wheels(sample["ROBOT_WHEELS"]),
                                            wheels(sample["TRAILER_WHEELS"]), joint))
                sink.write(json.dumps(pose.estimate_message(est)) + "\n")
        return frames

    return run


CONTENDERS: list[tuple[str, Callable[[Path, Path], Run]]] = [
    ("LogReader loop", bare_loop),
    ("ipecd.candump_log loop", fast_loop),
    ("  + Codec.decode", decode_only),
    ("  + Sampler", decode_and_sample),
    ("  + estimator (Pipeline)", pipeline_only),
    ("ipecd replay (+ JSON out)", ipecd_replay),
    ("naive (cantools, dicts)", naive),
]


def measure(make: Callable[[Path, Path], Run], path: Path, out: Path) -> tuple[int, float, float]:
    """(frames, CPU s, wall s) of one pass, set-up (DBC, estimator) excluded."""
    run = make(path, out)
    c0, w0 = time.process_time(), time.perf_counter()
    frames = run()
    return frames, time.process_time() - c0, time.perf_counter() - w0


def contest(path: Path, rounds: int) -> tuple[dict[str, tuple[int, float, float]], int]:
    """Every contender over the log, interleaved, best of `rounds` by CPU time: (label -> (frames, CPU s,
    wall s), poses written). Checked, so that no caller can print a figure the checks would refuse: every
    contender saw every frame, and `ipecd replay` and the naive pipeline wrote the same poses (a pipeline
    that rejected frames would go through them all, and faster: the poses tell)."""
    best: dict[str, tuple[int, float, float]] = {}
    poses: dict[str, list[Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "poses.jsonl"
        for _ in range(rounds):
            for label, fn in CONTENDERS:  # interleaved: a busy spell of the machine hits all alike
                result = measure(fn, path, out)
                if label not in best or result[1] < best[label][1]:
                    best[label] = result
                if label in POSE_WRITERS and label not in poses:
                    poses[label] = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    ours, theirs = (poses[label] for label in POSE_WRITERS)
    if not ours or ours != theirs:
        raise RuntimeError(f"ipecd replay wrote {len(ours)} poses, the naive pipeline {len(theirs)}, "
                           f"{'not the same' if len(ours) == len(theirs) else 'not as many'}")
    frames = best["LogReader loop"][0]
    for label, (n, _cpu, _wall) in best.items():
        if n != frames:
            raise RuntimeError(f"{label} saw {n} frames, the log has {frames}")
    return best, len(ours)


def replay_subprocess(path: Path, out: Path) -> tuple[float, float]:
    """`ipecd replay` as a user runs it: (CPU s of the child, wall s), start-up included."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ipecd", "replay", str(path), "--output", str(out)],
                   check=True, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - w0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="a ~15 000-frame log, one round (CI)")
    parser.add_argument("--repeat", type=int, help="rounds, best kept (default 3, 1 with --short)")
    args = parser.parse_args(argv)
    scenario, repeat = SHORT if args.short else FULL
    rounds = args.repeat or (1 if args.short else 3)

    path = make_log(scenario, repeat)
    best, poses = contest(path, rounds)
    with tempfile.TemporaryDirectory() as tmp:
        child_cpu, child_wall = replay_subprocess(path, Path(tmp) / "poses.jsonl")

    frames = best["LogReader loop"][0]
    base = frames / best["LogReader loop"][1]
    print(f"replay throughput: {path.name}, {frames} frames, {scenario} x{repeat}; "
          f"CPython {platform.python_version()}, {os.cpu_count()} cores, best of {rounds} (CPU time)")
    print(f"{'pipeline':<28} {'CPU s':>7} {'wall s':>7} {'frames/CPU-s':>13} {'us/frame':>9} {'x LogReader':>12}")
    for label, (n, cpu, wall) in best.items():
        note = "  (in-process, start-up excluded)" if label == "ipecd replay (+ JSON out)" else ""
        print(f"{label:<28} {cpu:7.2f} {wall:7.2f} {n / cpu:13,.0f} {1e6 * cpu / n:9.2f} {n / cpu / base:12.2f}"
              + note)
    print(f"{'ipecd replay (subprocess)':<28} {child_cpu:7.2f} {child_wall:7.2f} {frames / child_cpu:13,.0f} "
          f"{1e6 * child_cpu / frames:9.2f} {frames / child_cpu / base:12.2f}  (start-up included)")
    replay_rate = frames / best["ipecd replay (+ JSON out)"][1]
    naive_rate = frames / best["naive (cantools, dicts)"][1]
    ratio = replay_rate / base
    print(f"ratios: replay / LogReader {ratio:.3f} (target >= {REPLAY_TARGET}: "
          f"{'met' if ratio >= REPLAY_TARGET else 'NOT met'}); replay / naive {replay_rate / naive_rate:.2f} "
          f"(target > 1: {'met' if replay_rate > naive_rate else 'NOT met'}), both writing the same {poses} poses")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
