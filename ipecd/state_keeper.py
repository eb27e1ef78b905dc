"""The state file as the running daemon keeps it: what it resumes from, when it saves, what it refuses.

ipecd.state_file is the format (atomic writes, reading, checks); this is the daemon's policy over it,
apart from the loop so that it can be read on its own:
- a file resume refuses (another daemon's, another version's, a corrupt one) is moved to
  `<path>.refused-<UTC>` before the first save would overwrite the pose in it; one that cannot be
  moved, or cannot be read at all (EIO, EACCES, a directory: its content never judged), is never
  saved over, and `last_error` says why;
- each save runs on a thread of its own, so that an fsync on slow storage never delays a frame,
  and one that hangs is said once it is overdue (SAVE_OVERDUE_S) and never holds the exit;
- a pose counts as saved only after its save succeeded: a failed one is tried again at the next
  interval and at the stop; a pose the file holds but for its stamp and seq is not written again
  (a parked robot would otherwise write and fsync the same pose every interval, for ever).
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ipecd import state_file

log = logging.getLogger(__name__)

SAVE_STOP_WAIT_S = 2.0  # at the stop, the longest wait for the saves (the units' TimeoutStopSec is 5 s)
SAVE_OVERDUE_S = 2.0  # a save running longer is said and shown in the status's `state_file.overdue_s`


class StateKeeper:
    """The daemon's state file at `path` (None: no file, nothing saved); `identity` is the daemon's
    `name` and `can.channel`, saved with each pose so that another daemon's file is not resumed.
    The counters are written by the save threads and read by the status."""

    def __init__(self, path: Path | None, identity: Mapping[str, str]) -> None:
        self.path = path
        self.identity = dict(identity)
        self.saves = self.save_failures = 0
        self.last_error: str | None = None
        self._refused: str | None = None  # why nothing may be saved (a refused file that could not be moved)
        self._saved: dict[str, Any] | None = None  # what the file holds: set by a save that succeeded
        self._running: _Save | None = None

    def remove_temporaries(self) -> None:
        """A save killed between create and rename (SIGKILL, power cut) leaves its temporary: one per kill."""
        if self.path is not None:
            removed = state_file.remove_temporaries(self.path)
            if removed:
                log.info("state file %s: removed %d temporary file(s) left by saves cut short", self.path, removed)

    def resume(self) -> dict[str, Any] | None:
        """The pose message this daemon saved last, or None (the reason logged): no file, no pose in it
        yet, or a file refused."""
        if self.path is None:
            log.warning("resume: true but no state_file (and no $STATE_DIRECTORY): starting at the origin")
            return None
        try:
            found = state_file.read(self.path)
        except state_file.StateFileUnreadable as exc:  # its content never judged: neither moved nor saved over
            self._refused = self.last_error = f"not saved: {exc}; fix it and restart"
            log.error("resume: %s; starting at the origin, and saving nothing over it", exc)
            return None
        except state_file.StateFileError as exc:
            self._refuse(f"{exc}; starting at the origin")
            return None
        if found is None:
            log.info("resume: no saved pose at %s yet: starting at the origin", self.path)
            return None
        saved, identity = found
        if identity is not None:  # None: written by an ipecd that saved no identity, resumed as before
            differ = [f"{key} {identity.get(key)!r} (this daemon: {mine!r})" for key, mine in self.identity.items()
                      if identity.get(key) != mine]
            if differ:
                self._refuse(f"resume: {self.path} was saved by another daemon: {', '.join(differ)}; not "
                             f"resumed, starting at the origin (give each daemon its own state_file)")
                return None
        self._saved = saved
        return saved

    def _refuse(self, why: str) -> None:
        """A file resume refused is moved aside before the first save, which would overwrite the pose in
        it (another daemon's, another version's); one that cannot be moved is never saved over."""
        assert self.path is not None
        try:
            moved = state_file.move_aside(self.path, time.time())
        except OSError as exc:
            self._refused = self.last_error = (
                f"not saved: {self.path}, refused at the start, could not be moved aside ({exc.strerror}); move "
                f"it away and restart")
            log.error("%s; %s", why, self._refused)
            return
        log.error("%s; the file is moved to %s", why, moved)

    def save(self, msg: dict[str, Any] | None, wait: bool) -> None:
        """Save the pose message `msg`, on a thread of its own, unless the file holds it already but for
        its stamp and seq. `wait` (the stop): wait for a save still running, then for this one,
        SAVE_STOP_WAIT_S at most in all; one not done by then is logged and left (its thread never
        holds the exit). Not waiting: a save still running is left to run, and once overdue
        (SAVE_OVERDUE_S) it is said, once, and shown in the status."""
        deadline = time.monotonic() + SAVE_STOP_WAIT_S
        running = self._running
        if running is not None and not running.done():
            if not wait:
                self._say_overdue(running)
                return
            if not self._wait_for(running, deadline):
                return
        if self.path is None or msg is None or self._refused:
            return
        if state_file.same_but_when(self._saved, msg):
            return
        path = self.path
        self._running = _Save(lambda: self._save(path, msg))
        if wait:
            self._wait_for(self._running, deadline)

    def status(self, now: float) -> dict[str, Any]:
        """The status's `state_file` object (docs/status.md)."""
        return {"path": None if self.path is None else str(self.path), "saves": self.saves,
                "save_failures": self.save_failures, "last_error": self.last_error,
                "overdue_s": self._overdue_s(now)}

    def _wait_for(self, save: _Save, deadline: float) -> bool:
        done, _ = concurrent.futures.wait([save], timeout=max(0.0, deadline - time.monotonic()))
        if done:
            return True
        log.error("the save of the pose to %s has not finished after %s: not waited for, the stop goes on "
                  "(a disk or card that hangs in fsync?); a restart with resume: true would start from the "
                  "last pose saved", self.path, _running_for(save))
        return False

    def _say_overdue(self, save: _Save) -> None:
        if not save.overdue_said and self._overdue_s(time.monotonic()) is not None:
            save.overdue_said = True
            log.error("the save of the pose to %s has not finished after %s: no pose is saved until it does "
                      "(a disk or card that hangs in fsync?)", self.path, _running_for(save))

    def _overdue_s(self, now: float) -> float | None:
        """How long the save in progress has run, once longer than SAVE_OVERDUE_S; else None."""
        save = self._running
        if save is None or save.done():
            return None
        running_s = now - save.started
        return round(running_s, 1) if running_s > SAVE_OVERDUE_S else None

    def _save(self, path: Path, msg: dict[str, Any]) -> None:
        """One save, on its own thread; counted there, before the job ends, so that whoever waited
        for it sees the count. A failure is logged when its reason changes, and never raised (the
        shutdown waits for saves)."""
        try:
            state_file.save(path, msg, self.identity)
        except Exception as exc:  # OSError mostly (a full disk, a read-only directory); ValueError: a NaN
            error = exc.strerror if isinstance(exc, OSError) and exc.strerror else repr(exc)
            self.save_failures += 1
            if error != self.last_error:
                log.error("cannot save the pose to %s: %s (a restart with resume: true would start from the "
                          "last pose saved)", path, error)
            self.last_error = error
            return
        self._saved = msg  # before the job ends: whoever waited for it finds it saved
        self.saves += 1
        if self.last_error is not None:
            self.last_error = None
            log.info("state file %s: saved again", path)


class _Save(concurrent.futures.Future[None]):
    """One save of the pose, run on a daemon thread of its own: a save that hangs (an fsync stuck on a
    failing card) is left behind at the stop, where a pool's thread would be joined at the exit."""

    def __init__(self, job: Callable[[], None]) -> None:
        super().__init__()
        self.started = time.monotonic()
        self.overdue_said = False
        threading.Thread(target=self._run, args=(job,), name="ipecd-state", daemon=True).start()

    def _run(self, job: Callable[[], None]) -> None:
        self.set_running_or_notify_cancel()
        try:
            job()
        except BaseException as exc:  # _save raises nothing; whatever escapes is the waiter's to see
            self.set_exception(exc)
        else:
            self.set_result(None)


def _running_for(save: _Save) -> str:
    return f"{time.monotonic() - save.started:.1f} s"


def saved_when(stamp: Any) -> str:
    """How old a saved pose is, when its stamp is on the wall clock (SocketCAN's and udp_multicast's are)."""
    if isinstance(stamp, (int, float)) and 0.0 <= time.time() - stamp < 10 * 365 * 86400.0:
        return f"saved {time.time() - stamp:.0f} s ago"
    return f"stamp {stamp!r}"
