"""Two processes on one udp_multicast bus: `ipecd emulate` answering the SYNC of another process.

The SYNC master is first the test process itself (a paced SYNC producer), then the daemon
(`ipecd --interface udp_multicast`, its status read over Zenoh). Every SYNC must be answered by all
three nodes, once, with its counter, and with the daemon as master every answer must go into a
complete sample: no sample lost at 100 Hz or at 1 kHz.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import can
import pytest

from ipecd import config
from ipecd.protocol import Codec, NodeFrame
from ipecd.rx import enlarge_receive_buffer
from ipecd.world import WorldSim, load_scenario

pytestmark = pytest.mark.slow  # a few seconds each: real processes at real rates

CFG = config.load()
CODEC = Codec(CFG.can.ids)


def start_emulator(tmp_path: Path, udp: Any, rate_hz: int, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    scenario = tmp_path / "long.yaml"
    scenario.write_text(f"seed: 9\nrate_hz: {rate_hz}\npath: [{{straight: 20.0}}]\n"
                        "speed: {cruise_mps: 0.5, accel_mps2: 0.5}\n")
    env = {**os.environ, **udp.env}
    proc = subprocess.Popen([sys.executable, "-m", "ipecd", "emulate", "--interface", "udp_multicast",
                             "--iface", udp.channel, "--scenario", str(scenario), "--no-zenoh", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    deadline = time.monotonic() + 30
    for line in proc.stderr:  # the emulator says when its bus is open
        if "emulating" in line:
            return proc, scenario
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise AssertionError(f"the emulator did not start: {proc.stderr.read()}")


def stop_emulator(proc: subprocess.Popen[str]) -> dict[str, Any]:
    proc.terminate()
    _, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 0, stderr
    (line,) = [ln for ln in stderr.splitlines() if ln.startswith('{"emulate"')]
    return json.loads(line)["emulate"]


def sync_master(bus: can.BusABC, rate_hz: int, n: int) -> list[NodeFrame]:
    """Send n SYNCs on a monotonic schedule (k * period, no drift) and collect every answer."""
    answers: list[NodeFrame] = []
    done = threading.Event()

    def receive() -> None:
        give_up = None  # a generous deadline once the last SYNC is out: a loaded machine stalls processes
        while len(answers) < 3 * n:
            if done.is_set():
                give_up = give_up or time.monotonic() + 10.0
                if time.monotonic() > give_up:
                    return
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id != CFG.can.ids.sync:  # our SYNCs loop back
                answers.append(CODEC.decode(msg))

    enlarge_receive_buffer(bus)  # as the emulator does: a stall of this process must not drop answers
    receiver = threading.Thread(target=receive)
    receiver.start()
    period = 1.0 / rate_hz
    start = time.monotonic()
    for k in range(n):
        wait = start + k * period - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        bus.send(CODEC.encode_sync(k % 256))
    done.set()
    receiver.join(30)
    return answers


@pytest.mark.parametrize("rate_hz, n", [(100, 300), (1000, 2000)])
def test_every_sync_of_another_process_is_answered_by_all_three_nodes(tmp_path: Path, udp_multicast_channel: Any,
                                                                     rate_hz: int, n: int) -> None:
    rate_cfg = tmp_path / "rate.yaml"  # a follower's scenario rate must be the SYNC's (sync.rate_hz)
    rate_cfg.write_text(f"sync: {{rate_hz: {rate_hz}}}\n")
    proc, scenario_path = start_emulator(tmp_path, udp_multicast_channel, rate_hz, "--config", str(rate_cfg))
    try:
        with can.Bus(**udp_multicast_channel.bus_kwargs) as bus:
            answers = sync_master(bus, rate_hz, n)
    finally:
        summary = stop_emulator(proc)
    assert summary["syncs"] == n and summary["steps"] == n
    per_counter = Counter((f.counter, f.node) for f in answers)
    assert len(answers) == 3 * n, f"{3 * n - len(answers)} answers lost"
    assert set(per_counter.values()) == {n // 256 + 1, n // 256} and len(per_counter) == 3 * min(n, 256)
    # in order, each node's k-th answer is the world's k-th sample
    world = [s for s, _ in WorldSim(load_scenario(scenario_path, CFG), CFG)][:n]
    robot = [f for f in answers if f.node == "robot"]
    assert [f.counter for f in robot] == [k % 256 for k in range(n)]
    assert [f.reading for f in robot] == [s.robot for s in world]


# The sampler's answer window at its largest (2 s, capped at 100 SYNCs: 1 s at 100 Hz, 0.1 s at 1 kHz).
# Not a tolerance that hides a loss: a complete sample leaves the sampler the moment its third answer
# is in, whatever the window, and an answer that never comes leaves its sample incomplete however long
# the window. The window only decides how long an incomplete sample waits before it is given up, so a
# long one lets answers held up by a stall of this shared machine still make their sample instead of
# being counted `late`; a lost answer still fails the test (node_frames, complete, incomplete).
# sync.stale_after_s must then be at least 2 SYNC periods plus that window (1.02 s at 100 Hz).
ANSWER_WINDOW_S = 2.0
STALE_AFTER_S = 2.0


def daemon_config(tmp_path: Path, udp: Any, rate_hz: int, endpoint: str) -> Path:
    path = tmp_path / "ipecd.yaml"
    path.write_text(f"name: h6pair\ncan: {{interface: udp_multicast, channel: '{udp.channel}'}}\n"
                    f"sync: {{produce: true, rate_hz: {rate_hz}, answer_window_s: {ANSWER_WINDOW_S}, "
                    f"stale_after_s: {STALE_AFTER_S}}}\n"
                    f"zenoh: {{mode: peer, multicast_scouting: false, listen: ['{endpoint}']}}\n")
    return path


@pytest.mark.parametrize("rate_hz, seconds", [(100, 3.0), (1000, 2.0)])
def test_the_daemon_as_sync_master_gets_every_sample_from_the_emulator_process(
        tmp_path: Path, udp_multicast_channel: Any, zenoh_endpoint: str, rate_hz: int, seconds: float) -> None:
    from ipecd import zenoh_io

    cfg_path = daemon_config(tmp_path, udp_multicast_channel, rate_hz, zenoh_endpoint)
    emulator, _ = start_emulator(tmp_path, udp_multicast_channel, rate_hz, "--config", str(cfg_path))
    statuses: list[dict[str, Any]] = []
    env = {**os.environ, **udp_multicast_channel.env}
    daemon = subprocess.Popen([sys.executable, "-m", "ipecd", "--config", str(cfg_path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    try:
        session = None
        deadline = time.monotonic() + 20
        while session is None:
            try:
                session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[zenoh_endpoint],
                                                             multicast_scouting=False))
            except zenoh_io.ZenohUnavailable:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        try:
            sub = zenoh_io.subscribe_poses(session, "ipecd/h6pair", statuses.append, key="status")
            up_by = time.monotonic() + 30
            while not statuses and time.monotonic() < up_by:  # the daemon's Zenoh link is up
                time.sleep(0.05)
            time.sleep(seconds)
            daemon.terminate()
            _, daemon_err = daemon.communicate(timeout=15)
            final_by = time.monotonic() + 10  # the last status, sent at the stop, is still on its way
            while not any(s.get("final") for s in statuses) and time.monotonic() < final_by:
                time.sleep(0.05)
            sub.undeclare()
        finally:
            session.close()
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        summary = stop_emulator(emulator)
    assert daemon.returncode == 0, daemon_err
    final = [s for s in statuses if s.get("final")]
    assert final, f"no final status among {len(statuses)}: {daemon_err[-2000:]}"
    status = final[-1]
    sent = status["sync"]["sent"]
    print(f"{rate_hz} Hz: daemon sent {sent} SYNCs, samples {status['samples']}, missed slots "
          f"{status['sync']['missed_slots']}, emulator answered {summary['syncs']}")
    sampler = status["sampler"]
    print(f"  daemon: {sampler['node_frames']} of {3 * sent} answers received, {sampler['complete']} samples "
          f"complete, {sampler['late']} answers late (beyond the sampler's window), incomplete "
          f"{status['incomplete']}, latency {status['latency_ms']}")
    # missed slots (the daemon too late for a SYNC slot, which it skips) are a timing figure (issue 7),
    # not a lost sample: printed above, not asserted
    assert sent > 0.5 * seconds * rate_hz
    assert summary["syncs"] == sent  # the emulator saw and answered every SYNC the daemon sent
    assert status["counter_gaps"] == 0
    assert status["samples"] == sent
    # every answer reached the daemon, in time, and went into a complete sample: nothing lost. The daemon
    # reads its socket with a 4 MiB receive buffer (ipecd/rx.py) and drains the last SYNC's answers at
    # SIGTERM, so a stall of this machine delays answers but does not lose them.
    assert sampler["node_frames"] == 3 * sent
    assert sampler["used"] == 3 * sent
    assert sampler["late"] == sampler["orphans"] == sampler["duplicates"] == 0
    assert sampler["complete"] == sent
    assert status["incomplete"] == {"robot": 0, "trailer": 0, "joint": 0}
