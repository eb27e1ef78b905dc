"""Building the Zenoh session from the `zenoh` keys: config file + overrides, modes, clear errors."""

from __future__ import annotations

import json
import time

import pytest
import zenoh
from zenoh_helpers import PREFIX, free_endpoint, pose_payload, subscribe_when_ready, wait_for, zcfg

from ipecd import config, zenoh_io
from ipecd.errors import ConfigError


def js(text: str):
    return json.loads(text)


def test_keys_left_at_their_defaults_leave_zenoh_defaults():
    conf = zenoh_io.zenoh_config(config.Zenoh())
    assert js(conf.get_json("connect/endpoints")) == []
    # Zenoh's own default listener for a peer is kept: peers meeting through a router need it
    assert js(conf.get_json("listen/endpoints")) == {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"]}


@pytest.mark.parametrize("keys, file, lost", [
    ({}, None, False),  # multicast scouting finds the others
    ({"multicast_scouting": False}, None, True),  # a peer's default listener is on a port of its own choosing
    ({"multicast_scouting": False, "listen": ["tcp/127.0.0.1:0"]}, None, True),
    ({"multicast_scouting": False, "listen": ["tcp/0.0.0.0:7447"]}, None, False),
    ({"multicast_scouting": False, "connect": ["tcp/192.0.2.1:7447"]}, None, False),
    ({"multicast_scouting": False, "mode": "router"}, None, False),  # a router listens on 7447
    ({}, '{scouting: {multicast: {enabled: false}}, listen: {endpoints: ["tcp/127.0.0.1:7450"]}}', False),
    ({}, "{scouting: {multicast: {enabled: false}}}", True),  # the file's keys are judged too
])
def test_a_session_no_other_can_find_is_told_apart(tmp_path, keys, file, lost):
    """Review AB: scouting off and no endpoint, the daemon ran `ok` and `ipecd echo` waited for ever."""
    if file is not None:
        (tmp_path / "z.json5").write_text(file)
        keys = {**keys, "config_file": str(tmp_path / "z.json5")}
    assert zenoh_io.unfindable(zenoh_io.zenoh_config(config.Zenoh(**keys))) is lost


def test_keys_are_applied():
    conf = zenoh_io.zenoh_config(config.Zenoh(mode="client", connect=["tcp/192.0.2.1:7447"],
                                              listen=["tcp/127.0.0.1:7448"], multicast_scouting=False))
    assert js(conf.get_json("mode")) == "client"
    assert js(conf.get_json("connect/endpoints")) == ["tcp/192.0.2.1:7447"]
    assert js(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert js(conf.get_json("scouting/multicast/enabled")) is False


def test_config_file_with_keys_on_top(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text("""{
      // a JSON5 file as Zenoh users write them
      mode: "client",
      connect: { endpoints: ["tcp/192.0.2.1:7447"] },
      scouting: { multicast: { enabled: false } },
      queries_default_timeout: 1234,
    }""")
    kept = zenoh_io.zenoh_config(config.Zenoh(config_file=str(path)))
    assert js(kept.get_json("mode")) == "client"
    assert js(kept.get_json("connect/endpoints")) == ["tcp/192.0.2.1:7447"]
    assert js(kept.get_json("scouting/multicast/enabled")) is False
    assert js(kept.get_json("queries_default_timeout")) == 1234
    over = zenoh_io.zenoh_config(config.Zenoh(config_file=str(path), mode="router",
                                              connect=["tcp/198.51.100.7:7447"], listen=["tcp/0.0.0.0:7447"]))
    assert js(over.get_json("mode")) == "router"
    assert js(over.get_json("connect/endpoints")) == ["tcp/198.51.100.7:7447"]
    assert js(over.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]
    assert js(over.get_json("queries_default_timeout")) == 1234


def test_config_file_from_ipecd_yaml(tmp_path):
    zpath = tmp_path / "zenoh.json5"
    zpath.write_text('{mode: "client"}')
    ypath = tmp_path / "ipecd.yaml"
    ypath.write_text(f"zenoh:\n  config_file: {zpath}\n  listen: [tcp/127.0.0.1:7449]\n")
    conf = zenoh_io.zenoh_config(config.load(ypath).zenoh)
    assert js(conf.get_json("mode")) == "client"
    assert js(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7449"]


@pytest.mark.parametrize("text, said", [
    ("{mode: 'client',, }", "expected identifier"),
    ("{mode: 'klient'}", "unknown variant `klient`"),
    ("{no_such_key: 1}", "unknown field `no_such_key`"),
])
def test_bad_config_file_names_the_file_and_the_fault(tmp_path, text, said):
    path = tmp_path / "bad.json5"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"zenoh\.config_file: .*bad\.json5: not a usable Zenoh config") as err:
        zenoh_io.zenoh_config(config.Zenoh(config_file=str(path)))
    assert said in str(err.value)
    assert ".rs:" not in str(err.value)  # Zenoh's Rust source locations are noise to a user
    assert "Message {" not in str(err.value)  # and so is its Rust debug text around the parser's message


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="nothere.json5: not a usable Zenoh config: No such file"):
        zenoh_io.zenoh_config(config.Zenoh(config_file=str(tmp_path / "nothere.json5")))


def test_bad_endpoint_is_a_config_error():
    with pytest.raises(ConfigError, match=r"zenoh\.connect: \['nonsense'\] is not accepted by Zenoh: "
                                          r".*Endpoints must be of the form"):
        zenoh_io.zenoh_config(config.Zenoh(connect=["nonsense"]))


def test_client_with_absent_router_fails_at_once_with_a_clear_error():
    # Decided per mode (see the zenoh_io docstring): zenoh 1.x cannot open a client session without
    # its router, so the caller gets a typed error naming the endpoint and retries.
    endpoint = free_endpoint()
    started = time.monotonic()
    with pytest.raises(zenoh_io.ZenohUnavailable) as err:
        zenoh_io.open_session(zcfg("client", connect=(endpoint,)))
    assert time.monotonic() - started < 5.0  # loose: it does not hang waiting for the router
    message = str(err.value)
    assert f"mode client; connect {endpoint}" in message
    assert f"Unable to connect to any of [Single({endpoint})]" in message
    assert "mode peer with connect retries" in message


def test_client_without_any_endpoint():
    with pytest.raises(zenoh_io.ZenohUnavailable, match="No peer specified and multicast scouting deactivated"):
        zenoh_io.open_session(zcfg("client"))


def test_unusable_listen_endpoint():
    with pytest.raises(zenoh_io.ZenohUnavailable, match=r"listen tcp/127\.0\.0\.1:99999\): invalid port"):
        zenoh_io.open_session(zcfg(listen=("tcp/127.0.0.1:99999",)))


def test_peer_with_absent_peer_opens_and_joins_it_when_it_appears():
    endpoint = free_endpoint()
    publisher_session = zenoh_io.open_session(zcfg(connect=(endpoint,)))  # nobody listens yet: no error
    try:
        link = zenoh_io.DaemonLink(publisher_session, PREFIX)
        link.announce()  # subscribe_when_ready waits for its token
        subscriber_session = zenoh_io.open_session(zcfg(listen=(endpoint,)))
        try:
            got: list[int] = []
            subscribe_when_ready(subscriber_session, lambda msg: got.append(msg["seq"]))
            for seq in range(5):
                link.put_pose(pose_payload(seq))
            wait_for(lambda: len(got) >= 5, 10, "5 poses")
            assert got == [0, 1, 2, 3, 4]
            assert link.pose_failures == 0
        finally:
            subscriber_session.close()
        link.close()
    finally:
        publisher_session.close()


def test_the_pose_publisher_qos_and_encoding():
    endpoint = free_endpoint()
    with zenoh_io.open_session(zcfg(listen=(endpoint,))) as a, zenoh_io.open_session(zcfg(connect=(endpoint,))) as b:
        link = zenoh_io.DaemonLink(a, PREFIX)
        link.announce()  # subscribe_when_ready waits for its token
        samples: list[zenoh.Sample] = []
        subscriber = b.declare_subscriber(f"{PREFIX}/pose", samples.append)
        subscribe_when_ready(b, lambda msg: None)
        link.put_pose(pose_payload(7))
        wait_for(lambda: samples, 10, "one sample")
        sample = samples[0]
        assert str(sample.encoding) == "application/json"
        assert sample.priority == zenoh.Priority.REAL_TIME
        assert sample.congestion_control == zenoh.CongestionControl.DROP
        assert sample.express is False  # batched: see zenoh_io._declare_fast_publisher
        assert json.loads(sample.payload.to_string())["seq"] == 7
        subscriber.undeclare()
        link.close()


def test_real_time_queue_is_raised_unless_the_file_sets_it(tmp_path):
    queue = "transport/link/tx/queue/size/real_time"
    assert js(zenoh_io.zenoh_config(config.Zenoh()).get_json(queue)) == zenoh_io.RT_QUEUE_BATCHES == 16
    path = tmp_path / "zenoh.json5"
    path.write_text("{transport: {link: {tx: {queue: {size: {real_time: 4}}}}}}")
    assert js(zenoh_io.zenoh_config(config.Zenoh(config_file=str(path))).get_json(queue)) == 4


@pytest.mark.parametrize(("endpoint", "target"), [
    ("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447"),
    ("tcp/[::]:7447", "tcp/[::1]:7447"),
    ("udp/0.0.0.0:7447?iface=eth0", "udp/127.0.0.1:7447?iface=eth0"),
    ("tcp/192.0.2.1:7447", "tcp/192.0.2.1:7447"),
    ("tcp/robot.local:7447", "tcp/robot.local:7447"),
    ("tcp/[::]:0", None),  # a port of the listener's choosing: nothing to connect to
    ("unixsock-stream//run/zenoh.sock", "unixsock-stream//run/zenoh.sock"),
])
def test_where_to_connect_to_reach_a_listener(endpoint, target):
    assert zenoh_io.reach(endpoint) == target


def test_a_session_beside_the_daemon_connects_where_the_daemon_listens(tmp_path):
    """echo and emulate read the daemon's file: its zenoh.listen is the daemon's, which they connect to
    (a listener of theirs there failed while the daemon ran: 'Address already in use')."""
    daemon = config.Zenoh(connect=["tcp/192.0.2.1:7447"], listen=["tcp/0.0.0.0:7447"])
    beside = zenoh_io.beside_daemon_config(daemon)
    assert js(beside.get_json("connect/endpoints")) == ["tcp/192.0.2.1:7447", "tcp/127.0.0.1:7447"]
    assert js(beside.get_json("listen/endpoints")) == js(zenoh.Config().get_json("listen/endpoints"))
    assert js(beside.get_json("mode")) == "peer"
    own = zenoh_io.beside_daemon_config(daemon, connect=["tcp/198.51.100.7:7447"], listen=["tcp/127.0.0.1:7448"],
                                        mode="client", multicast_scouting=False)
    assert js(own.get_json("connect/endpoints")) == ["tcp/198.51.100.7:7447"]  # --connect: instead of the file's
    assert js(own.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert (js(own.get_json("mode")), js(own.get_json("scouting/multicast/enabled"))) == ("client", False)
    # a router's file: a router of one's own would take its port (Zenoh's default for a router, 7447)
    router = zenoh_io.beside_daemon_config(config.Zenoh(mode="router"))
    assert js(router.get_json("mode")) == "peer"
    assert js(router.get_json("connect/endpoints")) == ["tcp/[::1]:7447"]
    # the listener of the daemon's Zenoh config file, and its mode, are the daemon's as well
    zfile = tmp_path / "zenoh.json5"
    zfile.write_text('{mode: "router", listen: {endpoints: ["tcp/0.0.0.0:7450"]}, queries_default_timeout: 1234}')
    from_file = zenoh_io.beside_daemon_config(config.Zenoh(config_file=str(zfile)))
    assert js(from_file.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7450"]
    assert js(from_file.get_json("listen/endpoints")) == js(zenoh.Config().get_json("listen/endpoints"))
    assert (js(from_file.get_json("mode")), js(from_file.get_json("queries_default_timeout"))) == ("peer", 1234)


def test_a_listener_another_process_has_says_so():
    endpoint = free_endpoint()
    first = zenoh_io.open_session(zcfg(listen=(endpoint,)))
    try:
        with pytest.raises(zenoh_io.ZenohUnavailable) as err:
            zenoh_io.open_session(zcfg(listen=(endpoint,)))
    finally:
        first.close()
    assert f"(mode peer; listen {endpoint})" in str(err.value) and "Address already in use" in str(err.value)
    assert str(err.value).endswith("(another process listens on that endpoint already: another ipecd daemon with "
                                   "this configuration? Give each daemon its own zenoh.listen endpoints)")
