"""Live daemon: latency, lost samples, capacity, CPU and memory, with every part in its own process.

    python bench/bench_live.py [--short] [--seconds S] [--minutes M] [--rates R,R,...]
    python bench/bench_live.py --profile HZ | --breakdown HZ [--seconds S] [--priority fifo]

The set-up is the one a user has, on this host's `udp_multicast` python-can bus (a group address and
UDP port of its own, so parallel runs do not hear each other):

- `ipecd emulate` (follow mode: answers the daemon's SYNC with the `random-50m` world, looped);
- the daemon, `ipecd --config FILE`: SYNC master at `sync.rate_hz`, Zenoh peer listening on
  tcp/127.0.0.1:<free port>, multicast scouting off. With `--latency-master nodes` the emulator
  produces SYNC (`--sync`) and the daemon follows (`sync.produce: false`): a SYNC slot the emulator
  is late for is then sent late, not skipped, so every sample still comes, and the daemon's own
  timer is out of the question;
- a Zenoh subscriber process (this file with `--subscriber`) that stamps every pose on arrival with
  `time.time()` before doing anything else with it;
- this process, which taps the bus with a raw UDP socket and keeps the kernel's receive timestamp
  (SO_TIMESTAMPNS, CLOCK_REALTIME) of every frame: the *bus timestamp*. The daemon's socket receives
  each datagram at the same moment (one multicast loopback delivery on one host), so it is the time
  the daemon could first see the frame.

Latency of a pose = its arrival in the subscriber - the bus timestamp of the last of the three node
frames of its sample (its SYNC on the bus: the one with the pose's counter nearest the pose's stamp).
Both are CLOCK_REALTIME on one host: no offset to estimate. Also shown: arrival - the pose's own
`stamp` (the daemon's send time of the SYNC), which adds the nodes' answer time.

Lost samples: seqs missing from the subscriber's stream (no node answered in time, or Zenoh dropped
the pose), plus poses estimated without one of the three nodes (its frame missed the sampler's
window), plus SYNC slots the daemon missed (was too late for), plus SYNCs whose send failed, all counted over
the measurement window (the daemon's statuses that bracket it give the last three).

Capacity (3): the rate is raised until two windows in a row lose samples; the capacity is the highest
rate that delivered >= 99 % of its nominal samples with none lost, every lower rate of the sweep too.
It is printed against two limits of a saturated classic CAN bus at 1 Mbit/s, each output line naming
which:
- frames/s against 8-byte frames, the issue's definition and the contract of its target. An 8-byte
  frame with a standard identifier is SOF 1 + identifier 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + data 64
  + CRC 15 = 98 bits that are stuffed (a complement bit after five equal ones, the stuff bit starting
  the next run: at most 1 + floor((98 - 5) / 4) = 24), then CRC delimiter 1 + ACK 2 + EOF 7 +
  intermission (IFS) 3 = 13 bits that are not: 111 bits unstuffed, 135 at worst, 9 009..7 407
  frames/s. Random bits stuff about 98/32 ~= 3 of the 98 (~114 bits, ~8 750 frames/s); the issue's
  "about 8 900" is the unstuffed 9 009 less a stuff bit or two. The target (issue 7) is twice that on
  the live path: >= 17 800 frames/s, i.e. 4 450 samples/s of 4 frames.
- samples/s against the protocol's own saturation. Protocol v1 is not all 8-byte frames (SYNC 1
  byte, JOINT_ANGLE 4): an n-byte frame is 47 + 8n bits with at most floor((33 + 8n) / 4) stuff bits,
  so a sample (SYNC + 2 x 8 bytes + 4 bytes) is 55 + 2 x 111 + 79 = 356 bits unstuffed, 65 + 2 x 135
  + 95 = 430 at worst. `wire_bits_per_sample` counts the real stuffing, with the real CRC-15, over
  the frames of bench_replay's cached emulator log and prints it with the capacity: 376.8 bits a
  sample (the wheel frames 117.6 bits each: their counters stuff more than random bits do), so a
  1 Mbit/s bus saturates at ~2 654 samples/s of this protocol.

CPU (4): utime + stime of each process from /proc/PID/stat over the window, as a share of one core;
RSS from /proc/PID/status VmRSS. `--minutes M`: the daemon at 1 kHz for M minutes, RSS after the
warm-up and at the end (default 10; `--short`: the 1 kHz latency window's RSS stands in). Its nodes
are the responder and nothing taps the bus: the tap keeps ~283 B a datagram for the latency, which
this figure does not need, and shares the CPU.

Where the CPU goes: `--profile HZ` runs the daemon's loop under cProfile (which inflates small
functions); `--breakdown HZ` counts the loop thread's CPU time per part of the loop instead, with a
clock read around each part only (bench/support/parts_probe.py), and prints it per sample as a tree.

Nothing here asserts: tests/test_bench_short.py runs `--short` and checks only that it ran.
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import functools
import json
import os
import platform
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling bench_timer (python -P drops the dir)

import bench_timer  # noqa: E402

SO_TIMESTAMPNS = 35  # Linux asm-generic/socket.h; the socket module does not export it
SO_RXQ_OVFL = 40  # ditto: each datagram comes with the socket's count of datagrams dropped so far (queue full)
TAP_BUFFER_BYTES = 8 << 20
TapSample = tuple[float, dict[str, float]]  # a SYNC's bus timestamp, its answers' by node
SCENARIO = "random-50m"
RESPONDER = Path(__file__).resolve().parent / "support" / "responder.py"
PARTS_PROBE = Path(__file__).resolve().parent / "support" / "parts_probe.py"
TIMER = Path(bench_timer.__file__)
START_TIMEOUT_S = 30.0
WARMUP_S = 1.5
CLK_TCK = os.sysconf("SC_CLK_TCK")
# the daemon, its main thread profiled between SIGUSR1 and SIGUSR2 (bench_live.py --profile)
PROFILED_DAEMON = """
import cProfile, signal, sys, time
from ipecd.cli import entry
out = sys.argv[1]
profile = cProfile.Profile(time.thread_time)
signal.signal(signal.SIGUSR1, lambda *_: profile.enable())
signal.signal(signal.SIGUSR2, lambda *_: (profile.disable(), profile.dump_stats(out)))
entry(sys.argv[2:])  # the daemon's own exit (ipecd.cli.entry: no finalization once Zenoh is loaded)
"""
# how the three measured processes are scheduled: as any process, at a higher CFS weight, or real-time
# (what a deployment does with systemd's Nice= or CPUSchedulingPolicy=fifo); the last two need root
PRIORITY_PREFIX = {"default": [], "nice": ["nice", "-n", "-10"], "fifo": ["chrt", "--fifo", "10"]}
BUS_BITS_PER_S = 1_000_000
SATURATED_FPS = 8900  # 8-byte frames a second on a saturated 1 Mbit/s bus: the issue's definition
SUSTAINED_SHARE = 0.99  # of the nominal rate a capacity window must deliver to count
# issue 7's targets, each read where it is judged (here and in bench/table.py)
TARGETS = {"p99_ms_1k": 1.0, "cpu_1k": 35.0, "cpu_100": 5.0, "capacity_fps": 2 * SATURATED_FPS, "rss_mb": 120.0,
           "rss_drift": 0.05, "ipec_step_us": 20.0}


# --- the wire: bits of a classic CAN frame -------------------------------------------------------

def crc15(bits: list[int]) -> int:
    """CAN's CRC-15 (polynomial 0x4599) of a bit string, most significant bit first."""
    crc = 0
    for bit in bits:
        top = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= 0x4599
    return crc


def stuff_bits(bits: list[int]) -> int:
    """Stuff bits a transmitter inserts: one after each five equal bits, itself the first of the next run."""
    count, run, last = 0, 0, -1
    for bit in bits:
        run, last = (run + 1, bit) if bit == last else (1, bit)
        if run == 5:
            count, run, last = count + 1, 1, 1 - bit
    return count


def can_frame_bits(can_id: int, data: bytes) -> int:
    """Bits on the wire of a classic CAN data frame with a standard identifier: SOF to CRC stuffed,
    then the 13 bits of CRC delimiter, ACK, EOF and intermission."""
    def msb(value: int, width: int) -> list[int]:
        return [(value >> i) & 1 for i in range(width - 1, -1, -1)]

    bits = [0, *msb(can_id, 11), 0, 0, 0, *msb(len(data), 4), *msb(int.from_bytes(data), 8 * len(data))]
    bits += msb(crc15(bits), 15)
    return len(bits) + stuff_bits(bits) + 13


@functools.cache
def wire_bits_per_sample() -> float:
    """Mean bits a sample takes on the wire, over the protocol's real frames: bench_replay's cached
    emulator log (its short one), each frame with its real CRC and stuffing."""
    import bench_replay

    from ipecd import candump_log, config

    sync_id = config.load().can.ids.sync
    bits = samples = 0
    for frame in candump_log.frames(bench_replay.make_log(*bench_replay.SHORT)):
        bits += can_frame_bits(frame.arbitration_id, bytes(frame.data))
        samples += frame.arbitration_id == sync_id
    return bits / samples


# --- the subscriber process ---------------------------------------------------------------------

def subscriber_main(endpoint: str, prefix: str, out: str) -> int:
    """Stamp each pose on arrival; keep every status; write them to `out` on SIGTERM."""
    import zenoh

    from ipecd import signals

    arrivals: list[tuple[float, bytes]] = []
    statuses: list[tuple[float, bytes]] = []
    stop = threading.Event()
    signals.handle({signal.SIGTERM: stop.set})
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        clock = time.time
        pose_sub = session.declare_subscriber(f"{prefix}/pose",
                                              lambda s: arrivals.append((clock(), s.payload.to_bytes())))
        status_sub = session.declare_subscriber(f"{prefix}/status",
                                                lambda s: statuses.append((clock(), s.payload.to_bytes())))
        print("subscribed", flush=True)
        first_told = False
        while not stop.wait(0.05):
            if arrivals and not first_told:
                print("first pose", flush=True)
                first_told = True
        pose_sub.undeclare()
        status_sub.undeclare()
    poses = [(t, json.loads(p)) for t, p in arrivals]
    data = {"poses": [(t, m["seq"], m["stamp"]) for t, m in poses],
            "statuses": [(t, json.loads(p)) for t, p in statuses]}
    Path(out).write_text(json.dumps(data), encoding="utf-8")
    return 0


# --- the bus tap (in this process) ----------------------------------------------------------------

class BusTap:
    """Every datagram of the udp_multicast group with its kernel receive time, decoded after the run."""

    def __init__(self, group: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, TAP_BUFFER_BYTES)
        self.sock.bind(("", port))
        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                             socket.inet_aton(group) + struct.pack("@I", socket.INADDR_ANY))
        self.sock.settimeout(0.1)
        self.records: list[tuple[bytes, float]] = []
        self.dropped = 0  # datagrams the kernel dropped, the tap's receive queue full (SO_RXQ_OVFL)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-tap", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        recvmsg, append = self.sock.recvmsg, self.records.append
        ancsize = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
        while not self._stop.is_set():
            try:
                data, anc, _flags, _addr = recvmsg(512, ancsize)
            except TimeoutError:
                continue
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("@ll", raw[:16])
                    append((data, sec + nsec * 1e-9))
                elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                    self.dropped = struct.unpack("@I", raw[:4])[0]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()

    def frames(self) -> Iterator[tuple[float, Any]]:
        """(bus timestamp, decoded frame) of every protocol frame tapped."""
        from can.interfaces.udp_multicast.utils import unpack_message

        from ipecd.protocol import Codec

        codec = Codec()
        for data, stamp in self.records:
            try:
                yield stamp, codec.decode(unpack_message(data))
            except Exception:  # noqa: BLE001 - a stranger on the group is not ours to measure
                continue


def bus_samples(frames: Iterable[tuple[float, Any]]) -> dict[int, list[TapSample]]:
    """SYNC counter -> every sample with that counter on the bus, in bus order: its SYNC's bus
    timestamp and those of the node frames that answered it."""
    from ipecd.protocol import SyncFrame

    by_counter: dict[int, list[TapSample]] = {}
    for stamp, frame in frames:
        if isinstance(frame, SyncFrame):
            by_counter.setdefault(frame.counter, []).append((stamp, {}))
        elif frame.counter in by_counter:
            by_counter[frame.counter][-1][1][frame.node] = stamp
    return by_counter


def nearest_sync(samples: dict[int, list[TapSample]], seq: int, stamp: float, period_s: float) -> TapSample | None:
    """The sample on the bus of a pose: the SYNC with its counter (seq mod 256) nearest its stamp, within
    64 periods (a quarter of the counter's turn: unambiguous). Not by seq alone: the daemon unwraps
    counters from the first SYNC it heard, which may be a multiple of 256 SYNCs after the bus's first
    (a daemon following a SYNC already running). Not within half a period: as SYNC master the daemon
    stamps a pose's sample after its send returns, and a send preempted for longer would drop exactly
    the poses with the worst latency."""
    candidates = samples.get(seq % 256, [])
    i = bisect.bisect_left(candidates, stamp, key=lambda c: c[0])
    near = min(candidates[max(0, i - 1):i + 1], key=lambda c: abs(c[0] - stamp), default=None)
    return near if near is not None and abs(near[0] - stamp) < 64 * period_s else None


# --- one live run ---------------------------------------------------------------------------------

def proc_cpu_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds: utime and stime, fields 14 and 15 of /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) / CLK_TCK, int(fields[12]) / CLK_TCK


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds per thread name (/proc/PID/task/TID/stat; Zenoh's runtime threads are named)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        key = name.rstrip("0123456789-") or name
        out[key] = out.get(key, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def wakeups(pid: int) -> int:
    """Times the daemon's loop thread (the main thread, TID = PID) was switched in: its voluntary and
    involuntary context switches, /proc/PID/task/PID/status. Each costs a wake-up on this VM."""
    counts = [int(line.split()[1]) for line in Path(f"/proc/{pid}/task/{pid}/status").read_text().splitlines()
              if "ctxt_switches:" in line]
    return sum(counts)


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@dataclass
class RunResult:
    rate_hz: float
    window_s: float
    latency_ms: list[float] = field(default_factory=list)
    from_sync_ms: list[float] = field(default_factory=list)
    answer_ms: list[float] = field(default_factory=list)  # SYNC on the bus -> last node frame on the bus
    expected: int = 0
    delivered_hz: float = 0.0  # samples seen per second of the window
    missing: int = 0
    incomplete: int = 0
    missed_slots: int = 0
    send_failed: int = 0  # SYNCs the daemon's send gave up on: their samples never were
    unmatched: int = 0  # poses with no SYNC of their counter on the tap within 64 periods of their stamp
    poses: int = 0  # poses of the window received; the timed ones are latency_ms
    untimed: dict[str, int] = field(default_factory=dict)  # the others, by why they have no latency (tap runs)
    tap_dropped: int | None = None  # datagrams the tap's socket dropped over the run (SO_RXQ_OVFL); None: no tap
    never_estimated: int = 0  # of the missing: samples the daemon had no pose for (its status says)
    cpu: dict[str, float] = field(default_factory=dict)  # % of one core, user + system
    daemon_sys: float = 0.0  # the system part of cpu["daemon"]
    daemon_threads: dict[str, float] = field(default_factory=dict)  # % of one core per thread name
    rss_mb: dict[str, float] = field(default_factory=dict)
    wakeups: int = 0  # context switches of the daemon's loop thread over the window
    probe_slots: int = 0  # bench_timer.py alongside (`probe`): its slots and the ones it missed
    probe_missed: int = 0
    rss_trace: list[tuple[float, float]] = field(default_factory=list)  # (s into window, daemon MB)
    daemon_latency_ms: dict[str, Any] = field(default_factory=dict)
    daemon_age_ms: dict[str, Any] = field(default_factory=dict)  # the status's age_ms: bus stamp -> put
    steal_ms: float = 0.0  # time the host ran something else on this VM's vCPUs during the window, all vCPUs
    problem: str | None = None

    @property
    def lost(self) -> int:
        return self.missing + self.incomplete + self.missed_slots + self.send_failed

    @property
    def slots(self) -> int:
        """The SYNC slots of the window (60 000 at 1 kHz for 60 s): the denominator of the lost samples, the
        slots a late SYNC master skipped among them (a skipped slot does not advance the seq)."""
        return round(self.rate_hz * self.window_s)

    @property
    def kept_up(self) -> bool:
        """Zero loss at (nearly) the nominal rate: a SYNC master that fell behind loses no seq, only rate."""
        return not self.problem and not self.lost and self.delivered_hz >= SUSTAINED_SHARE * self.rate_hz

    @property
    def split(self) -> str:
        """The lost samples by kind, as every table prints them: (missing/incomplete/missed slots/failed sends)."""
        return f"({self.missing}/{self.incomplete}/{self.missed_slots}/{self.send_failed}){self.missing_why}"

    @property
    def missing_why(self) -> str:
        """Where the missing poses went, when some are: the daemon's side or Zenoh's."""
        if not self.missing:
            return ""
        return (f"; of the {self.missing} missing, {self.never_estimated} never estimated (SYNC not received or "
                f"no answer), {self.missing - self.never_estimated} published and not received")


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def _wait_line(proc: subprocess.Popen[str], want: str, timeout_s: float,
               alive: Callable[[], bool] = lambda: True) -> bool:
    """Read `proc`'s stdout until a line equal to `want`, in a helper thread so the timeout holds;
    give up early once `alive()` is false (the process that was to cause the line has exited)."""
    seen = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == want:
                seen.set()
                return

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while not seen.wait(0.2) and time.monotonic() < deadline and alive():
        pass
    return seen.is_set()


def _counters(status: dict[str, Any]) -> tuple[int, int, int, int]:
    """(samples estimated without one of their nodes, SYNC slots missed, SYNC sends that failed,
    samples the daemon had no pose for) so far. The last are SYNCs it never received (following) and
    samples no node answered: the subscriber counts them as missing seqs, and the rest of the missing
    ones Zenoh or the subscriber dropped."""
    sampler, sync = status["sampler"], status["sync"]
    return (sampler["samples"] - sampler["complete"] - status["empty_samples"], sync["missed_slots"],
            sync["send_failed"], status["counter_gaps"] + status["empty_samples"])


_percentile = bench_timer.percentile  # nearest rank


def live_run(rate_hz: float, window_s: float, tmp: Path, rss_every_s: float = 0.0,
             profile_to: Path | None = None, priority: str = "default", nodes: str = "emulator",
             daemon_syncs: bool = True, probe: bool = False, profiler: str = "cprofile") -> RunResult:
    """Nodes, daemon and subscriber processes at `rate_hz`; measure over `window_s` after a warm-up.
    `nodes`: "emulator" (`ipecd emulate`, the world model; the bus tap measures latency) or
    "responder" (bench/support/responder.py, for the capacity sweep and the memory run; no tap: latency is
    not their question).
    `daemon_syncs`: the daemon is the SYNC master (`sync.produce: true`), else the responder is
    (`--sync`) and the daemon follows.
    `probe`: run bench_timer.py alongside over the window, at the same rate and scheduling: the slots a
    bare timer misses in the same minutes, the machine's share of the daemon's missed slots.
    `profile_to`: profile the daemon's main thread (its loop) over the window and write the result
    there: with cProfile, timed by the CPU time of that thread (a pstats file), or with `profiler`
    "parts", the CPU time of that thread per part of the loop (bench/support/parts_probe.py, JSON)."""
    result = RunResult(rate_hz, window_s)
    tag = f"{os.getpid()}-{rate_hz:g}-{time.monotonic_ns()}"
    digest = zlib.crc32(tag.encode())
    group = f"239.{(digest >> 16) & 0xFF}.{(digest >> 8) & 0xFF}.{max(digest & 0xFF, 1)}"
    port, endpoint, name = _free_udp_port(), f"tcp/127.0.0.1:{_free_tcp_port()}", f"bench{digest & 0xFFFF}"
    cfg = tmp / f"live-{rate_hz:g}.yaml"
    cfg.write_text(f"name: {name}\ncan: {{interface: udp_multicast, channel: '{group}'}}\n"
                   f"sync: {{produce: {str(daemon_syncs).lower()}, rate_hz: {rate_hz:g}}}\n"
                   f"zenoh: {{mode: peer, multicast_scouting: false, listen: ['{endpoint}']}}\n", encoding="utf-8")
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": port}), "PYTHONFAULTHANDLER": "1"}  # see wait_exit
    out = tmp / f"sub-{rate_hz:g}.json"
    prefix = PRIORITY_PREFIX[priority]
    ipecd = [*prefix, sys.executable, "-m", "ipecd", "--log-level", "warning"]  # a subcommand's --config is its own
    tap = BusTap(group, port) if nodes == "emulator" else None
    procs: dict[str, subprocess.Popen[str]] = {}
    try:
        with (tmp / f"emulator-{rate_hz:g}.err").open("w") as emu_err, \
                (tmp / f"daemon-{rate_hz:g}.err").open("w") as daemon_err:
            procs["subscriber"] = subprocess.Popen(
                [*prefix, sys.executable, __file__, "--subscriber", endpoint, f"ipecd/{name}", str(out)],
                stdout=subprocess.PIPE, env=env, text=True)
            node_cmd = ([*ipecd, "emulate", "--config", str(cfg), "--scenario", SCENARIO, "--loop", "--no-zenoh",
                         *([] if daemon_syncs else ["--sync"])]
                        if nodes == "emulator" else
                        [*prefix, sys.executable, str(RESPONDER), "--config", str(cfg),
                         *([] if daemon_syncs else ["--sync"])])
            procs["nodes"] = subprocess.Popen(node_cmd, stdout=subprocess.DEVNULL, stderr=emu_err, env=env, text=True)
            daemon = [*ipecd, "--config", str(cfg)]
            if profile_to is not None:
                daemon[len(prefix) + 1:len(prefix) + 3] = (["-c", PROFILED_DAEMON, str(profile_to)]
                                                           if profiler == "cprofile" else
                                                           [str(PARTS_PROBE), str(profile_to)])
            procs["daemon"] = subprocess.Popen(daemon, stdout=subprocess.DEVNULL, stderr=daemon_err, env=env,
                                               text=True)
            if not _wait_line(procs["subscriber"], "first pose", START_TIMEOUT_S,
                              alive=lambda: procs["daemon"].poll() is None):
                daemon_err.flush()  # the temporary directory goes with the run: say what the daemon said
                said = Path(daemon_err.name).read_text().strip().splitlines()[-1:] or ["nothing"]
                exited = procs["daemon"].poll()
                when = f"the daemon exited ({exited})" if exited is not None else f"within {START_TIMEOUT_S:.0f} s"
                result.problem = f"no pose: {when}; the daemon said: {said[0]}"
                return result
            time.sleep(WARMUP_S)
            pids = {k: p.pid for k, p in procs.items()}
            cpu0 = {k: proc_cpu_s(pid) for k, pid in pids.items()}
            steal0 = bench_timer.steal_s()
            threads0 = thread_cpu_s(pids["daemon"])
            wakeups0 = wakeups(pids["daemon"])
            if probe:
                procs["probe"] = subprocess.Popen([*prefix, sys.executable, str(TIMER), "--rate", f"{rate_hz:g}",
                                                   "--seconds", f"{window_s:g}"], stdout=subprocess.PIPE, text=True)
            t0_wall, t0 = time.time(), time.monotonic()
            if profile_to is not None:
                procs["daemon"].send_signal(signal.SIGUSR1)
            result.rss_trace.append((0.0, proc_rss_mb(pids["daemon"])))
            while (now := time.monotonic()) < t0 + window_s:
                time.sleep(min(rss_every_s or window_s, t0 + window_s - now))
                if rss_every_s:
                    result.rss_trace.append((time.monotonic() - t0, proc_rss_mb(pids["daemon"])))
            if profile_to is not None:
                procs["daemon"].send_signal(signal.SIGUSR2)
            elapsed = time.monotonic() - t0
            t1_wall = time.time()
            cpu1 = {k: proc_cpu_s(pid) for k, pid in pids.items()}
            result.steal_ms = 1e3 * (bench_timer.steal_s() - steal0)
            result.wakeups = wakeups(pids["daemon"]) - wakeups0
            result.cpu = {k: 100.0 * (sum(cpu1[k]) - sum(cpu0[k])) / elapsed for k in pids}
            result.daemon_sys = 100.0 * (cpu1["daemon"][1] - cpu0["daemon"][1]) / elapsed
            result.daemon_threads = {name: 100.0 * (cpu - threads0.get(name, 0.0)) / elapsed
                                     for name, cpu in thread_cpu_s(pids["daemon"]).items()}
            result.rss_mb = {k: proc_rss_mb(pid) for k, pid in pids.items()}
            result.rss_trace.append((elapsed, result.rss_mb["daemon"]))
            if probe:
                out_probe, _ = procs["probe"].communicate(timeout=30)
                slots, missed = bench_timer.parse_row(out_probe)[:2]
                result.probe_slots, result.probe_missed = int(slots), int(missed)
            time.sleep(max(0.2, 10.0 / rate_hz))  # poses after the window: its last edge's losses are counted
            errs = {"daemon": Path(daemon_err.name), "nodes": Path(emu_err.name)}
            for key in ("daemon", "nodes", "subscriber"):  # the daemon's final status reaches the subscriber
                procs[key].send_signal(signal.SIGTERM)
                wait_exit(procs[key], key, 20 if key != "subscriber" else 60 + window_s / 5,  # it parses every pose
                          errs.get(key))
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        if tap is not None:
            tap.close()
    on_bus = bus_samples(tap.frames()) if tap is not None else {}
    result.tap_dropped = tap.dropped if tap is not None else None
    _analyse(result, json.loads(out.read_text()), on_bus, t0_wall, t1_wall)
    return result


def wait_exit(proc: subprocess.Popen[str], name: str, timeout_s: float, err: Path | None) -> None:
    """Wait for a process that was told to stop. One that does not stop is made to write its Python
    stacks (faulthandler's SIGABRT; PYTHONFAULTHANDLER=1 in its environment) to its stderr, and the
    error shows that stderr's end: what it was stuck in, not only that it was."""
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            pass  # the caller kills it
        said = err.read_text(errors="replace")[-4000:] if err is not None else "(see this process's stderr)"
        raise RuntimeError(f"the {name} ({proc.args}) did not exit within {timeout_s:g} s of SIGTERM; "
                           f"its stderr ends:\n{said}") from None


def window_poses(all_poses: list[Any], t0: float, t1: float) -> tuple[list[Any], int, str | None]:
    """(the poses (arrival, seq, stamp) whose SYNC was sent inside [t0, t1), the samples of the window, why the
    latter is short if it is). The samples of the window run from the seq after the last pose stamped before
    t0 to the one before the first stamped at or after t1: a pose lost at either edge of the window is
    counted (the seqs inside it alone would leave them out). A sample lost just outside an edge counts too,
    which can only make a zero-loss verdict stricter."""
    poses = [(arrival, seq, stamp) for arrival, seq, stamp in all_poses if t0 <= stamp < t1]
    if not poses:
        return poses, 0, "no pose inside the window"
    seqs = [seq for _, seq, _ in poses]
    outside = [seq for _, seq, stamp in all_poses if not t0 <= stamp < t1]
    first = max((seq for seq in outside if seq < min(seqs)), default=None)
    last = min((seq for seq in outside if seq > max(seqs)), default=None)
    problem = None
    if first is None or last is None:
        problem = f"no pose {'before' if first is None else 'after'} the window: its edge's losses uncounted"
        first, last = min(seqs) - 1 if first is None else first, max(seqs) + 1 if last is None else last
    return poses, last - first - 1, problem


def untimed(poses: int, on_bus: int, complete: int, timed: int) -> dict[str, int]:
    """The poses with no latency, by why: of `poses`, `on_bus` had their SYNC on the tap, `complete` three
    answers there too, `timed` arrived after the last of them."""
    return {"no SYNC of its counter on the tap": poses - on_bus,
            "fewer than three answers on the tap": on_bus - complete,
            "arrived before its last answer": complete - timed}


def _analyse(result: RunResult, sub: dict[str, Any], tap: dict[int, list[TapSample]], t0: float, t1: float) -> None:
    """Latencies and losses of the samples whose SYNC was sent inside the window [t0, t1]."""
    poses, result.expected, result.problem = window_poses(sub["poses"], t0, t1)
    if not poses:
        return
    seqs = {seq for _, seq, _ in poses}
    result.missing = result.expected - len(seqs)
    result.delivered_hz = len(seqs) / (t1 - t0)
    on_bus = [(arrival, near) for arrival, seq, stamp in poses
              if (near := nearest_sync(tap, seq, stamp, 1.0 / result.rate_hz)) is not None]
    result.poses = len(poses)
    result.unmatched = len(poses) - len(on_bus) if tap else 0
    complete = [(arrival, sync, max(answers.values())) for arrival, (sync, answers) in on_bus if len(answers) == 3]
    # a pose that left before its sample's last frame was estimated without it (incomplete): no latency
    result.latency_ms = sorted(v for arrival, _, last in complete if (v := 1e3 * (arrival - last)) >= 0.0)
    if tap:
        result.untimed = untimed(len(poses), len(on_bus), len(complete), len(result.latency_ms))
    result.from_sync_ms = sorted(1e3 * (arrival - stamp) for arrival, _, stamp in poses)
    result.answer_ms = sorted(1e3 * (last - sync) for _, sync, last in complete)
    # the daemon's counters from its last status stamped at or before t0 to its first at or after t1
    # (its final one, sent on SIGTERM): no second of the window unobserved, up to one a status period
    # (1 s) past each end counted too, which can only make a zero-loss verdict stricter
    before = [s for _, s in sub["statuses"] if s["stamp"] <= t0][-1:]
    after = [s for _, s in sub["statuses"] if s["stamp"] >= t1][:1]
    if not (before and after):
        result.problem = f"no status of the daemon {'before' if not before else 'after'} the window"
        return
    (i0, m0, f0, n0), (i1, m1, f1, n1) = _counters(before[0]), _counters(after[0])
    result.incomplete, result.missed_slots, result.send_failed = i1 - i0, m1 - m0, f1 - f0
    result.never_estimated = min(n1 - n0, result.missing)  # the bracket reaches past the window
    result.daemon_latency_ms = after[0].get("latency_ms", {})
    result.daemon_age_ms = after[0].get("age_ms", {})


# --- the report -----------------------------------------------------------------------------------

def _fmt_latency(r: RunResult) -> str:
    lat = r.latency_ms
    if not lat:
        return f"{'-':>7} {'-':>7} {'-':>7} {'-':>7}"
    return " ".join(f"{_percentile(lat, q):7.3f}" for q in (0.5, 0.99, 0.999)) + f" {lat[-1]:7.3f}"


def timed(r: RunResult) -> str:
    """How many of the window's poses have a latency, why the others have none, and what the tap lost."""
    why = ", ".join(f"{n} {reason}" for reason, n in r.untimed.items() if n) or "none untimed"
    drops = ("not checked (no tap)" if r.tap_dropped is None else
             f"{r.tap_dropped} datagrams dropped by the tap's socket over the run (SO_RXQ_OVFL)")
    return f"{len(r.latency_ms):,} of {r.poses:,} poses timed ({why}); {drops}"


def print_latency(results: list[RunResult]) -> None:
    print("live latency, bus timestamp of the last node frame -> Zenoh subscriber process (ms); "
          "udp_multicast on this host")
    print(f"{'rate Hz':>8} {'window s':>8} {'poses':>7} {'p50':>7} {'p99':>7} {'p99.9':>7} {'max':>7} "
          f"{'SYNC->sub p50':>13} {'p99':>7} {'answer p50':>10} {'p99':>7} {'lost':>5} "
          "(missing/incomplete/missed slots/failed SYNC sends)")
    for r in results:
        sync = r.from_sync_ms
        sync_txt = f"{_percentile(sync, 0.5):13.3f} {_percentile(sync, 0.99):7.3f}" if sync else f"{'-':>13} {'-':>7}"
        ans = r.answer_ms
        sync_txt += f" {_percentile(ans, 0.5):10.3f} {_percentile(ans, 0.99):7.3f}" if ans else f" {'-':>10} {'-':>7}"
        print(f"{r.rate_hz:8g} {r.window_s:8.1f} {len(r.latency_ms):7d} {_fmt_latency(r)} {sync_txt} "
              f"{r.lost:5d} {r.split}" + (f"  ! {r.problem}" if r.problem else ""))
        if r.untimed:
            print(f"{'':8} {timed(r)}")
        if r.probe_slots:
            print(f"{'':8} a bare timer alongside (bench_timer.py, same rate and scheduling) missed "
                  f"{r.probe_missed} of {r.probe_slots} slots over the window")


def print_cpu(results: list[RunResult]) -> None:
    print("CPU (% of one core) and RSS (MB) over the window")
    print(f"{'rate Hz':>8} {'daemon CPU':>10} {'of it sys':>9} {'RSS':>7} {'emulator CPU':>12} {'subscriber CPU':>14}  "
          f"in-daemon frame->publish p50/p99 ms; pose age at the put (status age_ms) p50/p99 ms")
    for r in results:
        if not r.cpu:
            continue
        inner, age = (f"{d.get('p50') or float('nan'):.3f}/{d.get('p99') or float('nan'):.3f}" if d else "-"
                      for d in (r.daemon_latency_ms, r.daemon_age_ms))
        print(f"{r.rate_hz:8g} {r.cpu['daemon']:9.1f}% {r.daemon_sys:8.1f}% {r.rss_mb['daemon']:7.1f} "
              f"{r.cpu['nodes']:11.1f}% {r.cpu['subscriber']:13.1f}%  {inner}; {age}")
        top = sorted(r.daemon_threads.items(), key=lambda kv: -kv[1])
        print(f"{'':8} daemon threads: " + ", ".join(f"{name} {pct:.1f}%" for name, pct in top if pct >= 0.05)
              + f"; loop thread woke {r.wakeups / max(1, r.expected):.2f} times per sample"
              + f"; the host stole {r.steal_ms:.0f} ms of vCPU time in the window")


def capacity(rates: list[float], window_s: float, tmp: Path, priority: str, daemon_syncs: bool) -> list[RunResult]:
    """Raise the rate until two windows in a row lose samples (one may be a neighbour's busy spell)."""
    runs: list[RunResult] = []
    for rate in rates:
        runs.append(live_run(rate, window_s, tmp, priority=priority, nodes="responder", daemon_syncs=daemon_syncs))
        if len(runs) >= 2 and all(r.problem or r.lost for r in runs[-2:]):
            break
    return runs


@dataclass(frozen=True)
class Capacity:
    """A sweep's sustained rate against the two saturated buses (its frames: 4 a sample)."""

    nominal_hz: float
    delivered_hz: float

    @property
    def fps(self) -> float:
        return 4 * self.delivered_hz

    @property
    def x_8_byte_frames(self) -> float:
        return self.fps / SATURATED_FPS

    @property
    def x_protocol_samples(self) -> float:
        return self.delivered_hz * wire_bits_per_sample() / BUS_BITS_PER_S


def rate_limit_hz() -> float:
    """The highest sync.rate_hz the daemon accepts (ipecd/config.py): no sweep can go above it."""
    from ipecd import config

    return float({f.name: f for f in dataclasses.fields(config.Sync)}["rate_hz"].metadata["le"])


def nominal_text(cap: Capacity, rates: list[float]) -> str:
    """The sustained nominal rate; '>=' when it is the sweep's top rate, the capacity being no more than a floor."""
    if cap.nominal_hz < max(rates):
        return f"{cap.nominal_hz:g} Hz"
    limit = " and sync.rate_hz's limit" if max(rates) >= rate_limit_hz() else ""
    return f">= {cap.nominal_hz:g} Hz (the sweep's top{limit})"


def capacity_of(runs: list[RunResult]) -> Capacity:
    best = sustained(runs)
    return Capacity(best.rate_hz, best.delivered_hz) if best else Capacity(0.0, 0.0)


def sustained(runs: list[RunResult]) -> RunResult | None:
    """The highest rate of the sweep that kept up, every lower one having kept up too: the highest
    zero-loss rate is not one that happened to be clean above a lossy one."""
    best = None
    for r in sorted(runs, key=lambda r: r.rate_hz):
        if not r.kept_up:
            break
        best = r
    return best


def print_capacity(runs: list[RunResult], daemon_syncs: bool, rates: list[float]) -> None:
    master = ("the daemon produces SYNC" if daemon_syncs else
              "bench/support/responder.py produces SYNC, the daemon follows (sync.produce: false)")
    print(f"capacity: highest rate with zero lost samples and >= {100 * SUSTAINED_SHARE:g} % of it delivered, every "
          f"lower rate too (4 frames per sample); nodes: bench/support/responder.py; {master}")
    for r in runs:
        verdict = ("ok" if r.kept_up else f"delivered only {r.delivered_hz:,.0f} Hz" if not r.lost and not r.problem
                   else f"LOST {r.lost} {r.split}" + (f" {r.problem}" if r.problem else ""))
        cpu = ""
        if r.cpu:
            # the window's samples (its seqs: SYNCs sent, a skipped slot has none), 4 frames each
            frames_per_s = 4 * (r.expected or r.rate_hz * r.window_s) / r.window_s
            per_frame_us = 1e4 * r.cpu["daemon"] / frames_per_s
            cpu = (f"daemon {r.cpu['daemon']:.0f}% ({per_frame_us:.0f} us CPU per frame: one whole core would take "
                   f"{1e6 / per_frame_us:,.0f} frames/s), responder {r.cpu['nodes']:.0f}%, "
                   f"subscriber {r.cpu['subscriber']:.0f}%")
        share = f" = {100 * r.lost / max(r.slots, 1):.1f} % of {r.slots:,} SYNC slots" if r.lost else ""
        print(f"  {r.rate_hz:6g} Hz nominal, {r.delivered_hz:7,.0f} Hz delivered over {r.window_s:g} s: "
              f"{verdict}{share}  {cpu}")
    cap = capacity_of(runs)
    target = TARGETS["capacity_fps"]
    bits = wire_bits_per_sample()
    print(f"  highest sustained: {nominal_text(cap, rates)} nominal, delivered {cap.delivered_hz:,.0f} Hz = "
          f"{cap.fps:,.0f} frames/s = {cap.x_8_byte_frames:.2f} x a saturated 1 Mbit/s bus counted in 8-byte frames "
          f"({SATURATED_FPS:,} frames/s, the issue's definition); target >= {target:,} frames/s: "
          f"{'met' if cap.fps >= target else 'NOT met'}")
    print(f"  in samples: {cap.delivered_hz:,.0f} samples/s = {cap.x_protocol_samples:.2f} x a 1 Mbit/s bus saturated "
          f"with this protocol's own frames ({bits:.1f} bits a sample, stuffed, over bench_replay's emulator log: "
          f"{BUS_BITS_PER_S / bits:,.0f} samples/s)")


def rss_drift(trace: list[tuple[float, float]]) -> float:
    """The largest |RSS - first| / first over the whole trace: not only its last sample against its first."""
    first = trace[0][1]
    return max(abs(mb - first) for _, mb in trace) / first


def print_memory(r: RunResult, minutes: float) -> None:
    first, last = r.rss_trace[0][1], r.rss_trace[-1][1]
    peak = max(mb for _, mb in r.rss_trace)
    drift = rss_drift(r.rss_trace)
    flat, small = drift <= TARGETS["rss_drift"], peak < TARGETS["rss_mb"]
    print(f"memory: daemon at {r.rate_hz:g} Hz for {minutes:g} min: RSS {first:.1f} MB after warm-up, "
          f"{last:.1f} MB at the end ({100 * (last - first) / first:+.1f} %), peak {peak:.1f} MB, largest departure "
          f"from the first {100 * drift:.1f} % over {len(r.rss_trace)} samples; lost {r.lost}; targets: "
          f"flat within {100 * TARGETS['rss_drift']:.0f} % ({'met' if flat else 'NOT met'}), "
          f"< {TARGETS['rss_mb']:.0f} MB ({'met' if small else 'NOT met'})")


def print_profile(path: Path, top: int = 25) -> None:
    """The daemon loop's functions by own CPU time, as shares of the thread's CPU over the window."""
    import pstats

    if not path.exists():
        print("no profile written (did the daemon exit cleanly?)")
        return
    stats = pstats.Stats(str(path))
    raw: dict[Any, Any] = stats.stats  # type: ignore[attr-defined]
    total = sum(tt for _cc, _nc, tt, _ct, _callers in raw.values())
    print(f"daemon main thread, cProfile timed by its CPU time: {total:.2f} CPU s in the window; "
          f"% of it (cProfile's own overhead inflates small functions)")
    print(f"{'self':>6} {'incl.':>6} {'calls':>9}  function")
    rows = sorted(raw.items(), key=lambda kv: -kv[1][2])[:top]
    for (file, line, func), (_cc, calls, tt, ct, _callers) in rows:
        where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if line else "built-in"
        print(f"{100 * tt / total:5.1f}% {100 * ct / total:5.1f}% {calls:9d}  {func} ({where})")


@dataclass
class Breakdown:
    """The loop thread's CPU per part of the loop (bench/support/parts_probe.py), per sample."""

    samples: int
    cpu_us: float  # all of the loop thread's CPU per sample
    share: float  # % of a core
    parts: dict[tuple[str, ...], tuple[float, float]]  # path of labels -> (calls, µs) per sample, children included
    probe_calls: float  # wrapped calls per sample
    probe_call_us: float  # the probe's own cost per wrapped call, warm

    @classmethod
    def read(cls, path: Path) -> Breakdown | None:
        if not path.exists():
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
        raw = {tuple(labels): (calls, ns) for labels, calls, ns in data["parts"]}
        samples = sum(calls for labels, (calls, _) in raw.items() if labels[-1] == "publish") or 1
        return cls(samples, data["thread_cpu_ns"] / 1e3 / samples, 100 * data["thread_cpu_ns"] / data["wall_ns"],
                   {k: (calls / samples, ns / 1e3 / samples) for k, (calls, ns) in raw.items()},
                   sum(calls for calls, _ in raw.values()) / samples, data["wrapped_call_ns"] / 1e3)

    def us(self, label: str) -> float:
        """A part's µs per sample, wherever in the loop it was called."""
        return sum(us for labels, (_, us) in self.parts.items() if labels[-1] == label)


def print_breakdown(path: Path) -> None:
    b = Breakdown.read(path)
    if b is None:
        print("no breakdown written (did the daemon exit cleanly?)")
        return
    print(f"daemon loop thread, CPU time per part: {b.cpu_us:.0f} µs per sample in all, {b.share:.1f} % of a core, "
          f"over {b.samples} samples; each part includes the parts under it")
    print(f"{'µs/sample':>10} {'own':>7} {'calls/sample':>13}  part")

    def show(parent: tuple[str, ...]) -> None:
        children = sorted((k for k in b.parts if k[:-1] == parent), key=lambda k: -b.parts[k][1])
        for labels in children:
            calls, us = b.parts[labels]
            below = sum(b.parts[k][1] for k in b.parts if k[:-1] == labels)
            print(f"{us:10.1f} {us - below:7.1f} {calls:13.2f}  {'  ' * len(parent)}{labels[-1]}")
            show(labels)

    show(())
    top = sum(us for labels, (_, us) in b.parts.items() if len(labels) == 1)
    print(f"{b.cpu_us - top:10.1f} {'':7} {'':13}  outside the parts (the loop's own lines between passes)")
    print(f"the probe's own cost: {b.probe_calls:.1f} wrapped calls per sample, {b.probe_call_us:.2f} µs each "
          f"warm (more cold), in the figures above")


def print_targets(t100: RunResult, t1k: RunResult) -> None:
    if not (t100.cpu and t1k.cpu and t1k.latency_ms):
        print("targets: not judged, a run failed")
        return
    p99 = _percentile(t1k.latency_ms, 0.99)
    p99_max, cpu_1k, cpu_100 = TARGETS["p99_ms_1k"], TARGETS["cpu_1k"], TARGETS["cpu_100"]
    print(f"targets: 1 kHz p99 {p99:.3f} ms <= {p99_max:g} ms: {'met' if p99 <= p99_max else 'NOT met'}; "
          f"1 kHz zero loss and >= {100 * SUSTAINED_SHARE:g} % delivered: "
          f"{f'not judged ({t1k.problem})' if t1k.problem else 'met' if t1k.kept_up else 'NOT met'}; "
          f"1 kHz CPU {t1k.cpu['daemon']:.1f} % <= {cpu_1k:g} %: "
          f"{'met' if t1k.cpu['daemon'] <= cpu_1k else 'NOT met'}; "
          f"100 Hz CPU {t100.cpu['daemon']:.1f} % <= {cpu_100:g} %: "
          f"{'met' if t100.cpu['daemon'] <= cpu_100 else 'NOT met'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", action="store_true", help="a few seconds per figure (CI)")
    parser.add_argument("--seconds", type=float, help="latency/CPU window per rate (default 60, 2 with --short)")
    parser.add_argument("--minutes", type=float, help="the memory run at 1 kHz (default 10; --short: none, the "
                        "1 kHz window's RSS stands in)")
    parser.add_argument("--rates", help="capacity sweep, Hz, ascending, until two in a row lose samples "
                        "(default 500,1000,1500,2000,3000,4000,5000; 2000 with --short)")
    parser.add_argument("--parts", default="latency,capacity,memory",
                        help="which figures, comma-separated (default: latency,capacity,memory)")
    parser.add_argument("--priority", choices=tuple(PRIORITY_PREFIX), default="default",
                        help="scheduling of emulator, daemon and subscriber: default, nice (-10) or fifo "
                        "(SCHED_FIFO 10, as systemd's CPUSchedulingPolicy=fifo would); the last two need root")
    parser.add_argument("--profile", type=float, metavar="HZ",
                        help="only: one run at HZ with the daemon's loop under cProfile (CPU time of its thread); "
                        "prints where it spends its CPU")
    parser.add_argument("--breakdown", type=float, metavar="HZ",
                        help="only: one run at HZ with the CPU time of the daemon's loop thread counted per part "
                        "of the loop (bench/support/parts_probe.py); prints it per sample")
    parser.add_argument("--capacity-master", dest="capacity_master", choices=("both", "daemon", "nodes"),
                        default="both", help="who produces SYNC in the capacity sweep (default: both, one sweep each)")
    parser.add_argument("--latency-master", dest="latency_master", choices=("daemon", "nodes"), default="daemon",
                        help="who produces SYNC in the latency part: the daemon (default, `sync.produce: true`) or "
                        "the emulator (`ipecd emulate --sync`), the daemon following")
    parser.add_argument("--subscriber", nargs=3, metavar=("ENDPOINT", "PREFIX", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.capacity_masters = {"both": (True, False), "daemon": (True,), "nodes": (False,)}[args.capacity_master]
    if args.subscriber:
        return subscriber_main(*args.subscriber)
    seconds = args.seconds or (2.0 if args.short else 60.0)
    if args.profile or args.breakdown:
        with tempfile.TemporaryDirectory(prefix="ipecd-bench-live-") as tmp_name:
            profile = Path(tmp_name) / "daemon-profile.txt"
            run = live_run(args.profile or args.breakdown, seconds, Path(tmp_name), profile_to=profile,
                           priority=args.priority, daemon_syncs=args.latency_master == "daemon",
                           profiler="cprofile" if args.profile else "parts")
            print_latency([run])
            print_cpu([run])
            (print_profile if args.profile else print_breakdown)(profile)
        return 0
    minutes = args.minutes if args.minutes is not None else (0.0 if args.short else 10.0)
    default_rates = "2000" if args.short else "500,1000,1500,2000,3000,4000,5000"
    rates = [float(r) for r in (args.rates or default_rates).split(",")]
    top = rate_limit_hz()
    if max(rates) > top:
        parser.error(f"--rates: {max(rates):g} Hz is above what the daemon accepts (sync.rate_hz <= {top:g})")
    sweep_s = min(seconds, 10.0)
    parts = set(args.parts.split(","))
    if not parts <= {"latency", "capacity", "memory"}:
        parser.error(f"--parts: {args.parts!r}: expected latency, capacity and/or memory")

    print(f"live bench: CPython {platform.python_version()}, {os.cpu_count()} cores, {platform.machine()}, "
          f"load average {os.getloadavg()[0]:.2f} at start; scenario {SCENARIO}; scheduling {args.priority}; "
          f"SYNC from the {args.latency_master} in the latency part")
    with tempfile.TemporaryDirectory(prefix="ipecd-bench-live-") as tmp_name:
        tmp = Path(tmp_name)
        runs: list[RunResult] = []
        if "latency" in parts:
            runs = [live_run(rate, seconds, tmp, rss_every_s=max(1.0, seconds / 10), priority=args.priority,
                             daemon_syncs=args.latency_master == "daemon", probe=True) for rate in (100.0, 1000.0)]
            print_latency(runs)
            print_cpu(runs)
            print_targets(*runs)
        if "capacity" in parts:
            for daemon_syncs in args.capacity_masters:
                print_capacity(capacity(rates, sweep_s, tmp, args.priority, daemon_syncs), daemon_syncs, rates)
        if "memory" in parts:
            if minutes or not runs:
                minutes = minutes or 1.0
                memory = live_run(1000.0, 60.0 * minutes, tmp, rss_every_s=max(1.0, 6.0 * minutes),
                                  priority=args.priority, nodes="responder")
                print_latency([memory])
            else:  # the 1 kHz run above stands in for the long one
                memory, minutes = runs[1], seconds / 60.0
            if memory.rss_trace and not memory.problem:
                print_memory(memory, minutes)
            else:
                print(f"memory: run failed: {memory.problem}")
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
