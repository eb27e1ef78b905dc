"""The last pose on disk, so that a restarted daemon can resume where it was (`resume: true`).

Written atomically: a temporary file in the same directory, fsync, rename over the old one, fsync of
the directory. A crash at any moment leaves either the old file or the new one, never a torn one
(and perhaps the temporary, which `remove_temporaries` takes away at the next start). The file's mode
follows the umask (0644 under 022; the units' UMask=0077 makes it 0600).

The file is a contract others may read: `{"version": 1, "pose": {...}, "identity": {"name": ...,
"channel": ...}}`, the pose an ipecd.pose message and the identity the daemon's `name` and
`can.channel` that wrote it (a file without it, from an older ipecd, is still read).
Fields are added, never removed; another `version` is refused.
"""

from __future__ import annotations

import json
import math
import os
import re
import secrets
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from ipecd.core.types import Pose2D
from ipecd.errors import IpecdError

FORMAT_VERSION = 1
_FLOAT_MAX = sys.float_info.max


class StateFileError(IpecdError):
    """The state file exists but cannot be read or does not hold a pose."""


class StateFileUnreadable(StateFileError):
    """The state file exists but reading it failed (EACCES, EIO, a directory): what it holds is not known."""


def default_path(configured: str | None, environ: Mapping[str, str] | None = None) -> Path | None:
    """`state_file` if set, else $STATE_DIRECTORY/pose.json under systemd (StateDirectory=), else None."""
    if configured:
        return Path(configured)
    env = os.environ if environ is None else environ
    state_dir = env.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(state_dir) / "pose.json" if state_dir else None


class Saved(NamedTuple):
    """What a state file holds: the pose message, and who wrote it (None: an older ipecd said not)."""

    message: dict[str, Any]
    identity: dict[str, Any] | None


def save(path: Path, message: dict[str, Any], identity: Mapping[str, Any] | None = None) -> None:
    """Save a pose message (ipecd.pose schema) atomically, with the identity of the daemon that saves it
    (`name`, `channel`: see `read`)."""
    payload: dict[str, Any] = {"version": FORMAT_VERSION, "pose": message}
    if identity is not None:
        payload["identity"] = dict(identity)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(payload, f, separators=(",", ":"), allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


# `.pose.json.` and 8 of these: the name tempfile.mkstemp gave, which an older ipecd left behind too
_TEMP_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789_"
_TEMP_TRIES = 100


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}." + "".join(secrets.choice(_TEMP_CHARS) for _ in range(8)))


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new file beside `path`, mode 0666 less the umask (mkstemp's is always 0600, which kept the
    file from the readers the contract is for)."""
    for _ in range(_TEMP_TRIES):
        tmp = _temporary_name(path)
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path} in {_TEMP_TRIES} tries")


def remove_temporaries(path: Path) -> int:
    """Remove the temporaries a save cut short (killed between create and rename) left beside `path`:
    only names of the exact pattern `save` uses. How many were removed; a directory that cannot be
    listed is none (the first save says what is wrong with it)."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[{_TEMP_CHARS}]{{8}}")
    try:
        leftovers = [p for p in path.parent.iterdir() if pattern.fullmatch(p.name) and p.is_file()]
    except OSError:
        return 0
    for p in leftovers:
        p.unlink(missing_ok=True)
    return len(leftovers)


def move_aside(path: Path, now: float) -> Path:
    """Move a state file that resume refused out of the way of the next save, to
    `<path>.refused-<UTC>` in its directory (os.replace: no copy, no other file system; `-2`, `-3`, ...
    after it should that name be taken); where it went. OSError if it cannot be moved: the caller must
    then not save into `path`, or the pose it holds is lost."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(now))
    target = path.with_name(f"{path.name}.refused-{stamp}")
    n = 1
    while target.exists() or target.is_symlink():
        n += 1
        target = path.with_name(f"{path.name}.refused-{stamp}-{n}")
    os.replace(path, target)
    return target


# what says when a pose was taken, not where: a parked robot's messages differ in these alone
WHEN_FIELDS = ("stamp", "seq")


def same_but_when(saved: Mapping[str, Any] | None, message: Mapping[str, Any]) -> bool:
    """Whether saving `message` over a file that holds `saved` would change nothing but WHEN_FIELDS: the
    pose, trailer, phi, covariance, stale nodes and the rest (the identity is the daemon's, the same)."""
    if saved is None:
        return False
    return saved is message or ({k: v for k, v in saved.items() if k not in WHEN_FIELDS} ==
                                {k: v for k, v in message.items() if k not in WHEN_FIELDS})


def load(path: Path) -> dict[str, Any] | None:
    """The saved pose message, or None if there is no file; StateFileError if it is unusable."""
    saved = read(path)
    return None if saved is None else saved.message


def read(path: Path) -> Saved | None:
    """The saved pose message and identity, or None if there is no file; StateFileUnreadable if reading
    it failed, StateFileError if it is unusable: not JSON (however broken: a RecursionError too), a
    `version` other than this one, no finite robot pose, a stamp that is neither a finite number nor
    null (null: a pose set before the first sample), an identity that is not an object."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileUnreadable(f"{path}: cannot read the saved pose: {exc.strerror}") from exc
    try:
        # bytes: json finds the encoding, and bytes that are no text are a ValueError; so is a number
        # that is not finite (NaN, Infinity, 1e999), which ipecd never writes
        payload = json.loads(raw, parse_constant=_no_constant, parse_float=_finite)
    except (ValueError, RecursionError) as exc:  # RecursionError: '[' nested deeper than the parser goes
        raise StateFileError(f"{path}: not a saved ipecd pose ({_short(exc)})") from exc
    version = payload.get("version") if isinstance(payload, dict) else None
    if isinstance(payload, dict) and "version" in payload and (version != FORMAT_VERSION or isinstance(version, bool)):
        raise StateFileError(f"{path}: a state file of version {version!r}, which this ipecd cannot read "
                             f"(it reads version {FORMAT_VERSION})")
    try:
        message = payload["pose"]
        robot_pose(message)
        _check_stamp(message.get("stamp"))
        identity = payload.get("identity")
        if identity is not None and not isinstance(identity, dict):
            raise TypeError(f"identity {identity!r} is not an object")
    except (ValueError, KeyError, TypeError, AttributeError, OverflowError) as exc:
        # OverflowError: an integer no float holds; AttributeError: a payload that is not an object
        raise StateFileError(f"{path}: not a saved ipecd pose ({_short(exc)})") from exc
    return Saved(message, identity)


def _check_stamp(stamp: Any) -> None:
    """A huge integer stamp crashed every start (OverflowError in the resume's "saved N s ago")."""
    if stamp is None:
        return
    # compared, not converted: an int beyond a float's range is no OverflowError here, and NaN fails both
    if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not -_FLOAT_MAX <= stamp <= _FLOAT_MAX:
        text = repr(stamp)
        raise ValueError(f"stamp {text if len(text) <= 24 else text[:24] + '...'} is not a finite number")


def _short(exc: BaseException) -> str:
    text = repr(exc)
    return text if len(text) <= 200 else text[:200] + "..."


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} in the saved pose (ipecd writes none)")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} in the saved pose is not a finite number")
    return value


def robot_pose(message: dict[str, Any]) -> Pose2D:
    """The robot pose of a saved message, checked finite."""
    r = message["robot"]
    pose = Pose2D(float(r["x"]), float(r["y"]), float(r["theta"]))
    if not all(math.isfinite(v) for v in pose):
        raise ValueError(f"non-finite pose {pose}")
    return pose
