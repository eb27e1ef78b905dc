"""The virtual trailer: the simulated world speaking protocol v1 on a CAN bus, as the firmware would.

Three encoder nodes (robot wheels, trailer wheels, hitch angle) answer every SYNC with the counts they
latched at it. The world advances one sample period per SYNC counter step, never by the wall clock,
so a run is the same whatever the timing; with `produce_sync` the emulator is also the SYNC master.

Two layers: `ipecd.emulated_nodes.NodeFirmware` is pure (a sample in, the frames of that SYNC out,
with the scenario's faults applied from seeded random streams), and `Emulator` here is the shell
that paces those frames on a bus, records them and hands each sample's ground truth to a sink. With
speed 0 nothing waits and the recorded timestamps are synthetic (world time plus the answer delays),
so a log is byte-identical for a seed and looks like a real bus at `rate_hz`.
"""

from __future__ import annotations

import heapq
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ipecd.core.geometry import wrap_angle
from ipecd.core.types import Pose2D, Sample, Truth
from ipecd.emulated_nodes import NodeFirmware
from ipecd.errors import ConfigError
from ipecd.pipeline import EXTENDED_KEY, frame_id_name
from ipecd.sync_counter import COUNTER_MODULUS, JUMP, SyncCounter

# python-can interfaces that carry a frame with is_error_frame=True to the other readers (docs/emulator.md)
ERROR_FRAME_INTERFACES = frozenset({"socketcan", "virtual", "udp_multicast"})
SEND_TIMEOUT_S = 0.001
RECV_ERROR_BACKOFF_S = 0.05  # a failing receive (link down) is retried this often
SEND_ATTEMPTS = 3
IDLE_RECV_S = 0.05
MIN_SLEEP_S = 150e-6  # a thread wakes up later than this anyway: shorter waits are not slept


def _compose(base: Pose2D, rel: Pose2D) -> Pose2D:
    """`rel` (seen from `base`) in `base`'s frame; theta in (-pi, pi], as every published heading."""
    c, s = math.cos(base.theta), math.sin(base.theta)
    return Pose2D(base.x + c * rel.x - s * rel.y, base.y + s * rel.x + c * rel.y, wrap_angle(base.theta + rel.theta))


def _relative(origin: Pose2D, pose: Pose2D) -> Pose2D:
    """`pose` seen from `origin`: the inverse of `_compose`."""
    c, s = math.cos(origin.theta), math.sin(origin.theta)
    dx, dy = pose.x - origin.x, pose.y - origin.y
    return Pose2D(c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose.theta - origin.theta))


class LoopedWorld:
    """The scenario's world, started again at its end when `loop` is set, as a robot driving the path
    again from where it stopped: the counters go on from what the wheels rolled (as in one long run),
    truth poses continue from the last pose, the trailer starts the new lap at the hitch angle it
    ended the last one with, and each lap has bumps and joint noise of its own.

    `make_sim(hitch_rad, follows)` makes one lap's world (a `WorldSim`) whose trailer starts at that
    hitch angle and which continues the lap `follows`; (None, None): the scenario's own start."""

    def __init__(self, make_sim: Callable[[float | None, Any], Any], loop: bool) -> None:
        self._make_sim = make_sim
        self.loop = loop
        self.loops = 0
        self._sim = make_sim(None, None)
        self.dt: float = self._sim.dt
        self._base: tuple[Pose2D, Pose2D] | None = None  # (end pose of the last loop, start pose of this one)
        self._last: tuple[Sample, Truth] | None = None

    def step(self) -> tuple[Sample, Truth] | None:
        item = self._sim.step()
        if item is None:
            if not self.loop or self._last is None:
                return None
            self._sim = self._make_sim(self._last[1].phi, self._sim)
            item = self._sim.step()
            if item is None:
                return None
            self.loops += 1
            self._base = (self._last[1].robot, item[1].robot)
        sample, truth = item
        if self._base is not None:
            end, start = self._base
            truth = truth._replace(robot=_compose(end, _relative(start, truth.robot)),
                                   trailer=_compose(end, _relative(start, truth.trailer)))
        self._last = (sample, truth)
        return sample, truth

    @property
    def last(self) -> tuple[Sample, Truth] | None:
        return self._last


@dataclass
class EmulatorSummary:
    """What a run did: world steps, SYNCs answered, frames sent by ID, faults injected by name."""

    steps: int = 0
    syncs: int = 0
    frames_by_id: dict[str, int] = field(default_factory=dict)
    frames_by_kind: dict[str, int] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=dict)
    send_retries: int = 0
    send_failures: int = 0
    send_failures_by_kind: dict[str, int] = field(default_factory=dict)  # the frames never sent, by kind
    receive_errors: int = 0  # recv raised (link down): waited out, as a node does
    truths: int = 0
    loops: int = 0
    world_time_s: float = 0.0
    ended: str = "stopped"  # "scenario_end", "stopped", or "error": the recorder or the truth sink raised

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class Emulator:
    """The three encoder nodes of `scenario` on `bus` (a python-can bus).

    speed: world seconds per wall second when producing SYNC, finite; 0 = as fast as the bus takes it,
    with synthetic timestamps. recorder: a python-can Listener (e.g. `can.Logger`) that sees every frame
    sent, and in follow mode every SYNC received. truth_sink: called with each world step's `Truth`,
    whose seq is the sample number the daemon's sampler gives that SYNC and whose stamp is that SYNC's
    time (as the pose's): the stamp it was sent with, or received with when following."""

    def __init__(self, cfg: Any, scenario: Any, bus: Any, *, run: int = 0, produce_sync: bool = False,
                 speed: float = 1.0, recorder: Any = None, truth_sink: Callable[[Truth], None] | None = None,
                 loop: bool = False, codec: Any = None, interface: str | None = None) -> None:
        from ipecd.protocol import Codec
        from ipecd.world import WorldSim

        if not (math.isfinite(speed) and speed >= 0):  # nan compares False with everything: it sent nothing
            raise ValueError(f"speed: {speed} is not a finite number >= 0")
        if not produce_sync and scenario.rate_hz not in (None, cfg.sync.rate_hz):
            # each SYNC moves the world one scenario period, and they come at sync.rate_hz: the robot
            # would drive at the wrong real speed
            raise ConfigError(f"scenario {scenario.name}: rate_hz {scenario.rate_hz:g} Hz is not sync.rate_hz "
                              f"{cfg.sync.rate_hz:g} Hz, the rate of the SYNC the emulator follows; set one "
                              "rate in both, or make the emulator the SYNC master")
        self.cfg = cfg
        self.bus = bus
        # every recorded frame names the configured channel: a log writer names a frame without one
        # after its own default (candump's vcan0), and a received frame after its sender's bus
        self.channel = cfg.can.channel
        self.produce_sync = produce_sync
        self.speed = speed
        self.recorder = recorder
        self.truth_sink = truth_sink
        self.codec = codec or Codec(cfg.can.ids, joint_bits=cfg.joint.bits)
        self.world = LoopedWorld(
            lambda hitch_rad, follows: WorldSim(scenario, cfg, run=run, hitch_rad=hitch_rad, follows=follows), loop)
        self.period_s = self.world.dt
        interface = interface or cfg.can.interface
        self.firmware = NodeFirmware(self.codec, scenario.faults, joint_bits=cfg.joint.bits,
                                     period_s=self.period_s, seed_text=f"{scenario.seed}:{run}", ids=cfg.can.ids,
                                     error_frames=interface in ERROR_FRAME_INTERFACES)
        self.summary = EmulatorSummary()
        self._pending: list[tuple[float, int, str, Any]] = []  # (due, order, kind, msg)
        self._order = 0
        self._node_due: dict[str, float] = {}
        self._sync_counter = SyncCounter(self.period_s)  # the follower's SYNCs, read as the sampler reads them
        self._seq = -1
        self._unstamped: deque[Truth] = deque()  # the truths of world steps whose SYNC has no time yet

    # -- the world side ------------------------------------------------------------------------------

    def _advance(self, steps: int) -> tuple[Sample, Truth] | None:
        """Step the world `steps` periods; the last step's (sample, truth), None at the scenario's end.
        Each step's truth waits in `_unstamped` for the time of its SYNC (`_emit_truth`)."""
        item = None
        for _ in range(steps):
            item = self.world.step()
            if item is None:
                self.summary.ended = "scenario_end"
                return None
            self._seq += 1
            self.summary.steps += 1
            self.summary.world_time_s = (self.summary.steps - 1) * self.period_s
            self._unstamped.append(item[1]._replace(seq=self._seq))
        return item

    def _emit_truth(self, stamp: float) -> None:
        """The oldest waiting truth, stamped with the time of its SYNC, to the sink: to the microsecond, what
        a CAN timestamp and a candump log keep, so that its pose in a replay of the --record log has this
        very stamp (0.35, not 0.35000000000000003 from 35 x 0.01)."""
        truth = self._unstamped.popleft()._replace(stamp=round(stamp, 6))
        if self.truth_sink is not None:
            self.truth_sink(truth)
            self.summary.truths += 1

    def _plan(self, due0: float, sample: Sample, counter: int) -> None:
        """The nodes latched `sample` at the SYNC `counter` sent or received at `due0`: queue their answers."""
        self.summary.syncs += 1
        for p in self.firmware.answer(self.summary.world_time_s, sample, counter):
            # a node answers its SYNCs in order, even when two SYNCs reach it close together
            due = max(due0 + p.offset_s / self._time_scale(), self._node_due.get(p.kind, -math.inf))
            self._node_due[p.kind] = due
            self._push(due, p.kind, p.msg)

    def _push(self, due: float, kind: str, msg: Any) -> None:
        heapq.heappush(self._pending, (due, self._order, kind, msg))
        self._order += 1

    def _time_scale(self) -> float:
        return self.speed if self.produce_sync and self.speed > 0 else 1.0

    # -- the bus side --------------------------------------------------------------------------------

    def _send(self, kind: str, msg: Any, stamp: float, stop: threading.Event) -> None:
        import can

        msg.timestamp = stamp
        msg.is_rx = False
        msg.channel = self.channel
        attempts = 0
        while True:
            try:
                self.bus.send(msg, timeout=SEND_TIMEOUT_S)
                break
            except can.CanError:  # a full virtual queue, ENOBUFS: the bus is busy for a moment
                attempts += 1
                self.summary.send_retries += 1
                if stop.is_set() or (attempts >= SEND_ATTEMPTS and self.speed > 0):
                    self.summary.send_failures += 1
                    failed = self.summary.send_failures_by_kind
                    failed[kind] = failed.get(kind, 0) + 1
                    return
                time.sleep(SEND_TIMEOUT_S)
        self.summary.frames_by_kind[kind] = self.summary.frames_by_kind.get(kind, 0) + 1
        # keyed as the daemon's status keys them (a 29-bit ID apart from the 11-bit one): the two reconcile
        key = "error" if msg.is_error_frame else frame_id_name(
            msg.arbitration_id | EXTENDED_KEY if msg.is_extended_id else msg.arbitration_id)
        self.summary.frames_by_id[key] = self.summary.frames_by_id.get(key, 0) + 1
        if self.recorder is not None:
            self.recorder.on_message_received(msg)

    def _send_due(self, until: float, stop: threading.Event, synthetic: bool) -> None:
        """Send every pending frame due before `until` (in the run's clock), waiting for each if real.
        A SYNC's truth goes out with the SYNC's stamp, also when the SYNC is lost (msg None)."""
        while self._pending and self._pending[0][0] < until:
            due, _, kind, msg = heapq.heappop(self._pending)
            if synthetic:
                stamp = due
            else:
                wait = due - time.monotonic()
                if wait > MIN_SLEEP_S and not stop.is_set():
                    stop.wait(wait)  # stopping sends what is pending at once
                stamp = time.time()
            if msg is not None:
                self._send(kind, msg, stamp, stop)
            if kind == "sync":
                self._emit_truth(stamp)

    def run(self, stop: threading.Event) -> EmulatorSummary:
        """Answer (and with `produce_sync` send) SYNCs until the scenario ends or `stop` is set."""
        try:
            if self.produce_sync:
                self._run_master(stop)
            else:
                self._run_follower(stop)
        except Exception:
            self.summary.ended = "error"
            raise
        finally:
            self.summary.faults = dict(sorted(self.firmware.injected.items()))
            self.summary.loops = self.world.loops
        return self.summary

    def _run_master(self, stop: threading.Event) -> None:
        synthetic = self.speed == 0
        start = 0.0 if synthetic else time.monotonic()
        wall_period_s = self.period_s / (self.speed or 1.0)
        k = 0
        while not stop.is_set():
            item = self._advance(1)
            if item is None:
                break
            sample, _ = item
            due0 = start + k * wall_period_s
            counter = k % COUNTER_MODULUS
            if self.firmware.sync_lost():
                self._push(due0, "sync", None)  # not sent: its truth still has the time it was due
            else:
                self._push(due0, "sync", self.codec.encode_sync(counter))
                self._plan(due0, sample, counter)
            for p in self.firmware.extras():
                self._push(due0 + p.offset_s / (self.speed or 1.0), p.kind, p.msg)
            k += 1
            if not stop.is_set():
                self._send_due(start + k * wall_period_s, stop, synthetic)
        self._send_due(math.inf, stop, synthetic)

    def _run_follower(self, stop: threading.Event) -> None:
        import can

        from ipecd.errors import ProtocolError
        from ipecd.protocol import SyncFrame

        while not stop.is_set():
            timeout = IDLE_RECV_S
            if self._pending:
                timeout = min(timeout, max(0.0, self._pending[0][0] - time.monotonic()))
            try:
                msg = self.bus.recv(timeout)
            except can.CanError:  # ENETDOWN while the link is down: a real node waits for the bus too
                self.summary.receive_errors += 1
                stop.wait(RECV_ERROR_BACKOFF_S)
                continue
            now = time.monotonic()
            if msg is not None and not msg.is_error_frame and msg.arbitration_id == self.cfg.can.ids.sync:
                try:
                    frame = self.codec.decode(msg)
                except ProtocolError:
                    frame = None
                if isinstance(frame, SyncFrame):
                    if self.recorder is not None:
                        msg.channel = self.channel
                        self.recorder.on_message_received(msg)
                    if not self._on_sync(frame.counter, now, msg.timestamp):
                        break
            self._send_due(time.monotonic(), stop, synthetic=False)
        self._send_due(math.inf, stop, synthetic=False)

    def _on_sync(self, counter: int, now: float, stamp: float) -> bool:
        """One received SYNC (at `now` on the monotonic clock, `stamp` its bus time): step the world,
        plan the answers; False at the scenario's end."""
        if self._sync_counter.last is None:
            self._seq = counter - 1  # the sampler numbers the first sample by the first counter it sees
        steps = self._sync_counter.step(counter, stamp)  # how far the world moves: as the sampler numbers samples
        if steps == JUMP:
            steps = 1
        if steps == 0:  # a repeated SYNC: the nodes latch again and answer again
            item = self.world.last
        else:
            item = self._advance(steps)
        # the last step is this SYNC's; those before it, of SYNCs lost on the way, a period apart before it
        for i in range(len(self._unstamped)):
            self._emit_truth(stamp - (steps - 1 - i) * self.period_s)
        if item is None:
            return False
        if not self.firmware.sync_lost():
            self._plan(now, item[0], counter)
        for p in self.firmware.extras():
            self._push(now + p.offset_s, p.kind, p.msg)
        return True
