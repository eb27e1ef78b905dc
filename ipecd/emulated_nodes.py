"""The three encoder nodes' behaviour on SYNC, with the scenario's faults: pure and deterministic.

`NodeFirmware.answer(t, sample, counter)` is what the robot, trailer and joint nodes send when they
latch `sample` at the SYNC `counter`: the frames, their delays after the SYNC and their kinds, after
drops, duplicates, reordering, jitter, restarts, encoder and sensor faults, silences and implausible
jumps. `extras()` gives one period's garbage and error frames. Every random choice comes from its own
stream seeded by the run, so adding one fault does not move the delays of another.

The nodes are already running when the emulation starts (counts from the scenario's initial_counts,
no restarted bit); a restart fault at 0 s emulates a power-up (docs/emulator.md).
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any

from ipecd.core.types import (
    JOINT_SENSOR_FAULT,
    NODE_RESTARTED,
    TICKS_MODULUS,
    WHEEL_LEFT_FAULT,
    WHEEL_RIGHT_FAULT,
    JointReading,
    Sample,
    WheelReading,
)

NODES = ("robot", "trailer", "joint")
WHEEL_NODES = ("robot", "trailer")
RESTART_FLAG_FRAMES = 3  # firmware_proto: bit 7 is set in a node's first 3 answers after boot
ANSWER_GAP_S = (50e-6, 300e-6)  # one answer follows the SYNC or the previous answer after this long
ANSWERS_SHARE_OF_PERIOD = 0.8  # at high rates the gaps shrink so that three answers fit this share
GARBAGE_KINDS = ("wrong_dlc", "unknown_id", "rtr", "extended")
# error frames: (class bits of the CAN ID, data) as linux/can/error.h defines them; none of them bus-off
ERROR_FRAMES = ((0x004, bytes([0, 0x04, 0, 0, 0, 0, 0, 0])),   # controller: RX error warning
                (0x008, bytes([0, 0, 0x01, 0, 0, 0, 0, 0])),   # protocol violation: single bit error
                (0x080, bytes(8)))                             # bus error
TIME_EPS_S = 1e-9  # sample times are k * period in floating point: 3 * 0.01 must count as 0.03


def _windows(items: Any, node: str | None = None) -> list[tuple[float, float]]:
    return [(w.from_s, w.to_s) for w in items if node is None or w.node == node]


def _inside(windows: list[tuple[float, float]], t_s: float) -> bool:
    t_s += TIME_EPS_S
    return any(start <= t_s < end for start, end in windows)


@dataclass(frozen=True)
class Planned:
    """One frame of a SYNC period: sent `offset_s` after that SYNC; `kind` names it in the summary."""

    offset_s: float
    kind: str
    msg: Any  # can.Message


class _Counter:
    """One wheel's reported count: the world's count through restarts and frozen (faulty) encoders."""

    def __init__(self) -> None:
        self.offset = 0
        self.held: int | None = None

    def report(self, raw: int, frozen: bool) -> int:
        if frozen:
            if self.held is None:
                self.held = (raw + self.offset) % TICKS_MODULUS
            return self.held
        if self.held is not None:  # the decoder resumes from where it stopped: the travel meanwhile is lost
            self.offset = self.held - raw
            self.held = None
        return (raw + self.offset) % TICKS_MODULUS

    def reset(self, raw: int) -> None:
        """The node rebooted: its counter starts again at 0 from this sample on."""
        self.offset = -raw
        self.held = None


class NodeFirmware:
    """The three nodes' answers to one SYNC with the faults applied; pure and deterministic.

    `faults` is the scenario's validated `faults` section. Every random choice comes from its own
    stream seeded by `seed_text`, so adding one fault does not move the delays of another run."""

    def __init__(self, codec: Any, faults: Any, *, joint_bits: int, period_s: float, seed_text: str,
                 ids: Any, error_frames: bool = True) -> None:
        self.codec = codec
        self.faults = faults
        self.joint_modulus = 1 << joint_bits
        self.period_s = period_s
        self.ids = ids
        self.error_frames = error_frames
        self._timing = random.Random(f"{seed_text}:timing")
        self._loss = random.Random(f"{seed_text}:loss")
        self._order = random.Random(f"{seed_text}:order")
        self._garbage = random.Random(f"{seed_text}:garbage")
        self._fault_values = random.Random(f"{seed_text}:values")
        self._counters = {(node, wheel): _Counter() for node in WHEEL_NODES for wheel in ("left", "right")}
        self._restarts = sorted((r.at_s, r.node) for r in faults.restarts)
        self._flag_left = dict.fromkeys(NODES, 0)
        self._silent = {node: _windows(faults.silent, node) for node in NODES}
        self._encoder_faults = {(node, wheel): [(w.from_s, w.to_s) for w in faults.encoder_faults
                                                if w.node == node and w.wheel == wheel]
                                for node in WHEEL_NODES for wheel in ("left", "right")}
        self._joint_faults = _windows(faults.joint_faults)
        self._implausible = sorted((j.at_s, j.node, j.ticks) for j in faults.implausible)
        self._garbage_due = 0.0
        self._errors_due = 0.0
        gap_scale = min(1.0, ANSWERS_SHARE_OF_PERIOD * period_s / (3 * ANSWER_GAP_S[1]))
        self._gap_s = (ANSWER_GAP_S[0] * gap_scale, ANSWER_GAP_S[1] * gap_scale)
        self.injected: dict[str, int] = {}

    def _count(self, name: str, n: int = 1) -> None:
        self.injected[name] = self.injected.get(name, 0) + n

    def sync_lost(self) -> bool:
        """The SYNC of this period is lost on the bus: no node latches, no node answers."""
        lost = self._loss.random() < self.faults.drop.sync
        if lost:
            self._count("drop_sync")
        return lost

    def answer(self, t_s: float, sample: Sample, counter: int) -> list[Planned]:
        """The frames that answer the SYNC `counter` latched at world time `t_s`, with their delays."""
        while self._restarts and self._restarts[0][0] <= t_s + TIME_EPS_S:
            _, node = self._restarts.pop(0)
            self._restart(node, sample)
        jumps: dict[str, int] = {}
        while self._implausible and self._implausible[0][0] <= t_s + TIME_EPS_S:
            _, node, ticks = self._implausible.pop(0)
            jumps[node] = jumps.get(node, 0) + ticks
        frames: list[tuple[str, Any]] = []
        for node, reading in zip(NODES, (sample.robot, sample.trailer, sample.joint), strict=True):
            if reading is None:
                continue
            # a silent node's counters go on (its frame is made), but what is only in a frame it sends
            # does not happen: the restarted bit is kept for its first answers, no fault is counted
            silent = _inside(self._silent[node], t_s)
            msg = self._node_frame(node, reading, counter, t_s, jumps.get(node, 0), sent=not silent)
            if silent:
                self._count(f"silent_{node}")
                continue
            if self._loss.random() < getattr(self.faults.drop, node):
                self._count(f"drop_{node}")
                continue
            frames.append((node, msg))
            if self._loss.random() < self.faults.duplicate:
                self._count("duplicate")
                frames.append((node, _copy(msg)))
        if self.faults.reorder and len(frames) > 1:
            before = [kind for kind, _ in frames]
            self._order.shuffle(frames)
            if [kind for kind, _ in frames] != before:
                self._count("reorder")
        planned = []
        offset_s = 0.0
        for kind, msg in frames:
            offset_s += self._timing.uniform(*self._gap_s)
            jitter_s = self._timing.uniform(0.0, self.faults.jitter_s) if self.faults.jitter_s > 0 else 0.0
            planned.append(Planned(offset_s + jitter_s, kind, msg))
        return planned

    def extras(self) -> list[Planned]:
        """Garbage and error frames of one SYNC period, at random moments within it."""
        out = []
        self._garbage_due += self.faults.garbage_hz * self.period_s
        while self._garbage_due >= 1.0:
            self._garbage_due -= 1.0
            kind = self._garbage.choice(GARBAGE_KINDS)
            self._count(f"garbage_{kind}")
            out.append(Planned(self._garbage.uniform(0.0, self.period_s), "garbage", self._garbage_frame(kind)))
        self._errors_due += self.faults.error_frames_hz * self.period_s
        while self._errors_due >= 1.0:
            self._errors_due -= 1.0
            if not self.error_frames:
                self._count("error_frame_unsupported")
                continue
            class_bits, data = self._garbage.choice(ERROR_FRAMES)
            self._count("error_frame")
            out.append(Planned(self._garbage.uniform(0.0, self.period_s), "error_frame",
                               _message(arbitration_id=class_bits, is_error_frame=True, data=data)))
        return out

    def _restart(self, node: str, sample: Sample) -> None:
        self._count(f"restart_{node}")
        self._flag_left[node] = RESTART_FLAG_FRAMES
        if node in WHEEL_NODES:
            reading = getattr(sample, node)
            if reading is not None:
                self._counters[(node, "left")].reset(reading.left_ticks)
                self._counters[(node, "right")].reset(reading.right_ticks)

    def _flag(self, node: str) -> int:
        if self._flag_left[node] == 0:
            return 0
        self._flag_left[node] -= 1
        return NODE_RESTARTED

    def _node_frame(self, node: str, reading: Any, counter: int, t_s: float, jump: int, sent: bool) -> Any:
        """The node's answer; `sent`: it goes on the bus (it may still be lost there), so the restarted
        bit is taken and the faults in it are counted."""
        if jump and sent:
            self._count(f"implausible_{node}")
        if node == "joint":
            status = self._flag(node) if sent else 0
            angle_raw = reading.angle_raw
            if _inside(self._joint_faults, t_s):
                status |= JOINT_SENSOR_FAULT
                angle_raw = self._fault_values.randrange(self.joint_modulus)  # what a sensor without magnet says
                if sent:
                    self._count("joint_fault_frames")
            return self.codec.encode_joint(JointReading(angle_raw, status), counter)
        status = 0
        ticks = []
        for wheel, raw, bit in (("left", reading.left_ticks, WHEEL_LEFT_FAULT),
                                ("right", reading.right_ticks, WHEEL_RIGHT_FAULT)):
            frozen = _inside(self._encoder_faults[(node, wheel)], t_s)
            if frozen:
                status |= bit
            ticks.append((self._counters[(node, wheel)].report(raw, frozen) + jump) % TICKS_MODULUS)
        if status and sent:
            self._count("encoder_fault_frames")
        if sent:
            status |= self._flag(node)
        return self.codec.encode_wheels(node, WheelReading(ticks[0], ticks[1], status), counter)

    def _garbage_frame(self, kind: str) -> Any:
        node_ids = (self.ids.robot, self.ids.trailer, self.ids.joint)
        payload = bytes(self._garbage.randrange(256) for _ in range(8))
        if kind == "wrong_dlc":
            frame_id = self._garbage.choice(node_ids)
            dlc = 8 if frame_id == self.ids.joint else self._garbage.choice((0, 3, 6, 7))
            return _message(arbitration_id=frame_id, data=payload[:dlc])
        if kind == "unknown_id":
            used = {self.ids.sync, *node_ids}
            frame_id = self._garbage.choice([i for i in (0x000, 0x100, 0x184, 0x7E5, 0x7FF) if i not in used])
            return _message(arbitration_id=frame_id, data=payload)
        if kind == "rtr":
            return _message(arbitration_id=self._garbage.choice(node_ids), is_remote_frame=True, dlc=8)
        return _message(arbitration_id=self._garbage.choice(node_ids), is_extended_id=True, data=payload)


def _message(**kwargs: Any) -> Any:
    import can

    kwargs.setdefault("is_extended_id", False)
    return can.Message(is_rx=False, **kwargs)


def _copy(msg: Any) -> Any:
    return _message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                    dlc=msg.dlc, data=bytes(msg.data))
