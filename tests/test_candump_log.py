"""ipecd.candump_log reads candump -L logs into the frames python-can's LogReader gives (4x faster).

Checked on the emulator's own recording of a fault scenario (garbage frames included), on a
hand-written log with every frame kind candump writes, and on lines that are not frames.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from ipecd import candump_log
from ipecd.cli.replay import LogReadError, replay

FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd")


def as_tuple(m: Any) -> tuple[Any, ...]:
    return (*(getattr(m, k) for k in FIELDS), b"" if m.is_remote_frame else bytes(m.data))


def test_an_emulator_recording_reads_as_python_can_reads_it(tmp_path: Path) -> None:
    log = tmp_path / "faults.log"
    done = subprocess.run([sys.executable, "-m", "ipecd", "emulate", "--interface", "virtual", "--iface",
                           f"candump-{tmp_path.name}", "--sync", "--speed", "0", "--scenario", "fault-mixed",
                           "--record", str(log), "--no-zenoh"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    ours = list(candump_log.frames(log))
    theirs = list(can.LogReader(str(log)))
    assert len(ours) > 1000
    # error frames: both see an error frame at the same time (python-can's writer keeps only the
    # bus-error class and python-can's reader drops the data; see the error frame test below)
    assert [(f.timestamp, f.is_error_frame) for f in ours] == [(m.timestamp, m.is_error_frame) for m in theirs]
    assert sum(f.is_error_frame for f in ours) > 5
    assert [as_tuple(f) for f in ours if not f.is_error_frame] == [as_tuple(m) for m in theirs if not m.is_error_frame]


HAND_WRITTEN = """\
(1700000000.000001) can0 080#07
(1700000000.000002) can0 181#0011223344556677 R

(1700000000.000003) vcan0 1ABCDE00#0102 T
(1700000000.000004) can0 183#R
(1700000000.000005) can0 183#R4
(1700000000.000006) can0 182##1000102030405060708090A0B
(1700000000.000007) can0 182##3
(1700000000.000008) can0 184#
(1700000000.000009) can0 80000181#0011
"""


def test_every_frame_kind_reads_as_python_can_reads_it(tmp_path: Path) -> None:
    log = tmp_path / "kinds.log"
    log.write_text(HAND_WRITTEN)
    ours = [as_tuple(f) for f in candump_log.frames(log)]
    assert ours == [as_tuple(m) for m in can.LogReader(str(log))]
    assert [(f[1], f[2], f[3], f[5]) for f in ours] == [
        (0x080, False, False, False), (0x181, False, False, False), (0x1ABCDE00, True, False, False),
        (0x183, False, True, False), (0x183, False, True, False), (0x182, False, False, True),
        (0x182, False, False, True), (0x184, False, False, False), (0x181, True, False, False)]
    assert ours[5][-1] == bytes(range(12)) and ours[7][-1] == b""


def test_an_error_frame_keeps_its_class_and_data_as_socketcan_delivers_it(tmp_path: Path) -> None:
    """The one deliberate difference from python-can (see the module docstring)."""
    log = tmp_path / "errors.log"
    log.write_text("(1.000000) can0 20000004#0004000000000000\n(2.000000) can0 20000040#0000000000000000\n")
    ours = list(candump_log.frames(log))
    assert [(f.is_error_frame, f.arbitration_id, f.is_extended_id, f.data[1]) for f in ours] == [
        (True, 0x004, False, 0x04), (True, 0x040, False, 0x00)]
    theirs = list(can.LogReader(str(log)))
    assert [m.is_error_frame for m in theirs] == [False, False]  # python-can: extended data frames


@pytest.mark.parametrize("line", [
    "(1.0) can0 181#00112233445566",  # fine: the line after it is the bad one
])
@pytest.mark.parametrize("bad", [
    "1.000000 can0 181#00", "(1.0) can0 18100", "(x) can0 181#00", "(1.0) can0 181#0G", "(1.0) can0 XYZ#00",
    "hello world", "(1.0) can0 182##G0", "(1.0) can0 181#001",
    "(1.0) can0 181#00 T extra", "(1.0)", "(1.0) can0 182##", "(1.0) can0 181#00 X", "(1.0) can0 183#R4x",
    "(inf) can0 181#00", "(-inf) can0 181#00", "(nan) can0 181#00", "(Infinity) can0 181#00", "(1e999) can0 181#00",
    # identifiers, lengths and DLCs candump never writes (python-can takes them all)
    "(1.0) can0 -81#00", "(1.0) can0 FFF#00", "(1.0) can0 18#00", "(1.0) can0 18100#00", "(1.0) can0 -1000181#00",
    "(1.0) can0 181#00112233445566778899AABB", "(1.0) can0 182##1" + "00" * 65, "(1.0) can0 +81#00",
    "(1.0) can0 0x1#00", "(1.0) can0 8_1#00", "(1.0) can0 183#R-1", "(1.0) can0 183#R99", "(1.0) can0 183#R4_9",
    "(1.0) can0 181#0011_9", "(1.0) can0 181#0011223344556677_8",
])
def test_a_line_that_is_no_frame_is_named_with_its_number(tmp_path: Path, line: str, bad: str) -> None:
    log = tmp_path / "bad.log"
    log.write_text(f"{line}\n{bad}\n{line}\n")
    frames = candump_log.frames(log)
    assert next(frames).arbitration_id == 0x181
    with pytest.raises(candump_log.CandumpFormatError, match=r"bad\.log:2: not a candump -L frame") as err:
        next(frames)
    # said in the format's words, not Python's: 'hello world' was '(list index out of range)'
    python_said = ("index out of range", "unpack", "invalid literal", "could not convert", "Odd-length", "Non-hex")
    assert not any(words in str(err.value) for words in python_said), str(err.value)


def test_what_python_can_s_writer_writes_reads_back(tmp_path: Path) -> None:
    """Its CanutilsLogWriter writes a CAN FD frame of any length (13 bytes here), which the live path
    takes too: a reader that held FD to the DLC lengths stopped replay there."""
    log = tmp_path / "written.log"
    msgs = [can.Message(arbitration_id=0x182, is_extended_id=False, is_fd=True, data=bytes(range(13))),
            can.Message(arbitration_id=0x1ABCDE00, is_extended_id=True, data=bytes(8)),
            can.Message(arbitration_id=0x183, is_extended_id=False, is_remote_frame=True, dlc=4)]
    with can.Logger(str(log)) as logger:
        for k, msg in enumerate(msgs):
            msg.timestamp = 1.0 + k
            logger.on_message_received(msg)
    assert [as_tuple(f) for f in candump_log.frames(log)] == [as_tuple(m) for m in can.LogReader(str(log))]
    assert [(f.arbitration_id, len(f.data), f.is_fd) for f in candump_log.frames(log)] == [
        (0x182, 13, True), (0x1ABCDE00, 8, False), (0x183, 0, False)]


def test_a_raw_dlc_after_8_bytes_is_a_frame_as_can_utils_writes_it(tmp_path: Path) -> None:
    """can-utils writes an 8-byte classic frame whose DLC field is 9..15 with `_` and that DLC
    (CC_DLC_DELIM, candump's cc-len8-dlc option); such a log used to stop replay at its first one."""
    log = tmp_path / "raw-dlc.log"
    log.write_text("(1.0) can0 181#0011223344556677_9\n(2.0) can0 183#R8_F\n(3.0) can0 1ABCDE00#0011223344556677_a\n")
    got = [(f.arbitration_id, f.data, f.is_remote_frame, f.is_extended_id) for f in candump_log.frames(log)]
    assert got == [(0x181, bytes.fromhex("0011223344556677"), False, False), (0x183, b"", True, False),
                   (0x1ABCDE00, bytes.fromhex("0011223344556677"), False, True)]


def test_replay_writes_the_poses_before_a_bad_line_and_then_stops_with_its_number(tmp_path: Path) -> None:
    from ipecd import config
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    log = tmp_path / "cut.log"
    lines = ["(0.000) can0 080#00", "(0.001) can0 181#0000000000000000", "(0.002) can0 182#0000000000000000",
             "(0.003) can0 183#00000000", "(0.010) can0 080#01", "(0.011) can0 181#0A0000000000000"]
    log.write_text("\n".join(lines) + "\n")
    cfg = config.load()
    out = tmp_path / "poses.jsonl"
    with out.open("w") as sink, pytest.raises(LogReadError, match="cut.log:6"):
        replay(candump_log.frames(log), Pipeline.from_config(cfg, make_estimator(cfg)), sink)
    assert len(out.read_text().splitlines()) == 1  # the complete sample before the bad line


def test_a_stamp_that_is_not_a_finite_number_is_refused_where_python_can_takes_it(tmp_path: Path) -> None:
    # the second deliberate difference (module docstring): python-can 4.x reads "(inf)" as a stamp of inf
    log = tmp_path / "inf.log"
    log.write_text("(inf) can0 080#00\n")
    assert [m.timestamp for m in can.LogReader(str(log))] == [float("inf")]
    with pytest.raises(candump_log.CandumpFormatError, match=r"inf\.log:1: .*not a finite number"):
        list(candump_log.frames(log))
