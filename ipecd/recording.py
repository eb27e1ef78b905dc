"""`ipecd emulate --record`: python-can's log writers, made to keep every frame the emulator sends.

python-can's `.db` writer (SqliteWriter, 4.4-4.6) writes from a thread of its own, about 500 frames
at a time, and its stop() lets that thread write one batch more and drops the rest of its queue: at
`--speed 0`, where the emulator queues frames far faster than the thread writes them, that was ~97 %
of a run. `SqliteLog` stops only once the queue is empty.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import can

DRAIN_POLL_S = 0.01  # how often stop() looks whether the .db writer's thread has taken every frame


class SqliteLog(can.SqliteWriter):
    """python-can's SqliteWriter whose stop() first waits for its thread to take every queued frame."""

    def stop(self) -> None:
        """The thread writes the batch it has taken before it ends, so an empty queue is a complete
        file; a thread that died (its own traceback told why) takes no more, and is not waited for."""
        while not self.buffer.empty() and self._writer_thread.is_alive():
            time.sleep(DRAIN_POLL_S)
        super().stop()


def open_log(path: str) -> Any:
    """The writer `can.Logger` picks by the suffix of `path`, a `SqliteLog` for `.db`."""
    if Path(path).suffix.lower() == ".db":
        return SqliteLog(path)
    return can.Logger(path)
