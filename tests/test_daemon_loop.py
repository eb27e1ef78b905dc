"""The daemon's loop in this process (python-can `virtual` bus, real Zenoh peers, real AF_UNIX notify
socket): poses out in order with the right numbers, status, queryables, stale nodes, SIGHUP-style
reload, a bus missing at start, the state file, and the watchdog of a hung loop."""

from __future__ import annotations

import contextlib
import errno
import itertools
import json
import math
import re
import socket
import threading
import time

import can
import pytest
import yaml
from daemon_support import (
    M_PER_TICK,
    TICKS_PER_SAMPLE,
    Nodes,
    Subscriber,
    host_interface,
    read_after_a_burst,
    wait_until,
    zenoh_keys,
)

from ipecd import config, state_file, state_keeper, zenoh_io
from ipecd import daemon as daemon_module
from ipecd.bus import BusIOError, ManagedBus, open_bus
from ipecd.core import make_estimator
from ipecd.core.types import Pose2D
from ipecd.daemon import Daemon
from ipecd.errors import IpecdError
from ipecd.protocol import Codec
from ipecd.systemd import Notifier


def make_cfg(channel: str, endpoint: str, **extra) -> config.Config:
    data = {"can": {"interface": "virtual", "channel": channel}, "zenoh": zenoh_keys(endpoint),
            "estimator": {"method": "dead-reckoning"}, "sync": {"rate_hz": 100.0, "stale_after_s": 0.3}}
    for k, v in extra.items():
        data[k] = {**data.get(k, {}), **v} if isinstance(v, dict) else v
    return config.from_mapping(data)


@contextlib.contextmanager
def running(daemon: Daemon):
    thread = threading.Thread(target=daemon.run, name="daemon-under-test")
    thread.start()
    try:
        yield daemon
    finally:
        daemon.stop()
        thread.join(10)
        assert not thread.is_alive(), "the daemon did not stop"


def test_poses_arrive_in_order_with_the_distance_and_status_and_queryables_work(zenoh_endpoint):
    cfg = make_cfg("loop-main", zenoh_endpoint)
    sub = Subscriber(zenoh_endpoint)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-main"}), running(Daemon(cfg)) as d:
            assert sub.wait_for(lambda: len(sub.poses) >= 100 and sub.statuses)
            state = sub.query("state")
            assert state["frame_id"] == "odom" and state["method"] == "dead-reckoning"
            answer = sub.query("set_pose", {"x": 10.0, "y": 5.0, "theta": 1.0})
            assert answer["robot"] == {"x": 10.0, "y": 5.0, "theta": 1.0}
            n = len(sub.poses)
            assert sub.wait_for(lambda: len(sub.poses) >= n + 20)
        seqs = [p["seq"] for p in sub.poses]
        assert seqs == sorted(set(seqs))  # in order, each once (Zenoh DROP may shed a few on a loaded host)
        assert len(seqs) >= 0.8 * (seqs[-1] - seqs[0] + 1) and d.poses == d.pipeline.estimates
        # x = seq * distance per sample; a sample whose robot frame came too late (a starved thread on
        # this shared machine) lags by its own motion, which the next sample brings back
        step = TICKS_PER_SAMPLE * M_PER_TICK
        before = [p for p in sub.poses if p["seq"] < answer["seq"]]
        exact = [p for p in before if p["robot"]["x"] == pytest.approx(p["seq"] * step, rel=1e-9)]
        assert len(exact) >= 0.9 * len(before)
        assert all(p["robot"]["x"] <= p["seq"] * step + 1e-9 for p in before)
        after = sub.poses[-1]  # driving straight along theta = 1 rad from the set pose
        dx, dy = after["robot"]["x"] - 10.0, after["robot"]["y"] - 5.0
        assert dy == pytest.approx(dx * 1.5574077246549023, rel=1e-6)  # tan(1 rad): on the line
        assert 0 < math.hypot(dx, dy) <= (after["seq"] - answer["seq"]) * step + 1e-9
        ok = [s for s in sub.statuses if s["state"] == "ok"]
        assert ok and ok[-1]["counter_gaps"] == 0 and ok[-1]["decode_errors"] == {}
        assert ok[-1]["fps"]["0x181"] > 20  # loose: 100 Hz nominal on a shared machine
        assert ok[-1]["latency_ms"]["p99"] is not None
        final = sub.statuses[-1]
        assert final.get("final") is True and final["samples"] == d.pipeline.sampler.stats.samples
    finally:
        sub.close()


def test_bad_set_pose_is_refused_with_a_reason(zenoh_endpoint):
    from ipecd.zenoh_io import QueryRefused

    cfg = make_cfg("loop-badpose", zenoh_endpoint)
    sub = Subscriber(zenoh_endpoint)
    try:
        with running(Daemon(cfg)):
            assert sub.wait_for(lambda: sub.statuses)
            with pytest.raises(QueryRefused, match="theta"):
                sub.query("set_pose", {"x": 1.0, "y": 2.0})
    finally:
        sub.close()


def test_a_set_pose_that_timed_out_is_not_applied_later(zenoh_endpoint):
    """The querier is told "did not apply within 1 s": the loop, when it comes to the request, must not
    apply it then (it did, so an operator who gave up or sent another got the pose he was told was not set)."""
    d = Daemon(make_cfg("loop-late-pose", zenoh_endpoint))  # no loop runs: nothing takes the request in time
    with pytest.raises(ValueError, match="did not apply set_pose within 1 s; it will not be applied"):
        d.set_pose({"x": 5.0, "y": 0.0, "theta": 0.0})()  # queued; waiting for the loop's answer
    d._serve_set_poses()
    assert d.latest_json is None and not d.set_poses


def test_a_set_pose_answer_is_a_pose_message_theta_wrapped_and_without_the_last_covariance(zenoh_endpoint):
    """theta 4.0 came back as 4.0, outside (-pi, pi], beside a trailer wrapped; the covariance was the
    last pose's, though the estimator's had just started again from zero."""
    d = Daemon(make_cfg("loop-pose-answer", zenoh_endpoint, estimator={"method": "ipec"}))
    d._latest_msg = {"seq": 7, "stamp": 1.5, "phi": 0.0, "covariance": [1.0] * 9}
    answer = json.loads(d._apply_set_pose(Pose2D(1.0, 2.0, 4.0)))
    assert answer["robot"]["theta"] == pytest.approx(4.0 - 2 * math.pi)
    assert answer["trailer"]["theta"] == pytest.approx(answer["robot"]["theta"])  # phi 0
    assert "covariance" not in answer and answer["seq"] == 7


def test_a_set_pose_before_the_first_sample_is_what_state_answers_with_seq_and_stamp_null(zenoh_endpoint):
    """docs/subscribe.md: `state` answers "no pose yet" before the first sample, but after a set_pose it
    answers that pose, its seq and stamp null (no sample numbered it)."""
    d = Daemon(make_cfg("loop-pose-first", zenoh_endpoint))
    assert d.latest_json is None  # what `state` serves: None is its "no pose yet"
    d._apply_set_pose(Pose2D(1.0, 2.0, 0.5))
    state = json.loads(d.latest_json)
    assert state["seq"] is None and state["stamp"] is None and state["phi"] is None
    assert state["robot"] == {"x": 1.0, "y": 2.0, "theta": 0.5}


def test_set_poses_queued_in_one_stall_of_the_loop_are_all_refused_before_their_queriers_give_up(zenoh_endpoint):
    """Zenoh runs one callback at a time per queryable. When the callback itself waited, each request's
    1 s began only when the one before it was answered: the third of three sent at once still waited
    when its querier gave up at 2 s (a bare Zenoh timeout), and the loop, back after the stall, would
    have applied it. Each request now waits in its own thread, from when it arrived: all are refused
    with the daemon's own answer, and the loop applies none."""
    d = Daemon(make_cfg("loop-queued-poses", zenoh_endpoint))  # no loop runs: the loop is stalled
    d.zenoh.ensure(d.cfg)
    d.zenoh.thread.join(30)
    assert d.zenoh.link is not None
    session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[zenoh_endpoint], multicast_scouting=False))
    answers: dict[int, str] = {}

    def ask(x: int) -> None:
        try:
            answers[x] = zenoh_io.query(session, "ipecd/robot1", "set_pose", json.dumps({"x": x, "y": 0, "theta": 0}))
        except IpecdError as exc:
            answers[x] = str(exc)

    try:
        def reachable() -> bool:  # the daemon's queryables are found: `state` answers (no pose yet: an error)
            try:
                zenoh_io.query(session, "ipecd/robot1", "state", timeout_s=0.5)
            except zenoh_io.QueryRefused:
                return True
            except zenoh_io.ZenohUnavailable:
                return False
            return True

        assert wait_until(reachable, 20)
        askers = [threading.Thread(target=ask, args=(x,)) for x in range(4)]
        for asker in askers:
            asker.start()
        for asker in askers:
            asker.join(10)
        d._serve_set_poses()
    finally:
        session.close()
        d.zenoh.link.close()
    assert sorted(answers) == [0, 1, 2, 3]
    for answer in answers.values():
        assert "did not apply set_pose within 1 s; it will not be applied" in answer, answers
    assert d.latest_json is None and not d.set_poses


@pytest.mark.parametrize("fault", ["silent", "off_counter"])
def test_a_node_silent_or_never_usable_makes_the_status_stale_and_poses_are_marked(zenoh_endpoint, caplog, fault):
    """off_counter: its frames all orphans (a counter no SYNC had). IPEC runs without the hitch angle
    as surely as when the node is silent, and the status must not say ok; the log tells the two apart."""
    cfg = make_cfg(f"loop-stale-{fault}", zenoh_endpoint)
    sub = Subscriber(zenoh_endpoint)
    try:
        with Nodes({"interface": "virtual", "channel": f"loop-stale-{fault}"}) as nodes, running(Daemon(cfg)):
            assert sub.wait_for(lambda: any(s["state"] == "ok" for s in sub.statuses))
            faulty = getattr(nodes, fault)
            faulty.add("joint")
            assert sub.wait_for(lambda: sub.statuses[-1]["state"] == "stale")
            joint = sub.statuses[-1]["nodes"]["joint"]
            assert sub.statuses[-1]["stale_nodes"] == ["joint"]
            if fault == "off_counter":
                assert joint["orphans"] > 0 and joint["used"] < joint["frames"]
            assert sub.wait_for(lambda: sub.poses[-1].get("stale") == ["joint"])
            assert sub.poses[-1]["phi"] is None
            faulty.clear()
            assert sub.wait_for(lambda: sub.statuses[-1]["state"] == "ok")
            assert sub.wait_for(lambda: "stale" not in sub.poses[-1])
    finally:
        sub.close()
    stale = [r.getMessage() for r in caplog.records if "no usable answer" in r.getMessage()]
    heard = "joint (heard, but its frames are orphans, late or duplicates"
    assert stale and (heard in stale[0]) == (fault == "off_counter"), stale


def test_nodes_that_come_up_after_the_daemon_are_not_stale_meanwhile(zenoh_endpoint, caplog):
    """The daemon started before its nodes (a boot, docs/emulator.md's order) said "no usable answer from
    robot, trailer, joint ... stale" while still waiting, then "all nodes answering again" of nodes
    never heard, and marked the first complete poses stale (review S)."""
    cfg = make_cfg("loop-late-nodes", zenoh_endpoint)
    sub = Subscriber(zenoh_endpoint)
    try:
        with running(Daemon(cfg)):
            # three times stale_after_s with no node: the status says waiting, and no node stale
            t0 = time.monotonic()
            assert sub.wait_for(lambda: sub.statuses and time.monotonic() - t0 > 0.9)
            assert all(s["state"] == "waiting" and s["stale_nodes"] == [] for s in sub.statuses), sub.statuses
            with Nodes({"interface": "virtual", "channel": "loop-late-nodes"}):
                assert sub.wait_for(lambda: len(sub.poses) >= 20)
    finally:
        sub.close()
    assert [p for p in sub.poses[:20] if "stale" in p] == []
    said = caplog.text
    assert "no usable answer" not in said and "all nodes answering again" not in said, said


def test_nodes_heard_from_the_start_but_never_usable_are_stale_not_ok(zenoh_endpoint, caplog):
    """Every answer an orphan from the first (a firmware that answers with a wrong counter): the daemon
    heard its nodes, so it is not waiting, and used none of them, so it is not ok (review T: the stale
    timers, started by answers used rather than frames heard, said ok with no pose published)."""
    cfg = make_cfg("loop-never-usable", zenoh_endpoint)
    sub = Subscriber(zenoh_endpoint)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-never-usable"}) as nodes:
            nodes.off_counter.update(("robot", "trailer", "joint"))
            with running(Daemon(cfg)):
                assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1]["state"] == "stale")
                assert sub.statuses[-1]["stale_nodes"] == ["robot", "trailer", "joint"]
                assert not any(s["state"] == "ok" for s in sub.statuses), sub.statuses
    finally:
        sub.close()
    assert "robot (heard, but its frames are orphans, late or duplicates" in caplog.text


def test_a_second_sync_master_on_the_bus_is_said_in_the_log(zenoh_endpoint, caplog):
    """foreign_syncs was in the status alone: a second daemon on the same bus (ipecd.service and
    ipecd@can0 at once) went unnoticed (review S). Said at the 1st, 2nd, 4th, ... of them."""
    cfg = make_cfg("loop-two-masters", zenoh_endpoint)
    other = can.Bus(interface="virtual", channel="loop-two-masters")
    codec = Codec(cfg.can.ids, cfg.joint.bits)
    try:
        with running(Daemon(cfg)) as d:
            assert wait_until(lambda: d.ready)
            for counter in range(12):
                other.send(codec.encode_sync(counter))
                time.sleep(0.02)
            assert wait_until(lambda: d.pipeline.foreign_syncs == 12)
            assert wait_until(lambda: "12 SYNC(s) received" in caplog.text or "8 SYNC(s) received" in caplog.text)
    finally:
        other.shutdown()
    said = [r.getMessage() for r in caplog.records if "received that this daemon did not send" in r.getMessage()]
    counts = [int(m.split(": ", 1)[1].split(" ")[0]) for m in said]
    assert counts and counts[0] >= 1 and all(b >= 2 * a for a, b in itertools.pairwise(counts)), said
    assert len(said) <= 4 and "another SYNC master on the bus?" in said[0], said


def test_a_second_sync_master_makes_the_state_degraded_until_its_syncs_stop(zenoh_endpoint):
    """Two masters interleave their counters and the samples lose answers, but the state said `ok`
    while poses came from half-answered samples: it is `degraded` while the other master's SYNCs
    come, and `ok` again sync.stale_after_s after the last."""
    cfg = make_cfg("loop-second-master", zenoh_endpoint)
    codec = Codec(cfg.can.ids, cfg.joint.bits)
    with Nodes({"interface": "virtual", "channel": "loop-second-master"}), running(Daemon(cfg)) as d, \
            can.Bus(interface="virtual", channel="loop-second-master") as other:
        assert wait_until(lambda: d.status()["state"] == "ok")
        stop = threading.Event()

        def second_master() -> None:  # at 100 Hz, as the daemon
            for counter in itertools.count():
                if stop.wait(0.01):
                    return
                other.send(codec.encode_sync(counter % 256))

        master = threading.Thread(target=second_master)
        master.start()
        try:
            assert wait_until(lambda: d.status()["state"] == "degraded", 10)
            assert d.status()["foreign_syncs"] > 0
        finally:
            stop.set()
            master.join()
        assert wait_until(lambda: d.status()["state"] == "ok", 10)
        assert time.monotonic() - d._foreign_at >= cfg.sync.stale_after_s


def test_reload_applies_the_publish_rate_and_refuses_unsafe_keys(zenoh_endpoint, caplog):
    cfg = make_cfg("loop-reload", zenoh_endpoint)
    new = make_cfg("loop-reload", zenoh_endpoint, publish={"rate_hz": 10.0}, hitch={"offset_m": 0.4})
    sub = Subscriber(zenoh_endpoint)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-reload"}), running(Daemon(cfg, reload=lambda: new)) as d:
            assert sub.wait_for(lambda: len(sub.poses) > 20)
            d.request_reload()
            assert sub.wait_for(lambda: d.cfg.publish.rate_hz == 10.0)
            n = len(sub.poses)
            assert sub.wait_for(lambda: len(sub.poses) > n + 5)
        seqs = [p["seq"] for p in sub.poses[n:]]
        gaps = [b - a for a, b in zip(seqs, seqs[1:], strict=False)]
        assert gaps and all(g % 10 == 0 for g in gaps) and gaps.count(10) >= 0.8 * len(gaps)  # DROP may shed one
        assert d.cfg.hitch.offset_m == 0.3
        assert "hitch.offset_m changed but need a restart" in caplog.text
    finally:
        sub.close()


def test_a_reload_names_a_zenoh_config_file_whose_content_changed_as_needing_a_restart(zenoh_endpoint, tmp_path,
                                                                                       caplog):
    """The operator points zenoh.config_file's content at a router and sends SIGHUP: the key's value
    was the same, so the log said "nothing to apply", as if the running session used the new file. The
    content compared is the one the open session read (review W): while no session is open, each
    attempt reads the file anew, and an edit then needs no restart."""
    zfile, f = tmp_path / "zenoh.json5", tmp_path / "ipecd.yaml"
    peer = '{mode: "peer", scouting: {multicast: {enabled: false}}}'
    zfile.write_text('{mode: "peer"}')
    data = config.to_mapping(make_cfg("reload-zenoh-file", zenoh_endpoint))
    data["zenoh"]["config_file"] = "zenoh.json5"
    f.write_text(yaml.safe_dump(data))
    d = Daemon(config.load(f, daemon=True), reload=lambda: config.load(f, daemon=True))
    caplog.set_level("INFO")
    zfile.write_text(peer)  # before any session: the first attempt reads this
    d._reload()
    assert "SIGHUP: nothing to apply" in caplog.text and "restart" not in caplog.text
    d.zenoh.open(d.cfg)
    assert d.zenoh.link is not None
    try:
        caplog.clear()
        d._reload()
        assert "SIGHUP: nothing to apply" in caplog.text and "restart" not in caplog.text  # the same bytes
        zfile.write_text('{mode: "client", connect: {endpoints: ["tcp/192.0.2.1:7447"]}}')
        caplog.clear()
        d._reload()
        assert [r.getMessage() for r in caplog.records] == [  # and no "nothing to apply" after it (review AB)
            "SIGHUP: zenoh.config_file (its content) changed but need a restart; not applied"]
    finally:
        d.zenoh.link.close()


def test_a_shorter_save_interval_reloaded_counts_from_the_reload(zenoh_endpoint, tmp_path):
    """state_save_interval_s 3600 -> 1 by SIGHUP: the next save came an hour later, at the old time."""
    old = make_cfg("loop-reload-save", zenoh_endpoint, state_file=str(tmp_path / "p.json"), state_save_interval_s=3600)
    new = make_cfg("loop-reload-save", zenoh_endpoint, state_file=str(tmp_path / "p.json"), state_save_interval_s=1)
    d = Daemon(old, reload=lambda: new)
    d._next_save = time.monotonic() + 3600
    d._reload()
    assert d.cfg.state_save_interval_s == 1 and d._next_save <= time.monotonic() + 1.0


def test_a_reload_refuses_a_stale_after_s_too_short_for_the_running_rate(zenoh_endpoint, tmp_path, caplog):
    """At 1 Hz a 0.5 s stale_after_s flips healthy nodes stale and back every period: refused at a
    SIGHUP as at the start, also when the file's new rate would have allowed it (the rate needs a restart)."""
    old = make_cfg("loop-reload-stale", zenoh_endpoint, sync={"rate_hz": 1.0, "stale_after_s": 5.0})
    f = tmp_path / "ipecd.yaml"
    d = Daemon(old, reload=lambda: config.load(f, daemon=True))
    data = config.to_mapping(old)
    data["sync"]["stale_after_s"] = 0.5
    f.write_text(yaml.safe_dump(data))
    d._reload()
    assert d.cfg.sync.stale_after_s == 5.0
    assert "not reloaded, keeping the running one: " + str(f) + ": sync.stale_after_s: 0.5 is shorter than 5 s" \
        in caplog.text
    data["sync"]["rate_hz"] = 100.0  # fine at 100 Hz, but the daemon keeps 1 Hz until a restart
    f.write_text(yaml.safe_dump(data))
    caplog.clear()
    d._reload()
    assert d.cfg.sync.stale_after_s == 5.0 and d.cfg.sync.rate_hz == 1.0
    assert "sync.stale_after_s: 0.5 is shorter than 5 s at sync.rate_hz 1" in caplog.text
    assert "sync.rate_hz and sync.answer_window_s are the running ones until a restart" in caplog.text
    data["sync"]["stale_after_s"] = 6.0  # long enough at either rate: applied
    f.write_text(yaml.safe_dump(data))
    d._reload()
    assert d.cfg.sync.stale_after_s == 6.0 and d.cfg.sync.rate_hz == 1.0


def test_a_link_whose_queryables_cannot_be_declared_is_closed_before_the_retry(zenoh_endpoint):
    """The session opened but declaring `state` failed: that session was left open, one more per retry
    (every 2 s). A stand-in link: a declaration failing on an open session cannot be produced on purpose."""
    from ipecd.zenoh_io import ZenohUnavailable

    class HalfOpenLink:
        closed = 0

        def serve_state(self, latest):
            raise ZenohUnavailable("Zenoh: cannot declare the state queryable: session closing")

        def close(self):
            HalfOpenLink.closed += 1

    d = Daemon(make_cfg("loop-half-open", zenoh_endpoint), link_factory=lambda cfg: HalfOpenLink())
    d.zenoh.open(d.cfg)
    d.zenoh.open(d.cfg)
    assert HalfOpenLink.closed == 2 and d.zenoh.link is None and "state queryable" in d.zenoh.error


def test_the_liveliness_token_is_declared_after_the_queryables(zenoh_endpoint):
    """A client that waits for `alive`, then asks `state` or `set_pose`, must find them: the token was
    declared with the link, before the daemon served either, and such a first query got no answer. A
    session knows its own tokens at once (a liveliness get on it is answered from its tables), so each
    queryable's declaration can see whether the token is already there."""
    session = zenoh_io.open_session(config.Zenoh(mode="peer", multicast_scouting=False))
    cfg = make_cfg("loop-announce", zenoh_endpoint)
    key = f"{cfg.key_prefix}/alive"

    def tokens() -> int:
        return len(list(session.liveliness().get(key, timeout=5)))

    seen: list[tuple[str, int]] = []

    class WatchedLink(zenoh_io.DaemonLink):
        def serve_state(self, latest):
            seen.append(("state", tokens()))
            super().serve_state(latest)

        def serve_set_pose(self, submit):
            seen.append(("set_pose", tokens()))
            super().serve_set_pose(submit)

    d = Daemon(cfg, link_factory=lambda c: WatchedLink(session, c.key_prefix))
    try:
        d.zenoh.open(d.cfg)
        assert seen == [("state", 0), ("set_pose", 0)]
        assert tokens() == 1
    finally:
        if d.zenoh.link is not None:
            d.zenoh.link.close()
        session.close()


def test_bus_missing_at_start_is_waiting_then_works_when_it_appears(zenoh_endpoint):
    # the opener fails like a missing socketcan interface until `present` is set: this kernel has no CAN
    present = threading.Event()
    cfg = make_cfg("loop-missing", zenoh_endpoint)

    def opener(c, ids):
        if not present.is_set():
            raise BusIOError("cannot open CAN socketcan can7", errno.ENODEV)
        return open_bus(c, ids)

    sub = Subscriber(zenoh_endpoint)
    try:
        bus = ManagedBus(cfg.can, cfg.can.ids, opener=opener)
        with Nodes({"interface": "virtual", "channel": "loop-missing"}), running(Daemon(cfg, bus=bus)):
            assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1]["state"] == "waiting")
            assert "no such device" in sub.statuses[-1]["bus"]["last_error"]
            present.set()
            assert sub.wait_for(lambda: len(sub.poses) > 10 and sub.statuses[-1]["state"] == "ok")
    finally:
        sub.close()


def test_a_bus_python_can_fails_to_open_with_a_type_error_is_waiting_and_the_watchdog_fed(zenoh_endpoint, tmp_path):
    """socketcand without host and port: python-can raises TypeError (a real open). It escaped the bus,
    every pass of the loop was an internal error, no WATCHDOG=1 and no status: systemd would have
    restarted the unit again and again for a bus it can only wait for."""
    path = tmp_path / "notify"
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(str(path))
    manager.settimeout(0.2)
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    cfg = make_cfg("unused", zenoh_endpoint, can={"interface": "socketcand", "channel": "can0"})
    got: list[str] = []

    def heard(prefix: str) -> bool:
        with contextlib.suppress(TimeoutError):
            got.append(manager.recv(4096).decode())
        return any(m.startswith(prefix) for m in got)

    try:
        with running(Daemon(cfg, notifier=notifier)) as d:
            assert wait_until(lambda: heard("WATCHDOG=1"), 20), got
            assert wait_until(lambda: heard("STATUS=waiting"), 20), got
            status = d.status()
    finally:
        manager.close()
    assert d.internal_errors == 0 and status["state"] == "waiting"
    assert "TypeError" in status["bus"]["last_error"] and "host" in status["bus"]["last_error"]


def test_state_is_saved_on_stop_and_resumed(zenoh_endpoint, tmp_path):
    path = tmp_path / "pose.json"
    cfg = make_cfg("loop-state", zenoh_endpoint, state_file=str(path), resume=True)
    with Nodes({"interface": "virtual", "channel": "loop-state"}), running(Daemon(cfg)) as d:
        deadline = time.monotonic() + 10
        while d.poses < 30 and time.monotonic() < deadline:
            time.sleep(0.02)
    saved = state_file.load(path)
    assert saved == json.loads(d.latest_json) and saved["robot"]["x"] > 0
    second = Daemon(cfg)
    assert second.resumed_from is None
    with Nodes({"interface": "virtual", "channel": "loop-state"}), running(second):
        deadline = time.monotonic() + 10
        while second.poses < 10 and time.monotonic() < deadline:
            time.sleep(0.02)
    assert second.resumed_from == saved
    assert json.loads(second.latest_json)["robot"]["x"] > saved["robot"]["x"]
    third = Daemon(cfg)
    third._resume()  # before its first pose, `<p>/state` answers the resumed one (it said "no pose yet")
    assert json.loads(third.latest_json) == state_file.load(path)


def test_after_a_resume_the_state_query_has_none_of_the_last_runs_fields_and_a_wrapped_theta(zenoh_endpoint,
                                                                                                 tmp_path):
    """`<p>/state` answered the last run's `stale`, `covariance` and `decimation` until the first pose, and
    a theta of 4 rad as saved (set_pose wraps to (-pi, pi]; the resume did not)."""
    path = tmp_path / "pose.json"
    cfg = make_cfg("resume-fields", zenoh_endpoint, state_file=str(path), resume=True)
    saved = {"stamp": 1.0, "seq": 9, "frame_id": "odom", "robot": {"x": 1.0, "y": 0.0, "theta": 4.0},
             "trailer": {"x": 0.2, "y": 0.0, "theta": 0.0}, "phi": 0.1, "correction": {"robot": 0.0, "trailer": 0.0},
             "method": "dead-reckoning", "covariance": [9.0] * 9, "stale": ["joint"], "decimation": 10}
    state_file.save(path, saved, {"name": cfg.name, "channel": cfg.can.channel})
    d = Daemon(cfg)
    d._resume()
    answered = json.loads(d.latest_json)
    assert d.resumed_from == saved and not {"stale", "covariance", "decimation"} & answered.keys()
    assert answered["robot"] == {"x": 1.0, "y": 0.0, "theta": pytest.approx(4.0 - 2 * math.pi)}
    with Nodes({"interface": "virtual", "channel": "resume-fields"}), running(d):
        assert wait_until(lambda: d.poses >= 5)
        first = json.loads(d.latest_json)["robot"]  # driving on along the wrapped heading, from the saved place
    assert -math.pi < first["theta"] <= math.pi and first["theta"] == pytest.approx(4.0 - 2 * math.pi)


def test_a_state_file_saved_by_another_daemon_is_not_resumed_and_an_older_ipecds_still_is(zenoh_endpoint,
                                                                                           tmp_path, caplog):
    """ipecd@can0 and ipecd@can1 sharing a config that names one state_file each resumed the other's
    pose, and a renamed robot its old one: the file now says who saved it."""
    path = tmp_path / "pose.json"
    saver = Daemon(make_cfg("resume-can0", zenoh_endpoint, state_file=str(path), resume=True))
    saver._latest_msg = {"seq": 3, "stamp": 1.0, "robot": {"x": 4.0, "y": 2.0, "theta": 0.5}}
    saver.state_keeper.save(saver._latest_msg, wait=True)
    assert state_file.read(path).identity == {"name": "robot1", "channel": "resume-can0"}

    same = Daemon(make_cfg("resume-can0", zenoh_endpoint, state_file=str(path), resume=True))
    same._resume()
    assert same.resumed_from == saver._latest_msg

    other_bus = Daemon(make_cfg("resume-can1", zenoh_endpoint, state_file=str(path), resume=True))
    renamed = Daemon(make_cfg("resume-can0", zenoh_endpoint, state_file=str(path), resume=True, name="robot2"))
    for d, differ in ((other_bus, "channel 'resume-can0' (this daemon: 'resume-can1')"),
                      (renamed, "name 'robot1' (this daemon: 'robot2')")):
        state_file.save(path, saver._latest_msg, saver.state_keeper.identity)  # the one before was moved aside
        caplog.clear()
        d._resume()
        assert d.resumed_from is None and d.latest_json is None
        said = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
        assert len(said) == 1 and said[0].startswith(
            f"resume: {path} was saved by another daemon: {differ}; not resumed, starting at the origin (give "
            f"each daemon its own state_file); the file is moved to {path}.refused-"), said

    path.write_text(json.dumps({"version": 1, "pose": saver._latest_msg}))  # an older ipecd's: no identity
    other_bus._resume()
    assert other_bus.resumed_from == saver._latest_msg


@pytest.mark.parametrize("refused", ["another daemon's", "another version's", "unusable"])
def test_a_state_file_resume_refuses_is_moved_aside_before_the_first_save(zenoh_endpoint, tmp_path, caplog, refused):
    """A refused file was overwritten at the first save: the pose another daemon, a newer ipecd or a
    damaged write left in it was lost. It is now moved to `<path>.refused-<UTC>` first, and the error says where."""
    path = tmp_path / "pose.json"
    pose_msg = {"seq": 3, "stamp": 1.0, "robot": {"x": 4.0, "y": 2.0, "theta": 0.5}}
    text = {"another daemon's": json.dumps({"version": 1, "pose": pose_msg, "identity": {"name": "robotB",
                                                                                         "channel": "c"}}),
            "another version's": json.dumps({"version": 2, "pose": pose_msg}),
            "unusable": json.dumps({"version": 1, "pose": {**pose_msg, "stamp": 10**400}})}[refused]
    path.write_text(text)
    channel = f"refused-{refused.split()[-1][:7]}"
    cfg = make_cfg(channel, zenoh_endpoint, state_file=str(path), resume=True, state_save_interval_s=0.1)
    with Nodes({"interface": "virtual", "channel": channel}), running(Daemon(cfg)) as d:
        assert wait_until(lambda: d.state_keeper.saves >= 2)
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("pose.json.refused-")]
    assert len(aside) == 1 and aside[0].read_text() == text
    assert re.fullmatch(r"pose\.json\.refused-\d{8}T\d{6}Z", aside[0].name)
    assert state_file.load(path) == json.loads(d.latest_json)  # the new run's own pose beside it
    said = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    advice = " (give each daemon its own state_file)" if refused == "another daemon's" else ""
    assert len(said) == 1 and said[0].endswith(f"starting at the origin{advice}; the file is moved to {aside[0]}"), said


def test_a_refused_state_file_that_cannot_be_moved_aside_is_never_saved_over(zenoh_endpoint, tmp_path, caplog):
    """The move fails for real: a name of 240 bytes is a valid state file, but `.refused-<UTC>` beside it
    passes NAME_MAX (255). Nothing is then saved into the path, and the status and the log say why."""
    path = tmp_path / ("p" * 235 + ".json")
    text = json.dumps({"version": 2, "pose": {"seq": 3, "stamp": 1.0, "robot": {"x": 4.0, "y": 2.0, "theta": 0.5}}})
    path.write_text(text)
    cfg = make_cfg("refused-stuck", zenoh_endpoint, state_file=str(path), resume=True, state_save_interval_s=0.1)
    with Nodes({"interface": "virtual", "channel": "refused-stuck"}), running(Daemon(cfg)) as d:
        assert wait_until(lambda: d.poses >= 30)
        d._apply_set_pose(Pose2D(1.0, 2.0, 0.0))  # a set_pose saves at once, too
        status = d.status()["state_file"]
    assert path.read_text() == text and [p.name for p in tmp_path.iterdir()] == [path.name]
    why = f"not saved: {path}, refused at the start, could not be moved aside (File name too long); move it away " \
          "and restart"
    assert status["last_error"] == why and status["saves"] == 0
    assert d.status()["state_file"]["last_error"] == why  # after the stop's save too
    assert f"(it reads version 1); starting at the origin; {why}" in caplog.text


def test_a_set_pose_is_saved_at_once_not_at_the_next_interval(zenoh_endpoint, tmp_path):
    """An operator re-localises the robot: a power cut before the next periodic save (an hour here)
    must resume from the pose set, not from the one before it (review AC: nothing checked the save)."""
    path = tmp_path / "pose.json"
    cfg = make_cfg("set-pose-saved", zenoh_endpoint, state_file=str(path), state_save_interval_s=3600)
    with Nodes({"interface": "virtual", "channel": "set-pose-saved"}), running(Daemon(cfg)) as d:
        assert wait_until(lambda: d.poses >= 30)
        assert not path.exists()  # the first periodic save is an hour away
        d._apply_set_pose(Pose2D(1.0, 2.0, 0.5))
        assert wait_until(lambda: (state_file.load(path) or {}).get("robot") == {"x": 1.0, "y": 2.0, "theta": 0.5})


def test_a_state_file_that_cannot_be_read_is_neither_moved_aside_nor_saved_over(zenoh_endpoint, tmp_path, caplog):
    """Review W: a read that failed (EIO, EACCES, a directory at the path) made a file whose content was
    never judged a 'refused' one and moved it aside, and the run then saved over the path: after the
    card or the permissions were mended, the next start resumed this run's pose, the good one left under
    `.refused-`. The failure here is real: a directory where the file should be (EISDIR)."""
    path = tmp_path / "pose.json"
    path.mkdir()
    (path / "keep").write_text("mine")
    cfg = make_cfg("unreadable", zenoh_endpoint, state_file=str(path), resume=True, state_save_interval_s=0.1)
    with Nodes({"interface": "virtual", "channel": "unreadable"}), running(Daemon(cfg)) as d:
        assert wait_until(lambda: d.poses >= 30)
        d._apply_set_pose(Pose2D(1.0, 2.0, 0.0))
    status = d.status()["state_file"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose.json"] and (path / "keep").read_text() == "mine"
    assert status["saves"] == 0 and status["last_error"].startswith(f"not saved: {path}: cannot read the saved pose")
    assert "starting at the origin, and saving nothing over it" in caplog.text


def test_a_state_file_of_another_version_or_nested_too_deep_is_a_start_at_the_origin(zenoh_endpoint, tmp_path):
    """Version 9 was resumed as if 1; '[' x 100000 raised RecursionError out of the start."""
    path = tmp_path / "pose.json"
    d = Daemon(make_cfg("resume-bad", zenoh_endpoint, state_file=str(path), resume=True))
    for text in (json.dumps({"version": 9, "pose": {"robot": {"x": 4.0, "y": 2.0, "theta": 0.5}}}), "[" * 100000,
                 json.dumps({"version": 1, "pose": {"stamp": 10**400, "robot": {"x": 4.0, "y": 2.0, "theta": 0.5}}})):
        path.write_text(text)
        d._resume()  # the stamp 10**400: OverflowError out of every start
        assert d.resumed_from is None and d.latest_json is None


def test_the_start_removes_the_temporaries_that_saves_cut_short_left_and_says_how_many(zenoh_endpoint, tmp_path,
                                                                                       caplog):
    """A save killed between create and rename (SIGKILL, a power cut) left `.pose.json.XXXXXXXX` for ever."""
    path = tmp_path / "pose.json"
    for _ in range(3):
        state_file._temporary_name(path).write_text("{")
    (tmp_path / ".pose.json.keep").write_text("")  # not the pattern: not the daemon's
    d = Daemon(make_cfg("start-temporaries", zenoh_endpoint, state_file=str(path)))
    caplog.set_level("INFO")
    d.state_keeper.remove_temporaries()
    assert [p.name for p in tmp_path.iterdir()] == [".pose.json.keep"]
    assert f"state file {path}: removed 3 temporary file(s) left by saves cut short" in caplog.text


def test_saves_that_fail_are_in_the_status_and_the_daemon_still_stops_cleanly(zenoh_endpoint, tmp_path):
    """A state file under a regular file cannot be written (its directory cannot be made: EEXIST, for real). The failure
    was only an error line in the log, with no path; the status now counts it."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cfg = make_cfg("loop-save-fails", zenoh_endpoint, state_file=str(blocker / "pose.json"), state_save_interval_s=0.1)
    d = Daemon(cfg)
    returned: list[int] = []
    thread = threading.Thread(target=lambda: returned.append(d.run()))
    with Nodes({"interface": "virtual", "channel": "loop-save-fails"}):
        thread.start()
        try:
            deadline = time.monotonic() + 10
            while d.state_keeper.save_failures < 2 and time.monotonic() < deadline:
                time.sleep(0.02)
            saving = d.status()["state_file"]
        finally:
            d.stop()
            thread.join(10)
    assert returned == [0]
    assert saving["path"] == str(blocker / "pose.json") and saving["saves"] == 0
    assert saving["save_failures"] >= 2 and saving["last_error"] == "File exists"  # the mkdir of its directory


def test_a_save_failing_while_the_stop_waits_for_it_does_not_end_the_shutdown(zenoh_endpoint, tmp_path, monkeypatch):
    """The shutdown waits for a save still running, then saves the last pose. A save that then failed
    re-raised out of the shutdown: exit 1, no final status, Zenoh and the bus left open. The first save
    here is slow and fails (an SD card filling up), a stand-in for state_file.save: that timing cannot
    be produced otherwise; the second is the real one."""
    path = tmp_path / "pose.json"
    d = Daemon(make_cfg("loop-save-inflight", zenoh_endpoint, state_file=str(path)))
    real_save = state_file.save
    calls = []

    def first_slow_and_failing(where, msg, *identity) -> None:
        calls.append(msg["seq"])
        if len(calls) == 1:
            time.sleep(0.3)
            raise OSError(errno.ENOSPC, "No space left on device")
        real_save(where, msg, *identity)

    monkeypatch.setattr(state_file, "save", first_slow_and_failing)
    info = state_keeper.log.info

    def slow_saved_again(text, *args):  # widens the window a done-callback's counting left open
        if "saved again" in text:
            time.sleep(0.2)
        info(text, *args)

    monkeypatch.setattr(state_keeper.log, "info", slow_saved_again)
    d._latest_msg = {"seq": 3, "stamp": 1.0, "robot": {"x": 1.0, "y": 2.0, "theta": 0.5}}
    d.state_keeper.save(d._latest_msg, wait=False)  # in flight
    d._latest_msg = {**d._latest_msg, "seq": 4}
    d.state_keeper.save(d._latest_msg, wait=True)  # what the shutdown does
    assert calls == [3, 4]
    # counted by the saver before its job ends, so the waiter sees the counts at once
    assert (d.state_keeper.save_failures, d.state_keeper.saves, d.state_keeper.last_error) == (1, 1, None)
    assert real_save is not state_file.save and state_file.load(path)["seq"] == 4


def test_a_save_that_failed_is_tried_again_when_no_new_pose_comes_and_at_the_stop(zenoh_endpoint, tmp_path):
    """A save that failed counted as done: once the nodes fell silent no new pose came, so neither the
    next intervals nor the stop saved again, and the file kept an older pose. The failure is real: a
    regular file where the state file's directory should be (a full disk cannot be made here, and the
    retry needs only a save that fails); removing it is the space freed (review AC: it was a stand-in)."""
    directory = tmp_path / "state"
    path = directory / "pose.json"
    d = Daemon(make_cfg("save-retried", zenoh_endpoint, state_file=str(path), state_save_interval_s=0.2))
    with running(d):
        with Nodes({"interface": "virtual", "channel": "save-retried"}):
            assert wait_until(lambda: d.state_keeper.saves >= 1 and d.poses >= 30)
            path.unlink()
            directory.rmdir()
            directory.write_text("not a directory")  # every save fails from here: mkdir, EEXIST
            assert wait_until(lambda: d.state_keeper.save_failures >= 1)
        # the nodes are silent: no new pose comes, and the last one's save is tried again each interval
        failures = d.state_keeper.save_failures
        assert wait_until(lambda: d.state_keeper.save_failures >= failures + 2)
        assert d.state_keeper.last_error is not None
        directory.unlink()  # space freed; the stop comes at once, perhaps before the next interval
    assert state_file.load(path) == d._latest_msg and d.state_keeper.last_error is None


def test_a_parked_robot_is_not_saved_again_until_it_moves(zenoh_endpoint, tmp_path, monkeypatch):
    """Parked, every sample was a new message with the same pose: a write and an fsync every
    state_save_interval_s for ever (an SD card's wear), where the status says saves come while the pose moves."""
    import daemon_support

    monkeypatch.setattr(daemon_support, "TICKS_PER_SAMPLE", 0)  # the counts never change: parked at the origin
    path = tmp_path / "pose.json"
    d = Daemon(make_cfg("parked", zenoh_endpoint, state_file=str(path), state_save_interval_s=0.2))
    with Nodes({"interface": "virtual", "channel": "parked"}), running(d):
        assert wait_until(lambda: d.state_keeper.saves >= 1)
        poses = d.poses
        assert wait_until(lambda: d.poses >= poses + 60)  # 0.6 s of samples at 100 Hz: three intervals or more
        assert d.state_keeper.saves == 1 and d.status()["state_file"]["saves"] == 1
        assert state_file.load(path)["robot"] == {"x": 0.0, "y": 0.0, "theta": 0.0}
        monkeypatch.setattr(daemon_support, "TICKS_PER_SAMPLE", 1)  # drives off (a first delta of seq ticks: < 3 m/s)
        assert wait_until(lambda: d.state_keeper.saves >= 2 and state_file.load(path)["robot"]["x"] > 0)


class FailingEstimator:
    """The real estimator, failing on every sample once told to (a bug in it): a stand-in, since no
    real estimator fails on purpose."""

    def __init__(self, cfg: config.Config) -> None:
        self.inner = make_estimator(cfg)
        self.method = self.inner.method
        self.stats = self.inner.stats
        self.failing = False

    def step(self, sample):
        if self.failing:
            raise ZeroDivisionError("a bug in the estimator")
        return self.inner.step(sample)

    def set_pose(self, p):
        self.inner.set_pose(p)


def test_a_step_of_the_stop_that_fails_is_logged_and_the_others_are_still_done(zenoh_endpoint, tmp_path, caplog):
    """Samples still open at the stop (the joint silent, a long answer window) go through the estimator
    in the shutdown, outside the loop's guard: an estimator failing there raised out of run(), with no
    save (the state file never written), no final status, Zenoh and the bus left open."""
    path = tmp_path / "pose.json"
    cfg = make_cfg("stop-step-fails", zenoh_endpoint, state_file=str(path), state_save_interval_s=3600,
                   sync={"answer_window_s": 1.0, "stale_after_s": 1.5})
    estimators: list[FailingEstimator] = []
    d = Daemon(cfg, estimator_factory=lambda c: estimators.append(FailingEstimator(c)) or estimators[-1])
    sub = Subscriber(zenoh_endpoint)
    returned: list[int] = []
    thread = threading.Thread(target=lambda: returned.append(d.run()))
    try:
        with Nodes({"interface": "virtual", "channel": "stop-step-fails"}) as nodes:
            thread.start()
            assert wait_until(lambda: d.poses >= 20 and sub.statuses)
            nodes.silent = {"joint"}  # the samples from now wait for it: open at the stop
            assert wait_until(lambda: d.pipeline.sampler.pending >= 5)
            estimators[0].failing = True
            d.stop()
            thread.join(10)
        assert not thread.is_alive() and returned == [1]  # a stop a step of which failed is not clean
        assert sub.wait_for(lambda: sub.statuses[-1].get("final") is True)
    finally:
        sub.close()
    assert not d.bus.is_open and d.zenoh.link is None
    assert state_file.load(path) == d._latest_msg and d.state_keeper.saves == 1
    assert sub.statuses[-1]["internal_errors"] == d.internal_errors >= 1
    failed = [r for r in caplog.records if r.getMessage().startswith("stop: ")]
    assert [r.getMessage() for r in failed] == ["stop: estimating the samples still open failed; the stop goes on"]
    assert "ZeroDivisionError" in caplog.text


@pytest.mark.parametrize("hangs", ["while running", "at the stop"])
def test_a_save_that_hangs_is_overdue_in_the_status_and_the_stop_waits_for_it_2_s_at_most(zenoh_endpoint, tmp_path,
                                                                                        monkeypatch, caplog, hangs):
    """While an fsync hung, saves stopped with nothing said (save_failures 0, last_error null), and the
    stop waited for it without limit: SIGKILL at TimeoutStopSec=5 with no final status, the bus open.
    "at the stop": the stop's own save is the one that hangs. The hanging save is a stand-in for
    state_file.save (an fsync that never returns cannot be made on purpose)."""
    path = tmp_path / "pose.json"
    gate, entered = threading.Event(), threading.Event()

    def hanging(where, msg, *identity) -> None:
        entered.set()
        gate.wait(60)

    monkeypatch.setattr(state_file, "save", hanging)
    channel = f"save-hangs-{hangs.replace(' ', '-')}"
    d = Daemon(make_cfg(channel, zenoh_endpoint, state_file=str(path),
                        state_save_interval_s=0.1 if hangs == "while running" else 3600))
    sub = Subscriber(zenoh_endpoint)
    returned: list[int] = []
    thread = threading.Thread(target=lambda: returned.append(d.run()))
    try:
        with Nodes({"interface": "virtual", "channel": channel}):
            thread.start()
            if hangs == "while running":
                assert entered.wait(10)
                assert sub.wait_for(lambda: any(s["state_file"].get("overdue_s") for s in sub.statuses))
                assert wait_until(lambda: "no pose is saved until it does" in caplog.text)  # at the next save due
            else:
                assert wait_until(lambda: d.poses >= 10) and not entered.is_set()
            d.stop()
            thread.join(10)  # the stop waits SAVE_STOP_WAIT_S (2 s) for the save
            stopped, saves = not thread.is_alive(), d.state_keeper.saves
        assert stopped and returned == [0] and saves == 0  # a save that failed or hung leaves the stop clean
        assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1].get("final") is True)
    finally:
        gate.set()  # the old code's stop waited here for ever
        thread.join(10)
        sub.close()
    final = sub.statuses[-1]["state_file"]
    assert final["save_failures"] == 0 and final["last_error"] is None
    if hangs == "while running":
        assert final["overdue_s"] >= 2.0
    said = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert any(m.startswith(f"the save of the pose to {path} has not finished after ") and
               "not waited for, the stop goes on" in m for m in said)
    assert not d.bus.is_open


class GatedEstimator:
    """The real estimator behind a gate: closing the gate hangs the loop inside `step`, the one way
    to make a real loop hang on purpose."""

    def __init__(self, cfg: config.Config) -> None:
        self.inner = make_estimator(cfg)
        self.method = self.inner.method
        self.stats = self.inner.stats
        self.gate = threading.Event()
        self.gate.set()
        self.blocked = threading.Event()

    def step(self, sample):
        if not self.gate.is_set():
            self.blocked.set()
            self.gate.wait(30)
        return self.inner.step(sample)

    def set_pose(self, p):
        self.inner.set_pose(p)


def test_a_hung_loop_stops_watchdog_pings_and_they_resume_after(zenoh_endpoint, tmp_path):
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.2)
    estimators = []

    def factory(c):
        estimators.append(GatedEstimator(c))
        return estimators[0]

    cfg = make_cfg("loop-watchdog", zenoh_endpoint)
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})  # ping every 50 ms

    def drain(seconds: float) -> list[str]:
        got, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                got.append(sock.recv(4096).decode())
            except TimeoutError:
                pass
        return got

    try:
        with Nodes({"interface": "virtual", "channel": "loop-watchdog"}), \
                running(Daemon(cfg, notifier=notifier, estimator_factory=factory)):
            first = drain(1.0)
            for _ in range(60):  # READY waits for the Zenoh session, which a loaded machine opens slowly
                if any(m.startswith("READY=1") for m in first):
                    break
                first += drain(0.5)
            assert any(m.startswith("READY=1") for m in first) and "WATCHDOG=1" in first
            estimators[0].gate.clear()
            assert estimators[0].blocked.wait(5)
            drain(0.1)
            assert "WATCHDOG=1" not in drain(0.5)
            estimators[0].gate.set()
            assert "WATCHDOG=1" in drain(1.0)
        assert any(m.startswith("STOPPING=1") for m in drain(0.3))
    finally:
        sock.close()


class CongestedNotifier(Notifier):
    """A notify socket whose manager's queue is full for the first `full_for` READY=1s: EAGAIN, as a
    busy PID 1 gives. A stand-in for the queue only, whose depth is a sysctl (net.unix.max_dgram_qlen,
    10 in a container, 512 under systemd), so that no number of sends fills it for sure; the datagram
    that does go is sent on a real socket to a real reader."""

    def __init__(self, path: str, full_for: int) -> None:
        super().__init__({"NOTIFY_SOCKET": path})
        self.full_for = full_for
        self.attempts = 0

    def ready(self, status: str | None = None) -> bool:
        self.attempts += 1
        if self.attempts <= self.full_for:
            self.last_error = BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
            return False
        return super().ready(status)


def test_a_ready_the_notify_socket_did_not_take_is_sent_again(zenoh_endpoint, tmp_path, caplog):
    """The manager's notify queue full (PID 1 busy at boot): the datagram is dropped, and a READY=1
    sent only once would leave the unit activating for good."""
    path = tmp_path / "notify"
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(str(path))
    manager.settimeout(0.2)
    notifier = CongestedNotifier(str(path), full_for=5)
    daemon = Daemon(make_cfg("loop-ready-again", zenoh_endpoint), notifier=notifier)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-ready-again"}), running(daemon):
            assert wait_until(lambda: daemon.ready, 30), notifier.attempts
            got = []
            while not any(m.startswith("READY=1") for m in got):
                got.append(manager.recv(4096).decode())  # TimeoutError if it never came
    finally:
        manager.close()
    assert notifier.attempts == 6
    assert sum("its queue is full): trying again" in r.getMessage() for r in caplog.records) == 1


def test_a_notify_socket_that_refuses_ready_is_said_once_and_not_tried_again(zenoh_endpoint, tmp_path, caplog):
    """A NOTIFY_SOCKET that names nothing (ENOENT): retrying every pass would only burn a syscall."""
    daemon = Daemon(make_cfg("loop-ready-refused", zenoh_endpoint),
                    notifier=Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone")}))
    with Nodes({"interface": "virtual", "channel": "loop-ready-refused"}), running(daemon):
        assert wait_until(lambda: daemon.ready, 30)
        time.sleep(0.1)
    refused = [r.getMessage() for r in caplog.records if "refused READY=1" in r.getMessage()]
    assert len(refused) == 1 and "No such file or directory" in refused[0], refused


def test_an_error_on_every_frame_is_counted_and_the_sync_kept_on_time(zenoh_endpoint):
    """Review N: a caught per-frame error made the whole pass 'not ok', and the loop then backed off
    50 ms (meant for a persistent fault) and skipped the watchdog: 237 of 300 slots were missed in 3 s
    at 100 Hz with every sample failing. Bad input is counted; the good keeps its pace."""
    def failing(cfg: config.Config) -> FailingEstimator:
        estimator = FailingEstimator(cfg)
        estimator.failing = True
        return estimator

    daemon = Daemon(make_cfg("loop-frame-errors", zenoh_endpoint), estimator_factory=failing)
    with Nodes({"interface": "virtual", "channel": "loop-frame-errors"}), running(daemon):
        assert wait_until(lambda: daemon.ready and daemon.sync_sent > 10, 30)
        sent0, missed0 = daemon.sync_sent, daemon.schedule.missed_slots
        time.sleep(2.0)
        sent, missed = daemon.sync_sent - sent0, daemon.schedule.missed_slots - missed0
    assert daemon.internal_errors >= sent / 2 and daemon.poses == 0
    assert missed < sent, (sent, missed)  # the old loop missed four slots in five


class DroppingNotifier(Notifier):
    """A notify socket whose queue is full for the first WATCHDOG=1: a stand-in for the queue only, as
    CongestedNotifier is; the attempts are timed on the monotonic clock."""

    def __init__(self, path: str, watchdog_usec: int) -> None:
        super().__init__({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(watchdog_usec)})
        self.attempts: list[float] = []

    def watchdog_ping(self) -> bool:
        self.attempts.append(time.monotonic())
        if len(self.attempts) == 1:
            self.last_error = BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
            return False
        return super().watchdog_ping()


def test_a_watchdog_ping_the_notify_socket_did_not_take_is_sent_again_at_the_next_pass(zenoh_endpoint, tmp_path):
    """Review N: the ping's time was taken before it was sent and its result ignored, so one dropped
    ping left systemd a whole WatchdogSec without one, and it killed the unit. Here the interval is
    5 s: the old code tried again 5 s later, the loop now at its next pass."""
    path = tmp_path / "notify"
    manager = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    manager.bind(str(path))
    notifier = DroppingNotifier(str(path), watchdog_usec=10_000_000)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-ping-again"}), \
                running(Daemon(make_cfg("loop-ping-again", zenoh_endpoint), notifier=notifier)):
            assert wait_until(lambda: len(notifier.attempts) >= 2, 4.0), notifier.attempts
    finally:
        manager.close()
    assert notifier.attempts[1] - notifier.attempts[0] < 2.5  # well under the 5 s interval


class FullQueueBus(can.BusABC):
    """A bus whose transmit queue is always full (ENOBUFS), as a saturated SocketCAN queue would be;
    not producible here without a real CAN controller. Raised as python-can's socketcan raises it."""

    def __init__(self) -> None:
        super().__init__(channel="full")
        self.attempts = 0

    def send(self, msg, timeout=None):
        self.attempts += 1
        raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS) from OSError(
            errno.ENOBUFS, "No buffer space available")

    def _recv_internal(self, timeout):
        time.sleep(timeout or 0)
        return None, False


def test_enobufs_on_every_sync_send_never_blocks_the_loop(zenoh_endpoint):
    cfg = make_cfg("loop-enobufs", zenoh_endpoint)
    fake = FullQueueBus()
    d = Daemon(cfg, bus=ManagedBus(cfg.can, cfg.can.ids, opener=lambda c, i: fake))
    with running(d):
        deadline = time.monotonic() + 30.0  # SYNCs start once Zenoh is up: not at once on a loaded machine
        while d.sync_send_failed < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert d.bus.is_open and d.bus.losses == 0  # a full queue is not a lost bus
    assert d.sync_sent == 0 and d.sync_send_failed >= 50  # ~100 slots a second; loose bound
    assert d.bus.send_retries > 0
    # the retry budget is a tenth of the period, so the slots are attempted on time, not skipped
    assert d.schedule.missed_slots < d.sync_send_failed


def test_an_absent_zenoh_router_at_start_estimation_goes_on_and_poses_flow_once_it_is_up(
        zenoh_endpoint, monkeypatch):
    import ipecd.daemon
    from ipecd import zenoh_io

    monkeypatch.setattr(ipecd.daemon, "ZENOH_START_GRACE_S", 0.2)  # shorten the wait for the test
    cfg = make_cfg("loop-norouter", zenoh_endpoint,
                   zenoh={"mode": "client", "connect": [zenoh_endpoint], "listen": []})
    with Nodes({"interface": "virtual", "channel": "loop-norouter"}), running(Daemon(cfg)) as d:
        deadline = time.monotonic() + 10
        while d.pipeline.estimates < 50 and time.monotonic() < deadline:
            time.sleep(0.02)
        status = d.status()
        assert status["zenoh"]["up"] is False and "client" in status["zenoh"]["error"]
        assert status["state"] == "degraded" and d.unpublished >= 50
        router = zenoh_io.open_session(config.Zenoh(mode="router", listen=[zenoh_endpoint],
                                                    multicast_scouting=False))
        try:
            sub = Subscriber.__new__(Subscriber)
            sub.session, sub.prefix, sub.poses, sub.statuses = router, "ipecd/robot1", [], []
            sub._subs = [zenoh_io.subscribe_poses(router, sub.prefix, sub.poses.append)]
            assert sub.wait_for(lambda: len(sub.poses) >= 20, 15)
            assert d.status()["zenoh"]["up"] is True
            for s in sub._subs:
                s.undeclare()
        finally:
            router.close()


def test_the_status_counts_the_peers_reached_and_the_last_one_leaving_is_a_notice(zenoh_endpoint, caplog):
    """A subscriber that closes is normal for a peer daemon: logged at INFO, not WARNING (losing a
    router is the warning; tests/test_daemon_process.py kills one)."""
    cfg = make_cfg("loop-reach", zenoh_endpoint)
    caplog.set_level("INFO", logger="ipecd.zenoh_keeper")
    with Nodes({"interface": "virtual", "channel": "loop-reach"}), running(Daemon(cfg)) as d:
        sub = Subscriber(zenoh_endpoint)
        try:
            assert sub.wait_for(lambda: sub.statuses and sub.statuses[-1]["zenoh"]["peers"] == 1, 10), sub.statuses
            assert sub.statuses[-1]["zenoh"]["routers"] == 0
        finally:
            sub.close()
        deadline = time.monotonic() + 10
        while d.status()["zenoh"]["peers"] != 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert d.status()["zenoh"]["peers"] == 0
    said = [(r.levelname, r.getMessage()) for r in caplog.records if r.getMessage().startswith("Zenoh:")]
    assert ("INFO", "Zenoh: reaching 0 router(s), 1 peer(s)") in said, said
    left = [level for level, text in said if text.startswith("Zenoh: no router or peer reached any more (had 0")]
    assert left == ["INFO"], said


def test_a_stalled_subscriber_does_not_slow_the_loop(zenoh_endpoint):
    from ipecd import zenoh_io

    cfg = make_cfg("loop-stall", zenoh_endpoint)
    session = zenoh_io.open_session(config.Zenoh(mode="peer", connect=[zenoh_endpoint], multicast_scouting=False))
    got = []

    def stalled(message):  # a subscriber that takes half a second per pose
        got.append(message)
        time.sleep(0.5)

    sub = zenoh_io.subscribe_poses(session, "ipecd/robot1", stalled)
    try:
        with Nodes({"interface": "virtual", "channel": "loop-stall"}), running(Daemon(cfg)) as d:
            deadline = time.monotonic() + 15
            while (not got or d.pipeline.estimates < 200) and time.monotonic() < deadline:
                time.sleep(0.05)
            status = d.status()
        assert got and d.pipeline.estimates >= 200 and d.poses == d.pipeline.estimates
        assert len(got) < d.poses / 2  # the subscriber saw few; the loop published all
        assert status["latency_ms"]["p99"] < 1000.0  # loose safety bound; bench/bench_live.py measures it
        assert status["counter_gaps"] == 0
    finally:
        sub.undeclare()
        session.close()


class LinkDownBus(can.BusABC):
    """A SocketCAN bus whose link goes down (ENETDOWN on send and once on receive) and comes back up,
    as `ip link set vcan0 down/up` does: not producible on this kernel, which has no SocketCAN. Raised
    as python-can's socketcan raises it, a CanOperationError from the OSError."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.down = False
        self.report_down = False

    def send(self, msg, timeout=None):
        if self.down:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN) from OSError(
                errno.ENETDOWN, "Network is down")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        if self.report_down:
            self.report_down = False
            raise can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN) from OSError(
                errno.ENETDOWN, "Network is down")
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_link_down_is_degraded_at_once_and_the_stream_resumes_by_itself(zenoh_endpoint):
    cfg = make_cfg("loop-linkdown", zenoh_endpoint)
    fake = LinkDownBus("loop-linkdown")
    sub = Subscriber(zenoh_endpoint)
    try:
        bus = ManagedBus(cfg.can, cfg.can.ids, opener=lambda c, i: fake)
        with Nodes({"interface": "virtual", "channel": "loop-linkdown"}), running(Daemon(cfg, bus=bus)) as d:
            assert sub.wait_for(lambda: len(sub.poses) > 20 and sub.statuses and sub.statuses[-1]["state"] == "ok")
            fake.down = fake.report_down = True
            assert sub.wait_for(lambda: sub.statuses[-1]["state"] == "degraded", 3)
            assert sub.statuses[-1]["bus"]["link_down"] is True and "link down" in sub.statuses[-1]["bus"]["last_error"]
            passes, iterate = 0, d._iterate

            def counted() -> bool:
                nonlocal passes
                passes += 1
                return iterate()

            d._iterate = counted  # type: ignore[method-assign]
            time.sleep(1.0)
            # waits for the next probe (LINK_PROBE_S) or MAX_WAIT_S: ~25 passes a second; it spun until the
            # next probe, 135 000 passes a second, a core at real-time priority under the shipped unit
            assert passes <= 100, passes
            n = len(sub.poses)
            fake.down = False
            assert sub.wait_for(lambda: len(sub.poses) > n + 20 and sub.statuses[-1]["state"] == "ok")
            assert d.bus.opens == 1 and d.bus.losses == 0  # no reopen, no restart: the socket stayed bound
            assert sub.statuses[-1]["bus"]["last_error"] is None  # docs/status.md: null once the bus works again
    finally:
        sub.close()


@pytest.mark.skipif(host_interface(up=True) is None, reason="no network interface here is up")
def test_a_follower_whose_link_is_up_again_is_not_link_down_without_a_frame(zenoh_endpoint, caplog):
    """sync.produce false, no node and no master on the bus: after one ENETDOWN the status said "link
    down" for good, since only a frame received or sent ended it. The link is a real interface of
    this host, up; the stand-in bus only reports the one ENETDOWN (no SocketCAN here)."""
    channel = host_interface(up=True)
    cfg = make_cfg(channel, zenoh_endpoint, sync={"produce": False})
    fake = LinkDownBus(channel)
    bus = ManagedBus(cfg.can, cfg.can.ids, opener=lambda c, i: fake)
    caplog.set_level("INFO", logger="ipecd.bus")
    with running(Daemon(cfg, bus=bus)) as d:
        assert wait_until(lambda: d.bus.is_open)
        fake.report_down = True
        assert wait_until(lambda: any("link down" in r.getMessage() for r in caplog.records))
        assert wait_until(lambda: not d.status()["bus"]["link_down"])
        status = d.status()
    assert status["bus"]["last_error"] is None and status["state"] == "waiting"  # for a node, not the link
    assert sum(status["frames_by_id"].values()) == 0 and d.sync_sent == 0 and d.bus.opens == 1
    assert any(r.getMessage() == f"CAN {channel}: the link is up again" for r in caplog.records)


@pytest.mark.skipif(host_interface(up=True) is None, reason="no network interface here is up")
def test_bus_off_stays_while_frames_come_and_ends_when_the_link_goes_down_and_up(zenoh_endpoint, caplog):
    """`ip link set can0 down` then `up` restarts the controller error-active and sends no restart error
    frame: bus-off stayed in the status for good. Frames received must not end it (an injected bus-off,
    or a gateway's, while the nodes go on answering), the link's down and up must. The link is a real
    interface of this host, up (sysfs knows it, as it knows can0); the stand-in bus reports the one
    ENETDOWN (no SocketCAN here); the error frames come from a peer on its virtual bus."""
    channel = host_interface(up=True)
    cfg = make_cfg(channel, zenoh_endpoint, sync={"produce": False})
    fake = LinkDownBus(channel)
    bus = ManagedBus(cfg.can, cfg.can.ids, opener=lambda c, i: fake)
    bus_off = can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8))
    caplog.set_level("INFO", logger="ipecd.daemon")
    with can.Bus(interface="virtual", channel=channel) as peer, running(Daemon(cfg, bus=bus)) as d:
        assert wait_until(lambda: d.bus.is_open)
        peer.send(bus_off)
        assert wait_until(lambda: d.status()["bus"]["state"] == "bus-off")
        for _ in range(20):
            peer.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)))
        assert wait_until(lambda: sum(d.status()["frames_by_id"].values()) >= 20)
        assert d.status()["bus"]["state"] == "bus-off"  # frames prove nothing of this controller
        fake.report_down = True
        assert wait_until(lambda: d.status()["bus"]["state"] == "error-active")  # up again (check_link)
        status = d.status()
        assert status["bus"]["link_resets"] == 1 and status["bus"]["bus_off_seen"] == 1
        assert status["bus"]["restarts"] == 0 and not status["bus"]["link_down"]
        peer.send(bus_off)  # the next bus-off is shown again
        assert wait_until(lambda: d.status()["bus"]["state"] == "bus-off")
    assert any("the link went down and up: the controller is error-active again (it was bus-off)" in r.getMessage()
               for r in caplog.records)


def test_a_sync_due_exactly_now_is_sent_and_float_rounding_counts_no_negative_missed_slot(zenoh_endpoint):
    """start + k x period, divided back by the period, can round to k - 1: that is slot k, on time."""
    cfg = make_cfg("loop-rounding", zenoh_endpoint, sync={"rate_hz": 1000.0})
    d = Daemon(cfg)
    start, k = 12345.678, 5
    assert int((start + k * 1e-3 - start) / 1e-3) == k - 1  # the case under test
    try:
        d.bus.ensure_open()
        d.schedule.start, d.schedule.k = start, k
        d._produce_sync(start + k * 1e-3)
        assert (d.sync_sent, d.schedule.missed_slots, d.schedule.k) == (1, 0, k + 1)
    finally:
        d.bus.close()


def test_frames_the_kernel_dropped_are_in_the_status_and_said_at_the_1st_2nd_4th_second_with_drops(
        zenoh_endpoint, udp_multicast_channel, caplog):
    """Frames lost to a full receive queue were counted nowhere. Real sockets (udp_multicast): the
    daemon's receive buffer made as small as the kernel allows, then a burst before each of four
    statuses, read for the daemon as its loop would."""
    udp = udp_multicast_channel
    cfg = make_cfg("unused", zenoh_endpoint, can={"interface": "udp_multicast", "channel": udp.channel},
                   sync={"produce": False})
    d = Daemon(cfg, bus=ManagedBus(cfg.can, cfg.can.ids, opener=lambda c, i: can.Bus(**udp.bus_kwargs)))
    tx = can.Bus(**udp.bus_kwargs)
    burst = [can.Message(arbitration_id=0x181, data=bytes([k]), is_extended_id=False) for k in range(64)]
    try:
        assert d.bus.ensure_open() and d.status()["bus"]["rx_dropped"] == 0
        with socket.fromfd(d.bus._bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as bus_socket:  # a dup
            bus_socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
        with caplog.at_level("WARNING", logger="ipecd.daemon"):
            for _ in range(4):
                read_after_a_burst(d.bus, tx.send, burst, d._sync_frames[0])
                d._publish_status(time.monotonic())
        said = [r.getMessage() for r in caplog.records if "the kernel dropped" in r.getMessage()]
        assert len(said) == 3, said  # at the 1st, 2nd and 4th second with drops
        assert said[-1].endswith(f"({d.bus.rx_dropped} in all; logged at the 1st, 2nd, 4th, ... second with drops)")
        assert d.status()["bus"]["rx_dropped"] == d.bus.rx_dropped > 3 * len(burst) // 2
        for _ in range(daemon_module.RX_DROPS_QUIET_S):  # a quiet minute ends the episode ...
            d._publish_status(time.monotonic())
        with caplog.at_level("WARNING", logger="ipecd.daemon"):
            read_after_a_burst(d.bus, tx.send, burst, d._sync_frames[0])
            d._publish_status(time.monotonic())
        said = [r.getMessage() for r in caplog.records if "the kernel dropped" in r.getMessage()]
        assert len(said) == 4, said  # ... and the next one is said at its 1st second (it waited for the 8th)
    finally:
        d.bus.close()
        tx.shutdown()


def test_a_status_due_between_two_housekeepings_is_waited_for_not_spun_on(zenoh_endpoint):
    """Only a housekeeping (at most every HOUSEKEEPING_S) publishes the status: the loop sleeps until
    then, where it used to find a zero wait on every pass until the next housekeeping came."""
    d = Daemon(make_cfg("loop-status-wait", zenoh_endpoint, sync={"produce": False}))
    now = 1000.0
    d._next_status, d._next_housekeeping = now - 0.002, now + 0.006
    assert d._wait_s(now) == pytest.approx(0.006)
    d._next_status, d._next_housekeeping = now + 0.02, now - 0.001
    assert d._wait_s(now) == pytest.approx(0.02)


def test_the_loop_passes_about_once_per_sync_across_status_publishes(zenoh_endpoint):
    """A SYNC master at 100 Hz on a bus nobody answers on: one pass per SYNC, plus a few, over two
    status publishes; a loop that spins until the next housekeeping makes more, as many as fit."""
    d = Daemon(make_cfg("loop-no-spin", zenoh_endpoint))
    passes = 0
    iterate = d._iterate

    def counted() -> bool:
        nonlocal passes
        passes += 1
        return iterate()

    d._iterate = counted  # type: ignore[method-assign]
    with running(d):
        deadline = time.monotonic() + 10.0
        while d.sync_sent < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        passes, syncs0 = 0, d.sync_sent
        time.sleep(2.5)
        syncs = d.sync_sent - syncs0
    assert syncs >= 100, syncs
    # measured: 250 passes for 250 SYNCs; with the spin, 259 and 337 (the exact rule is the test above)
    assert passes <= syncs + 12, (passes, syncs)


def test_puts_that_zenoh_refuses_are_counted_in_the_status(zenoh_endpoint):
    """A real session closed under the daemon's link (what a Zenoh runtime shutting down does): the
    pose and status puts fail, and the status says how many instead of nothing."""
    from ipecd.core.types import Estimate, Pose2D

    d = Daemon(make_cfg("loop-put-failures", zenoh_endpoint))
    d.zenoh.open(d.cfg)
    assert d.zenoh.link is not None and d.status()["zenoh"]["put_failures"] == 0
    d.zenoh.link._session.close()
    d._publish(Estimate(1, 1.0, Pose2D(0.0, 0.0, 0.0), Pose2D(-0.8, 0.0, 0.0), 0.0, 0.0, 0.0, "dead-reckoning"))
    d.zenoh.link.put_status("{}")
    zenoh_status = d.status()["zenoh"]
    assert zenoh_status["put_failures"] == 2 and zenoh_status["query_failures"] == 0
    assert d.poses == 1  # counted as put, as docs/status.md says
    d.zenoh.link._link.close()
    d.bus.close()


def test_latency_is_taken_for_the_poses_put_only(zenoh_endpoint):
    """publish.rate_hz 10 at 100 Hz: nine samples in ten are decimated away, and publish nothing to
    time (docs/status.md: "from taking a frame to having published its pose")."""
    from ipecd.core.types import Estimate, Pose2D

    d = Daemon(make_cfg("loop-latency-decimated", zenoh_endpoint, publish={"rate_hz": 10.0}))
    d.zenoh.open(d.cfg)
    try:
        for seq in range(1, 51):
            est = Estimate(seq, seq / 100, Pose2D(0.0, 0.0, 0.0), Pose2D(-0.8, 0.0, 0.0), 0.0, 0.0, 0.0,
                           "dead-reckoning")
            d._publish_all([est], time.perf_counter(), time.time())
        assert d.poses == 5 and d.decimated == 45
        assert d.latency.as_dict()["n"] == d.age.as_dict()["n"] == 5
    finally:
        assert d.zenoh.link is not None
        d.zenoh.link.close()
        d.bus.close()
