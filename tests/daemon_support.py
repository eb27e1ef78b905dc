"""Shared parts of the daemon tests: encoder nodes that answer SYNC with known counts, Zenoh peers."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import can

from ipecd import config, zenoh_io
from ipecd.core.types import JointReading, WheelReading
from ipecd.protocol import Codec, SyncFrame

M_PER_TICK = 2 * math.pi * 0.075 / 8000
TICKS_PER_SAMPLE = 100

# a short drive (about 4 s) with bumps, for the tests that run the emulator as a process
SCENARIO = """\
seed: 3
path:
  - straight: 1.5
  - arc: {radius_m: 1.0, angle_deg: 90}
  - straight: 1.0
speed: {cruise_mps: 0.8, accel_mps2: 0.8, hold_start_s: 0.3, hold_end_s: 0.3}
bumps:
  robot_left: [{every_m: 0.5, start_m: 0.25, height_m: 0.010}]
"""


class Nodes:
    """The three encoder nodes, driving straight: at the SYNC of sample n both robot and trailer wheels
    read n * TICKS_PER_SAMPLE, the hitch reads 0. So dead reckoning puts the robot at
    x = (seq - first seq) * TICKS_PER_SAMPLE * M_PER_TICK. `silent` names nodes that stop answering,
    `off_counter` nodes that answer with a counter no SYNC had (a firmware bug: every frame an orphan)."""

    def __init__(self, bus_kwargs: dict[str, Any], cfg: config.Config | None = None) -> None:
        cfg = cfg or config.Config()
        self.codec = Codec(cfg.can.ids, cfg.joint.bits)
        self.bus = can.Bus(**bus_kwargs)
        self.silent: set[str] = set()
        self.off_counter: set[str] = set()
        self.answered = 0
        self._seq = -1
        self._last: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Nodes:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.02)
            if msg is None or msg.arbitration_id != self.codec.layouts["sync"].frame_id:
                continue
            frame = self.codec.decode(msg)
            assert isinstance(frame, SyncFrame)
            self._seq = frame.counter if self._last is None else self._seq + (frame.counter - self._last) % 256
            self._last = frame.counter
            ticks = (self._seq * TICKS_PER_SAMPLE) % 2**24
            answer = {node: (frame.counter + 128) % 256 if node in self.off_counter else frame.counter
                      for node in ("robot", "trailer", "joint")}
            for node in ("robot", "trailer"):
                if node not in self.silent:
                    self.bus.send(self.codec.encode_wheels(node, WheelReading(ticks, ticks), answer[node]))
            if "joint" not in self.silent:
                self.bus.send(self.codec.encode_joint(JointReading(0), answer["joint"]))
            self.answered += 1


def zenoh_keys(endpoint: str) -> dict[str, Any]:
    """The daemon's zenoh section: a peer listening on `endpoint`, no multicast scouting."""
    return {"mode": "peer", "listen": [endpoint], "connect": [], "multicast_scouting": False}


def host_interface(up: bool) -> str | None:
    """A network interface of this host that is up (or down), by its IFF_UP flag in sysfs; None if none is."""
    for flags in sorted(Path("/sys/class/net").glob("*/flags")):
        if bool(int(flags.read_text(), 16) & 0x1) == up:
            return flags.parent.name
    return None


def read_after_a_burst(managed: Any, send: Any, burst: list[can.Message], marker: can.Message,
                       timeout_s: float = 2.0) -> tuple[int, int]:
    """Send `burst` while nobody reads `managed` (an ipecd.bus.ManagedBus), then read everything,
    sending `marker` frames until one is read back after every frame of the burst was queued or
    dropped: the kernel's drop count comes with the next frame queued after the drops. (sent, received):
    `sent` counts what reached the socket. A burst can also overflow the kernel's input backlog
    (net.core.netdev_max_backlog, on a loaded machine whose softirqs wait), which drops before any
    socket sees the frame; /proc/net/softnet_stat counts those, and they are left out."""
    dropped_before = managed.rx_dropped or 0
    backlog_before = backlog_drops()
    for msg in burst:
        send(msg)
    sent = received = 0
    for _ in range(20):  # what is queued, then a marker read back; again if the count does not add up yet
        got = managed.recv_batch(0.0, 1000)
        while got:  # room for the marker
            received += len(got)
            got = managed.recv_batch(0.0, 1000)
        send(marker)
        sent += 1
        got = managed.recv_batch(timeout_s, 1000)
        while got and got[-1].arbitration_id != marker.arbitration_id:
            received += len(got)
            got = managed.recv_batch(timeout_s, 1000)
        received += len(got)
        reached = len(burst) + sent - (backlog_drops() - backlog_before)
        if received + (managed.rx_dropped or 0) - dropped_before == reached:
            break
    return reached, received


def backlog_drops() -> int:
    """Frames the kernel's per-CPU input backlogs dropped so far (the second column of
    /proc/net/softnet_stat, hex, one line per CPU)."""
    lines = Path("/proc/net/softnet_stat").read_text().splitlines()
    return sum(int(line.split()[1], 16) for line in lines)


def wait_until(predicate, timeout_s: float = 10.0) -> bool:
    """True as soon as `predicate()` is, False if it is not within `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


class Subscriber:
    """A second Zenoh peer connected to the daemon's endpoint, collecting poses and statuses."""

    def __init__(self, endpoint: str, prefix: str = "ipecd/robot1") -> None:
        self.session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[endpoint], multicast_scouting=False))
        self.prefix = prefix
        self.poses: list[dict[str, Any]] = []
        self.statuses: list[dict[str, Any]] = []
        self._subs = [zenoh_io.subscribe_poses(self.session, prefix, self.poses.append),
                      zenoh_io.subscribe_poses(self.session, prefix, self.statuses.append, key="status")]

    def query(self, name: str, payload: dict[str, float] | None = None) -> dict[str, Any]:
        return json.loads(zenoh_io.query(self.session, self.prefix, name,
                                         None if payload is None else json.dumps(payload)))

    def wait_for(self, predicate, timeout_s: float = 10.0) -> bool:
        return wait_until(predicate, timeout_s)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
