"""The daemon's face on Zenoh (publishers, queryables, liveliness) and `ipecd echo` in its own process."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import threading
import time
from collections.abc import Callable

import pytest
from zenoh_helpers import (
    PREFIX,
    LineReader,
    echo_process,
    free_endpoint,
    open_link,
    pose_payload,
    subscribe_when_ready,
    wait_for,
    zcfg,
)

from ipecd import zenoh_io
from ipecd.cli.echo import SeqWatch, format_pose


def ask(user, name: str, payload: str | None = None) -> str:
    """Query until the queryable's declaration has reached the user's session, then return the answer."""
    deadline = time.monotonic() + 20
    while True:
        try:
            return zenoh_io.query(user, PREFIX, name, payload, timeout_s=0.5)
        except zenoh_io.ZenohUnavailable:
            if time.monotonic() > deadline:
                raise


@pytest.fixture
def pair():
    """A daemon-side session with its DaemonLink, and a separate subscriber-side session."""
    endpoint = free_endpoint()
    daemon_session, link = open_link(zcfg(listen=(endpoint,)))
    user_session = zenoh_io.open_session(zcfg(connect=(endpoint,)))
    alive: list[bool] = []
    zenoh_io.watch_alive(user_session, PREFIX, alive.append)
    wait_for(lambda: alive == [True], 20, "the sessions to connect")
    yield link, user_session
    user_session.close()
    link.close()
    daemon_session.close()


def test_state_before_and_after_the_first_pose(pair):
    link, user = pair
    latest: list[str] = []
    link.serve_state(lambda: latest[-1] if latest else None)
    with pytest.raises(zenoh_io.QueryRefused, match="state: no pose yet"):
        ask(user, "state")
    latest.append(pose_payload(41))
    assert json.loads(ask(user, "state"))["seq"] == 41


def test_set_pose_good_request(pair):
    link, user = pair
    seen: list[dict[str, float]] = []

    def handler(pose: dict[str, float]) -> Callable[[], str]:
        seen.append(pose)
        return lambda: json.dumps({"seq": 3, "robot": pose})

    link.serve_set_pose(handler)
    answer = json.loads(ask(user, "set_pose", '{"x": 1, "y": -2.5, "theta": 0.5}'))
    assert seen == [{"x": 1.0, "y": -2.5, "theta": 0.5}]
    assert all(isinstance(v, float) for v in seen[0].values())  # ints become floats
    assert answer == {"seq": 3, "robot": {"x": 1.0, "y": -2.5, "theta": 0.5}}


@pytest.mark.parametrize("payload, said", [
    (None, 'set_pose needs a JSON payload {"x": m, "y": m, "theta": rad}'),
    ("x=1", "set_pose payload is not JSON: Expecting value: line 1 column 1 (char 0)"),
    ("[1, 2, 3]", "set_pose payload must be a JSON object, got list"),
    ('{"x": 1}', "set_pose payload lacks y, theta"),
    # an unknown key was ignored: theta_deg 90 beside theta 0 set a heading of 0, in silence
    ('{"x": 0, "y": 0, "theta_deg": 90, "theta": 0}', "set_pose payload has the unknown key 'theta_deg': it takes "
     "x, y (m) and theta (rad), and nothing else; give the heading as theta, in radians (theta_deg 90 is theta "
     "1.5708)"),
    ('{"x": 0, "y": 0, "thta": 1, "z": 0}', "set_pose payload has the unknown keys 'thta', 'z': it takes x, y (m) "
     "and theta (rad), and nothing else"),
    ('{"x": 1, "y": "2", "theta": 0}', "set_pose y: '2' is not a finite number"),
    ('{"x": NaN, "y": 2, "theta": 0}', "set_pose x: nan is not a finite number"),
    ('{"x": 1, "y": 2, "theta": true}', "set_pose theta: True is not a finite number"),
    ('{"x": 1e999, "y": 2, "theta": 0}', "set_pose x: inf is not a finite number"),
    # these two escaped as OverflowError and RecursionError: no answer, a traceback in Zenoh's thread
    ('{"x": 1, "y": 2, "theta": 1%s}' % ("0" * 400), "set_pose theta: a 401-digit integer is not a finite number"),
    ("[" * 10_000 + "]" * 10_000, "set_pose payload is nested too deeply to be a pose"),
])
def test_set_pose_bad_requests_get_an_error_reply_and_never_reach_the_handler(pair, payload, said):
    link, user = pair
    seen: list[dict[str, float]] = []
    link.serve_set_pose(lambda pose: seen.append(pose) or (lambda: "{}"))
    with pytest.raises(zenoh_io.QueryRefused) as err:
        ask(user, "set_pose", payload)
    assert str(err.value) == f"{PREFIX}/set_pose: {said}"
    assert seen == []


def test_set_pose_handler_refusal_is_an_error_reply(pair):
    link, user = pair

    def handler(pose: dict[str, float]) -> Callable[[], str]:
        if pose["x"] > 5:  # refused at once, in Zenoh's callback
            raise ValueError(f"x={pose['x']} is off the map")

        def answer() -> str:  # refused after a wait, in the request's thread
            raise ValueError(f"cannot set the pose before the first sample (asked x={pose['x']})")
        return answer

    link.serve_set_pose(handler)
    with pytest.raises(zenoh_io.QueryRefused, match=r"before the first sample \(asked x=4.0\)"):
        ask(user, "set_pose", '{"x": 4, "y": 0, "theta": 0}')
    with pytest.raises(zenoh_io.QueryRefused, match=r"x=6.0 is off the map"):
        ask(user, "set_pose", '{"x": 6, "y": 0, "theta": 0}')
    # the queryable still serves the next request
    link.serve_state(lambda: '{"seq": 1}')
    assert ask(user, "state") == '{"seq": 1}'


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the bug, raised on
@pytest.mark.parametrize("where", ["submit", "answer"])
def test_a_bug_in_the_handler_is_still_answered(pair, where):
    """A handler raising what it should not (a bug): the query was dropped unanswered, and the querier
    said "no answer within 2 s (is the daemon running?)" of a daemon that had answered nothing at once."""
    link, user = pair

    def submit(pose: dict[str, float]) -> Callable[[], str]:
        if where == "submit":  # in Zenoh's callback
            raise RuntimeError("a bug")

        def answer() -> str:  # in the request's own thread
            raise RuntimeError("a bug")
        return answer

    link.serve_set_pose(submit)
    with pytest.raises(zenoh_io.QueryRefused) as err:
        ask(user, "set_pose", '{"x": 1, "y": 2, "theta": 0}')
    assert str(err.value) == f"{PREFIX}/set_pose: internal error: RuntimeError"
    # the answer's thread raises the bug after answering: within this test (ignored above), not the next one's
    deadline = time.monotonic() + 5
    while any(t.name == "ipecd-set_pose" for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.01)


def test_set_pose_requests_wait_side_by_side_and_those_beyond_the_limit_are_refused_at_once(pair):
    """The handler waits (the daemon's loop applies the pose): requests arriving together wait together,
    each in its own thread, not one after the other in Zenoh's callback; one more than
    MAX_WAITING_QUERIES is refused at once instead of starting one more thread."""
    link, user = pair
    limit = zenoh_io.MAX_WAITING_QUERIES
    arrived = threading.Semaphore(0)
    go = threading.Event()

    def handler(pose: dict[str, float]) -> Callable[[], str]:
        def answer() -> str:
            arrived.release()
            assert go.wait(20)
            return json.dumps({"robot": pose})
        return answer

    link.serve_set_pose(handler)
    link.serve_state(lambda: '{"seq": 1}')
    assert ask(user, "state") == '{"seq": 1}'  # the queryables have reached the user's session
    answers: dict[int, str] = {}

    def request(x: int) -> None:  # one query each (no retry): its wait is the handler's, 20 s at most
        try:
            answers[x] = zenoh_io.query(user, PREFIX, "set_pose", json.dumps({"x": x, "y": 0, "theta": 0}),
                                        timeout_s=30)
        except zenoh_io.QueryRefused as exc:
            answers[x] = str(exc)

    waiting = [threading.Thread(target=request, args=(x,)) for x in range(limit)]
    for thread in waiting:
        thread.start()
    for _ in range(limit):  # all in the handler together: one at a time, the second would never get there
        assert arrived.acquire(timeout=20)
    request(limit)
    assert answers[limit] == f"{PREFIX}/set_pose: {limit} set_pose requests are waiting already; this one is not taken"
    go.set()
    for thread in waiting:
        thread.join(20)
    assert [json.loads(answers[x])["robot"]["x"] for x in range(limit)] == list(range(limit))


def test_set_pose_requests_are_submitted_in_the_order_they_came(pair):
    """The daemon applies set_poses in the order it was handed them: the last one asked is where the
    robot ends. Submitting them from each request's own thread let a later one overtake: here the first
    request's submission is slow, and the two behind it were submitted before it."""
    link, user = pair
    order: list[float] = []

    def submit(pose: dict[str, float]) -> Callable[[], str]:
        if pose["x"] == 0:
            time.sleep(0.3)  # in Zenoh's callback: the requests behind it wait, as they must
        order.append(pose["x"])
        return lambda: json.dumps({"robot": pose})

    link.serve_set_pose(submit)
    link.serve_state(lambda: '{"seq": 1}')
    assert ask(user, "state") == '{"seq": 1}'  # the queryables have reached the user's session
    # three gets sent from one thread without waiting for the answers: in this order by construction
    # (review AC: a thread per request, 50 ms apart, could be overtaken on a loaded host)
    pending = [user.get(f"{PREFIX}/set_pose", payload=json.dumps({"x": x, "y": 0, "theta": 0}),
                        encoding=zenoh_io.JSON, timeout=10) for x in range(3)]
    answers = [[reply.result.payload.to_string() for reply in replies] for replies in pending]
    assert [json.loads(a[0])["robot"]["x"] for a in answers] == [0, 1, 2]
    assert order == [0.0, 1.0, 2.0]


def test_query_without_a_daemon_says_so():
    """No queryable: Zenoh ends the get at once, and that is not "no answer within 30 s"."""
    with zenoh_io.open_session(zcfg(listen=(free_endpoint(),))) as lonely:
        with pytest.raises(zenoh_io.ZenohUnavailable, match=r"^query ipecd/ztest/state: no queryable answered "
                           r"\(is the daemon running\?\)$"):
            zenoh_io.query(lonely, PREFIX, "state", timeout_s=30)


def test_query_of_a_daemon_that_does_not_answer_in_time_says_so(pair):
    """Zenoh ends it with an error reply of its own, "Timeout": that was a QueryRefused, as if the daemon
    had refused the request."""
    link, user = pair
    release = threading.Event()
    link.serve_set_pose(lambda pose: lambda: (release.wait(20), "{}")[1])
    link.serve_state(lambda: '{"seq": 1}')
    assert ask(user, "state") == '{"seq": 1}'  # the queryables have reached the user's session
    try:
        with pytest.raises(zenoh_io.ZenohUnavailable, match=r"^query ipecd/ztest/set_pose: no answer within 0.3 s"):
            zenoh_io.query(user, PREFIX, "set_pose", '{"x": 1, "y": 2, "theta": 0}', timeout_s=0.3)
    finally:
        release.set()


def test_liveliness_token_seen_and_gone_after_close():
    endpoint = free_endpoint()
    with zenoh_io.open_session(zcfg(listen=(endpoint,))) as daemon_side, \
            zenoh_io.open_session(zcfg(connect=(endpoint,))) as user:
        changes: list[bool] = []
        lock = threading.Lock()
        zenoh_io.watch_alive(user, PREFIX, lambda alive: (lock.acquire(), changes.append(alive), lock.release()))
        link = zenoh_io.DaemonLink(daemon_side, PREFIX)
        link.announce()
        wait_for(lambda: changes == [True], 10, "the token to appear")
        late: list[bool] = []
        zenoh_io.watch_alive(user, PREFIX, late.append)  # a late watcher learns of the token at once
        wait_for(lambda: late == [True], 10, "the token's history")
        link.close()
        wait_for(lambda: changes == [True, False], 10, "the token to go")


def test_a_second_daemon_of_the_same_name_is_said_in_the_log(caplog):
    """Two daemons named alike (two robots both robot1) interleave their poses on one key; neither said
    so (review S). The second to announce asks who holds the token first; the first is told nothing."""
    caplog.set_level("WARNING", logger="ipecd.zenoh_io")
    endpoint = free_endpoint()
    said = "another ipecd daemon is alive under ipecd/ztest/alive"
    with zenoh_io.open_session(zcfg(listen=(endpoint,))) as first_side, \
            zenoh_io.open_session(zcfg(connect=(endpoint,))) as second_side:
        first = zenoh_io.DaemonLink(first_side, PREFIX)
        first.announce()
        time.sleep(1.0)  # nobody else holds it: the answer (none) is in long before this
        assert said not in caplog.text
        seen = []
        zenoh_io.watch_alive(second_side, PREFIX, seen.append)
        wait_for(lambda: seen == [True], 10, "the first daemon's token")
        second = zenoh_io.DaemonLink(second_side, PREFIX)
        second.announce()
        wait_for(lambda: said in caplog.text, 10, "the second daemon's warning")
        assert caplog.text.count(said) == 1
        second.close()
        first.close()


def test_status_and_truth_publishers(pair):
    link, user = pair
    status: list[dict] = []
    truth: list[dict] = []
    zenoh_io.subscribe_poses(user, PREFIX, status.append, key="status")
    subscribe_when_ready(user, truth.append, key="truth")
    truth_pub = zenoh_io.TruthPublisher(link._session, PREFIX)
    link.put_status('{"state": "ok", "uptime_s": 1.0}')
    truth_pub.put(pose_payload(9))
    wait_for(lambda: status and truth, 10, "status and truth")
    assert status == [{"state": "ok", "uptime_s": 1.0}]
    assert truth[0]["seq"] == 9
    truth_pub.close()


def test_malformed_payloads_are_counted_and_skipped(pair):
    link, user = pair
    got: list[dict] = []
    sub = subscribe_when_ready(user, got.append)
    for payload in ("not json", "[1, 2]"):
        link.put_pose(payload)
    for _ in range(2):  # not UTF-8: it raised in Zenoh's thread, a traceback and uncounted
        link._session.put(f"{PREFIX}/pose", b"\xff\xfe{")
    link.put_pose("[" * 10_000 + "]" * 10_000)  # json's RecursionError: the same, a traceback and uncounted
    link._session.delete(f"{PREFIX}/pose")  # a DELETE carries no message: neither a pose nor a bad one
    link.put_pose(pose_payload(5))
    wait_for(lambda: got and sub.bad_messages >= 5, 10, "the good pose and the five bad ones")
    time.sleep(0.2)  # anything else would have come by now
    assert [m["seq"] for m in got] == [5]
    assert (sub.received, sub.bad_messages) == (1, 5)


def test_put_after_the_session_died_counts_instead_of_raising():
    session, link = open_link(zcfg(listen=(free_endpoint(),)))
    link.put_pose(pose_payload(0))
    session.close()
    link.put_pose(pose_payload(1))
    link.put_status("{}")
    assert (link.poses_sent, link.pose_failures, link.status_failures) == (1, 1, 1)
    link.close()  # undeclaring on a closed session is harmless


def test_echo_process_receives_every_pose_in_order_and_ends_at_count():
    endpoint = free_endpoint()
    session, link = open_link(zcfg(listen=(endpoint,)))
    echo = echo_process("--json", "--count", "200", "--connect", endpoint)
    try:
        out, errors = LineReader(echo.stdout), LineReader(echo.stderr)
        wait_for(lambda: "# daemon ipecd/ztest alive" in errors.lines, 30, "echo to see the daemon")
        sent = [pose_payload(seq) for seq in range(200)]
        for payload in sent:
            link.put_pose(payload)
            time.sleep(0.01)  # the default 100 Hz
        try:
            echo.wait(20)
        except subprocess.TimeoutExpired:
            pass  # the comparison below says what is missing
        out.join()
    finally:
        echo.kill()
        link.close()
        session.close()
    assert out.lines == sent  # every pose, in order, byte for byte
    assert echo.returncode == 0  # --count 200 ended it
    assert not any(line.startswith("# gap") for line in errors.lines)


def test_echo_readable_lines_gap_notice_and_sigterm():
    endpoint = free_endpoint()
    session, link = open_link(zcfg(listen=(endpoint,)))
    echo = echo_process("--connect", endpoint)
    try:
        out, errors = LineReader(echo.stdout), LineReader(echo.stderr)
        wait_for(lambda: "# daemon ipecd/ztest alive" in errors.lines, 30, "echo to see the daemon")
        for seq in (10, 11, 15):
            link.put_pose(pose_payload(seq))
        wait_for(lambda: len(out.lines) == 3, 10, "three lines")
        link.close()
        wait_for(lambda: "# daemon ipecd/ztest gone" in errors.lines, 10, "echo to see the daemon go")
        echo.send_signal(signal.SIGTERM)
        assert echo.wait(10) == 0
    finally:
        echo.kill()
        session.close()
    assert "# gap: 3 missing (seq 12..14)" in errors.lines
    assert errors.lines[-1] == "# 3 received, 3 missing by seq"
    assert out.lines[0] == format_pose(json.loads(pose_payload(10)))
    assert out.lines[0].startswith("seq      10 t      0.100  robot x    0.0100 y   -0.5000 th   14.324")


def test_format_pose_by_hand():
    msg = {"stamp": 12.5, "seq": 1250, "robot": {"x": 1.0, "y": 2.0, "theta": math.pi / 2},
           "trailer": {"x": 0.2, "y": 2.0, "theta": -math.pi / 4}, "phi": None,
           "correction": {"robot": math.radians(0.5), "trailer": 0.0}, "method": "ipec"}
    assert format_pose(msg) == (
        "seq    1250 t     12.500  robot x    1.0000 y    2.0000 th   90.000  "
        "trailer x    0.2000 y    2.0000 th  -45.000  phi -  corr r    0.500 t    0.000  ipec")
    assert format_pose({"seq": 1}).startswith("(not a pose message)")


def test_seq_watch():
    watch = SeqWatch()
    assert [watch.notice(s) for s in (5, 6, 9, 10, 2, None, 2)] == [
        None, None, "# gap: 2 missing (seq 7..8)", None, "# seq went back from 10 to 2 (daemon restarted?)", None,
        "# seq went back from 2 to 2 (daemon restarted?)"]
    assert watch.missing == 2
    decimated = SeqWatch()  # publish.rate_hz: one sample in 10; sample 40 lost (the daemon published 41), pose 61
    assert [decimated.notice(s, 10) for s in (10, 20, 30, 41, 51, 71, 70)] == [
        None, None, None, None, None, "# gap: 1 missing (between seq 51 and 71, one sample in 10 published)",
        "# seq went back from 71 to 70 (daemon restarted?)"]
    assert decimated.missing == 1


def test_echo_ctrl_c_ends_cleanly_with_no_daemon_around():
    echo = echo_process("--listen", free_endpoint())
    try:
        assert echo.stderr is not None
        assert echo.stderr.readline().strip() == "# listening on ipecd/ztest/pose"
        echo.send_signal(signal.SIGINT)
        assert echo.wait(10) == 0
        assert echo.stderr.read() == "# 0 received, 0 missing by seq\n"  # and no traceback
    finally:
        echo.kill()


def test_echo_that_can_find_no_daemon_says_so():
    """Review AB: `--no-scouting` and no endpoint, echo waited for ever, saying only "listening on"."""
    echo = echo_process()
    try:
        assert echo.stderr is not None
        first = echo.stderr.readline()
        assert " ipecd WARNING ipecd.zenoh_io: multicast scouting is off and this session has no endpoint" in first
        assert "give echo --connect EP" in first
        assert echo.stderr.readline().strip() == "# listening on ipecd/ztest/pose"
        echo.send_signal(signal.SIGINT)
        assert echo.wait(10) == 0
    finally:
        echo.kill()


def test_echo_with_an_unreachable_router_says_why():
    echo = echo_process("--mode", "client", "--connect", free_endpoint())
    _, err = echo.communicate(timeout=30)
    assert echo.returncode == 2
    assert err.startswith("ipecd: cannot open a Zenoh session (mode client; connect tcp/127.0.0.1:")


def test_echo_names_the_flag_whose_endpoint_zenoh_refuses():
    # it said "zenoh.connect: ['garbage'] is not accepted by Zenoh: Json5Err(Message { msg: ..., location: ... })"
    echo = echo_process("--connect", "garbage")
    _, err = echo.communicate(timeout=30)
    assert echo.returncode == 2
    assert err == ("ipecd: zenoh.connect (from --connect): ['garbage'] is not accepted by Zenoh: Endpoints must be "
                   "of the form <protocol>/<address>[?<metadata>][#<config>]: garbage\n")


@pytest.mark.parametrize("count", ["0", "-1"])
def test_echo_refuses_a_count_below_1(count):
    # it was taken, and echo exited 0 at once having printed nothing
    echo = echo_process("--count", count, "--listen", free_endpoint())
    _, err = echo.communicate(timeout=30)
    assert echo.returncode == 2
    assert err.endswith(f"ipecd echo: error: argument --count: '{count}' is not a whole number >= 1\n")


def test_echo_with_the_daemons_own_file_connects_to_the_daemons_listener(tmp_path):
    """The README's daemon file listens on tcp/0.0.0.0:7447, and echo --help says to reuse it: echo took
    that listener as its own and failed, 'Address already in use', exit 2, while the daemon ran. It
    connects to it now (0.0.0.0 as 127.0.0.1), multicast scouting off: the file's endpoint is the only way."""
    port = free_endpoint().rsplit(":", 1)[1]
    (tmp_path / "ipecd.yaml").write_text(f"zenoh: {{listen: ['tcp/0.0.0.0:{port}'], multicast_scouting: false}}\n")
    session, link = open_link(zcfg(listen=(f"tcp/0.0.0.0:{port}",)))  # the daemon, from the same file
    echo = echo_process("--json", "--count", "3", "--config", str(tmp_path / "ipecd.yaml"))
    try:
        out, errors = LineReader(echo.stdout), LineReader(echo.stderr)
        wait_for(lambda: "# daemon ipecd/ztest alive" in errors.lines or echo.poll() is not None, 30,
                 "echo to see the daemon")
        assert echo.poll() is None, errors.lines
        for seq in range(3):
            link.put_pose(pose_payload(seq))
        assert echo.wait(20) == 0
        out.join()
    finally:
        echo.kill()
        link.close()
        session.close()
    assert out.lines == [pose_payload(seq) for seq in range(3)]


def test_echo_listening_where_another_process_listens_says_what_to_do():
    endpoint = free_endpoint()
    session = zenoh_io.open_session(zcfg(listen=(endpoint,)))
    try:
        echo = echo_process("--listen", endpoint)
        _, err = echo.communicate(timeout=30)
    finally:
        session.close()
    assert echo.returncode == 2
    assert err.startswith(f"ipecd: cannot open a Zenoh session (mode peer; listen {endpoint}): ")
    assert "Address already in use" in err
    assert err.rstrip().endswith("(another process listens on that endpoint already: give --listen another one, "
                                 "or none (a program beside the daemon connects to the daemon's zenoh.listen "
                                 "endpoints and needs no listener of its own))")
