"""The daemon as a real process (`python -m ipecd`) on a udp_multicast bus shared with other processes:
systemd notifications on a real AF_UNIX socket, SIGTERM, SIGKILL and resume, and the acceptance run
with `ipecd emulate` as a third process."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from daemon_support import M_PER_TICK, SCENARIO, TICKS_PER_SAMPLE, Nodes, Subscriber
from zenoh_helpers import LineReader, echo_process, free_endpoint, router_process

from ipecd import state_file

RATE_HZ = 50.0  # udp_multicast drops bursts: keep the bus gentle


def write_config(tmp_path: Path, udp, endpoint: str, **extra) -> Path:
    data = {"can": {"interface": "udp_multicast", "channel": udp.channel},
            "sync": {"rate_hz": RATE_HZ, "stale_after_s": 1.0},
            "estimator": {"method": "dead-reckoning"},
            # the daemon connects to the test's subscriber, so a restarted daemon is joined at once
            "zenoh": {"mode": "peer", "connect": [endpoint], "listen": [], "multicast_scouting": False},
            "state_file": str(tmp_path / "state" / "pose.json"), "state_save_interval_s": 0.2}
    data.update(extra)
    path = tmp_path / "ipecd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class NotifySocket:
    """What systemd would listen on: a real AF_UNIX datagram socket."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[str] = []

    def wait_for(self, prefix: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(m.startswith(prefix) for m in self.messages):
                return True
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except TimeoutError:
                pass
        return any(m.startswith(prefix) for m in self.messages)

    def close(self) -> None:
        self.sock.close()


def start_daemon(cfg_path: Path, udp, tmp_path: Path, notify: NotifySocket | None = None,
                 log_name: str = "daemon.log") -> subprocess.Popen:
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": udp.port})}
    if notify is not None:
        env.update(NOTIFY_SOCKET=str(notify.path), WATCHDOG_USEC="400000")
    log = open(tmp_path / log_name, "w")  # noqa: SIM115 (the child owns it)
    return subprocess.Popen([sys.executable, "-m", "ipecd", "--config", str(cfg_path)], env=env,
                            stdout=log, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)


@pytest.fixture
def listening_subscriber(zenoh_endpoint):
    from ipecd import config, zenoh_io

    sub = Subscriber.__new__(Subscriber)
    sub.session = zenoh_io.open_session(config.Zenoh(mode="peer", listen=[zenoh_endpoint], multicast_scouting=False))
    sub.prefix = "ipecd/robot1"
    sub.poses, sub.statuses = [], []
    sub._subs = [zenoh_io.subscribe_poses(sub.session, sub.prefix, sub.poses.append),
                 zenoh_io.subscribe_poses(sub.session, sub.prefix, sub.statuses.append, key="status")]
    yield sub
    sub.close()


def test_notify_ready_watchdog_sighup_reload_then_sigterm_saves_state_and_exits_0(
        tmp_path, udp_multicast_channel, zenoh_endpoint, listening_subscriber):
    sub = listening_subscriber
    notify = NotifySocket(tmp_path / "notify")
    cfg_path = write_config(tmp_path, udp_multicast_channel, zenoh_endpoint)
    with Nodes(udp_multicast_channel.bus_kwargs):
        proc = start_daemon(cfg_path, udp_multicast_channel, tmp_path, notify)
        try:
            assert notify.wait_for("READY=1", 30), (tmp_path / "daemon.log").read_text()
            assert notify.wait_for("WATCHDOG=1", 5)
            assert sub.wait_for(lambda: len(sub.poses) >= 50, 20), (tmp_path / "daemon.log").read_text()
            undecimated = len(sub.poses)
            write_config(tmp_path, udp_multicast_channel, zenoh_endpoint, publish={"rate_hz": 10.0})
            proc.send_signal(signal.SIGHUP)
            log = tmp_path / "daemon.log"
            assert sub.wait_for(lambda: "SIGHUP: applied publish.rate_hz=10.0" in log.read_text(), 10)
            assert sub.wait_for(lambda: sum("decimation" in p for p in sub.poses) >= 3, 10)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(10)
            elapsed = time.monotonic() - t0
            assert notify.wait_for("STOPPING=1", 2)
        finally:
            stop(proc)
            notify.close()
    assert rc == 0, (tmp_path / "daemon.log").read_text()
    assert elapsed < 5.0  # loose safety bound; bench/daemon_stop.py measures it
    saved = state_file.load(tmp_path / "state" / "pose.json")
    assert saved["seq"] >= sub.poses[-1]["seq"]
    step = TICKS_PER_SAMPLE * M_PER_TICK  # x = seq * step, less a sample's motion if its robot frame was late
    assert saved["seq"] * step - 3 * step <= saved["robot"]["x"] <= saved["seq"] * step + 1e-9
    assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1].get("final") is True, 2)
    seqs = [p["seq"] for p in sub.poses]
    assert seqs == sorted(set(seqs))  # in order, each once
    assert all("decimation" not in p for p in sub.poses[:undecimated])
    decimated = [p for p in sub.poses[undecimated:] if "decimation" in p]  # the poses after the SIGHUP's
    every = round(RATE_HZ / 10.0)  # one sample in `every` makes 10 Hz
    assert len(decimated) >= 3 and {p["decimation"] for p in decimated} == {every}
    assert all(b["seq"] - a["seq"] >= every for a, b in zip(decimated, decimated[1:], strict=False))
    seqs = seqs[:undecimated]  # before SIGHUP, every sample; Zenoh DROP may shed a few on a loaded host
    assert len(seqs) >= 0.8 * (seqs[-1] - seqs[0] + 1)


def test_sigkill_then_restart_with_resume_continues_from_the_saved_pose(tmp_path, udp_multicast_channel,
                                                                         zenoh_endpoint, listening_subscriber):
    sub = listening_subscriber
    cfg_path = write_config(tmp_path, udp_multicast_channel, zenoh_endpoint, resume=True)
    path = tmp_path / "state" / "pose.json"
    with Nodes(udp_multicast_channel.bus_kwargs):
        first = start_daemon(cfg_path, udp_multicast_channel, tmp_path, log_name="first.log")
        try:
            assert sub.wait_for(lambda: len(sub.poses) >= 60 and path.exists(), 30), \
                (tmp_path / "first.log").read_text()
            first.send_signal(signal.SIGKILL)
            first.wait(10)
        finally:
            stop(first)
        saved = state_file.load(path)
        assert saved["robot"]["x"] > 0.2
        n = len(sub.poses)
        second = start_daemon(cfg_path, udp_multicast_channel, tmp_path, log_name="second.log")
        try:
            assert sub.wait_for(lambda: len(sub.poses) >= n + 20, 30), (tmp_path / "second.log").read_text()
        finally:
            second.send_signal(signal.SIGTERM)
            second.wait(10)
            stop(second)
    after = [p for p in sub.poses[n:] if p["seq"] < 1000]  # the second run numbers its samples from 0
    assert after
    # the saved pose, then straight on: x = saved + seq * distance per sample (a sample whose robot
    # frame was late on this shared machine lags by its own motion, which the next one brings back)
    step = TICKS_PER_SAMPLE * M_PER_TICK
    exact = [p for p in after if p["robot"]["x"] == pytest.approx(saved["robot"]["x"] + p["seq"] * step, abs=1e-9)]
    assert len(exact) >= 0.9 * len(after)
    for p in after:
        assert saved["robot"]["x"] <= p["robot"]["x"] <= saved["robot"]["x"] + p["seq"] * step + 1e-9
        assert p["robot"]["y"] == pytest.approx(saved["robot"]["y"], abs=1e-9)




def test_a_router_killed_mid_run_the_daemon_says_so_estimates_on_and_poses_flow_again(tmp_path,
                                                                                      udp_multicast_channel):
    """Row 11 with the whole daemon as a process: a Zenoh client of a router that is SIGKILLed mid-run
    and started again on the same endpoint. The daemon stays up, logs the loss and the return, and a
    subscriber that hears it only through the router (`ipecd echo`, a client of the router) gets
    poses again: the outage is a gap in seq, no pose comes twice or out of order."""
    endpoint = free_endpoint()
    cfg_path = write_config(tmp_path, udp_multicast_channel, endpoint,
                            zenoh={"mode": "client", "connect": [endpoint], "listen": [], "multicast_scouting": False})
    log = tmp_path / "daemon.log"

    def until(condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}; the daemon's log:\n{log.read_text()}"
            time.sleep(0.05)

    router = router_process(endpoint)
    echo = daemon = None
    try:
        with Nodes(udp_multicast_channel.bus_kwargs):
            daemon = start_daemon(cfg_path, udp_multicast_channel, tmp_path)
            echo = echo_process("--name", "robot1", "--json", "--mode", "client", "--connect", endpoint)
            out, notices = LineReader(echo.stdout), LineReader(echo.stderr)
            until(lambda: len(out.lines) >= 20, 30, "poses through the router")
            router.kill()  # without a goodbye
            router.wait()
            until(lambda: "no router or peer reached" in log.read_text(), 10, "the daemon's warning")
            router = router_process(endpoint)
            until(lambda: "again after" in log.read_text(), 20, "the daemon's notice that the router is back")
            resumed = json.loads(out.lines[-1])["seq"]
            until(lambda: json.loads(out.lines[-1])["seq"] >= resumed + 50, 30, "poses after the router came back")
            assert daemon.poll() is None, log.read_text()
            daemon.send_signal(signal.SIGTERM)
            rc = daemon.wait(10)
    finally:
        for proc in (echo, router, daemon):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
    assert rc == 0, log.read_text()
    out.join()
    notices.join()
    seqs = [json.loads(line)["seq"] for line in out.lines]
    assert seqs == sorted(set(seqs)), "in order, each once"
    gaps = [b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False) if b != a + 1]
    # the daemon estimated on through the outage: its samples while nobody heard it are the gap,
    # at least the time between the kill and the warning (up to one status interval), at 50 Hz
    assert gaps and max(gaps) >= 10, gaps
    assert any(line.startswith("# gap: ") for line in notices.lines), notices.lines


@pytest.mark.slow
def test_acceptance_emulator_daemon_and_subscriber_as_three_processes(tmp_path, udp_multicast_channel,
                                                                      zenoh_endpoint, listening_subscriber):
    sub = listening_subscriber
    cfg_path = write_config(tmp_path, udp_multicast_channel, zenoh_endpoint, estimator={"method": "ipec"},
                            sync={"rate_hz": 100.0})
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    truth_path = tmp_path / "truth.jsonl"
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": udp_multicast_channel.port})}
    emulator = subprocess.Popen([sys.executable, "-m", "ipecd", "emulate", "--config", str(cfg_path),
                                 "--scenario", str(scenario), "--truth", str(truth_path), "--no-zenoh"],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    daemon = None
    try:
        for line in emulator.stderr:  # start the daemon once the emulator listens for SYNC
            if "emulating" in line:
                break
        daemon = start_daemon(cfg_path, udp_multicast_channel, tmp_path)
        emulator.wait(120)  # it returns at the end of the scenario
        time.sleep(0.5)
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(10) == 0
    finally:
        stop(emulator)
        if daemon is not None:
            stop(daemon)
    assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1].get("final") is True, 5)
    final = sub.statuses[-1]
    truths = {t["seq"]: t for t in map(json.loads, truth_path.read_text().splitlines())}
    seqs = [p["seq"] for p in sub.poses]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    answered = [s for s in seqs if s in truths]
    # the daemon published every answered sample, in order ...
    assert final["poses"] == final["estimates"] == final["samples"] - final["empty_samples"]
    # ... and the subscriber got them, except what Zenoh's DROP congestion control shed when this
    # shared machine starved a process for a moment (seen: runs of 4-13 on a loaded host; the seq gap
    # shows them, as the pose contract says). Loose bound; none lost on an idle machine.
    missing = sorted(set(range(answered[0], answered[-1] + 1)) - set(answered))
    assert len(missing) <= 0.2 * len(answered), f"{len(missing)} samples never arrived: {missing}"
    # SYNCs after the scenario's end go unanswered (empty samples); udp_multicast may drop a datagram
    partly = {node: n - final["empty_samples"] for node, n in final["sampler"]["incomplete"].items()}
    assert sum(partly.values()) <= 3, partly
    last = sub.poses[-1]
    truth = truths[last["seq"]]
    err = math.hypot(last["robot"]["x"] - truth["robot"]["x"], last["robot"]["y"] - truth["robot"]["y"])
    assert err < 0.05, f"final ipec error {err:.3f} m"


def test_a_missing_interface_at_start_is_status_waiting_and_no_exit(tmp_path, udp_multicast_channel,
                                                                    zenoh_endpoint, listening_subscriber):
    sub = listening_subscriber
    cfg_path = write_config(tmp_path, udp_multicast_channel, zenoh_endpoint,
                            can={"interface": "socketcan", "channel": "ipecdnone0"})
    notify = NotifySocket(tmp_path / "notify")
    proc = start_daemon(cfg_path, udp_multicast_channel, tmp_path, notify)
    try:
        assert sub.wait_for(lambda: len(sub.statuses) >= 2, 30), (tmp_path / "daemon.log").read_text()
        status = sub.statuses[-1]
        assert status["state"] == "waiting" and not status["bus"]["open"]
        assert "ipecdnone0" in status["bus"]["last_error"]
        assert notify.wait_for("WATCHDOG=1", 5)  # a missing bus is a status, not a watchdog failure
        assert not any(m.startswith("READY=1") for m in notify.messages)  # not ready without its bus
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        stop(proc)
        notify.close()
    assert "retrying with backoff" in (tmp_path / "daemon.log").read_text()


def test_a_bad_configuration_is_a_clear_message_and_exit_2(tmp_path):
    cfg_path = tmp_path / "bad.yaml"
    cfg_path.write_text("sync: {rate_hz: -5}\n")
    result = subprocess.run([sys.executable, "-m", "ipecd", "--config", str(cfg_path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.rstrip().endswith("sync.rate_hz: -5.0 is not > 0"), result.stderr


def test_a_daemon_stalled_behind_its_bus_says_behind_with_the_age_then_caught_up(tmp_path, udp_multicast_channel,
                                                                                 zenoh_endpoint, listening_subscriber):
    """A real stall: the daemon is SIGSTOPped while the emulator, SYNC master, goes on; the frames wait
    in its socket, and after SIGCONT its poses leave that much later than their frames."""
    sub = listening_subscriber
    cfg_path = write_config(tmp_path, udp_multicast_channel, zenoh_endpoint,
                            sync={"rate_hz": RATE_HZ, "stale_after_s": 5.0, "produce": False})
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": udp_multicast_channel.port})}
    emulator = subprocess.Popen([sys.executable, "-m", "ipecd", "emulate", "--config", str(cfg_path), "--sync",
                                 "--loop", "--scenario", str(scenario), "--no-zenoh"],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    daemon = start_daemon(cfg_path, udp_multicast_channel, tmp_path)
    log = tmp_path / "daemon.log"
    stall_s = 1.5
    try:
        # not behind before the stall (a loaded machine may be behind at the start: wait for a status that is not)
        assert sub.wait_for(lambda: len(sub.poses) >= 50 and sub.statuses and not sub.statuses[-1]["behind"], 30), \
            log.read_text()
        before = len(sub.statuses)
        daemon.send_signal(signal.SIGSTOP)
        time.sleep(stall_s)
        daemon.send_signal(signal.SIGCONT)
        assert sub.wait_for(lambda: any(s["behind"] for s in sub.statuses[before:]), 10), \
            [s["age_ms"] for s in sub.statuses[before:]]
        late = next(s for s in sub.statuses[before:] if s["behind"])
        assert late["age_ms"]["max"] >= 0.7 * stall_s * 1e3, late["age_ms"]  # the first frames waited all of it
        after = sub.statuses.index(late) + 1
        assert sub.wait_for(lambda: any(not s["behind"] for s in sub.statuses[after:]), 10), \
            [s["age_ms"] for s in sub.statuses[after:]]
        assert daemon.poll() is None and late["internal_errors"] == 0
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(10) == 0
    finally:
        stop(emulator)
        stop(daemon)
    text = log.read_text()
    assert "behind the bus: poses leave" in text and "caught up with the bus: poses leave" in text, text


@pytest.mark.parametrize("with_zenoh", [True, False], ids=["zenoh-loaded", "no-zenoh"])
def test_the_command_exits_with_mains_code_and_its_output_flushed(with_zenoh):
    """`ipecd` (ipecd.cli.entry) leaves without the interpreter's finalization once Zenoh is loaded:
    before 3.14 CPython ends with pthread_exit a thread that takes the GIL then, and one of Zenoh's
    Rust threads doing so aborted a daemon that had stopped cleanly (exit -6, "FATAL: exception not
    rethrown", once in the soak). That race cannot be made to happen on purpose; what is checked is
    that the exit keeps main's code and what was printed and logged, buffered in a pipe."""
    code = textwrap.dedent(f"""
        import logging, sys
        {'import zenoh' if with_zenoh else ''}
        from ipecd import cli
        def main(argv=None):
            print("printed", end="")
            logging.basicConfig(stream=sys.stderr, format="%(message)s")
            logging.getLogger("t").warning("logged")
            return 3
        cli.main = main
        cli.entry()
        """)
    done = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stdout, done.stderr) == (3, "printed", "logged\n")
