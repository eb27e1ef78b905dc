"""The daemon's Zenoh side over its lifetime: opened off the loop, retried, watched, closed once.

A Zenoh session that cannot be opened (client mode without its router) must never hold the loop:
each attempt runs in a helper thread, ZENOH_RETRY_S apart, and the daemon estimates meanwhile. Once
open, the link is kept to the end (Zenoh reconnects by itself); who it reaches is looked at once a
second, because Zenoh says nothing when the last router or peer goes. The link itself (publishers,
queryables, liveliness) is ipecd.zenoh_io's.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from ipecd import hot_reload
from ipecd.config import Config
from ipecd.errors import IpecdError

log = logging.getLogger(__name__)

ZENOH_RETRY_S = 2.0


class ZenohKeeper:
    """`link` is None until a session is open and serving: then a zenoh_io.DaemonLink-like object
    (`link_factory(cfg)`, a Zenoh session and its DaemonLink by default). `latest_json` answers
    `<p>/state`; `set_pose` is the `<p>/set_pose` handler; `stopping` set, a session opened too late
    is closed at once."""

    def __init__(self, link_factory: Callable[[Config], Any] | None, latest_json: Callable[[], str | None],
                 set_pose: Callable[[Mapping[str, float]], Callable[[], str]], stopping: threading.Event) -> None:
        self._factory = link_factory or ZenohLink
        self._latest_json = latest_json
        self._set_pose = set_pose
        self._stopping = stopping
        self.link: Any = None
        self.error: str | None = None
        self.file_digest: str | None = None  # of the zenoh.config_file the open session read
        self.thread: threading.Thread | None = None
        self._next_attempt = 0.0
        self._reach: dict[str, int] | None = None  # routers and peers at the last look
        self._lost_at: float | None = None  # when the last router or peer went away

    def ensure(self, cfg: Config) -> None:
        """Open the Zenoh side in a helper thread, retrying; the loop never waits for it."""
        if self.link is not None or (self.thread is not None and self.thread.is_alive()):
            return
        if time.monotonic() < self._next_attempt:
            return
        self._next_attempt = time.monotonic() + ZENOH_RETRY_S
        self.thread = threading.Thread(target=self.open, args=(cfg,), name="ipecd-zenoh-open", daemon=True)
        self.thread.start()

    def open(self, cfg: Config) -> None:
        """One attempt, on the helper thread (in tests, on theirs)."""
        digest = hot_reload.file_digest(cfg.zenoh.config_file)  # the file each attempt reads anew
        try:
            link = self._factory(cfg)
        except IpecdError as exc:
            self._failed(exc)
            return
        try:
            link.serve_state(self._latest_json)
            link.serve_set_pose(self._set_pose)
            link.announce()  # `alive` after the queryables: a client that sees it finds them
        except IpecdError as exc:  # the session is open: closed here, or every retry would leave one more
            link.close()
            self._failed(exc)
            return
        self.error = None
        if self._stopping.is_set():
            link.close()
            return
        self.link, self.file_digest = link, digest

    def _failed(self, exc: IpecdError) -> None:
        if self.error != str(exc):
            log.warning("%s; retrying every %.0f s, estimating meanwhile", exc, ZENOH_RETRY_S)
        self.error = str(exc)

    def watch_reach(self, now: float) -> None:
        """Who the Zenoh session reaches, once a second: a router killed or a network gone is logged
        when the last router or peer goes, and again when one is back (Zenoh itself says nothing).
        Losing a router is a warning; the last peer leaving (a subscriber closed) is only a notice."""
        connections = getattr(self.link, "connections", None)
        if connections is None:
            return
        before, reach = self._reach or {"routers": 0, "peers": 0}, connections()
        self._reach = reach
        reached, reached_before = sum(reach.values()) > 0, sum(before.values()) > 0
        if reached_before and not reached:
            self._lost_at = now
            log.log(logging.WARNING if before["routers"] else logging.INFO,
                    "Zenoh: no router or peer reached any more (had %d router(s), %d peer(s)); estimating on, "
                    "poses go to nobody until one is back", before["routers"], before["peers"])
        elif reached and not reached_before:
            again = "" if self._lost_at is None else f" again after {now - self._lost_at:.1f} s"
            log.info("Zenoh: reaching %d router(s), %d peer(s)%s", reach["routers"], reach["peers"], again)

    def close(self) -> None:
        """At the stop: the open link closed (once: `link` is None from here on, even if closing fails)."""
        link, self.link = self.link, None
        if link is not None:
            link.close()

    def status(self) -> dict[str, Any]:
        """The status's `zenoh` object (docs/status.md)."""
        failures = getattr(self.link, "failures", None)  # the link is opened once and kept to the end
        return {"up": self.link is not None, "error": self.error,
                **(self._reach or {"routers": None, "peers": None}),
                **(failures() if failures is not None else {"put_failures": 0, "query_failures": 0})}


class ZenohLink:
    """zenoh_io.DaemonLink plus the session it lives on, closed together: the default link."""

    def __init__(self, cfg: Config) -> None:
        from ipecd import zenoh_io

        self._session = zenoh_io.open_session(cfg.zenoh)
        try:
            self._link = zenoh_io.DaemonLink(self._session, cfg.key_prefix)
        except IpecdError:
            self._session.close()
            raise
        self.put_pose = self._link.put_pose
        self.put_status = self._link.put_status
        self.serve_state = self._link.serve_state
        self.serve_set_pose = self._link.serve_set_pose
        self.announce = self._link.announce
        self.connections = self._link.connections
        self.failures = self._link.failures

    def close(self) -> None:
        self._link.close()
        self._session.close()
