"""`ipecd emulate`'s output files: the `--record` log through python-can's writers, the `--truth` lines.

Whatever writing or closing one raises (a full disk: OSError; the `.db` writer: sqlite3.Error; a
format python-can cannot write here: ValueError, NotImplementedError) becomes one OutputWriteError
naming the option and the file, for `ipecd` to print as its one-line error.

python-can's `.db` writer (SqliteWriter, as in python-can 4.6.1) writes from a thread of its own, about 500 frames
at a time, and its stop() lets that thread write one batch more and drops the rest of its queue: at
`--speed 0`, where the emulator queues frames far faster than the thread writes them, that was ~97 %
of a run. `SqliteLog` stops only once the queue is empty, and keeps its thread's error for the run.
"""

from __future__ import annotations

import sqlite3
import time
from contextlib import suppress
from pathlib import Path
from typing import Any, Self

import can

from ipecd.errors import IpecdError

DRAIN_POLL_S = 0.01  # how often stop() looks whether the .db writer's thread has taken every frame
WRITE_ERRORS = (OSError, sqlite3.Error)


class OutputWriteError(IpecdError):
    """The --record log or the --truth file cannot be written (a full disk, a format python-can cannot
    write here): the output's fault, not the run's."""


class SqliteLog(can.SqliteWriter):
    """python-can's SqliteWriter whose stop() first waits for its thread to take every queued frame,
    and whose thread's error (a full disk, a file that is no database) is raised to the writing
    thread, by the next on_message_received or by stop(), instead of ending the thread in a traceback."""

    error: Exception | None = None

    def _db_writer_thread(self) -> None:
        try:
            super()._db_writer_thread()
        except Exception as exc:  # sqlite3.Error, OSError: handed to the run, the thread has no one to tell
            self.error = exc

    def on_message_received(self, msg: can.Message) -> None:
        if self.error is not None:
            raise self.error
        super().on_message_received(msg)

    def stop(self) -> None:
        """The thread writes the batch it has taken before it ends, so an empty queue is a complete file.
        (`buffer` and `_writer_thread` are python-can's own, as in 4.4 to 4.6: without them, a plain stop.)"""
        buffer, thread = getattr(self, "buffer", None), getattr(self, "_writer_thread", None)
        while buffer is not None and thread is not None and not buffer.empty() and thread.is_alive():
            time.sleep(DRAIN_POLL_S)
        super().stop()
        if self.error is not None:
            raise self.error


class _Output:
    """One output file, named in its errors by the option that asked for it. As a context manager it
    is closed at the end, quietly if it or the run has failed already: the first error is the one to tell."""

    def __init__(self, option: str, path: str) -> None:
        self.name = f"{option} {path}"
        self.failed = False

    def error(self, exc: Exception) -> OutputWriteError:
        self.failed = True
        said = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return OutputWriteError(f"{self.name}: cannot write: {said}")

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        self.failed = self.failed or exc is not None
        self.close()


class Recorder(_Output):
    """The `--record` log, a python-can Listener: the writer `can.Logger` picks by the suffix, a
    `SqliteLog` for `.db`."""

    def __init__(self, path: str) -> None:
        super().__init__("--record", path)
        try:
            self._writer: Any = SqliteLog(path) if Path(path).suffix.lower() == ".db" else can.Logger(path)
        except (*WRITE_ERRORS, ValueError, NotImplementedError) as exc:  # unknown suffix; .mf4 without asammdf
            raise self.error(exc) from exc

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._writer.on_message_received(msg)
        except WRITE_ERRORS as exc:
            raise self.error(exc) from exc

    def close(self) -> None:
        try:
            self._writer.stop()
        except WRITE_ERRORS as exc:
            file = getattr(self._writer, "file", None)  # BLF's stop fails before it closes its file
            if file is not None:
                with suppress(*WRITE_ERRORS):
                    file.close()
            if not self.failed:
                raise self.error(exc) from exc


class TruthFile(_Output):
    """The `--truth` file, one JSON line per sample."""

    def __init__(self, path: str) -> None:
        super().__init__("--truth", path)
        try:
            self._file = Path(path).open("w", encoding="utf-8")  # noqa: SIM115 (closed by close())
        except OSError as exc:
            raise self.error(exc) from exc

    def write(self, line: str) -> None:
        try:
            self._file.write(line + "\n")
        except OSError as exc:
            raise self.error(exc) from exc

    def close(self) -> None:
        try:
            self._file.close()  # what is still buffered can fail to write as well
        except OSError as exc:
            if not self.failed:
                raise self.error(exc) from exc
