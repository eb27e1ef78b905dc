"""sd_notify without a dependency: READY=1, WATCHDOG=1, STOPPING=1 and STATUS= over $NOTIFY_SOCKET.

Outside systemd (no NOTIFY_SOCKET) every call does nothing, so the daemon runs the same in a shell.
An address starting with '@' is an abstract socket. The watchdog interval is half of WATCHDOG_USEC,
as sd_watchdog_enabled(3) advises, and only if WATCHDOG_PID (when set) names this process.
"""

from __future__ import annotations

import errno
import os
import socket
from collections.abc import Mapping


class Notifier:
    """One datagram socket to systemd; a failed or would-block send is dropped (notification is best
    effort, and an AF_UNIX datagram queue holds only net.unix.max_dgram_qlen messages)."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # never block the caller (the real-time loop) on a reader that is behind: drop instead
            self._socket.setblocking(False)
        self.watchdog_interval_s = _watchdog_interval_s(env)
        self.last_error: OSError | None = None  # of the last send that failed

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, state: str) -> bool:
        """Send one notification ("READY=1", "STATUS=...", several joined by newlines); True if sent."""
        if self._socket is None:
            return False
        try:
            self._socket.sendto(state.encode("utf-8"), self._address)
        except OSError as exc:
            self.last_error = exc
            return False
        return True

    @property
    def congested(self) -> bool:
        """The last failed send found the manager's queue full (it drops, not refuses): worth a retry."""
        return self.last_error is not None and self.last_error.errno in (errno.EAGAIN, errno.ENOBUFS)

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog_ping(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def _watchdog_interval_s(env: Mapping[str, str]) -> float | None:
    """Half of WATCHDOG_USEC, or None when the watchdog is off or meant for another process."""
    try:
        usec = int(env.get("WATCHDOG_USEC", "0"))
        pid = int(env.get("WATCHDOG_PID", str(os.getpid())))
    except ValueError:
        return None
    if usec <= 0 or pid != os.getpid():
        return None
    return usec / 2e6
