"""`ipecd replay LOG`: the daemon's pipeline over a recorded CAN log, as fast as it goes.

The same `ipecd.pipeline.Pipeline` the daemon runs, fed the log's frames in order with their recorded
timestamps, so a log recorded next to a live run gives that run's poses, every sample's: the daemon's
`publish.rate_hz` decimation and its watch of silent nodes are not replayed, so no pose has a
`decimation` or a `stale` key. The SYNC frames in the log open the samples whatever `sync.produce`
says (a recording holds the SYNCs whoever sent them).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import IO, Any

from ipecd import candump_log, config
from ipecd.cli import common
from ipecd.errors import IpecdError

PROGRESS_INTERVAL_S = 0.25


class LogReadError(IpecdError):
    """The log cannot be opened or a record in it cannot be parsed."""


class PoseWriteError(IpecdError):
    """The poses cannot be written (a full disk, an output gone away): the output's fault, not the log's."""


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "replay", help="run the estimator over a recorded CAN log, one pose JSON per line",
        description="Feed a recorded CAN log (candump -L .log, .asc, .blf, .trc, .csv, ...: any format "
        "python-can's LogReader reads) through the daemon's pipeline as fast as possible and write one "
        "pose JSON object per sample (the ipecd/<name>/pose schema; every sample's, so publish.rate_hz and "
        "the live watch of silent nodes do not apply: no pose has a decimation or a stale key). The log's SYNC "
        "frames open the samples, whatever sync.produce says. A summary goes to stderr. Exit status: 0; 1 when the log "
        "gave no sample (no frame, or no SYNC frame); 2 on an error.",
        epilog="Example: candump -L can0 > run.log; ipecd replay run.log --output poses.jsonl. "
        "From a pipe: candump -L can0 | ipecd replay -")
    parser.add_argument("log", metavar="LOG", help="the recorded CAN log; - reads candump -L text from standard input")
    common.add_config_option(parser)
    parser.add_argument("--estimator", choices=common.METHODS, default=common.UNSET,
                        help="estimation method (overrides estimator.method)")
    parser.add_argument("--output", metavar="FILE.jsonl", help="write the poses here (default: stdout)")
    return parser


class Log:
    """The frames of a log: a candump `.log` (or `-`, standard input) through ipecd.candump_log (~3x
    faster than python-can's reader), any other format through `can.LogReader`, whose readers raise
    what their parsers raise (struct.error, zlib.error, BLFParseError, ...): each becomes a
    LogReadError. The log is opened here, before any output is, so a log that cannot be read leaves
    the output as it was."""

    def __init__(self, path: str) -> None:
        import can

        self._reader: Any = None
        self._file: Any = None  # the candump log's, closed even if replay never began to read it
        if path == "-":
            self.frames: Any = candump_log.read(sys.stdin.buffer, "standard input")
            return
        file = Path(path)
        if not file.exists():
            raise LogReadError(f"{path}: no such log file")
        if file.is_dir():
            raise LogReadError(f"{path}: is a directory, not a log file")
        suffixes = [s.lower() for s in file.suffixes[-2:]]
        try:
            if suffixes[-1:] == [".log"]:  # a file, or a named pipe
                self._file = open(path, "rb")  # noqa: SIM115 (closed by close)
                self.frames = candump_log.read(self._file, path)
                return
        except OSError as exc:
            raise LogReadError(f"{path}: cannot read: {exc.strerror or repr(exc)}") from exc
        if not file.is_file():
            raise LogReadError(f"{path}: not a regular file; to read a pipe, give - and candump -L text on "
                               "standard input")
        # .asc stamps are kept on the recording's clock (its `date` line), as every other format's
        # are, not made relative to the first frame (python-can's default for .asc)
        options = {"relative_timestamp": False} if ".asc" in suffixes else {}
        try:
            self._reader = can.LogReader(path, **options)
        except Exception as exc:  # python-can's format readers: no common error type
            raise LogReadError(f"{path}: cannot read as a CAN log: {exc!r}") from exc
        self.frames = _records(self._reader, path)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.stop()
        else:
            self.frames.close()
            if self._file is not None:
                self._file.close()


def _records(reader: Any, path: str) -> Any:
    """The reader's frames; what its parser raises on a bad record, as a LogReadError, and so is a
    time stamp that is no finite number (python-can's text readers take "nan"). (Only the reader's
    own errors arrive here: the consumer's never enter the generator.)"""
    try:
        for number, msg in enumerate(reader, 1):
            if not math.isfinite(msg.timestamp):
                raise LogReadError(f"{path}: frame {number} has the time stamp {msg.timestamp!r}")
            yield msg
    except LogReadError:
        raise
    except Exception as exc:
        raise LogReadError(f"{path}: {exc!r}") from exc


class _Progress:
    """A one-line counter on a terminal's stderr; silent otherwise."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        self.enabled = stream.isatty()
        self._next = time.monotonic() + PROGRESS_INTERVAL_S
        self._t0 = time.monotonic()

    def tick(self, frames: int, poses: int) -> None:
        if not self.enabled or time.monotonic() < self._next:
            return
        self._next = time.monotonic() + PROGRESS_INTERVAL_S
        rate = frames / max(time.monotonic() - self._t0, 1e-9)
        self.stream.write(f"\rreplay: {frames} frames, {poses} poses ({rate:,.0f} frames/s)")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\r\033[K")


def replay(reader: Any, pipeline: Any, out: IO[str], progress: _Progress | None = None) -> tuple[int, int]:
    """Feed every frame of `reader` through `pipeline`, writing pose lines to `out`: (frames, poses).
    A bad record is a LogReadError, a failed write a PoseWriteError: each says whose fault it is."""
    from ipecd.pose import dumps, estimate_message

    def write(estimates: list[Any]) -> int:
        try:  # not a context manager: this runs once a sample, and one costs ~2.7 µs
            for est in estimates:
                out.write(dumps(estimate_message(est)) + "\n")
        except BrokenPipeError:  # the output's reader went away (`| head`): cli.main ends quietly
            raise
        except OSError as exc:
            raise _write_error(out, exc) from exc
        return len(estimates)

    frames = poses = 0
    next_tick = 128
    on_frame = pipeline.on_frame
    try:
        for msg in reader:  # three frames in four complete nothing: the per-frame path is this short
            frames += 1
            estimates = on_frame(msg)
            if estimates:
                poses += write(estimates)
                if progress is not None and poses >= next_tick:
                    next_tick = poses + 128
                    progress.tick(frames, poses)
    except BrokenPipeError:
        raise
    except (OSError, candump_log.CandumpFormatError, LogReadError) as exc:  # the reader's (writes raise the above)
        poses += write(pipeline.flush())
        said = str(exc) if isinstance(exc, IpecdError) else exc.strerror or repr(exc)
        where = "the log's first record" if frames == 0 else f"the log record after frame {frames}"
        written = "no pose was written" if poses == 0 else \
            f"the {poses} poses before it were written" if poses > 1 else "the 1 pose before it was written"
        raise LogReadError(f"{where}: {said} ({written})") from exc
    poses += write(pipeline.flush())
    return frames, poses


def _write_error(out: IO[str], exc: OSError) -> PoseWriteError:
    name = "stdout" if out is sys.stdout else f"--output {getattr(out, 'name', '?')}"
    return PoseWriteError(f"{name}: cannot write the poses: {exc.strerror or repr(exc)}")


def _finish(out: IO[str]) -> None:
    """Flush the output (and close a file): what is still buffered can fail to write as well."""
    try:
        if out is sys.stdout:
            out.flush()
        else:
            out.close()
    except BrokenPipeError:
        raise
    except OSError as exc:
        raise _write_error(out, exc) from exc


def summary(counters: dict[str, Any], frames: int, poses: int, seconds: float) -> str:
    s = counters["sampler"]
    rejected = sum(counters["decode_errors"].values())
    kinds = ", ".join(f"{k} {v}" for k, v in counters["decode_errors"].items())
    est = counters["estimator"]
    lines = [
        f"replay: {frames} frames in {seconds:.2f} s ({frames / max(seconds, 1e-9):,.0f} frames/s)",
        f"  samples {s['samples']} ({s['complete']} complete), poses {poses}, counter gaps {s['counter_gaps']}",
        f"  incomplete: robot {s['incomplete']['robot']}, trailer {s['incomplete']['trailer']}, "
        f"joint {s['incomplete']['joint']}; duplicates {s['duplicates']}, late {s['late']}, orphans {s['orphans']}",
        f"  rejected frames {rejected}" + (f" ({kinds})" if kinds else "")
        + f", error frames {counters['bus']['error_frames']}",
        f"  estimator: rejected deltas {est.get('rejected_deltas', 0)}, rejected joint {est.get('rejected_joint', 0)}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ipecd.core import make_estimator
    from ipecd.pipeline import Pipeline

    cfg = common.load_config(args)
    pipeline = Pipeline.from_config(cfg, make_estimator(cfg), own_sync=False)
    if args.output and args.log != "-" and Path(args.output).exists() and Path(args.log).exists() \
            and os.path.samefile(args.log, args.output):
        raise LogReadError(f"--output {args.output} is the log itself: writing the poses would destroy it")
    log = Log(args.log)
    t0 = time.monotonic()
    try:
        if args.output:
            try:
                out: IO[str] = open(args.output, "w", encoding="utf-8")  # noqa: SIM115 (closed below)
            except OSError as exc:
                raise PoseWriteError(f"--output {args.output}: cannot write: {exc.strerror}") from exc
        else:
            out = sys.stdout
        progress = _Progress(sys.stderr)
        try:
            frames, poses = replay(log.frames, pipeline, out, progress)
        finally:
            progress.done()
            _finish(out)
    finally:
        log.close()
    counters = pipeline.counters()
    print(summary(counters, frames, poses, time.monotonic() - t0), file=sys.stderr)
    if counters["sampler"]["samples"] == 0:
        said = "the log holds no frame" if frames == 0 else \
            f"none of its {frames} frames is a SYNC (can.ids.sync {config.can_id_text(cfg.can.ids.sync)}): " \
            "SYNCs open the samples"
        print(f"replay: no sample: {said}", file=sys.stderr)
        return 1
    return 0
