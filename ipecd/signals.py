"""Signals answered on an ordinary thread, never inside the interrupted code.

A Python signal handler runs in the main thread between two of its bytecodes, and that can be inside
`threading.Event.wait` with the event's lock held (its `with self._cond:` calls Python functions, and
each call is a point where a pending signal is handled). `Event.set` in the handler then waits for
that lock forever: `ipecd emulate --sync` hung so on SIGTERM in CI, and so could the daemon waiting for
its bus or after a failed pass of its loop. Here the handler only writes the signal's number to a
pipe, which takes no lock; one thread reads the pipe and runs the action, where taking a lock is safe.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)

_actions: dict[int, Callable[[], None]] = {}
_pipe_w: int | None = None


def handle(actions: Mapping[signal.Signals, Callable[[], None]]) -> None:
    """Run each action on the dispatch thread when its signal arrives (from the main thread only, as
    `signal.signal`). Calling again replaces the actions of those signals."""
    global _pipe_w
    if _pipe_w is None:
        read_fd, _pipe_w = os.pipe()
        os.set_blocking(_pipe_w, False)  # a handler must never block: a full pipe already has a wake-up
        threading.Thread(target=_dispatch, args=(read_fd,), name="ipecd-signals", daemon=True).start()
    for signum, action in actions.items():
        _actions[signum] = action
        signal.signal(signum, _deliver)


def _deliver(signum: int, _frame: object) -> None:
    assert _pipe_w is not None
    try:
        os.write(_pipe_w, bytes([signum]))
    except BlockingIOError:
        pass  # 64 KiB of signals not yet dispatched: this one adds nothing


def _dispatch(read_fd: int) -> None:
    while True:
        for signum in os.read(read_fd, 64):
            try:
                _actions[signum]()
            except Exception:  # an action's bug must not end the answering of signals
                log.exception("the action for %s failed", signal.Signals(signum).name)
