"""Shared by the tests/test_zenoh_*.py files: isolated Zenoh sessions on 127.0.0.1 and child processes.

Isolation: multicast scouting off, explicit tcp endpoints on free ports, so tests running in
parallel (here or in other checkouts) never see each other.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ipecd import config, zenoh_io

PREFIX = "ipecd/ztest"


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def zcfg(mode: str = "peer", connect: tuple[str, ...] = (), listen: tuple[str, ...] = (),
         config_file: str | None = None) -> config.Zenoh:
    return config.Zenoh(mode=mode, connect=list(connect), listen=list(listen), multicast_scouting=False,
                        config_file=config_file)


def wait_for(condition: Callable[[], Any], timeout_s: float = 15.0, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def pose_payload(seq: int) -> str:
    """A pose message of the real schema and size, with seq and a stamp of seq/100 s."""
    return json.dumps({"stamp": seq / 100, "seq": seq, "frame_id": "odom",
                       "robot": {"x": 0.001 * seq, "y": -0.5, "theta": 0.25},
                       "trailer": {"x": 0.001 * seq - 0.8, "y": -0.5, "theta": 0.2},
                       "phi": 0.05, "correction": {"robot": 1e-4, "trailer": -2e-4}, "method": "ipec"},
                      separators=(",", ":"))


class LineReader:
    """Collects a child process's output lines on a thread, so the test can wait on them."""

    def __init__(self, stream: Any) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def join(self, timeout_s: float = 10.0) -> None:
        self._thread.join(timeout_s)


def echo_process(*args: str) -> subprocess.Popen[str]:
    """`python -m ipecd echo --name ztest --no-scouting ARGS...`, as a user would run it."""
    return subprocess.Popen([sys.executable, "-m", "ipecd", "echo", "--name", "ztest", "--no-scouting", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


ROUTER_CODE = """
import sys
from ipecd import config, zenoh_io
session = zenoh_io.open_session(config.Zenoh(mode="router", listen=[sys.argv[1]], multicast_scouting=False))
print("up", flush=True)
sys.stdin.read()
"""


def router_process(endpoint: str) -> subprocess.Popen[str]:
    """A Zenoh router in its own process, listening on `endpoint`; returns once it listens."""
    proc = subprocess.Popen([sys.executable, "-c", ROUTER_CODE, endpoint], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
    return proc


def open_link(session_cfg: config.Zenoh) -> tuple[Any, zenoh_io.DaemonLink]:
    """A session and a DaemonLink on it, announced (its liveliness token declared)."""
    session = zenoh_io.open_session(session_cfg)
    link = zenoh_io.DaemonLink(session, PREFIX)
    link.announce()
    return session, link


def subscribe_when_ready(session: Any, callback: Callable[[Any], None], **kwargs: Any) -> zenoh_io.PoseSubscription:
    """Subscribe, then wait until the daemon's liveliness token is seen: by then the publishing side
    is connected and has had the subscription (publisher matching status is always true for peers,
    so it cannot tell)."""
    sub = zenoh_io.subscribe_poses(session, PREFIX, callback, **kwargs)
    alive: list[bool] = []
    watch = zenoh_io.watch_alive(session, PREFIX, alive.append)
    wait_for(lambda: alive and alive[-1], 20, "the daemon's liveliness token")
    watch.undeclare()
    return sub
