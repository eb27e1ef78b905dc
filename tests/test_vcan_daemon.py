"""The daemon on a real kernel, every piece its own process as a user would run them: `ipecd`
(producing SYNC), `ipecd emulate` (the three encoder nodes), `ipecd echo` and a Zenoh subscriber
for the poses, `candump -L` recording the bus, `ipecd replay` of the recording. And the fault matrix
rows that need the kernel: 1 link down/up; 3 interface missing at start, 2 deleted and re-created and
4 error frames (one run, to spare the VM process starts). The bus adapter's side of rows 1-3 is in
test_vcan_bus_faults.py. And `sync.timer: kernel`, which only a real kernel has: the broadcast
manager's SYNC schedule, through rows 1 and 2 and the daemon's end.

Timeouts are generous (processes start in seconds natively, in tens of seconds in the qemu VM);
nothing here measures speed.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import pytest
from daemon_support import Subscriber

pytestmark = pytest.mark.vcan

START_TIMEOUT_S = 90.0
STATE_TIMEOUT_S = 30.0
RATE_HZ = 20  # low: the VM runs Python several times slower, and this is about behaviour, not speed
NAME = "vcantest"
SCENARIO = "paper-square"

# linux/can/error.h
CAN_ERR_FLAG = 0x20000000
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_OVERFLOW = 0x01


def write_config(path: Path, channel: str, endpoint: str, timer: str = "daemon") -> Path:
    path.write_text(f"""name: {NAME}
can: {{interface: socketcan, channel: {channel}}}
sync: {{rate_hz: {RATE_HZ}, timer: {timer}, stale_after_s: 2.0, answer_window_s: 1.0}}
zenoh: {{mode: peer, listen: ["{endpoint}"], connect: [], multicast_scouting: false}}
""")
    return path


class Rig:
    """The processes of one run; every one is stopped (and, if it will not stop, killed) at exit."""

    def __init__(self, tmp: Path, channel: str, endpoint: str, timer: str = "daemon") -> None:
        self.tmp = tmp
        self.channel = channel
        self.endpoint = endpoint
        self.config = write_config(tmp / "ipecd.yaml", channel, endpoint, timer)
        self.truth = tmp / "truth.jsonl"
        self.recording = tmp / "candump.log"
        self.procs: dict[str, subprocess.Popen[Any]] = {}
        self.stopped: set[str] = set()
        self._files: list[IO[Any]] = []
        self.subscriber: Subscriber | None = None

    def start_process(self, name: str, argv: list[str], stdout: IO[Any] | int | None = None) -> subprocess.Popen[Any]:
        log = (self.tmp / f"{name}.err").open("a")
        self._files.append(log)
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=stdout if stdout is not None else log,
                                stderr=log, text=True, cwd=self.tmp)
        self.procs[name] = proc
        self.stopped.discard(name)
        return proc

    def start_candump(self) -> None:
        out = self.recording.open("w")
        self._files.append(out)
        self.start_process("candump", ["candump", "-L", self.channel], stdout=out)

    def start_emulator(self) -> None:
        self.start_process("emulate", [sys.executable, "-m", "ipecd", "emulate", "--config", str(self.config),
                                "--scenario", SCENARIO, "--loop", "--no-zenoh", "--truth", str(self.truth)])

    def start_daemon(self) -> None:
        self.start_process("daemon", [sys.executable, "-m", "ipecd", "--config", str(self.config)])

    def start_echo(self) -> None:
        out = (self.tmp / "echo.jsonl").open("w")
        self._files.append(out)
        self.start_process("echo", [sys.executable, "-m", "ipecd", "echo", "--name", NAME, "--connect", self.endpoint,
                             "--no-scouting", "--json"], stdout=out)

    def subscribe(self) -> Subscriber:
        self.subscriber = Subscriber(self.endpoint, prefix=f"ipecd/{NAME}")
        return self.subscriber

    def wait(self, what: str, predicate: Callable[[], Any], timeout_s: float = STATE_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            for name, proc in self.procs.items():
                if proc.poll() is not None and name not in self.stopped:
                    pytest.fail(f"{name} exited with {proc.returncode} while waiting for {what}:\n"
                                + self.stderr(name)[-3000:], pytrace=False)
            time.sleep(0.05)
        pytest.fail(f"timed out after {timeout_s} s waiting for {what}; last status: {self.last_status()}\n"
                    + "\n".join(f"--- {n} stderr:\n{self.stderr(n)[-3000:]}" for n in self.procs), pytrace=False)

    def last_status(self) -> dict[str, Any] | None:
        statuses = self.subscriber.statuses if self.subscriber else []
        return statuses[-1] if statuses else None

    def state_is(self, state: str) -> Callable[[], bool]:
        return lambda: (self.last_status() or {}).get("state") == state

    def stderr(self, name: str) -> str:
        """All the process wrote to stderr: a check on its log must not lose the first lines of a long one."""
        path = self.tmp / f"{name}.err"
        return path.read_text() if path.exists() else ""

    def stop(self, name: str, timeout_s: float = 30.0) -> int:
        self.stopped.add(name)
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        return proc.returncode

    def close(self) -> None:
        if self.subscriber is not None:
            self.subscriber.close()
        for name in reversed(list(self.procs)):
            self.stop(name, timeout_s=10.0)
        for f in self._files:
            f.close()


@pytest.fixture
def rig_factory(tmp_path: Path, zenoh_endpoint: str) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(channel: str, timer: str = "daemon") -> Rig:
        rigs.append(Rig(tmp_path, channel, zenoh_endpoint, timer))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def by_seq(messages: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    return {m["seq"]: m for m in messages}


def robot_xy(msg: dict[str, Any]) -> tuple[float, float]:
    return msg["robot"]["x"], msg["robot"]["y"]


def robot_pose(msg: dict[str, Any]) -> tuple[float, float, float]:
    return msg["robot"]["x"], msg["robot"]["y"], msg["robot"]["theta"]


def replay(log: Path, config_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[list[dict[str, Any]], str]:
    """`ipecd replay LOG` (in this process: a Python start costs tens of seconds in the VM): the
    poses and the summary it writes to stderr."""
    from ipecd.cli import main

    out = log.with_suffix(".poses.jsonl")
    capsys.readouterr()
    rc = main(["replay", str(log), "--config", str(config_path), "--output", str(out)])
    summary = capsys.readouterr().err
    assert rc == 0, summary
    return read_jsonl(out), summary


def path_length_m(poses: list[dict[str, Any]]) -> float:
    xy = [robot_xy(p) for p in sorted(poses, key=lambda p: p["seq"])]
    return sum(math.dist(a, b) for a, b in itertools.pairwise(xy))


def inject_error_frame(channel: str, error_class: int, data: bytes = bytes(8)) -> None:
    """What a CAN controller reports, written on the vcan as canerrsim (can-utils) does."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.bind((channel,))
        s.send(struct.pack("=IB3x8s", CAN_ERR_FLAG | error_class, len(data), data))


def test_emulator_daemon_and_subscribers_as_processes_and_the_recording_replays_to_the_same_poses(
        rig_factory: Callable[[str], Rig], vcan_channel: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    if shutil.which("candump") is None:
        pytest.fail("candump is missing: apt-get install can-utils", pytrace=False)
    rig = rig_factory(vcan_channel)
    rig.start_candump()
    rig.start_emulator()
    rig.start_daemon()
    rig.start_echo()
    sub = rig.subscribe()
    rig.wait("the first poses", lambda: len(sub.poses) >= 20 and rig.state_is("ok")(), START_TIMEOUT_S)
    echo_file = tmp_path / "echo.jsonl"
    rig.wait("the echo process's poses", lambda: echo_file.stat().st_size > 0, START_TIMEOUT_S)
    # 3 s more counted from the echo process's first pose, not the test's: a Python start in the VM can
    # take longer than the in-test subscriber needs for 20 + 3 s of poses (a CI run had only 12 in common)
    heard = len(sub.poses)
    rig.wait("3 s more of poses", lambda: len(sub.poses) >= heard + 3 * RATE_HZ)

    assert rig.stop("daemon") == 0
    final = rig.last_status()
    time.sleep(1.0)  # let candump read what the daemon last sent
    for name in ("echo", "emulate", "candump"):
        rig.stop(name)
    live = by_seq(sub.poses)
    echoed = by_seq(read_jsonl(echo_file))
    assert final["decode_errors"] == {} or sum(final["decode_errors"].values()) == 0
    assert final["error_frames"] == 0 and final["sync"]["send_failed"] == 0

    # what the echo process printed is what the in-test subscriber received
    common = sorted(set(live) & set(echoed))
    assert len(common) >= RATE_HZ
    assert all(robot_xy(echoed[s]) == robot_xy(live[s]) for s in common)

    # the candump -L recording, replayed offline, gives the live poses: same seq, same numbers
    replayed_poses, replay_summary = replay(rig.recording, rig.config, capsys)
    replayed = by_seq(replayed_poses)
    shared = sorted(set(live) & set(replayed))
    assert len(shared) >= len(live) - 2, (len(shared), len(live), len(replayed))
    differing = [s for s in shared if robot_pose(replayed[s]) != pytest.approx(robot_pose(live[s]), abs=1e-9)]
    assert not differing, (f"{len(differing)} of {len(shared)} poses differ, first at seq {differing[0]}: "
                           f"live {live[differing[0]]}, replayed {replayed[differing[0]]}; live sampler "
                           f"{final['sampler']}; {replay_summary}")


def start_running(rig: Rig) -> Subscriber:
    """Emulator and daemon on the rig's interface, poses flowing, state ok."""
    rig.start_emulator()
    rig.start_daemon()
    sub = rig.subscribe()
    rig.wait("the first poses", lambda: len(sub.poses) >= 20 and rig.state_is("ok")(), START_TIMEOUT_S)
    return sub


def last_seq(sub: Subscriber) -> int:
    return max(p["seq"] for p in sub.poses)


def process_cpu_s(pid: int) -> float:
    """User and system CPU time of a process so far, all its threads (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def link_down_then_up(rig: Rig, sub: Subscriber, vcan: Any) -> float:
    """Row 1: down -> degraded with link_down; up -> poses again and state ok, on the same socket.
    Returns how long the link was down, s (the wait for `degraded` is part of it)."""
    vcan.down()
    down_at = time.monotonic()
    rig.wait("state degraded", lambda: rig.state_is("degraded")() and rig.last_status()["bus"]["link_down"])
    seq_down = last_seq(sub)
    cpu_before = process_cpu_s(rig.procs["daemon"].pid)
    time.sleep(1.0)
    cpu_down_s = process_cpu_s(rig.procs["daemon"].pid) - cpu_before
    print(f"link down 1 s: daemon CPU {cpu_down_s:.2f} s")
    vcan.up()
    outage_s = time.monotonic() - down_at
    # the loop waits for the next probe SYNC while the link is down; it spun until then (a whole core)
    assert cpu_down_s < 0.5, f"the daemon used {cpu_down_s:.2f} s of CPU in the 1 s the link was down"
    rig.wait("poses after the link returned", lambda: last_seq(sub) > seq_down + 2 * RATE_HZ)
    # a status made after them: the link's flags end `link_down` before the first SYNC is back, and a
    # status `ok` made then counts none of the SYNCs after the outage, nor its counter gap
    resumed_at = time.time()
    rig.wait("a status after the poses resumed", lambda: rig.last_status()["stamp"] > resumed_at)
    rig.wait("state ok", rig.state_is("ok"))
    status = rig.last_status()
    assert status["bus"]["opens"] == 1 and status["bus"]["losses"] == 0  # the socket stayed bound
    return outage_s


def deleted_and_recreated(rig: Rig, sub: Subscriber, vcan: Any) -> None:
    """Row 2: deleted -> degraded, bus lost; re-created -> reopened (backoff <= can.reopen_max_s = 5 s),
    poses again and state ok. The emulator's socket is unbound with the interface too (real nodes on
    a real bus would not notice), so it is stopped first and a new one answers once the interface is back."""
    rig.stop("emulate")
    vcan.delete()
    rig.wait("state degraded", lambda: rig.state_is("degraded")() and rig.last_status()["bus"]["losses"] == 1)
    seq_gone = last_seq(sub)
    vcan.create()
    rig.start_emulator()
    rig.wait("poses after re-creation", lambda: last_seq(sub) > seq_gone + RATE_HZ, START_TIMEOUT_S)
    rig.wait("state ok", rig.state_is("ok"))
    assert rig.last_status()["bus"]["opens"] == 2


def test_a_candump_recording_of_the_emulator_replays_like_its_own_recording(
        rig_factory: Callable[[str], Rig], vcan_channel: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The emulator as SYNC master (no daemon): what candump -L saw on the kernel's bus and what the
    emulator recorded of its own traffic give the same poses through `ipecd replay`. In real time:
    faster, the stamps between SYNCs shrink and the estimator's speed gate starts rejecting deltas."""
    if shutil.which("candump") is None:
        pytest.fail("candump is missing: apt-get install can-utils", pytrace=False)
    rig = rig_factory(vcan_channel)
    rig.start_candump()
    own = tmp_path / "emulator.log"
    time.sleep(1.0)  # candump is a C program: up at once
    emulator = rig.start_process("emulate", [sys.executable, "-m", "ipecd", "emulate", "--config", str(rig.config),
                                      "--scenario", SCENARIO, "--sync", "--speed", "1", "--no-zenoh",
                                      "--record", str(own)])
    assert emulator.wait(START_TIMEOUT_S + 60) == 0, rig.stderr("emulate")[-3000:]
    time.sleep(0.5)
    rig.stop("candump")

    (from_kernel, kernel_summary), (from_emulator, emulator_summary) = (replay(rig.recording, rig.config, capsys),
                                                                        replay(own, rig.config, capsys))
    assert len(from_kernel) > 100
    differing = [i for i, (a, b) in enumerate(zip(from_kernel, from_emulator, strict=False))
                 if (a["seq"], robot_pose(a)) != (b["seq"], robot_pose(b))]
    assert len(from_kernel) == len(from_emulator) and not differing, (
        f"{len(differing)} poses differ, first {from_kernel[differing[0]] if differing else None} against "
        f"{from_emulator[differing[0]] if differing else None}\ncandump -L: {kernel_summary}\n"
        f"emulator --record: {emulator_summary}\nemulator: {rig.stderr('emulate')[-1500:]}")


def test_row1_link_down_then_up_degraded_then_resumes_with_no_restart_and_no_distance_lost(
        rig_factory: Callable[[str], Rig], scratch_vcan) -> None:
    rig = rig_factory(scratch_vcan.name)
    sub = start_running(rig)
    pid = rig.procs["daemon"].pid
    # a bus-off first, with no restart frame after it: the link's down and up (a restart of the controller
    # that sends none) ends it, and link_down_then_up's `ok` needs that
    inject_error_frame(scratch_vcan.name, CAN_ERR_BUSOFF)
    rig.wait("bus-off shown", lambda: rig.state_is("degraded")() and rig.last_status()["bus"]["state"] == "bus-off")
    link_down_then_up(rig, sub, scratch_vcan)
    bus = rig.last_status()["bus"]
    assert (bus["state"], bus["link_resets"], bus["bus_off_seen"], bus["restarts"]) == ("error-active", 1, 1, 0)
    assert rig.procs["daemon"].pid == pid and rig.procs["daemon"].poll() is None

    # no distance lost: the path the daemon's poses trace is as long as the emulated robot's true
    # path over the same samples (IPEC's heading error bends the path, it does not shorten it;
    # a lost wheel delta would: 0.5 m/s x the outage)
    assert rig.stop("daemon") == 0
    rig.stop("emulate")
    truth = by_seq(read_jsonl(rig.truth))
    poses = [p for p in sub.poses if p["seq"] in truth]
    estimated_m, true_m = path_length_m(poses), path_length_m([truth[p["seq"]] for p in poses])
    assert true_m > 1.0 and estimated_m == pytest.approx(true_m, rel=0.02), (estimated_m, true_m)


def test_rows_3_2_4_missing_at_start_deleted_and_recreated_then_error_frames(
        rig_factory: Callable[[str], Rig], scratch_vcan) -> None:
    scratch_vcan.delete()
    rig = rig_factory(scratch_vcan.name)
    rig.start_daemon()
    sub = rig.subscribe()

    # row 3: missing at start -> `waiting` with the reason, and it starts working when the link appears
    rig.wait("state waiting", rig.state_is("waiting"), START_TIMEOUT_S)
    assert "no such device" in (rig.last_status()["bus"]["last_error"] or "").lower()
    assert rig.procs["daemon"].poll() is None
    scratch_vcan.create()
    rig.start_emulator()
    rig.wait("the first poses", lambda: len(sub.poses) >= 10 and rig.state_is("ok")(), START_TIMEOUT_S)

    # row 2, from bus-off: the interface re-created (a new ifindex, a new controller) ends it
    inject_error_frame(scratch_vcan.name, CAN_ERR_BUSOFF)
    rig.wait("bus-off shown", lambda: rig.state_is("degraded")() and rig.last_status()["bus"]["state"] == "bus-off")
    deleted_and_recreated(rig, sub, scratch_vcan)
    assert rig.last_status()["bus"]["link_resets"] == 1

    # row 4 (in the same run, to spare the VM a start of both processes): error frames are counted,
    # change the state shown, and are never decoded as data
    inject_error_frame(scratch_vcan.name, CAN_ERR_BUSOFF)
    rig.wait("bus-off shown", lambda: rig.state_is("degraded")() and rig.last_status()["bus"]["state"] == "bus-off")
    inject_error_frame(scratch_vcan.name, CAN_ERR_RESTARTED)
    inject_error_frame(scratch_vcan.name, CAN_ERR_CRTL, bytes([0, CAN_ERR_CRTL_RX_OVERFLOW]) + bytes(6))
    rig.wait("the restart and the overflow counted",
             lambda: rig.last_status()["error_frames"] == 4 and rig.state_is("ok")())
    status = rig.last_status()
    assert status["bus"]["bus_off_seen"] == 2 and status["bus"]["restarts"] == 1
    assert status["bus"]["controller_overflows"] == 1
    assert sum(status["decode_errors"].values()) == 0
    assert rig.stop("daemon") == 0


def sync_frames(channel: str, seconds: float) -> list[tuple[float, int]]:
    """(kernel receive stamp, counter) of every SYNC on `channel` over `seconds`, read as the daemon
    reads: a python-can socketcan bus with the protocol's kernel filters, through ipecd.rx."""
    from ipecd.bus import open_bus
    from ipecd.config import Can
    from ipecd.protocol import Codec, SyncFrame
    from ipecd.rx import SocketReader

    can_cfg = Can(interface="socketcan", channel=channel)
    codec, bus = Codec(can_cfg.ids, 14), open_bus(can_cfg, can_cfg.ids)
    reader = SocketReader(bus, "socketcan")
    out: list[tuple[float, int]] = []
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for frame in reader.read(0.05, 64):
                decoded = codec.decode(frame)
                if isinstance(decoded, SyncFrame):
                    out.append((frame.timestamp, decoded.counter))
    finally:
        reader.close()
        bus.shutdown()
    return out


def assert_kernel_schedule(channel: str, seconds: float, rel: float) -> list[tuple[float, int]]:
    """SYNC every 1 / RATE_HZ on average (within `rel`), counters one after the other, none missing,
    over `seconds` of the SYNCs on `channel` (returned). An interval a tenth of a period late or more is
    a stall of the VM, which the kernel does not make up (it re-arms from the late expiry) and the tuner
    does not take as latency: left out of the mean, three in 80 intervals at most and never fewer than
    three (only long intervals are left out: more would bias the mean fast). A window with more is
    measured again, up to five windows in all: a VM
    starved that long (6 stalls in 80 intervals, with other work loading both of the host's vCPUs) says
    nothing of the schedule, and two such windows in a row were one retry too few (review AC)."""
    for attempt in range(1, 6):
        frames = sync_frames(channel, seconds)
        intervals = [b[0] - a[0] for a, b in itertools.pairwise(frames)]
        kept = [i for i in intervals if i < 1.1 / RATE_HZ]
        stalls_allowed = max(3, 3 * len(intervals) // 80)
        if len(intervals) - len(kept) <= stalls_allowed:
            break
        print(f"kernel SYNC: {len(intervals) - len(kept)} stalls in {len(intervals)} intervals (attempt {attempt})")
    assert len(frames) >= 0.8 * RATE_HZ * seconds, len(frames)
    steps = [(b[1] - a[1]) % 256 for a, b in itertools.pairwise(frames)]
    assert set(steps) == {1}, steps
    assert len(intervals) - len(kept) <= stalls_allowed, intervals
    period, with_stalls = sum(kept) / len(kept), sum(intervals) / len(intervals)
    print(f"kernel SYNC: {1e3 * period:.3f} ms on average over {len(kept)} intervals, "
          f"{len(intervals) - len(kept)} stalls left out (mean with them {1e3 * with_stalls:.3f} ms)")
    assert period == pytest.approx(1.0 / RATE_HZ, rel=rel), (period, intervals)
    return frames


def test_kernel_timer_the_kernel_keeps_the_sync_through_link_down_and_re_creation_and_ends_it_with_the_process(
        rig_factory: Callable[..., Rig], scratch_vcan) -> None:
    """sync.timer kernel: the broadcast manager sends the SYNC; the daemon samples on its loop-back.
    Rows 1 and 2 of the fault matrix again, since the cycle must survive the first and be started
    again after the second; and a SIGKILLed daemon leaves no SYNC behind (the kernel ends the cycle
    with the socket), where a daemon-timed one could only stop sending."""
    rig = rig_factory(scratch_vcan.name, timer="kernel")
    sub = start_running(rig)
    status = rig.last_status()
    assert status["sync"]["timer"] == "kernel" and status["sync"]["kernel_cycle"] is True
    assert status["sync"]["missed_slots"] == 0 and status["sync"]["sent"] > 0
    # the broadcast manager re-arms its timer from each expiry, so at first SYNCs come every period
    # plus the timer's latency (~0.5 ms in the VM); the daemon shortens the interval to make up
    first = assert_kernel_schedule(scratch_vcan.name, 3.0, rel=0.05)
    untuned_excess = (first[-1][0] - first[0][0]) / (len(first) - 1) * RATE_HZ - 1.0
    assert "the kernel sends it every 50.000 ms from counter 0 on" in rig.stderr("daemon")

    # row 1: the cycle is the kernel's and goes on through the outage; the poses resume, no restart.
    # The broadcast manager moves on to its next frame when a send fails, so the SYNCs of the outage
    # show as a counter gap, as those of another master that went on sending would. An 8-bit counter
    # tells a gap from a restart only below 128 SYNCs (ipecd/sampler.py): an outage longer than that
    # (6.4 s at 20 Hz; a slow VM can take that long to report `degraded`) shows as a sync jump instead
    before = rig.last_status()
    outage_s = link_down_then_up(rig, sub, scratch_vcan)
    after = rig.last_status()
    gaps = after["counter_gaps"] - before["counter_gaps"]
    jumps = after["sampler"]["sync_jumps"] - before["sampler"]["sync_jumps"]
    if outage_s * RATE_HZ < 128 - RATE_HZ:  # a second's margin
        assert gaps >= RATE_HZ // 2, (outage_s, gaps, jumps)  # the link was down >= 1 s
    else:
        assert gaps >= RATE_HZ // 2 or jumps == 1, (outage_s, gaps, jumps)

    # row 2: the bus is reopened and the cycle started again on it, its counters going on from the
    # last SYNC seen: no gap, no jump
    before = rig.last_status()
    deleted_and_recreated(rig, sub, scratch_vcan)
    status = rig.last_status()
    assert status["sync"]["kernel_cycle"] is True and status["counter_gaps"] == before["counter_gaps"]
    assert status["sampler"]["sync_jumps"] == before["sampler"]["sync_jumps"] and status["sync"]["missed_slots"] == 0
    assert rig.stderr("daemon").count("the kernel sends it every") == 2

    # by now the interval is tuned (and kept through the reopen): the rate is the configured one.
    # Where the timer's latency is small (bare metal) there was little to tune; in the VM there was.
    # Over 10 s, not fewer: the VM's latency, a second's mean of it, went from 304 to 1149 µs within
    # one run (0.6 to 2.3 % of the period), and the rate over a few seconds follows it, as any tuning
    # from past windows must (docs/sync-timer.md): CI measured it 0.53 and 0.86 % fast over 4 s
    if untuned_excess > 0.002:
        assert status["sync"]["kernel_interval_us"] < 1e6 / RATE_HZ, (untuned_excess, status["sync"])
    print(f"kernel SYNC: untuned {100 * untuned_excess:.2f} % slow; "
          f"interval tuned to {status['sync']['kernel_interval_us']} µs")
    assert isinstance(status["sync"]["kernel_latency_us"], float), status["sync"]  # windows were measured
    seen = len(sub.statuses)
    try:
        assert_kernel_schedule(scratch_vcan.name, 10.0, rel=0.005)
    finally:
        print("kernel SYNC: the tuner's windows meanwhile, latency / interval set, µs:",
              [(s["sync"]["kernel_latency_us"], s["sync"]["kernel_interval_us"]) for s in sub.statuses[seen:]])

    # a daemon killed outright: its sockets close with the process, and the kernel's cycle with them
    rig.procs["daemon"].kill()
    rig.procs["daemon"].wait(10)
    rig.stopped.add("daemon")
    assert sync_frames(scratch_vcan.name, 1.0) == []


def test_kernel_timer_sigterm_exits_cleanly_and_leaves_no_sync_on_the_bus(
        rig_factory: Callable[..., Rig], scratch_vcan) -> None:
    rig = rig_factory(scratch_vcan.name, timer="kernel")
    rig.start_daemon()
    rig.subscribe()
    rig.wait("the daemon's status", lambda: rig.last_status() is not None, START_TIMEOUT_S)
    rig.wait("the kernel's SYNC on the bus", lambda: len(sync_frames(scratch_vcan.name, 0.5)) > 0)
    assert rig.stop("daemon") == 0
    assert sync_frames(scratch_vcan.name, 1.0) == []


def test_the_vm_runner_sees_the_environment_it_promises() -> None:
    """Under IPECD_REQUIRE_VCAN=1 (the VM, or a native run under IPECD_REQUIRE_ALL=1) both interfaces of
    the suite exist, and a missing one would fail, not skip."""
    if os.environ.get("IPECD_REQUIRE_VCAN") != "1":
        pytest.skip("only meaningful under IPECD_REQUIRE_VCAN=1 (tests/vm/run-vcan-tests)")
    for name in (os.environ.get("IPECD_TEST_CAN", "vcan0"), os.environ.get("IPECD_TEST_CANFD", "vcanfd0")):
        assert Path("/sys/class/net", name).exists(), name
