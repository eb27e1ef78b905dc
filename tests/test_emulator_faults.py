"""Every fault of the scenario list, emulated, recorded and fed through the daemon's Pipeline.

Each test runs a shipped fault scenario through the emulator (SYNC master, as fast as possible, on a
real python-can `virtual` bus, the frames recorded as `--record` would), then through
`ipecd.pipeline.Pipeline` with the configured estimator exactly as `ipecd replay` does, and checks
the daemon's reaction: the fault is counted where the status shows it, no distance is lost that the
protocol can save, nothing crashes and no pose is NaN. The reference is the same scenario without
its faults (the world's randomness does not depend on them, so the path and bumps are the same).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from functools import cache
from typing import Any

import can

from ipecd import config
from ipecd.core import make_estimator
from ipecd.core.types import Estimate, Truth
from ipecd.emulator import Emulator, EmulatorSummary
from ipecd.pipeline import Pipeline
from ipecd.protocol import Codec
from ipecd.world import Faults, load_scenario

CFG = config.load()


class Frames(can.Listener):
    def __init__(self) -> None:
        self.msgs: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.msgs.append(msg)


@dataclasses.dataclass
class Outcome:
    summary: EmulatorSummary
    truths: list[Truth]
    estimates: list[Estimate]
    counters: dict[str, Any]

    @property
    def final_error_m(self) -> float:
        est, truth = self.estimates[-1].robot, self.truths[-1].robot
        return math.hypot(est.x - truth.x, est.y - truth.y)


def run(scenario: Any, name: str) -> Outcome:
    rec, truths = Frames(), []
    with can.Bus(interface="virtual", channel=f"h6-faults-{name}") as bus:
        summary = Emulator(CFG, scenario, bus, produce_sync=True, speed=0, recorder=rec,
                           truth_sink=truths.append).run(threading.Event())
    pipe = Pipeline(Codec(CFG.can.ids, joint_bits=CFG.joint.bits), make_estimator(CFG))
    estimates = []
    for msg in rec.msgs:
        estimates += pipe.on_frame(msg)
    estimates += pipe.flush()
    assert all(math.isfinite(v) for e in estimates for v in (*e.robot, *e.trailer))
    return Outcome(summary, truths, estimates, pipe.counters())


@cache
def outcome(name: str, clean: bool = False) -> Outcome:
    scenario = load_scenario(name, CFG)
    if clean:
        scenario = dataclasses.replace(scenario, faults=Faults())
    return run(scenario, f"{name}-{clean}")


def gap_m(a: Outcome, b: Outcome) -> float:
    pa, pb = a.estimates[-1].robot, b.estimates[-1].robot
    return math.hypot(pa.x - pb.x, pa.y - pb.y)


def report(name: str, faulty: Outcome, clean: Outcome) -> None:
    print(f"{name}: final error {faulty.final_error_m * 1000:.1f} mm (clean {clean.final_error_m * 1000:.1f} mm), "
          f"faulty vs clean {gap_m(faulty, clean) * 1000:.2f} mm; faults {faulty.summary.faults}")


def variant(name: str, **faults: Any) -> Any:
    """A shipped scenario with its faults replaced."""
    scenario = load_scenario(name, CFG)
    return dataclasses.replace(scenario, faults=dataclasses.replace(Faults(), **faults))


def test_dropped_wheel_frames_and_duplicates_lose_no_distance() -> None:
    from ipecd.world.scenario import Drop

    clean = outcome("fault-drops", clean=True)
    faulty = run(variant("fault-drops", drop=Drop(robot=0.05, trailer=0.05), duplicate=0.02), "wheel-drops")
    report("wheel drops", faulty, clean)
    s = faulty.counters["sampler"]
    assert s["incomplete"] == {"robot": faulty.summary.faults["drop_robot"],
                               "trailer": faulty.summary.faults["drop_trailer"], "joint": 0}
    assert s["duplicates"] == faulty.summary.faults["duplicate"]
    assert faulty.counters["estimator"]["deferred_samples"] == faulty.summary.faults["drop_robot"]
    assert gap_m(faulty, clean) < 0.001  # cumulative counts: the next delta covers the lost one


def test_dropped_joint_frames_and_lost_syncs_are_counted_and_cost_little() -> None:
    faulty, clean = outcome("fault-drops"), outcome("fault-drops", clean=True)
    report("fault-drops", faulty, clean)
    s, injected = faulty.counters["sampler"], faulty.summary.faults
    assert s["counter_gaps"] == injected["drop_sync"]
    assert s["samples"] == faulty.summary.steps - injected["drop_sync"]
    assert s["incomplete"] == {"robot": injected["drop_robot"], "trailer": injected["drop_trailer"],
                               "joint": injected["drop_joint"]}
    assert s["duplicates"] == injected["duplicate"]
    assert gap_m(faulty, clean) < 0.02
    assert faulty.final_error_m < 0.03


def test_reordered_jittered_and_duplicated_answers_change_nothing() -> None:
    faulty, clean = outcome("fault-reorder"), outcome("fault-reorder", clean=True)
    report("fault-reorder", faulty, clean)
    s = faulty.counters["sampler"]
    assert faulty.summary.faults["reorder"] > 0
    assert s["complete"] == s["samples"] == faulty.summary.steps
    assert s["duplicates"] == faulty.summary.faults["duplicate"]
    assert faulty.estimates == clean.estimates


def test_answers_later_than_the_sampler_waits_are_counted_late_and_lose_no_distance() -> None:
    clean = outcome("fault-reorder", clean=True)
    # up to 3 periods late at 100 Hz: beyond the sampler's window of 3 SYNCs now and then
    faulty = run(variant("fault-reorder", jitter_s=0.03), "late")
    report("jitter 30 ms", faulty, clean)
    s = faulty.counters["sampler"]
    assert s["late"] > 0
    assert s["late"] == sum(s["incomplete"].values())  # a late frame's sample went out without it
    assert s["used"] + s["late"] == 3 * faulty.summary.steps
    assert gap_m(faulty, clean) < 0.02


def test_a_restarted_node_is_rebaselined_counted_and_costs_at_most_one_period() -> None:
    faulty, clean = outcome("fault-restart"), outcome("fault-restart", clean=True)
    report("fault-restart", faulty, clean)
    assert faulty.summary.faults == {"restart_robot": 1, "restart_trailer": 1}
    assert faulty.counters["estimator"]["restarts"] == 2
    assert faulty.counters["estimator"]["rejected_deltas"] == 0  # no delta is taken across the reset
    assert gap_m(faulty, clean) < 0.01  # 0.5 m/s x 10 ms of travel lost at each restart, at most


def test_an_encoder_fault_and_an_implausible_jump_are_counted_and_rejected() -> None:
    faulty, clean = outcome("fault-encoder"), outcome("fault-encoder", clean=True)
    report("fault-encoder", faulty, clean)
    est = faulty.counters["estimator"]
    assert faulty.summary.faults == {"encoder_fault_frames": 100, "implausible_trailer": 1}
    assert est["wheel_faults"] == 1
    assert est["rejected_deltas"] >= 2  # the jump out and the jump back, on both trailer wheels
    assert gap_m(faulty, clean) < 0.02


def test_a_silent_joint_and_a_joint_sensor_fault_give_samples_without_correction_not_wrong_ones() -> None:
    faulty, clean = outcome("fault-silent-joint"), outcome("fault-silent-joint", clean=True)
    report("fault-silent-joint", faulty, clean)
    s, est = faulty.counters["sampler"], faulty.counters["estimator"]
    assert s["incomplete"]["joint"] == faulty.summary.faults["silent_joint"] == 100  # 1 s at 100 Hz
    assert est["joint_faults"] == faulty.summary.faults["joint_fault_frames"] == 50
    assert gap_m(faulty, clean) < 0.1


def test_garbage_and_error_frames_are_rejected_by_kind_and_change_nothing() -> None:
    faulty, clean = outcome("fault-garbage"), outcome("fault-garbage", clean=True)
    report("fault-garbage", faulty, clean)
    injected = faulty.summary.faults
    assert faulty.counters["decode_errors"] == {kind: injected[f"garbage_{kind}"]
                                                for kind in ("extended", "rtr", "unknown_id", "wrong_dlc")}
    assert faulty.counters["bus"]["error_frames"] == injected["error_frame"]
    assert faulty.estimates == clean.estimates


def test_counters_that_start_near_2_24_wrap_without_a_trace() -> None:
    wrapped = outcome("fault-wrap")
    scenario = load_scenario("fault-wrap", CFG)
    from_zero = run(dataclasses.replace(scenario, initial_counts=type(scenario.initial_counts)()), "wrap-zero")
    report("fault-wrap", wrapped, from_zero)
    assert wrapped.counters["estimator"]["rejected_deltas"] == 0
    assert [e.robot for e in wrapped.estimates] == [e.robot for e in from_zero.estimates]


def test_every_fault_at_once_is_counted_and_nothing_crashes() -> None:
    faulty, clean = outcome("fault-mixed"), outcome("fault-mixed", clean=True)
    report("fault-mixed", faulty, clean)
    injected, s = faulty.summary.faults, faulty.counters["sampler"]
    assert s["counter_gaps"] == injected["drop_sync"]
    assert s["duplicates"] == injected["duplicate"]
    assert sum(faulty.counters["decode_errors"].values()) == sum(v for k, v in injected.items()
                                                                 if k.startswith("garbage_"))
    assert faulty.counters["bus"]["error_frames"] == injected["error_frame"]
    assert faulty.counters["estimator"]["restarts"] == 1
    assert gap_m(faulty, clean) < 0.15


def test_the_emulator_and_the_pipeline_count_the_same_frames_under_the_same_ids() -> None:
    # the emulator keyed 0x{id:03X} whatever the frame's format: its 0x181 held the 29-bit garbage
    # frames 0x00000181 the pipeline counts apart (1586 against 1556 + 30 on fault-mixed)
    faulty = outcome("fault-mixed")
    sent = dict(faulty.summary.frames_by_id)
    assert sent.pop("error") == faulty.counters["bus"]["error_frames"] == faulty.summary.faults["error_frame"]
    assert sent == faulty.counters["frames_by_id"]
    extended = {k: v for k, v in sent.items() if len(k) == len("0x00000181")}
    assert sum(extended.values()) == faulty.summary.faults["garbage_extended"] > 0
