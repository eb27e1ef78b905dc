"""`ipecd replay`: the same poses as the live daemon, from a log recorded beside it; the summary."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
import yaml
from daemon_support import M_PER_TICK

from ipecd import config
from ipecd.core.types import JointReading, WheelReading
from ipecd.daemon import Daemon
from ipecd.emulator import Emulator
from ipecd.protocol import Codec
from ipecd.world import load_scenario


def ipecd(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ipecd", *args], capture_output=True, text=True, timeout=timeout)


class CapturingLink:
    """Where the daemon's pose texts go in this test: the comparison is of the published text itself;
    the Zenoh transport is covered by test_daemon_loop and test_daemon_process."""

    def __init__(self, cfg) -> None:
        self.poses: list[str] = []

    def put_pose(self, text: str) -> None:
        self.poses.append(text)

    def put_status(self, text: str) -> None:
        pass

    def serve_state(self, latest) -> None:
        pass

    def serve_set_pose(self, handler) -> None:
        pass

    def announce(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_replay_of_a_log_recorded_beside_the_live_daemon_gives_the_same_poses(tmp_path):
    channel = "replay-live"
    data = {"can": {"interface": "virtual", "channel": channel}, "sync": {"produce": False},
            "zenoh": {"multicast_scouting": False}}
    cfg_path = tmp_path / "ipecd.yaml"
    cfg_path.write_text(yaml.safe_dump(data))
    cfg = config.load(cfg_path)
    links: list[CapturingLink] = []
    daemon = Daemon(cfg, link_factory=lambda c: links.append(CapturingLink(c)) or links[-1])
    log_path = tmp_path / "run.log"
    recorder_bus = can.Bus(interface="virtual", channel=channel)  # candump beside the daemon
    emulator_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    thread = threading.Thread(target=daemon.run)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not daemon.status()["zenoh"]["up"] and time.monotonic() < deadline:  # poses can go out
            time.sleep(0.01)
        with can.Logger(str(log_path)) as logger:
            emulator = Emulator(cfg, load_scenario("fault-mixed", cfg), emulator_bus, produce_sync=True, speed=0)
            emulator.run(threading.Event())  # at speed 0 it returns at the end of the scenario
            recorded = 0
            while (msg := recorder_bus.recv(0.5)) is not None:
                logger.on_message_received(msg)
                recorded += 1
        deadline = time.monotonic() + 60
        while sum(daemon.pipeline.frames_by_id.values()) + daemon.pipeline.bus_state.error_frames < recorded \
                and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        daemon.stop()
        thread.join(30)
        recorder_bus.shutdown()
        emulator_bus.shutdown()
    live = links[0].poses
    assert len(live) > 1000
    result = ipecd("replay", str(log_path), "--config", str(cfg_path), "--output", str(tmp_path / "poses.jsonl"))
    assert result.returncode == 0, result.stderr
    replayed = [json.loads(line) for line in (tmp_path / "poses.jsonl").read_text().splitlines()]
    live_msgs = [json.loads(text) for text in live]
    assert len(replayed) == len(live_msgs)
    for r, lv in zip(replayed, live_msgs, strict=True):  # candump -L keeps stamps to the microsecond
        assert r.pop("stamp") == pytest.approx(lv.pop("stamp"), abs=1e-6)
        lv.pop("stale", None)  # the live marking of a silent node (wall-clock); the last pose, flushed at stop
        assert r == lv
    assert "samples" in result.stderr and "counter gaps" in result.stderr


def straight_log(path, n: int, bad: bool = False) -> None:
    codec = Codec(config.CanIds(), 14)
    with can.Logger(str(path)) as logger:
        for k in range(n):
            t = 1_700_000_000.0 + k * 0.01
            frames = [codec.encode_sync(k % 256)]
            frames += [codec.encode_wheels(node, WheelReading(k * 100, k * 100), k % 256)
                       for node in ("robot", "trailer")]
            frames.append(codec.encode_joint(JointReading(0), k % 256))
            if bad and k == 10:
                frames.append(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(3)))
                frames.append(can.Message(arbitration_id=0x004, is_error_frame=True, data=bytes(8)))
            for i, msg in enumerate(frames):
                msg.timestamp = t + i * 1e-4
                logger.on_message_received(msg)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_replay_reads_the_log_formats_and_writes_one_pose_per_line_to_stdout(tmp_path, suffix):
    path = tmp_path / f"straight{suffix}"
    straight_log(path, 300, bad=True)
    result = ipecd("replay", str(path), "--estimator", "dead-reckoning")
    assert result.returncode == 0, result.stderr
    poses = [json.loads(line) for line in result.stdout.splitlines()]
    assert [p["seq"] for p in poses] == list(range(300))
    # on the recording's clock in every format (python-can reads .asc relative to its first frame by default)
    assert poses[0]["stamp"] == pytest.approx(1_700_000_000.0, abs=1e-3)
    assert poses[-1]["robot"]["x"] == pytest.approx(299 * 100 * M_PER_TICK, rel=1e-9)
    assert poses[-1]["method"] == "dead-reckoning"
    assert "samples 300 (300 complete), poses 300, counter gaps 0" in result.stderr
    assert "rejected frames 1 (wrong_dlc 1), error frames 1" in result.stderr


def test_replay_of_a_missing_log_is_a_clear_error(tmp_path):
    result = ipecd("replay", str(tmp_path / "nope.log"))
    assert result.returncode == 2
    assert "nope.log: no such log file" in result.stderr


def test_replay_reads_candump_text_on_standard_input_given_as_dash(tmp_path):
    """`candump -L can0 | ipecd replay -`: the same poses as from the file."""
    path = tmp_path / "straight.log"
    straight_log(path, 50)
    from_file = ipecd("replay", str(path))
    from_pipe = subprocess.run([sys.executable, "-m", "ipecd", "replay", "-"], input=path.read_text(),
                               capture_output=True, text=True, timeout=120)
    assert from_pipe.returncode == 0, from_pipe.stderr
    assert from_pipe.stdout == from_file.stdout and len(from_pipe.stdout.splitlines()) == 50


def test_an_output_that_is_the_log_itself_is_refused_and_the_log_kept(tmp_path):
    """The output was opened (emptied) before the log was read: replay wrote 0 poses from a 0-byte log."""
    path = tmp_path / "run.log"
    straight_log(path, 50)
    before = path.read_bytes()
    result = ipecd("replay", str(path), "--output", str(path))
    assert result.returncode == 2
    assert f"--output {path} is the log itself: writing the poses would destroy it" in result.stderr
    assert path.read_bytes() == before


def test_a_log_that_cannot_be_opened_leaves_the_output_as_it_was(tmp_path):
    """A `.log` was opened only at its first frame, after --output had been emptied. A Unix socket named
    .log is a file that cannot be opened even by root (ENXIO): a real fault, whoever runs the tests."""
    import socket

    unopenable = tmp_path / "socket.log"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(unopenable))
    out = tmp_path / "poses.jsonl"
    out.write_text("earlier poses\n")
    try:
        result = ipecd("replay", str(unopenable), "--output", str(out))
    finally:
        listener.close()
    assert result.returncode == 2
    assert f"ipecd: {unopenable}: cannot read: No such device or address" in result.stderr
    assert out.read_text() == "earlier poses\n"


def test_an_output_that_cannot_be_opened_is_the_outputs_fault_not_the_logs(tmp_path):
    """It was a LogReadError ("the log cannot be opened or a record in it cannot be parsed")."""
    from ipecd.cli import build_parser, replay

    path = tmp_path / "straight.log"
    straight_log(path, 20)
    out = tmp_path / "nowhere" / "poses.jsonl"
    with pytest.raises(replay.PoseWriteError) as err:
        replay.run(build_parser().parse_args(["replay", str(path), "--output", str(out)]))
    assert str(err.value) == f"--output {out}: cannot write: No such file or directory"


@pytest.mark.parametrize("keep", ["nothing", "no SYNC"])
def test_a_log_that_gives_no_sample_says_why_and_exits_1(tmp_path, keep):
    """A candump filter without the SYNC identifier, a wrong can.ids.sync, an empty file: rc 0 with no
    pose at all said nothing was wrong."""
    full = tmp_path / "full.log"
    straight_log(full, 20)
    path = tmp_path / "partial.log"
    path.write_text("" if keep == "nothing" else
                    "".join(line for line in full.read_text().splitlines(True) if " 080#" not in line))
    result = ipecd("replay", str(path))
    assert result.returncode == 1 and result.stdout == ""
    said = "the log holds no frame" if keep == "nothing" else \
        "none of its 60 frames is a SYNC (can.ids.sync 0x080): SYNCs open the samples"
    assert f"replay: no sample: {said}" in result.stderr


def test_a_corrupt_or_foreign_blf_is_a_clear_error_not_a_traceback(tmp_path):
    """python-can's BLF reader raises struct.error on a file that is no BLF and zlib.error on a
    damaged container: both are named, exit 2, the poses before the damage kept."""
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(b"LOGG" + bytes(40))
    result = ipecd("replay", str(garbage))
    assert result.returncode == 2 and "garbage.blf: cannot read as a CAN log: error(" in result.stderr, result.stderr
    good = tmp_path / "straight.blf"
    straight_log(good, 3000)
    damaged = bytearray(good.read_bytes())
    damaged[len(damaged) // 2:len(damaged) // 2 + 64] = b"\xff" * 64
    (tmp_path / "damaged.blf").write_bytes(bytes(damaged))
    result = ipecd("replay", str(tmp_path / "damaged.blf"), "--estimator", "dead-reckoning")
    assert result.returncode == 2 and "damaged.blf: error('Error -3 while decompressing" in result.stderr, \
        result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stdout.splitlines()
    assert [json.loads(line)["seq"] for line in lines] == list(range(len(lines)))  # before the damage, in order
    assert len(lines) > 1000 and f"the {len(lines)} poses before it were written" in result.stderr  # not none


def test_a_reader_that_goes_away_ends_replay_quietly_with_141(tmp_path):
    """`ipecd replay run.log | head -1`: the pipe's reader leaves; replay stops with 128 + SIGPIPE and
    nothing on stderr, not a "log record" error blaming the log (which it did)."""
    path = tmp_path / "straight.log"
    straight_log(path, 20000)
    proc = subprocess.Popen([sys.executable, "-m", "ipecd", "replay", str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert json.loads(proc.stdout.readline())["seq"] == 0
    proc.stdout.close()
    assert proc.wait(60) == 141
    assert proc.stderr.read() == b""


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full, a device every write to fails")
@pytest.mark.parametrize("to_stdout", [False, True])
def test_a_full_disk_is_the_output_fault_not_a_bad_log_record(tmp_path, to_stdout):
    """/dev/full fails every write with ENOSPC, as a full disk does (a real fault, not a double). It
    used to be reported as "log record after frame N: OSError(28, ...)", blaming a good log, and
    "(the poses up to it were written)", which they were not."""
    path = tmp_path / "straight.log"
    straight_log(path, 3000)
    if to_stdout:
        with open("/dev/full", "w") as full:
            result = subprocess.run([sys.executable, "-m", "ipecd", "replay", str(path)], stdout=full,
                                    stderr=subprocess.PIPE, text=True, timeout=120)
    else:
        result = ipecd("replay", str(path), "--output", "/dev/full")
    assert result.returncode == 2, result.stderr
    where = "stdout" if to_stdout else "--output /dev/full"
    assert result.stderr == f"ipecd: {where}: cannot write the poses: No space left on device\n"


def test_a_frame_stamped_nan_is_a_clear_error_not_a_traceback(tmp_path):
    """python-can's CSV reader takes "nan" for a time stamp; a SYNC stamped so made a pose whose stamp
    the JSON writer refuses (ValueError)."""
    path = tmp_path / "straight.csv"
    straight_log(path, 50)
    lines = path.read_text().splitlines()
    lines[1 + 4 * 20] = "nan" + lines[1 + 4 * 20][lines[1 + 4 * 20].index(","):]  # sample 20's SYNC
    path.write_text("\n".join(lines) + "\n")
    result = ipecd("replay", str(path), "--estimator", "dead-reckoning")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "straight.csv: frame 81 has the time stamp nan" in result.stderr
    assert [json.loads(line)["seq"] for line in result.stdout.splitlines()] == list(range(20))


def test_replay_uses_the_log_sync_even_when_the_config_produces_sync(tmp_path):
    path = tmp_path / "s.log"
    straight_log(path, 50)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text("sync: {produce: true}\n")
    result = ipecd("replay", str(path), "--config", str(cfg_path))
    assert result.returncode == 0 and len(result.stdout.splitlines()) == 50


def test_replay_writes_every_sample_whatever_publish_rate_hz_says_as_its_help_tells(tmp_path):
    """README and `replay --help`: the live decimation is not replayed, so no pose has a decimation key."""
    path = tmp_path / "s.log"
    straight_log(path, 50)
    cfg_path = tmp_path / "c.yaml"
    cfg_path.write_text("publish: {rate_hz: 50}\n")  # one sample in two, live at sync.rate_hz 100
    result = ipecd("replay", str(path), "--config", str(cfg_path))
    assert result.returncode == 0, result.stderr
    poses = [json.loads(line) for line in result.stdout.splitlines()]
    assert [p["seq"] for p in poses] == list(range(50))
    assert not any("decimation" in p or "stale" in p for p in poses)


def test_a_line_that_is_no_frame_is_said_in_the_formats_words_with_the_poses_written(tmp_path):
    """`hello world` was 'log record after frame 0: bad.log:1: not a candump -L frame: 'hello world'
    (list index out of range) (the poses up to it were written)': Python's words for a short line, and
    poses claimed where none was written. The poses that were are counted now."""
    bad = tmp_path / "bad.log"
    bad.write_text("hello world\n")
    result = ipecd("replay", str(bad))
    assert (result.returncode, result.stdout) == (2, "")
    assert result.stderr == (f"ipecd: the log's first record: {bad}:1: not a candump -L frame: 'hello world' "
                             "(expected '(seconds) interface id#data [T|R]') (no pose was written)\n")
    cut = tmp_path / "cut.log"
    straight_log(tmp_path / "straight.log", 3)
    cut.write_text((tmp_path / "straight.log").read_text() + "(9.0) can0 181#0G\n")
    result = ipecd("replay", str(cut), "--estimator", "dead-reckoning")
    assert result.returncode == 2 and len(result.stdout.splitlines()) == 3
    assert result.stderr == (f"ipecd: the log record after frame 12: {cut}:13: not a candump -L frame: "
                             "'(9.0) can0 181#0G' (the identifier or the data is not hex digits as candump writes "
                             "them) (the 3 poses before it were written)\n")
