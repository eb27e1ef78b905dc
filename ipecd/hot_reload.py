"""What SIGHUP may change in a running daemon, and what needs a restart.

Safe: publish.rate_hz (decimation), sync.stale_after_s (the stale timer), state_save_interval_s.
Everything else would change the bus, the SYNC schedule, the geometry or the estimator under a
running estimate, so a changed value is named in a warning and left for a restart; so is a
`zenoh.config_file` whose content changed under the same name since the session opened (it read the
file then).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ipecd import config
from ipecd.config import Config
from ipecd.errors import ConfigError

SAFE_TO_RELOAD = ("publish.rate_hz", "sync.stale_after_s", "state_save_interval_s")


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        path = f"{prefix}.{k}" if prefix else k
        out.update(_flatten(v, path) if isinstance(v, Mapping) else {path: v})
    return out


def file_digest(path: str | None) -> str | None:
    """The SHA-256 of a file's bytes, to tell at a reload that its content changed; None for no file,
    or one that cannot be read (the reload's own check of it then says why)."""
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def changes(running: Config, new: Config, zenoh_file_digest: str | None = None) -> tuple[dict[str, Any], list[str]]:
    """(the safe changes as dotted key -> new value, the dotted keys that changed but need a restart).
    `zenoh_file_digest`: the `file_digest` of the zenoh.config_file the open session read (None: no session
    yet, and the next attempt reads the file anew, so nothing to tell); the same name with
    other bytes now is `zenoh.config_file (its content)` among those that need a restart."""
    old_keys, new_keys = _flatten(config.to_mapping(running)), _flatten(config.to_mapping(new))
    changed = [k for k in new_keys if new_keys[k] != old_keys.get(k)]
    safe = {k: new_keys[k] for k in changed if k in SAFE_TO_RELOAD}
    unsafe = [k for k in changed if k not in SAFE_TO_RELOAD]
    if ("zenoh.config_file" not in unsafe and zenoh_file_digest is not None
            and file_digest(new.zenoh.config_file) != zenoh_file_digest):
        unsafe.append("zenoh.config_file (its content)")
    return safe, unsafe


def apply(running: Config, safe: Mapping[str, Any]) -> Config:
    """The running configuration with the safe changes applied, validated again: the file's new
    sync.stale_after_s was checked against the file's rate, which is not applied before a restart."""
    data = config.to_mapping(running)
    for dotted, value in safe.items():
        *parents, last = dotted.split(".")
        node = data
        for p in parents:
            node = node[p]
        node[last] = value
    cfg = config.from_mapping(data)
    try:
        config.check_stale_after(cfg.sync)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; sync.rate_hz and sync.answer_window_s are the running ones until a "
                          f"restart") from None
    return cfg
