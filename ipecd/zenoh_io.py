"""The Zenoh adapter: a session from the `zenoh` configuration keys, the daemon's publishers,
queryables and liveliness token, the emulator's truth publisher, and the subscriber side.

The only module that imports zenoh (`ipecd echo`, the daemon, the emulator and the demo go through it).
Zenoh's errors become `ZenohUnavailable` (or `ConfigError` for a bad Zenoh config file) here, at the
boundary.

Key layout under the prefix `<p>` = `ipecd/<name>` (the contract of `ipecd.pose`):
`<p>/pose`, `<p>/truth`, `<p>/status` (JSON puts), `<p>/state`, `<p>/set_pose` (queryables),
`<p>/alive` (liveliness token while the daemon runs).

Modes and an absent peer at start (zenoh 1.x behaviour, checked by tests/test_zenoh_config.py):
- peer and router: `open_session` returns at once; `connect` endpoints are retried in the
  background for as long as the session lives, so a peer or router that is absent at start, or
  dies and comes back, is (re)joined by itself.
- client: zenoh cannot open a client session without a router. `open_session` raises
  `ZenohUnavailable` naming the endpoints, and the caller (the daemon) keeps working and retries.
  Once open, a client reconnects by itself when its router comes back. To ride out an absent router
  from the very start, use `mode: peer` with `connect: [<router endpoint>]`.

Close every session (`with open_session(...) as session:`): zenoh runs Python callbacks on a
non-daemon thread, so a process that leaves a session with callbacks open never exits.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import re
import threading
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import zenoh

from ipecd import config
from ipecd.errors import ConfigError, IpecdError

log = logging.getLogger(__name__)
# how long the daemon's question "is another daemon of this name alive?" waits for answers, s
OTHER_DAEMON_TIMEOUT_S = 2.0

JSON = zenoh.Encoding.APPLICATION_JSON
MAX_WAITING_QUERIES = 8  # set_pose requests waiting for the daemon's loop at once, a thread each


class ZenohUnavailable(IpecdError):
    """A Zenoh session could not be opened or declared: which endpoints, and what Zenoh said."""


_PARSER_MESSAGE = re.compile(r'Message \{ msg: "((?:[^"\\]|\\.)*)", location: '
                             r'(?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None) \}')


def _said(exc: Exception, place: bool = False) -> str:
    """What Zenoh said, without the Rust source locations it appends, and a JSON5 parser's message
    without the Rust debug text around it (`Json5Err(Message { msg: "...", location: ... })`);
    `place`: with the line and column it gives, when the text parsed was the user's file."""
    said = re.sub(r"\s*at \S+\.rs:\d+\.?", "", str(exc)).strip()
    parsed = _PARSER_MESSAGE.search(said)
    if parsed is None:
        return said
    message = re.sub(r"\\(.)", r"\1", parsed[1])  # Rust's debug escapes: \" and \\
    return f"{message} (line {parsed[2]}, column {parsed[3]})" if place and parsed[2] else message


def _non_default(zcfg: config.Zenoh) -> set[str]:
    defaults = config.Zenoh()
    return {f.name for f in fields(zcfg) if getattr(zcfg, f.name) != getattr(defaults, f.name)}


_RT_QUEUE = "transport/link/tx/queue/size/real_time"
_ZENOH_RT_QUEUE_BATCHES = 2
# Zenoh's 2 batches of real-time queue drop poses whenever its transmit thread is starved for a few
# ms on a loaded machine (seen in tests); 16 (Zenoh's maximum) ride that out, and a stalled
# subscriber makes `put` drop, not block (bench_zenoh.py).
RT_QUEUE_BATCHES = 16


def zenoh_config(zcfg: config.Zenoh) -> zenoh.Config:
    """Build the Zenoh config: the file `zcfg.config_file` if set, with the ipecd keys applied on top.

    A key is applied only when it differs from its ipecd default, so that the file (or Zenoh's own
    defaults) decides the rest. In particular an empty `listen` keeps Zenoh's default listener (a
    peer listens on a random TCP port), without which two peers meeting through a router never
    exchange data: the router leaves peers to connect to each other directly. The real-time
    transmit queue is raised to `RT_QUEUE_BATCHES` unless the file sets its size to other than Zenoh's 2
    (a file that sets 2 gets 16 too: Zenoh's config does not say whether a value was set or defaulted).
    """
    if zcfg.config_file is not None:
        try:
            conf = zenoh.Config.from_file(zcfg.config_file)
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh.config_file: {zcfg.config_file}: not a usable Zenoh config: "
                              f"{_said(exc, place=True)}") from exc
    else:
        conf = zenoh.Config()
    paths = {"mode": "mode", "connect": "connect/endpoints", "listen": "listen/endpoints",
             "multicast_scouting": "scouting/multicast/enabled"}
    for name in _non_default(zcfg) & paths.keys():
        value = getattr(zcfg, name)
        try:
            conf.insert_json5(paths[name], json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh.{name}: {value!r} is not accepted by Zenoh: {_said(exc)}") from exc
    if json.loads(conf.get_json(_RT_QUEUE)) == _ZENOH_RT_QUEUE_BATCHES:
        conf.insert_json5(_RT_QUEUE, str(RT_QUEUE_BATCHES))
    return conf


def _where(zcfg: config.Zenoh) -> str:
    parts = [f"mode {zcfg.mode}"]
    if zcfg.connect:
        parts.append("connect " + ", ".join(zcfg.connect))
    if zcfg.listen:
        parts.append("listen " + ", ".join(zcfg.listen))
    if zcfg.config_file:
        parts.append(f"config file {zcfg.config_file}")
    return "; ".join(parts)


_IN_USE = "Address already in use"


def _open(conf: zenoh.Config, mode: str, where: str, in_use: str) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        said = _said(exc)
        hint = " (a client needs its router at start; mode peer with connect retries)" if mode == "client" else ""
        if _IN_USE in said:
            hint = f" ({in_use})"
        raise ZenohUnavailable(f"cannot open a Zenoh session ({where}): {said}{hint}") from exc


def open_session(zcfg: config.Zenoh) -> zenoh.Session:
    """Open a Zenoh session, or raise `ZenohUnavailable` saying which endpoints and what Zenoh said."""
    return _open(zenoh_config(zcfg), zcfg.mode, _where(zcfg),
                 "another process listens on that endpoint already: another ipecd daemon with this "
                 "configuration? Give each daemon its own zenoh.listen endpoints")


def _get(conf: zenoh.Config, path: str, mode: str) -> Any:
    value = json.loads(conf.get_json(path))
    return value.get(mode) if isinstance(value, dict) else value  # a value by mode, as Zenoh's defaults are


def reach(endpoint: str) -> str | None:
    """The endpoint to connect to for a listener on `endpoint`: the same, but the unspecified address
    (0.0.0.0, [::]: every interface) is this host's loopback; None for a port the listener chooses (0),
    which has no name to connect to (scouting finds it). Endpoints other than host:port (unixsock-stream)
    are connected to as written."""
    m = re.fullmatch(r"(?P<proto>[\w-]+)/(?P<host>\[[^\]]*\]|[^/:?#\[]*):(?P<port>\d+)(?P<rest>[?#].*)?", endpoint)
    if m is None:
        return endpoint
    if int(m["port"]) == 0:
        return None
    host = m["host"]
    try:
        address = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        address = None  # a host name
    if address is not None and address.is_unspecified:
        host = "127.0.0.1" if address.version == 4 else "[::1]"
    return f"{m['proto']}/{host}:{m['port']}{m['rest'] or ''}"


def unfindable(conf: zenoh.Config) -> bool:
    """A session that can find no other and that no other can find: multicast scouting off, no endpoint to
    connect to, and no listener on a port known beforehand (a peer's default listens on port 0, one of
    its own choosing; a router's on 7447). It opens, and the daemon's status says `ok`, but nothing it
    publishes reaches anyone: valid, and almost certainly not meant."""
    mode = json.loads(conf.get_json("mode")) or "peer"
    if json.loads(conf.get_json("scouting/multicast/enabled")) is not False or _get(conf, "connect/endpoints", mode):
        return False
    return not any(isinstance(e, str) and reach(e) is not None for e in _get(conf, "listen/endpoints", mode) or [])


def beside_daemon_config(zcfg: config.Zenoh, *, connect: list[str] | None = None, listen: list[str] | None = None,
                         mode: str | None = None, multicast_scouting: bool | None = None) -> zenoh.Config:
    """The Zenoh config of a program that runs beside the daemon and reads the daemon's configuration
    file (`ipecd echo`, `ipecd emulate`): `zcfg` describes the daemon's session, not this one's.

    The daemon listens where zcfg says (its `zenoh.listen`, its config file's, or Zenoh's default for
    its mode: a router on tcp/[::]:7447); a second listener there fails ("Address already in use")
    while the daemon runs, and takes the daemon's port while it does not. So this session connects to
    those endpoints instead (`reach`: 0.0.0.0 and [::] as loopback), besides zcfg's own `connect`, and
    listens as Zenoh's default for its mode (a peer on a port of its choosing); a router's file gives
    a peer. The keyword arguments are this session's own, given on its command line: `connect`
    replaces the endpoints it connects to, `listen` is where it listens, `mode` (peer, client) and
    `multicast_scouting` override the file's. The rest of zcfg (its config file: TLS, timeouts) is kept.
    ConfigError for what Zenoh refuses: zcfg's keys named as the daemon's are, the arguments by their key."""
    conf = zenoh_config(zcfg)
    daemon_mode = json.loads(conf.get_json("mode")) or "peer"
    if connect is None:
        connect = list(_get(conf, "connect/endpoints", daemon_mode) or [])
        for endpoint in _get(conf, "listen/endpoints", daemon_mode) or []:
            target = reach(endpoint) if isinstance(endpoint, str) else None
            if target is not None and target not in connect:
                connect.append(target)
    own_mode = mode or ("peer" if daemon_mode == "router" else daemon_mode)
    own = {"mode": own_mode, "connect": connect,
           "listen": listen if listen is not None else json.loads(zenoh.Config().get_json("listen/endpoints"))}
    if multicast_scouting is not None:
        own["multicast_scouting"] = multicast_scouting
    paths = {"mode": "mode", "connect": "connect/endpoints", "listen": "listen/endpoints",
             "multicast_scouting": "scouting/multicast/enabled"}
    for name, value in own.items():
        try:
            conf.insert_json5(paths[name], json.dumps(value))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh.{name}: {value!r} is not accepted by Zenoh: {_said(exc)}") from exc
    return conf


def open_beside_daemon(zcfg: config.Zenoh, **own: Any) -> zenoh.Session:
    """A session beside the daemon whose configuration is `zcfg` (`beside_daemon_config`), or
    `ZenohUnavailable` saying which endpoints and what Zenoh said."""
    conf = beside_daemon_config(zcfg, **own)
    mode = json.loads(conf.get_json("mode"))
    connect, listen = _get(conf, "connect/endpoints", mode), _get(conf, "listen/endpoints", mode)
    parts = [f"mode {mode}"] + [f"{word} {', '.join(eps)}" for word, eps in (("connect", connect), ("listen", listen))
                                if own.get(word) is not None or word == "connect" and eps]
    if zcfg.config_file:
        parts.append(f"config file {zcfg.config_file}")
    if unfindable(conf):  # echo --no-scouting without --connect: it would wait for ever, saying nothing
        log.warning("multicast scouting is off and this session has no endpoint to connect to: it can find no "
                    "daemon; give echo --connect EP, or a configuration file whose zenoh.listen or zenoh.connect "
                    "the daemon's session can be reached at")
    return _open(conf, mode, "; ".join(parts),
                 "another process listens on that endpoint already: give --listen another one, or none (a "
                 "program beside the daemon connects to the daemon's zenoh.listen endpoints and needs no "
                 "listener of its own)")


class QueryRefused(IpecdError):
    """The daemon answered a query with an error (e.g. a malformed set_pose request)."""


def _declare_fast_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher that does not make its caller wait: DROP under congestion, real-time priority.

    Not express: an express message takes a whole batch of the queue, so 16 batches hold 16 poses,
    3 ms at 5 kHz. Batched, a 64 KiB batch holds ~150 of them, so a transmit thread starved for
    tens of ms delays poses instead of dropping them. Only a link stalled for longer (a stalled
    subscriber) fills the queue; `put` then waits at most Zenoh's wait_before_drop (1 ms) once and
    drops. When the link keeps up, a message goes out at once as an express one would
    (tests/test_zenoh_tx_stall.py, docs/performance.md)."""
    return session.declare_publisher(key, encoding=JSON, congestion_control=zenoh.CongestionControl.DROP,
                                     express=False, priority=zenoh.Priority.REAL_TIME)


class _Outlet:
    """One publisher whose `put` never raises: Zenoh failures are counted instead."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self.publisher = publisher
        self.sent = 0
        self.failures = 0

    def put(self, payload: str) -> None:
        try:
            self.publisher.put(payload)
            self.sent += 1
        except zenoh.ZError:
            self.failures += 1

    def undeclare(self) -> None:
        try:
            self.publisher.undeclare()
        except zenoh.ZError:
            pass  # the session is already closed: nothing is left to undeclare


def _declare(what: str, declare: Callable[[], Any]) -> Any:
    try:
        return declare()
    except zenoh.ZError as exc:
        raise ZenohUnavailable(f"cannot declare {what}: {_said(exc)}") from exc


def _reply_json(query: zenoh.Query, key: str, payload: str) -> None:
    query.reply(key, payload, encoding=JSON)


def parse_pose_request(payload: str | bytes | None) -> dict[str, float]:
    """The `set_pose` request body: a JSON object with finite numbers x, y (m) and theta (rad), and no
    other key: one was ignored in silence, so `{"x": 0, "y": 0, "theta_deg": 90, "theta": 0}` set a
    heading of 0, and a typo (`"thta"`) went unseen."""
    if not payload:
        raise ValueError('set_pose needs a JSON payload {"x": m, "y": m, "theta": rad}')
    try:
        request = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"set_pose payload is not JSON: {exc}") from None
    except RecursionError:  # json's own limit on nesting: a malformed request, not a fault of ours
        raise ValueError("set_pose payload is nested too deeply to be a pose") from None
    if not isinstance(request, dict):
        raise ValueError(f"set_pose payload must be a JSON object, got {type(request).__name__}")
    unknown = [k for k in request if k not in ("x", "y", "theta")]
    if unknown:
        said = ", ".join(repr(k) for k in unknown)
        hint = ""
        degrees = request.get("theta_deg")
        if "theta_deg" in unknown:
            hint = "; give the heading as theta, in radians"
            if isinstance(degrees, (int, float)) and not isinstance(degrees, bool) and math.isfinite(degrees):
                hint += f" (theta_deg {degrees:g} is theta {math.radians(degrees):.6g})"
        raise ValueError(f"set_pose payload has the unknown key{'s' if len(unknown) > 1 else ''} {said}: it "
                         f"takes x, y (m) and theta (rad), and nothing else{hint}")
    missing = [k for k in ("x", "y", "theta") if k not in request]
    if missing:
        raise ValueError(f"set_pose payload lacks {', '.join(missing)}")
    pose = {}
    for k in ("x", "y", "theta"):
        v = request[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"set_pose {k}: {v!r} is not a finite number")
        try:
            number = float(v)
        except OverflowError:  # an integer beyond every float: said by its length, not its hundreds of digits
            raise ValueError(f"set_pose {k}: a {len(str(abs(v)))}-digit integer is not a finite number") from None
        if not math.isfinite(number):
            raise ValueError(f"set_pose {k}: {v!r} is not a finite number")
        pose[k] = number
    return pose


class DaemonLink:
    """The daemon's face on Zenoh under `prefix`: pose and status publishers, queryables, liveliness.

    `put_pose` and `put_status` never block (DROP) and never raise; failures are counted in
    `pose_failures` / `status_failures`. Queryable handlers run on Zenoh's threads: what they call
    must be thread-safe. The liveliness token is declared by `announce()`, after the queryables.
    """

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self._session = session
        self.prefix = prefix
        self._pose = _Outlet(_declare(f"{prefix}/pose", lambda: _declare_fast_publisher(session, f"{prefix}/pose")))
        self._status = _Outlet(_declare(f"{prefix}/status", lambda: session.declare_publisher(
            f"{prefix}/status", encoding=JSON, congestion_control=zenoh.CongestionControl.DROP)))
        self._queryables: list[Any] = []
        self._token: Any = None
        self.queries_failed = 0
        self._failures_lock = threading.Lock()

    @property
    def poses_sent(self) -> int:
        return self._pose.sent

    @property
    def pose_failures(self) -> int:
        return self._pose.failures

    @property
    def status_failures(self) -> int:
        return self._status.failures

    def failures(self) -> dict[str, int]:
        """For the daemon's status: puts Zenoh refused (pose and status) and query answers it could not send."""
        return {"put_failures": self._pose.failures + self._status.failures, "query_failures": self.queries_failed}

    def connections(self) -> dict[str, int]:
        """The routers and peers this session has a transport to now. Zenoh reconnects by itself and
        says nothing; 0 and 0 after some means that nobody hears the poses any more."""
        try:
            info = self._session.info
            return {"routers": len(info.routers_zid()), "peers": len(info.peers_zid())}
        except zenoh.ZError:  # the session is closed
            return {"routers": 0, "peers": 0}

    def put_pose(self, payload: str) -> None:
        self._pose.put(payload)

    def put_status(self, payload: str) -> None:
        self._status.put(payload)

    def _serve(self, name: str, take: Callable[[zenoh.Query], Callable[[], str]], *,
               wait_in_own_thread: bool = False) -> None:
        """Answer `<p>/<name>`: `take(query)` runs in Zenoh's callback and must not block; what it returns
        gives the answer text. A ValueError or IpecdError from either is an error reply.

        Anything else raised (a bug) is answered too, as "internal error: <type>", and then raised for
        Zenoh or the thread to report: a querier always gets an answer, never a silence it would take
        for a daemon that is not there.

        Zenoh runs one callback at a time per queryable, in the order the queries came. An answer that
        waits (set_pose waits for the daemon's loop) is therefore given by a thread of its own,
        `wait_in_own_thread`: each request's wait starts when it arrives, not when the one before it has
        been answered, and `take` still sees the requests in their order. At most MAX_WAITING_QUERIES
        wait at once; a request beyond them is refused at once, before `take`."""
        key = f"{self.prefix}/{name}"
        waiting = threading.BoundedSemaphore(MAX_WAITING_QUERIES)

        def respond(query: zenoh.Query, answer: Callable[[], str]) -> None:
            try:
                try:
                    text = answer()
                except (ValueError, IpecdError) as exc:
                    query.reply_err(str(exc))
                except BaseException as exc:
                    query.reply_err(f"internal error: {type(exc).__name__}")
                    raise
                else:
                    _reply_json(query, key, text)
            except zenoh.ZError:
                with self._failures_lock:  # answers are given from several threads
                    self.queries_failed += 1  # the querier went away before the answer
            finally:
                query.drop()  # finalized now, not when Python collects it: the querier stops waiting

        def respond_and_release(query: zenoh.Query, answer: Callable[[], str]) -> None:
            try:
                respond(query, answer)
            finally:
                waiting.release()

        def refuse(exc: Exception) -> Callable[[], str]:
            def answer() -> str:
                raise exc
            return answer

        def on_query(query: zenoh.Query) -> None:
            if wait_in_own_thread and not waiting.acquire(blocking=False):
                respond(query, refuse(ValueError(f"{MAX_WAITING_QUERIES} {name} requests are waiting already; "
                                                 "this one is not taken")))
                return
            try:
                answer = take(query)
            except (ValueError, IpecdError) as exc:
                answer = refuse(exc)
            except BaseException as exc:  # a bug: answered as one, then Zenoh logs it; the permit is not kept by it
                if wait_in_own_thread:
                    waiting.release()
                respond(query, refuse(IpecdError(f"internal error: {type(exc).__name__}")))
                raise
            if not wait_in_own_thread:
                respond(query, answer)
                return
            try:
                threading.Thread(target=respond_and_release, args=(query, answer), name=f"ipecd-{name}",
                                 daemon=True).start()
            except RuntimeError:  # no thread to be had: wait here, as a callback, rather than not answer
                respond_and_release(query, answer)

        self._queryables.append(_declare(key, lambda: self._session.declare_queryable(key, on_query)))

    def serve_state(self, latest: Callable[[], str | None]) -> None:
        """`<p>/state` answers with `latest()`, the newest pose message, or an error before the first."""

        def take(_query: zenoh.Query) -> Callable[[], str]:
            payload = latest()
            if payload is None:
                raise ValueError("no pose yet: the daemon has not estimated a sample")
            return lambda: payload

        self._serve("state", take)

    def serve_set_pose(self, submit: Callable[[dict[str, float]], Callable[[], str]]) -> None:
        """`<p>/set_pose` takes {"x", "y", "theta"} (m, m, rad), no other key. `submit(request)` is called in the order
        the requests came and must not block; it returns the wait for the answer (the new pose message,
        or a ValueError the querier receives as an error reply), which runs in a thread of its own."""

        def take(query: zenoh.Query) -> Callable[[], str]:
            payload = query.payload
            return submit(parse_pose_request(payload.to_bytes() if payload is not None else None))

        self._serve("set_pose", take, wait_in_own_thread=True)

    def announce(self) -> None:
        """Declare the liveliness token `<p>/alive`, once the queryables are served: a client that sees
        it may ask `state` and `set_pose` at once (a session's declarations reach a peer in their order).
        Declared with the link, it came before them, and such a client's first query went unanswered.
        First it asks, without waiting, whether another daemon holds the token: two daemons of one name
        (two robots both `robot1`) interleave their poses on one key, and neither would say so."""
        key = f"{self.prefix}/alive"

        def other_daemon(reply: Any) -> None:
            if reply.ok is not None:
                log.warning("another ipecd daemon is alive under %s on this Zenoh network: two daemons of one "
                            "name publish their poses on one key, interleaved (give each its own `name`), unless "
                            "it is this daemon's last run, ended without closing its session moments ago", key)

        try:  # asked before this session holds the token, so only another session's answers it
            self._session.liveliness().get(key, handler=other_daemon, timeout=OTHER_DAEMON_TIMEOUT_S)
        except zenoh.ZError as exc:
            log.debug("liveliness get %s: %s", key, _said(exc))
        self._token = _declare(key, lambda: self._session.liveliness().declare_token(key))

    def close(self) -> None:
        """Undeclare publishers and queryables first, the liveliness token last: when subscribers see
        the token go, nothing more will come."""
        self._pose.undeclare()
        self._status.undeclare()
        for queryable in self._queryables:
            try:
                queryable.undeclare()
            except zenoh.ZError:
                pass  # the session is already closed
        self._queryables.clear()
        if self._token is None:
            return  # never announced
        try:
            self._token.undeclare()
        except zenoh.ZError:
            pass  # the session is already closed: the token went with it


class TruthPublisher:
    """The emulator's ground truth on `<p>/truth`, same schema as the pose (`ipecd.pose.truth_message`)."""

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        key = f"{prefix}/truth"
        self._outlet = _Outlet(_declare(key, lambda: _declare_fast_publisher(session, key)))

    @property
    def failures(self) -> int:
        return self._outlet.failures

    def put(self, payload: str) -> None:
        self._outlet.put(payload)

    def close(self) -> None:
        self._outlet.undeclare()


class PoseSubscription:
    """A subscription to `<p>/<key>`; `bad_messages` counts payloads that were not a JSON object."""

    def __init__(self) -> None:
        self.received = 0
        self.bad_messages = 0
        self._subscriber: Any = None

    def undeclare(self) -> None:
        try:
            self._subscriber.undeclare()
        except zenoh.ZError:
            pass  # the session is already closed


def subscribe_poses(session: zenoh.Session, prefix: str, callback: Callable[[Any], None], key: str = "pose",
                    raw: bool = False) -> PoseSubscription:
    """Call `callback(message)` for each message on `<prefix>/<key>`: the parsed JSON object, or with
    `raw=True` the payload text as sent. A payload that is not a JSON object is counted and skipped.

    The callback runs on a Zenoh thread; it may be slow without slowing the publisher (DROP)."""
    sub = PoseSubscription()
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return  # a DELETE carries no message
        try:
            text = sample.payload.to_string()  # ValueError if not UTF-8
            message = json.loads(text)
        except (ValueError, RecursionError):  # RecursionError: nested deeper than json reads
            text, message = "", None
        if not isinstance(message, dict):
            with lock:
                sub.bad_messages += 1
            return
        with lock:
            sub.received += 1
        callback(text if raw else message)

    sub._subscriber = _declare(f"{prefix}/{key}",
                               lambda: session.declare_subscriber(f"{prefix}/{key}", on_sample))
    return sub


def watch_alive(session: zenoh.Session, prefix: str, callback: Callable[[bool], None]) -> Any:
    """Call `callback(True)` when the daemon's liveliness token `<p>/alive` appears (also if it is
    already there), `callback(False)` when it goes. Returns the subscriber (undeclare to stop)."""

    def on_change(sample: zenoh.Sample) -> None:
        callback(sample.kind == zenoh.SampleKind.PUT)

    key = f"{prefix}/alive"
    return _declare(f"liveliness {key}",
                    lambda: session.liveliness().declare_subscriber(key, on_change, history=True))


def query(session: zenoh.Session, prefix: str, name: str, payload: str | None = None,
          timeout_s: float = 2.0) -> str:
    """Ask `<p>/<name>` (state, set_pose) once; the answer text, or `ZenohUnavailable` with the reason."""
    key = f"{prefix}/{name}"
    try:
        replies = list(session.get(key, payload=payload, encoding=JSON if payload is not None else None,
                                   timeout=timeout_s))
    except zenoh.ZError as exc:
        raise ZenohUnavailable(f"query {key}: {_said(exc)}") from exc
    if not replies:  # Zenoh ends a get at once, with nothing, when no queryable matches it
        raise ZenohUnavailable(f"query {key}: no queryable answered (is the daemon running?)")
    result = replies[0].result
    if isinstance(result, zenoh.ReplyError):
        said = result.payload.to_string()
        if said == "Timeout":  # Zenoh's own, from this session or the daemon's; the daemon's refusals say why
            raise ZenohUnavailable(f"query {key}: no answer within {timeout_s:g} s (is the daemon running?)")
        raise QueryRefused(f"{key}: {said}")
    return result.payload.to_string()
