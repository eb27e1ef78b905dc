"""`ipecd demo`: the whole system in one process, no CAN hardware, no vcan, no network.

The virtual trailer (ipecd.emulator) is the SYNC master on python-can's in-process `virtual` bus
and runs the scenario `--speed` times faster than real time, its frames stamped in world time; the
daemon (ipecd.daemon, following that SYNC) estimates and publishes on a Zenoh session with multicast
scouting off; an echo subscriber on the same session prints the poses with the ground truth beside
them. At the end the same frames go through dead reckoning alone, and the final errors are compared.
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import threading
import time
from contextlib import ExitStack
from typing import Any

from ipecd.cli import common
from ipecd.errors import IpecdError

DEMO_CHANNEL = "ipecd-demo"
LINES_PER_WORLD_S = 1.0


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "demo", help="virtual trailer + daemon + echo in one process: start here",
        description="Run the virtual trailer, the daemon and a pose subscriber together in this process "
        "(python-can virtual bus, in-process Zenoh), print the estimated poses beside the ground truth, "
        "and end with the accuracy of IPEC against dead reckoning on the same frames. Ctrl-C ends the drive "
        "early: the accuracy of what was driven, then exit status 130, as every command that runs to an end "
        "does on SIGINT (the daemon, echo and emulate run until stopped, and stop on SIGINT as on SIGTERM, "
        "with 0).")
    common.add_config_option(parser)
    parser.add_argument("--scenario", default="paper-square", metavar="NAME|FILE.yaml",
                        help="a shipped scenario (config/scenarios) or a scenario file (default: paper-square)")
    parser.add_argument("--speed", type=float, default=3.0, metavar="X",
                        help="run the world X times faster than real time (default 3: paper-square in ~13 s)")
    parser.add_argument("--estimator", choices=common.METHODS, default=common.UNSET,
                        help="estimation method (default: ipec)")
    return parser


class _Frames:
    """A python-can listener keeping every frame the emulator sent, for the dead-reckoning rerun."""

    def __init__(self) -> None:
        self.messages: list[Any] = []

    def on_message_received(self, msg: Any) -> None:
        self.messages.append(msg)


def _error(pose: dict[str, Any], truth: Any) -> tuple[float, float]:
    r = pose["robot"]
    d_theta = math.remainder(r["theta"] - truth.robot.theta, math.tau)
    return math.hypot(r["x"] - truth.robot.x, r["y"] - truth.robot.y), abs(d_theta)


def _line(p: dict[str, Any], truth: Any, period_s: float) -> str:
    r = p["robot"]
    pos_err, head_err = _error(p, truth)
    return (f"t {p['seq'] * period_s:6.2f} s  {p['method']:>14} x {r['x']:7.3f} y {r['y']:7.3f} "
            f"th {math.degrees(r['theta']):7.1f}°  | truth x {truth.robot.x:7.3f} y {truth.robot.y:7.3f} "
            f"th {math.degrees(truth.robot.theta):7.1f}°  | error {pos_err * 1000:6.1f} mm "
            f"{math.degrees(head_err):5.2f}°")


def _demo_config(args: argparse.Namespace) -> tuple[Any, Any]:
    """The daemon's configuration and the scenario: the daemon samples at the scenario's rate, if it
    sets one, since the emulator steps the world by that period and the frames are stamped by it."""
    from ipecd import config
    from ipecd.world import load_scenario

    base = common.load_config(args)
    scenario = load_scenario(args.scenario, base)
    data = config.to_mapping(base)
    data["can"].update(interface="virtual", channel=DEMO_CHANNEL)
    data["sync"].update(produce=False, timer="daemon")  # the emulator is the SYNC master: faster than real time
    if scenario.rate_hz is not None:
        data["sync"]["rate_hz"] = scenario.rate_hz
        # the file's stale_after_s was meant for its own rate: at least what the scenario's rate needs
        least = config.least_stale_after_s(config.build(config.Sync, data["sync"], "sync"))
        data["sync"]["stale_after_s"] = max(data["sync"]["stale_after_s"], least)
    data["zenoh"].update(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"], multicast_scouting=False,
                         config_file=None)
    data["state_file"], data["resume"] = None, False
    return config.from_mapping(data), scenario


class _WorldClock:
    """Stamps frames in world time: the world runs `--speed` times faster than the wall clock, and a
    busy host delays frames, so wall-clock stamps would hand the estimators a wrong, jittery dt. The
    n-th SYNC is stamped n periods after the first; every other frame with its SYNC's stamp."""

    def __init__(self, codec: Any, period_s: float) -> None:
        self._codec = codec
        self._period_s = period_s
        self._sync_id = codec.layouts["sync"].frame_id
        self._n = -1
        self._counter: int | None = None
        self._stamp = 0.0

    def stamp(self, msg: Any) -> float:
        if msg.arbitration_id == self._sync_id and not msg.is_error_frame:
            try:
                counter = self._codec.decode(msg).counter
            except IpecdError:
                return self._stamp
            step = 1 if self._counter is None else (counter - self._counter) % 256
            if step == 0:  # a repeated SYNC: the sampler ignores it, so does the clock
                return self._stamp
            self._n += step
            self._counter = counter
            self._stamp = self._n * self._period_s
        return self._stamp


class _WorldTimeBus:
    """The daemon's bus in the demo, its frames stamped by a _WorldClock."""

    def __init__(self, bus: Any, clock: _WorldClock) -> None:
        self._bus = bus
        self._clock = clock

    def recv(self, timeout: float) -> Any:
        msg = self._bus.recv(timeout)
        if msg is not None:
            msg.timestamp = self._clock.stamp(msg)
        return msg

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout=timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()


def run(args: argparse.Namespace) -> int:
    import can

    from ipecd import zenoh_io
    from ipecd.bus import ManagedBus, open_bus
    from ipecd.core import make_estimator
    from ipecd.daemon import Daemon
    from ipecd.emulator import Emulator
    from ipecd.errors import ConfigError
    from ipecd.pipeline import Pipeline
    from ipecd.protocol import Codec
    from ipecd.world import WorldSim

    if not (args.speed > 0 and math.isfinite(args.speed)):  # the emulator has no time scale for inf
        raise ConfigError(f"--speed: {args.speed} is not a finite number > 0")
    cfg, scenario = _demo_config(args)
    truths: dict[int, Any] = {}
    poses: queue.Queue[dict[str, Any]] = queue.Queue()
    with ExitStack() as stack:  # what is opened is closed also when the next step fails (a Daemon refusing cfg)
        session = zenoh_io.open_session(cfg.zenoh)
        stack.callback(session.close)
        subscription = zenoh_io.subscribe_poses(session, cfg.key_prefix, poses.put)
        stack.callback(subscription.undeclare)
        codec = Codec(cfg.can.ids, cfg.joint.bits)
        emulator_bus = can.Bus(interface="virtual", channel=DEMO_CHANNEL)
        stack.callback(emulator_bus.shutdown)
        frames = _Frames()
        emulator = Emulator(cfg, scenario, emulator_bus, produce_sync=True, speed=args.speed, recorder=frames,
                            truth_sink=lambda t: truths.__setitem__(t.seq, t))
        period_s = emulator.period_s
        bus = ManagedBus(cfg.can, cfg.can.ids,
                         opener=lambda c, ids: _WorldTimeBus(open_bus(c, ids), _WorldClock(codec, period_s)))
        start = next(iter(WorldSim(scenario, cfg)))[1].robot  # the first truth pose, as `ipecd simulate` starts
        # the daemon's link on the demo's session: closing it leaves the session to the demo
        daemon = Daemon(cfg, bus=bus, link_factory=lambda c: zenoh_io.DaemonLink(session, c.key_prefix),
                        estimator_factory=lambda c: make_estimator(c, start=start))
        daemon_thread = threading.Thread(target=daemon.run, name="ipecd-daemon")
        stop = threading.Event()
        emulator_thread = threading.Thread(target=emulator.run, args=(stop,), name="ipecd-emulator")
        every = max(1, round(1.0 / (period_s * LINES_PER_WORLD_S)))
        last: dict[str, Any] | None = None
        interrupted = False  # Ctrl-C: the summary of what was driven, then 130 as replay and simulate
        print(f"ipecd demo: scenario {args.scenario!r} at {args.speed:g}x, estimator {cfg.estimator.method}, "
              f"poses on Zenoh {cfg.key_prefix}/pose (in-process)")
        daemon_thread.start()
        try:
            deadline = time.monotonic() + 10
            while not daemon.ready and time.monotonic() < deadline:
                time.sleep(0.01)
            emulator_thread.start()
            while emulator_thread.is_alive() or not poses.empty():
                try:
                    p = poses.get(timeout=0.5)
                except queue.Empty:
                    if not emulator_thread.is_alive():
                        break
                    continue
                last = p
                if p["seq"] % every == 0 and p["seq"] in truths:
                    print(_line(p, truths[p["seq"]], period_s), flush=True)
        except KeyboardInterrupt:
            interrupted = True
            stop.set()
        finally:
            stop.set()
            if emulator_thread.is_alive():
                emulator_thread.join(5)
            daemon.stop()
            daemon_thread.join(5)
    if last is None or last["seq"] not in truths:
        print("ipecd demo: no pose arrived", file=sys.stderr)
        return 130 if interrupted else 1
    truth = truths[last["seq"]]
    dr = Pipeline.from_config(cfg, make_estimator(cfg, method="dead-reckoning", start=start))
    dr_last = None
    clock = _WorldClock(codec, period_s)
    for msg in frames.messages:
        for est in dr.on_frame(msg, clock.stamp(msg)):
            if est.seq <= last["seq"]:
                dr_last = est
    for est in dr.flush():
        if est.seq <= last["seq"]:
            dr_last = est
    ipec_err = _error(last, truth)
    print(f"\naccuracy after {last['seq'] * period_s:.1f} s of driving "
          f"({daemon.pipeline.sampler.stats.samples} samples, {daemon.poses} poses, "
          f"{daemon.pipeline.sampler.stats.counter_gaps} counter gaps):")
    print(f"  {cfg.estimator.method:>14}: final position error {ipec_err[0] * 1000:7.1f} mm, "
          f"heading error {math.degrees(ipec_err[1]):6.2f}°")
    if dr_last is not None:
        from ipecd import pose

        dr_err = _error(pose.estimate_message(dr_last), truths.get(dr_last.seq, truth))
        print(f"  {'dead-reckoning':>14}: final position error {dr_err[0] * 1000:7.1f} mm, "
              f"heading error {math.degrees(dr_err[1]):6.2f}°")
        if ipec_err[0] > 0 and cfg.estimator.method != "dead-reckoning":
            print(f"  {cfg.estimator.method} is {dr_err[0] / ipec_err[0]:.1f}x more accurate in position")
    return 130 if interrupted else 0
