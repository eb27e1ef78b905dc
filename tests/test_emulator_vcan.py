"""The emulator on a real SocketCAN vcan: error frames and garbage as the kernel carries them.

Runs where vcan0 (or $IPECD_TEST_CAN) is up, else in the VM of tests/vm/run-vcan-tests.
"""

from __future__ import annotations

import socket
import threading
from collections import Counter
from pathlib import Path

import can
import pytest

from ipecd import config
from ipecd.emulator import Emulator
from ipecd.world import load_scenario

pytestmark = pytest.mark.vcan
SO_RCVBUFFORCE = 33  # Linux (asm-generic/socket.h): SO_RCVBUF beyond net.core.rmem_max, as root; not in `socket`

SCENARIO = """\
seed: 4
rate_hz: 100
path: [{straight: 0.5}]
speed: {cruise_mps: 0.5, accel_mps2: 1.0}
faults: {garbage_hz: 50.0, error_frames_hz: 20.0}
"""


def test_error_frames_and_garbage_reach_another_socketcan_reader(tmp_path: Path, vcan_channel: str) -> None:
    cfg = config.load(overrides={"can.interface": "socketcan", "can.channel": vcan_channel})
    (tmp_path / "s.yaml").write_text(SCENARIO)
    scenario = load_scenario(tmp_path / "s.yaml", cfg)
    received: list[can.Message] = []
    done = threading.Event()
    with can.Bus(interface="socketcan", channel=vcan_channel) as reader, \
            can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        # the emulator at 4x in this process holds the GIL for long stretches, and the kernel's default
        # queue holds ~200 frames: a CI run received 27 of 30 error frames with no send failure (most
        # likely that queue overflowing while the reader waited for the GIL), so the queue is made deep
        try:
            reader.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 << 20)
        except PermissionError:  # not root: as much as net.core.rmem_max allows
            reader.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)

        def read() -> None:
            while True:
                msg = reader.recv(0.2)
                if msg is not None:
                    received.append(msg)
                elif done.is_set():
                    return

        worker = threading.Thread(target=read)
        worker.start()
        summary = Emulator(cfg, scenario, bus, produce_sync=True, speed=4.0).run(threading.Event())
        done.set()
        worker.join(10)
    injected = summary.faults
    assert injected["error_frame"] > 0 and "error_frame_unsupported" not in injected
    errors = [m for m in received if m.is_error_frame]
    assert len(errors) == injected["error_frame"]  # vcan delivers a CAN_ERR_FLAG frame to every reader
    assert {m.arbitration_id & 0x1FF for m in errors} <= {0x004, 0x008, 0x080}
    kinds = Counter("extended" if m.is_extended_id else "rtr" if m.is_remote_frame else "std"
                    for m in received if not m.is_error_frame)
    assert kinds["extended"] == injected["garbage_extended"]
    assert kinds["rtr"] == injected["garbage_rtr"]
    assert summary.send_failures == 0
