"""The emulator on a real python-can `virtual` bus, in one process: SYNC master, follower, loop, retries."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest

from ipecd import config
from ipecd.core.types import Truth
from ipecd.emulator import Emulator
from ipecd.protocol import Codec, NodeFrame
from ipecd.world import WorldSim, load_scenario

CFG = config.load()
CODEC = Codec(CFG.can.ids)
STRAIGHT = """\
seed: 3
rate_hz: 100
path: [{straight: 1.0}]
speed: {cruise_mps: 1.0, accel_mps2: 2.0}
"""


def scenario(tmp_path: Path, text: str = STRAIGHT, name: str = "s") -> Any:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return load_scenario(path, CFG)


class Frames(can.Listener):
    def __init__(self) -> None:
        self.msgs: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.msgs.append(can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                     data=bytes(msg.data), is_extended_id=msg.is_extended_id,
                                     is_error_frame=msg.is_error_frame, is_remote_frame=msg.is_remote_frame,
                                     dlc=msg.dlc))


class Following:
    """The emulator following a test's SYNC master, on a thread: `sync(counter)` sends one SYNC and
    returns the three answers, decoded."""

    def __init__(self, emulator: Emulator, master: can.BusABC) -> None:
        self.master = master
        self.stop = threading.Event()
        self.worker = threading.Thread(target=emulator.run, args=(self.stop,))

    def __enter__(self) -> Following:
        self.worker.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.worker.join(5.0)

    def sync(self, counter: int) -> list[Any]:
        self.master.send(CODEC.encode_sync(counter))
        got = []
        while len(got) < 3:
            msg = self.master.recv(5.0)
            assert msg is not None, f"no answer to SYNC {counter}"
            got.append(CODEC.decode(msg))
        return got


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0)) is not None:
        out.append(msg)
    return out


def test_sync_master_as_fast_as_possible_answers_every_sync_with_synthetic_timestamps(tmp_path: Path) -> None:
    sc = scenario(tmp_path)
    expected = list(WorldSim(sc, CFG))
    rec, truths = Frames(), []
    with can.Bus(interface="virtual", channel="h6-master") as bus, \
            can.Bus(interface="virtual", channel="h6-master") as listener:
        summary = Emulator(CFG, sc, bus, produce_sync=True, speed=0, recorder=rec,
                           truth_sink=truths.append).run(threading.Event())
        on_bus = drain(listener)
    n = len(expected)
    assert summary.steps == summary.syncs == summary.truths == n
    assert summary.frames_by_id == {"0x080": n, "0x181": n, "0x182": n, "0x183": n}
    assert summary.ended == "scenario_end" and summary.send_failures == 0
    assert [bytes(m.data) for m in on_bus] == [bytes(m.data) for m in rec.msgs]
    syncs = [m for m in rec.msgs if m.arbitration_id == CFG.can.ids.sync]
    assert [m.timestamp for m in syncs] == pytest.approx([k * 0.01 for k in range(n)], abs=1e-12)
    stamps = [m.timestamp for m in rec.msgs]
    assert stamps == sorted(stamps)
    last = [CODEC.decode(m) for m in rec.msgs[-3:]]
    sample, truth = expected[-1]
    counter = (n - 1) % 256
    assert last == [NodeFrame("robot", counter, sample.robot), NodeFrame("trailer", counter, sample.trailer),
                    NodeFrame("joint", counter, sample.joint)]
    assert truths[-1] == truth._replace(seq=n - 1)


def test_follower_answers_each_received_sync_and_a_counter_gap_moves_the_world_by_the_gap(tmp_path: Path) -> None:
    sc = scenario(tmp_path)
    expected = [s for s, _ in WorldSim(sc, CFG)]
    truths: list[Truth] = []
    counters = [250, 251, 252, 255, 0, 1]  # 253 and 254 lost: the world moves 3 periods at 255
    with can.Bus(interface="virtual", channel="h6-follow") as bus, \
            can.Bus(interface="virtual", channel="h6-follow") as master:
        emulator = Emulator(CFG, sc, bus, truth_sink=truths.append)
        with Following(emulator, master) as following:
            answers = [following.sync(counter) for counter in counters]
    steps = [0, 1, 2, 5, 6, 7]
    for counter, step, got in zip(counters, steps, answers, strict=True):
        assert [f.counter for f in got] == [counter] * 3
        assert {f.node: f.reading for f in got} == {"robot": expected[step].robot, "trailer": expected[step].trailer,
                                                    "joint": expected[step].joint}
    # truth seq numbers the samples as the daemon's sampler will: from the first counter, unwrapped
    assert [t.seq for t in truths] == list(range(250, 258))
    assert emulator.summary.syncs == 6 and emulator.summary.steps == 8


def test_after_an_outage_of_200_syncs_the_follower_moves_the_world_as_the_sampler_numbers_it(tmp_path: Path) -> None:
    """A step back of 201 after a silence with room for it is 200 lost SYNCs, not a restart of the master
    (ipecd/sync_counter.py, shared with the sampler): the world moves 201 periods, the truth's seq with it."""
    cfg = config.load(None, {"sync.rate_hz": 1000})
    path = tmp_path / "fast.yaml"
    path.write_text(STRAIGHT.replace("rate_hz: 100", "rate_hz: 1000").replace("1.0}]", "5.0}]"))
    truths: list[Truth] = []
    with can.Bus(interface="virtual", channel="h6-outage") as bus, \
            can.Bus(interface="virtual", channel="h6-outage") as master:
        emulator = Emulator(cfg, load_scenario(path, cfg), bus, truth_sink=truths.append)
        with Following(emulator, master) as following:
            for counter in (10, 11, 12):
                following.sync(counter)
            time.sleep(0.25)  # 250 periods of silence: room for the 201 steps
            following.sync(213)
    assert emulator.summary.steps == 204 and truths[-1].seq == 213


def test_a_followers_log_names_the_configured_channel_for_the_syncs_received_and_the_answers_sent(
        tmp_path: Path) -> None:
    # the answers went out without a channel (candump's writer named them vcan0) while the received
    # SYNCs kept their sender's: canplayer would have sent the two to different interfaces
    data = config.to_mapping(CFG)
    data["can"].update(interface="virtual", channel="can7")
    cfg = config.from_mapping(data)
    log = tmp_path / "follow.log"
    recorder = can.Logger(str(log))
    with can.Bus(interface="virtual", channel="can7") as bus, can.Bus(interface="virtual", channel="can7") as master:
        emulator = Emulator(cfg, scenario(tmp_path), bus, recorder=recorder)
        try:
            with Following(emulator, master) as following:
                for counter in range(5):
                    following.sync(counter)
        finally:
            recorder.stop()
    lines = log.read_text().splitlines()
    assert len(lines) == 5 * 4
    assert {ln.split()[1] for ln in lines} == {"can7"}


def test_a_followers_truth_is_stamped_with_the_time_the_sync_of_its_sample_was_received(tmp_path: Path) -> None:
    # truth was stamped in world time from 0 whatever the SYNC's time; the truths of SYNCs lost on the
    # way (253, 254) get the times they were due, a period apart before the one received
    truths: list[Truth] = []
    stop = threading.Event()
    sent = [(250, 1000.0), (251, 1000.01), (252, 1000.02), (255, 1000.05), (0, 1000.06)]
    with can.Bus(interface="virtual", channel="h6-stamp") as bus, \
            can.Bus(interface="virtual", channel="h6-stamp", preserve_timestamps=True) as master:
        emulator = Emulator(CFG, scenario(tmp_path), bus, truth_sink=truths.append)
        worker = threading.Thread(target=emulator.run, args=(stop,))
        worker.start()
        try:
            for counter, stamp in sent:
                sync = CODEC.encode_sync(counter)
                sync.timestamp = stamp
                master.send(sync)
                for _ in range(3):
                    assert master.recv(5.0) is not None, f"no answer to SYNC {counter}"
        finally:
            stop.set()
            worker.join(5.0)
    assert [t.seq for t in truths] == list(range(250, 257))
    assert [t.stamp for t in truths] == pytest.approx([1000.0, 1000.01, 1000.02, 1000.03, 1000.04, 1000.05, 1000.06],
                                                      abs=1e-9)


def test_loop_continues_counts_and_truth_from_where_the_robot_stopped(tmp_path: Path) -> None:
    sc = scenario(tmp_path)
    one = list(WorldSim(sc, CFG))
    n = len(one)
    truths: list[Truth] = []
    stop = threading.Event()

    def sink(t: Truth) -> None:
        truths.append(t)
        if len(truths) == 2 * n:
            stop.set()

    rec = Frames()
    with can.Bus(interface="virtual", channel="h6-loop") as bus:
        summary = Emulator(CFG, sc, bus, produce_sync=True, speed=0, recorder=rec, truth_sink=sink,
                           loop=True).run(stop)
    assert summary.loops == 1 and summary.ended == "stopped"
    end1, end2 = truths[n - 1].robot, truths[2 * n - 1].robot
    assert (end1.x, end2.x) == (pytest.approx(1.0, abs=1e-9), pytest.approx(2.0, abs=1e-9))
    assert truths[n].robot.x == pytest.approx(1.0, abs=1e-9)  # the second pass starts where the first stopped
    robot = [CODEC.decode(m).reading for m in rec.msgs if m.arbitration_id == CFG.can.ids.robot]
    per_pass = one[-1][0].robot.left_ticks - one[0][0].robot.left_ticks
    assert per_pass == math.floor(1.0 / (2 * math.pi * 0.075) * 8000)
    assert robot[n].left_ticks == robot[n - 1].left_ticks  # standing still across the restart
    assert robot[2 * n - 1].left_ticks - robot[0].left_ticks == pytest.approx(2 * per_pass, abs=1)


def test_a_full_receiver_queue_is_retried_briefly_then_counted_not_raised(tmp_path: Path) -> None:
    sc = scenario(tmp_path, STRAIGHT.replace("rate_hz: 100", "rate_hz: 10"))
    with can.Bus(interface="virtual", channel="h6-full") as bus, \
            can.Bus(interface="virtual", channel="h6-full", rx_queue_size=4) as stuck:
        summary = Emulator(CFG, sc, bus, produce_sync=True, speed=1000.0).run(threading.Event())
        assert len(drain(stuck)) == 4
    sent = sum(summary.frames_by_kind.values())
    assert sent == 4
    assert summary.send_failures == 4 * summary.steps - 4
    assert summary.send_retries == 3 * summary.send_failures
    # by kind, for books that must close (bench/soak.py): the frames never sent are no bus loss
    kinds = {k: n + summary.send_failures_by_kind.get(k, 0) for k, n in summary.frames_by_kind.items()}
    assert kinds == dict.fromkeys(("sync", "robot", "trailer", "joint"), summary.steps)


def test_stop_ends_a_real_time_run_promptly(tmp_path: Path) -> None:
    sc = scenario(tmp_path)
    stop = threading.Event()
    with can.Bus(interface="virtual", channel="h6-stop") as bus:
        emulator = Emulator(CFG, sc, bus, produce_sync=True, speed=1.0, loop=True)
        worker = threading.Thread(target=emulator.run, args=(stop,))
        worker.start()
        threading.Timer(0.2, stop.set).start()
        worker.join(5.0)
        assert not worker.is_alive()
    assert emulator.summary.ended == "stopped"
    assert 0 < emulator.summary.syncs < 200  # loose: a fifth of a second at 100 Hz is ~20


def test_a_socket_bus_gets_a_receive_buffer_that_rides_out_a_stall(udp_multicast_channel: Any) -> None:
    import os
    import socket

    from ipecd.rx import RECEIVE_BUFFER_BYTES, enlarge_receive_buffer

    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    with can.Bus(**udp_multicast_channel.bus_kwargs) as bus:
        enlarge_receive_buffer(bus)
        with socket.socket(fileno=os.dup(bus.fileno())) as sock:
            size = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert size >= min(RECEIVE_BUFFER_BYTES, rmem_max)  # Linux reports twice what was granted
    with can.Bus(interface="virtual", channel="h6-nosocket") as bus:
        enlarge_receive_buffer(bus)  # no socket: nothing to do, no error
