"""The soak (issue 6, row 15): emulated driving at 100 Hz with random faults, for half an hour.

    python bench/soak.py                 # 30 minutes (outside CI)
    python bench/soak.py --minutes 2     # what tests/test_soak_short.py runs in CI

Three processes, as a user would have them: `ipecd emulate --loop --scenario soak` (the robot, the
trailer and the hitch encoder, answering SYNC, with the scenario's faults), the daemon `python -m ipecd`
(SYNC master, IPEC, systemd notifications to a socket of ours), both on a `udp_multicast` bus of their
own (a group and port of this run), and this script as the Zenoh subscriber of poses and statuses.

At the end the emulator is stopped first (its JSON summary: frames sent by kind, faults injected),
then the daemon (its final status, `"final": true`), and the two are set against each other:

- the daemon's own books close: every frame received is a SYNC echo, a rejected frame (by reason),
  an error frame, or a node frame that was used, a duplicate, late or an orphan; every SYNC sent
  opened a sample; every missing reading of a sample is counted (`incomplete`);
- against the emulator: no category received more than was sent, rejections by reason match the
  garbage injected, and what was sent but never received (lost on the multicast bus) is small;
- every missing reading is explained: SYNCs the nodes never answered, drops and silences injected,
  frames that came late, frames lost on the way;
- no pose with a NaN or infinite coordinate, seq strictly increasing;
- the daemon never stopped: alive at every sample, no internal error, watchdog pings to the end,
  exit 0 on SIGTERM;
- memory: the daemon's RSS (from /proc) in the first window after warm-up against the last window.

Prints the tables; `--report FILE` also writes every figure as JSON. Exit 0 if every check passes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter, deque
from pathlib import Path
from typing import Any

GARBAGE_KINDS = ("wrong_dlc", "unknown_id", "rtr", "extended")
NODES = ("robot", "trailer", "joint")
SAMPLE_EVERY_S = 1.0
WATCHDOG_USEC = 5_000_000  # as systemd/ipecd.service (WatchdogSec=5): a longer gap would be a restart
STOP_WAIT_S = 20.0


# --- the processes ------------------------------------------------------------------------------

def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1" if kind == socket.SOCK_STREAM else "", 0))
        return int(s.getsockname()[1])


def write_config(tmp: Path, channel: str, endpoint: str, rate_hz: float, estimator: str) -> Path:
    import yaml

    data = {"can": {"interface": "udp_multicast", "channel": channel},
            "sync": {"rate_hz": rate_hz},
            "estimator": {"method": estimator},
            "zenoh": {"mode": "peer", "connect": [endpoint], "listen": [], "multicast_scouting": False},
            "state_file": str(tmp / "state" / "pose.json"), "state_save_interval_s": 1.0}
    path = tmp / "ipecd.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class NotifySocket:
    """What systemd listens on: READY=1, WATCHDOG=1, STOPPING=1 with their monotonic arrival times."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.events: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-notify", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            for line in data.decode(errors="replace").splitlines():
                if not line.startswith("STATUS="):
                    self.events.append((time.monotonic(), line))

    def times(self, what: str) -> list[float]:
        return [t for t, line in self.events if line == what]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


class PoseWatch:
    """Every pose and status from Zenoh: finiteness and order of the poses, the states shown."""

    def __init__(self, endpoint: str, prefix: str) -> None:
        from ipecd import config, zenoh_io

        self.session = zenoh_io.open_session(config.Zenoh(mode="peer", listen=[endpoint], connect=[],
                                                          multicast_scouting=False))
        self.poses = 0
        self.nonfinite = 0
        self.out_of_order = 0
        self.seq_gaps = 0
        self.phi_missing = 0
        self.stale_marked = 0
        self.first_seq: int | None = None
        self.last: dict[str, Any] | None = None
        self.statuses: list[dict[str, Any]] = []
        self.states: Counter[str] = Counter()
        self.transitions: list[tuple[float, str]] = []
        self._subs = [zenoh_io.subscribe_poses(self.session, prefix, self._on_pose),
                      zenoh_io.subscribe_poses(self.session, prefix, self._on_status, key="status")]

    def _on_pose(self, msg: dict[str, Any]) -> None:
        self.poses += 1
        values = [msg["robot"][k] for k in ("x", "y", "theta")] + [msg["trailer"][k] for k in ("x", "y", "theta")]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            self.nonfinite += 1
        if msg.get("phi") is None:
            self.phi_missing += 1
        if msg.get("stale"):
            self.stale_marked += 1
        seq = msg["seq"]
        if self.last is None:
            self.first_seq = seq
        elif seq <= self.last["seq"]:
            self.out_of_order += 1
        else:
            self.seq_gaps += seq - self.last["seq"] - 1
        self.last = msg

    def _on_status(self, msg: dict[str, Any]) -> None:
        self.statuses.append(msg)
        state = msg.get("state", "?")
        self.states[state] += 1
        if not self.transitions or self.transitions[-1][1] != state:
            self.transitions.append((time.monotonic(), state))

    def final_status(self, timeout_s: float) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.statuses and self.statuses[-1].get("final") is True:
                return self.statuses[-1]
            time.sleep(0.05)
        return None

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in path.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.1)
    return False


def _stop(proc: subprocess.Popen) -> int | None:
    """SIGTERM, then the exit code; SIGKILL (and None) if it does not stop in time."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(STOP_WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)
        return None


def emulator_summary(stderr_text: str) -> dict[str, Any] | None:
    for line in reversed(stderr_text.splitlines()):
        if line.startswith('{"emulate"'):
            return dict(json.loads(line)["emulate"])
    return None


def last_truth(path: Path, seq: int) -> dict[str, Any] | None:
    """The ground truth of sample `seq` (near the end of the file: the emulator stopped first)."""
    if not path.exists():
        return None
    with path.open(encoding="utf-8") as f:
        tail = deque(f, maxlen=5000)
    for line in reversed(tail):
        truth = json.loads(line)
        if truth["seq"] == seq:
            return dict(truth)
    return None


def soak(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Run the three processes for args.minutes; everything measured, as plain data."""
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    digest = zlib.crc32(f"soak:{os.getpid()}:{time.time()}".encode())
    channel = args.channel or f"239.{(digest >> 16) & 0xFF}.{(digest >> 8) & 0xFF}.{max(digest & 0xFF, 1)}"
    port = args.port or free_port(socket.SOCK_DGRAM)
    cfg_path = write_config(tmp, channel, endpoint, args.rate_hz, args.estimator)
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": port})}
    watch = PoseWatch(endpoint, "ipecd/robot1")
    notify = NotifySocket(tmp / "notify")
    emu_err, daemon_log = tmp / "emulate.stderr", tmp / "daemon.log"
    truth_path = tmp / "truth.jsonl"
    rss: list[tuple[float, int]] = []
    alive_samples = dead_samples = 0
    emulator = daemon = None
    result: dict[str, Any] = {"minutes": args.minutes, "rate_hz": args.rate_hz, "channel": channel, "port": port,
                              "scenario": args.scenario, "estimator": args.estimator, "workdir": str(tmp)}
    try:
        with emu_err.open("w") as err:
            emulator = subprocess.Popen(
                [sys.executable, "-m", "ipecd", "emulate", "--config", str(cfg_path), "--scenario", args.scenario,
                 "--loop", "--no-zenoh", "--truth", str(truth_path)],
                env=env, stdout=subprocess.DEVNULL, stderr=err)
        if not _wait_for_text(emu_err, "emulating", emulator, 60):
            raise RuntimeError(f"the emulator did not start: {emu_err.read_text()[-2000:]}")
        with daemon_log.open("w") as log:
            daemon = subprocess.Popen(
                [sys.executable, "-m", "ipecd", "--config", str(cfg_path)],
                env={**env, "NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": str(WATCHDOG_USEC)},
                stdout=log, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        end = t0 + 60.0 * args.minutes
        next_progress = t0 + 60.0
        while time.monotonic() < end:
            time.sleep(min(SAMPLE_EVERY_S, max(0.0, end - time.monotonic())))
            now = time.monotonic()
            value = rss_kib(daemon.pid)
            if daemon.poll() is None and value is not None:
                alive_samples += 1
                rss.append((now - t0, value))
            else:
                dead_samples += 1
                break
            if emulator.poll() is not None:
                break
            if now >= next_progress:
                next_progress += 60.0
                state = watch.statuses[-1]["state"] if watch.statuses else "-"
                print(f"soak: {(now - t0) / 60:.0f}/{args.minutes:g} min, {watch.poses} poses, "
                      f"rss {value / 1024:.1f} MiB, state {state}", file=sys.stderr, flush=True)
        result["elapsed_s"] = round(time.monotonic() - t0, 1)
        result["emulator_alive_at_end"] = emulator.poll() is None
        result["emulator_exit"] = _stop(emulator)
        time.sleep(0.5)  # the last answers reach the daemon before it stops
        stop_at = time.monotonic()
        result["daemon_alive_at_end"] = daemon.poll() is None
        result["daemon_exit"] = _stop(daemon)
        result["final_status"] = watch.final_status(10.0)
    finally:
        for proc in (emulator, daemon):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
        notify.close()
        watch.close()
    result["emulator"] = emulator_summary(emu_err.read_text(errors="replace"))
    result["alive_samples"], result["dead_samples"] = alive_samples, dead_samples
    result["rss_kib"] = rss
    result["poses_seen"] = {"count": watch.poses, "nonfinite": watch.nonfinite, "out_of_order": watch.out_of_order,
                            "seq_gaps": watch.seq_gaps, "phi_missing": watch.phi_missing,
                            "stale_marked": watch.stale_marked, "first_seq": watch.first_seq,
                            "last_seq": watch.last["seq"] if watch.last else None}
    result["states"] = dict(watch.states)
    result["state_changes"] = max(0, len(watch.transitions) - 1)
    pings = notify.times("WATCHDOG=1")
    ready = notify.times("READY=1")
    result["watchdog"] = {"ready": bool(ready), "pings": len(pings), "interval_s": WATCHDOG_USEC / 2e6,
                          "max_gap_s": round(max((b - a for a, b in zip(pings, pings[1:], strict=False)),
                                                 default=0.0), 3),
                          "last_ping_before_stop_s": round(stop_at - pings[-1], 3) if pings else None,
                          "stopping": bool(notify.times("STOPPING=1"))}
    if watch.last is not None:
        truth = last_truth(truth_path, watch.last["seq"])
        if truth is not None:
            result["final_error_m"] = round(math.hypot(watch.last["robot"]["x"] - truth["robot"]["x"],
                                                       watch.last["robot"]["y"] - truth["robot"]["y"]), 4)
            result["distance_seq"] = watch.last["seq"]
    return result


# --- the account ----------------------------------------------------------------------------------

def memory(rss: list[tuple[float, int]], elapsed_s: float) -> dict[str, Any]:
    """Median RSS of the first window after warm-up and of the last window; the window is a minute,
    or a quarter of a short run (the first window is then the warm-up)."""
    window = min(60.0, elapsed_s / 4)

    def median_in(lo: float, hi: float) -> float | None:
        values = [v for t, v in rss if lo <= t < hi]
        return statistics.median(values) if values else None
    first = median_in(window, 2 * window)
    last = median_in(elapsed_s - window, elapsed_s + 1)
    start = median_in(0.0, window)
    growth = (last - first) / first if first and last else None
    return {"window_s": window, "warmup_median_kib": start, "first_median_kib": first, "last_median_kib": last,
            "max_kib": max((v for _, v in rss), default=None), "growth": growth}


def account(result: dict[str, Any]) -> dict[str, Any]:
    """The daemon's final counters against the emulator's summary: the books, the gaps, the losses."""
    f, e = result["final_status"], result["emulator"]
    s = f["sampler"]
    sent = e["frames_by_kind"]
    injected = e["faults"]
    decode = f["decode_errors"]
    node_sent = sum(sent.get(n, 0) for n in NODES)
    frames_by_id = sum(f["frames_by_id"].values())
    received_from_emulator = frames_by_id - f["own_sync_echoes"] - f["foreign_syncs"] + f["error_frames"]
    syncs_heard = e["syncs"] + injected.get("drop_sync", 0)
    dropped = sum(injected.get(f"drop_{n}", 0) for n in NODES)
    silent = sum(injected.get(f"silent_{n}", 0) for n in NODES)
    missing = sum(s["incomplete"].values())
    books = {
        "received": frames_by_id + f["error_frames"],
        "sync_echoes": f["own_sync_echoes"], "foreign_syncs": f["foreign_syncs"],
        "rejected": dict(decode), "error_frames": f["error_frames"],
        "node_frames": s["node_frames"], "used": s["used"], "duplicates": s["duplicates"], "late": s["late"],
        "orphans": s["orphans"],
    }
    books["unaccounted"] = (books["received"] - f["own_sync_echoes"] - f["foreign_syncs"] - sum(decode.values())
                            - f["error_frames"] - s["used"] - s["duplicates"] - s["late"] - s["orphans"])
    versus = {  # (sent by the emulator, received by the daemon)
        "node_frames": (node_sent, s["node_frames"]),
        **{f"garbage_{k}": (injected.get(f"garbage_{k}", 0), decode.get(k, 0)) for k in GARBAGE_KINDS},
        "error_frames": (sent.get("error_frame", 0), f["error_frames"]),
        "duplicates": (injected.get("duplicate", 0), s["duplicates"]),
        "all_frames": (sum(sent.values()), received_from_emulator),
    }
    lost_node = node_sent - s["node_frames"]
    not_sent = e.get("send_failures_by_kind", {})  # the emulator's own: its bus refused them (a loaded host)
    gaps = {  # why readings are missing from samples; the sum should be the daemon's `incomplete`
        "unanswered_syncs_x3": 3 * (f["sync"]["sent"] - e["syncs"]),
        "dropped_by_fault": dropped, "silent_by_fault": silent, "late": s["late"], "orphans": s["orphans"],
        "lost_on_the_bus": lost_node, "not_sent_by_the_emulator": sum(not_sent.get(n, 0) for n in NODES),
        "duplicates_not_injected": s["duplicates"] - injected.get("duplicate", 0),
    }
    gaps["explained"] = sum(gaps.values())
    gaps["incomplete"] = missing
    return {"books": books, "versus": versus, "gaps": gaps, "not_sent": dict(not_sent),
            "syncs": {"sent": f["sync"]["sent"], "samples": s["samples"], "heard_by_nodes": syncs_heard,
                      "answered": e["syncs"], "dropped_by_fault": injected.get("drop_sync", 0),
                      "missed_slots": f["sync"]["missed_slots"], "send_failed": f["sync"]["send_failed"],
                      "empty_samples": f["empty_samples"]},
            "injected": injected, "memory": memory(result["rss_kib"], result["elapsed_s"])}


def checks(result: dict[str, Any], acct: dict[str, Any] | None,
           args: argparse.Namespace) -> list[tuple[str, bool, str]]:
    out: list[tuple[str, bool, str]] = []

    def check(name: str, ok: object, detail: object) -> None:
        out.append((name, bool(ok), str(detail)))

    f = result.get("final_status")
    check("daemon alive at every sample", result["dead_samples"] == 0 and result.get("daemon_alive_at_end"),
          f"{result['alive_samples']} samples, {result['dead_samples']} dead")
    check("daemon exit 0 on SIGTERM", result.get("daemon_exit") == 0, result.get("daemon_exit"))
    check("emulator alive to the end, exit 0", result.get("emulator_alive_at_end") and result.get("emulator_exit") == 0,
          result.get("emulator_exit"))
    check("final status received", f is not None, "final: true" if f else "none within 10 s")
    check("emulator summary received", result.get("emulator") is not None, "")
    if f is None or acct is None:
        return out
    b, v, g, sy = acct["books"], acct["versus"], acct["gaps"], acct["syncs"]
    s = f["sampler"]
    check("every received frame accounted for", b["unaccounted"] == 0, f"unaccounted {b['unaccounted']}")
    check("node frames = used + duplicates + late + orphans",
          s["node_frames"] == s["used"] + s["duplicates"] + s["late"] + s["orphans"], s["node_frames"])
    check("every SYNC sent opened one sample", sy["sent"] == sy["samples"] == s["syncs"] and s["counter_gaps"] == 0,
          f"sent {sy['sent']}, samples {sy['samples']}, gaps {s['counter_gaps']}")
    check("3 x samples = used + incomplete", 3 * s["samples"] == s["used"] + g["incomplete"],
          f"{3 * s['samples']} = {s['used']} + {g['incomplete']}")
    check("every missing reading explained", g["explained"] == g["incomplete"],
          f"{g['explained']} of {g['incomplete']}")
    check("estimates = samples - empty samples",
          f["estimates"] == s["samples"] - f["empty_samples"] - f["nonfinite_estimates"], f["estimates"])
    check("estimates all published", f["poses"] + f["decimated"] + f["unpublished"] == f["estimates"],
          f"poses {f['poses']}, unpublished {f['unpublished']}")
    over = [k for k, (sent, got) in v.items() if k != "duplicates" and got > sent]
    check("no category received more than sent", not over, ", ".join(over) or "none")
    # a garbage frame planned (counted injected) is missing if the bus lost it or the emulator's bus refused it
    garbage_not_sent = acct["not_sent"].get("garbage", 0)
    mismatched = [k for k in GARBAGE_KINDS if v[f"garbage_{k}"][1] > v[f"garbage_{k}"][0]
                  or v[f"garbage_{k}"][0] - v[f"garbage_{k}"][1]
                  > v["all_frames"][0] - v["all_frames"][1] + garbage_not_sent]
    check("rejections by reason match the garbage injected", not mismatched and not
          (set(f["decode_errors"]) - set(GARBAGE_KINDS)), f["decode_errors"])
    sent_all, got_all = v["all_frames"]
    loss = (sent_all - got_all) / sent_all if sent_all else 0.0
    check(f"frames lost on the bus <= {args.max_loss:.2%}", loss <= args.max_loss,
          f"{sent_all - got_all} of {sent_all} ({loss:.4%})")
    check("no NaN pose (status and subscriber)",
          f["nonfinite_estimates"] == 0 and result["poses_seen"]["nonfinite"] == 0, result["poses_seen"]["nonfinite"])
    check("poses in seq order", result["poses_seen"]["out_of_order"] == 0, result["poses_seen"]["out_of_order"])
    check("no internal error", f["internal_errors"] == 0, f["internal_errors"])
    wd = result["watchdog"]
    check("READY=1 and watchdog pings until the stop", wd["ready"] and wd["pings"] > 0
          and wd["last_ping_before_stop_s"] is not None and wd["last_ping_before_stop_s"] < 2 * wd["interval_s"],
          f"{wd['pings']} pings, last {wd['last_ping_before_stop_s']} s before the stop")
    check("no watchdog gap systemd would restart on", wd["max_gap_s"] < 2 * wd["interval_s"],
          f"longest {wd['max_gap_s']} s, WatchdogSec {2 * wd['interval_s']:g} s")
    if any(k.startswith("silent_") for k in acct["injected"]):
        check("silences shown as `stale`", "stale" in result["states"], result["states"])
    growth = acct["memory"]["growth"]
    check(f"daemon RSS growth <= {args.max_rss_growth:.0%} after warm-up",
          growth is not None and growth <= args.max_rss_growth,
          "n/a" if growth is None else f"{growth:+.2%}")
    return out


# --- the tables -----------------------------------------------------------------------------------

def _table(title: str, rows: list[tuple[Any, ...]]) -> str:
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = [f"\n{title}"]
    for r in rows:
        lines.append("  " + "  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)
                                      for i, (c, w) in enumerate(zip(r, widths, strict=True))))
    return "\n".join(lines)


def render(result: dict[str, Any], acct: dict[str, Any] | None, results: list[tuple[str, bool, str]]) -> str:
    parts = [f"soak: {result['elapsed_s'] / 60:.1f} min at {result['rate_hz']:g} Hz, scenario {result['scenario']}, "
             f"{result['estimator']}, udp_multicast {result['channel']}:{result['port']}"]
    if acct is not None:
        b, v, g, sy, m = acct["books"], acct["versus"], acct["gaps"], acct["syncs"], acct["memory"]
        rows: list[tuple[Any, ...]] = [("daemon received", "frames"), ("all", b["received"]),
                                       ("  own SYNC echoes", b["sync_echoes"]), ("  foreign SYNCs", b["foreign_syncs"])]
        rows += [(f"  rejected: {k}", n) for k, n in sorted(b["rejected"].items())]
        rows += [("  error frames", b["error_frames"]), ("  node frames used", b["used"]),
                 ("  node frames duplicate", b["duplicates"]), ("  node frames late", b["late"]),
                 ("  node frames orphan", b["orphans"]), ("  unaccounted", b["unaccounted"])]
        parts.append(_table("The daemon's books (final status)", rows))
        parts.append(_table("Emulator sent vs daemon received",
                            [("what", "sent", "received", "missing")]
                            + [(k, a, r, a - r) for k, (a, r) in v.items()]))
        parts.append(_table("Missing readings in samples (sampler `incomplete`), explained",
                            [("cause", "readings")] + [(k, n) for k, n in g.items()]))
        parts.append(_table("SYNC", [("what", "count")] + [(k, n) for k, n in sy.items()]))
        parts.append(_table("Faults injected (emulator)", [("fault", "count")] + sorted(acct["injected"].items())))
        mib = {k: "-" if m[k] is None else f"{m[k] / 1024:.1f}" for k in
               ("warmup_median_kib", "first_median_kib", "last_median_kib", "max_kib")}
        parts.append(_table(f"Daemon RSS, MiB (windows of {m['window_s']:.0f} s)",
                            [("warm-up", "first window", "last window", "max", "growth")]
                            + [(mib["warmup_median_kib"], mib["first_median_kib"], mib["last_median_kib"],
                                mib["max_kib"], "-" if m["growth"] is None else f"{m['growth']:+.2%}")]))
    p, wd = result["poses_seen"], result["watchdog"]
    parts.append(_table("Poses and liveness", [
        ("poses received", p["count"]), ("  non-finite", p["nonfinite"]), ("  out of order", p["out_of_order"]),
        ("  seq gaps (unanswered SYNCs, Zenoh DROP)", p["seq_gaps"]), ("  without phi", p["phi_missing"]),
        ("  marked stale", p["stale_marked"]), ("states shown (statuses)", json.dumps(result["states"])),
        ("state changes", result["state_changes"]), ("watchdog pings", wd["pings"]),
        ("  longest gap s", wd["max_gap_s"]), ("final position error m", result.get("final_error_m", "-"))]))
    if result.get("final_status"):
        parts.append(_table("Estimator (final status)", [("counter", "count")]
                            + sorted(result["final_status"]["estimator"].items())))
    parts.append(_table("Checks", [("check", "result", "detail")]
                        + [(name, "PASS" if ok else "FAIL", detail) for name, ok, detail in results]))
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0, help="how long to drive (default 30)")
    parser.add_argument("--short", action="store_true", help="a 20 s smoke run (bench/run --short)")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="SYNC rate (default 100)")
    parser.add_argument("--scenario", default="soak", help="scenario name or file (default soak)")
    parser.add_argument("--estimator", default="ipec", choices=("ipec", "ipec-1994", "dead-reckoning"))
    parser.add_argument("--channel", help="udp_multicast group (default: one derived from this run)")
    parser.add_argument("--port", type=int, help="udp_multicast port (default: a free one)")
    parser.add_argument("--max-rss-growth", type=float, default=0.05, help="fraction (default 0.05)")
    parser.add_argument("--max-loss", type=float, default=0.001,
                        help="fraction of the emulator's frames the multicast bus may lose (default 0.001)")
    parser.add_argument("--report", metavar="FILE.json", help="also write every figure as JSON")
    parser.add_argument("--keep", metavar="DIR", help="run in DIR and keep the logs (default: a temporary dir)")
    args = parser.parse_args(argv)
    if args.short:  # a smoke run: the books stay exact, what load moves gets the CI test's loose bounds
        args.minutes = 20 / 60
        args.max_rss_growth, args.max_loss = max(args.max_rss_growth, 0.5), max(args.max_loss, 0.02)
    try:
        if args.keep:
            tmp = Path(args.keep)
            tmp.mkdir(parents=True, exist_ok=True)
            result = soak(args, tmp)
        else:
            with tempfile.TemporaryDirectory(prefix="ipecd-soak-") as name:
                result = soak(args, Path(name))
                daemon_tail = (Path(name) / "daemon.log").read_text(errors="replace")[-3000:]
    except RuntimeError as exc:  # a process that would not start: nothing to account
        print(f"soak: FAILED: {exc}", file=sys.stderr)
        return 1
    acct = account(result) if result.get("final_status") and result.get("emulator") else None
    results = checks(result, acct, args)
    print(render(result, acct, results))
    failed = [name for name, ok, _ in results if not ok]
    if args.report:
        Path(args.report).write_text(json.dumps({**result, "account": acct,
                                                 "checks": [{"name": n, "ok": ok, "detail": d}
                                                            for n, ok, d in results]}, indent=1))
    if failed:
        if not args.keep:
            print(f"\ndaemon log (tail):\n{daemon_tail}", file=sys.stderr)
        print(f"\nsoak: FAILED: {'; '.join(failed)}", file=sys.stderr)
        return 1
    print("\nsoak: every check passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
