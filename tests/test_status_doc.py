"""docs/status.md against the status messages of a running daemon (python-can `virtual` bus, a real
Zenoh subscriber): every field sent is in the doc's table with its type, every field there is sent."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import can
from daemon_support import Nodes, Subscriber
from test_daemon_loop import make_cfg, running

from ipecd.daemon import Daemon

DOC = Path(__file__).resolve().parent.parent / "docs" / "status.md"
# what a <placeholder> of the table stands for
PLACEHOLDERS = {"<id>": r"0x[0-9A-F]{3}|0x[0-9A-F]{8}", "<node>": r"robot|trailer|joint",
                "<kind>": r"wrong_dlc|unknown_id|rtr|extended|fd|reserved_bits"}  # error frames: never decoded
TYPES = {"integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
         "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
         "string": lambda v: isinstance(v, str), "boolean": lambda v: isinstance(v, bool),
         "list of strings": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)}


def documented() -> dict[str, tuple[re.Pattern[str], str]]:
    """field -> (the regex of the dotted paths it stands for, its type), from the doc's table."""
    rows = re.findall(r"^\| `([^`]+)` \| ([^|]+) \|", DOC.read_text(encoding="utf-8"), flags=re.MULTILINE)
    assert len(rows) > 50, "docs/status.md: the table was not found"
    out = {}
    for name, kind in rows:
        pattern = re.escape(name)
        for placeholder, alternatives in PLACEHOLDERS.items():
            pattern = pattern.replace(re.escape(placeholder), f"(?:{alternatives})")
        out[name] = (re.compile(pattern), kind.strip())
    return out


def leaves(message: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted path, value) of every field that is not itself an object."""
    out = []
    for key, value in message.items():
        path = f"{prefix}{key}"
        out.extend(leaves(value, path + ".") if isinstance(value, dict) else [(path, value)])
    return out


def type_ok(kind: str, value: Any) -> bool:
    base, nullable = kind.removesuffix(" or null"), kind.endswith(" or null")
    return (nullable and value is None) or TYPES[base](value)


def test_the_status_doc_lists_every_field_sent_with_its_type_and_nothing_else(zenoh_endpoint):
    fields = documented()
    assert set(TYPES) >= {kind.removesuffix(" or null") for _, kind in fields.values()}
    cfg = make_cfg("status-doc", zenoh_endpoint, estimator={"method": "ipec"})
    sub = Subscriber(zenoh_endpoint)
    try:
        with Nodes({"interface": "virtual", "channel": "status-doc"}), running(Daemon(cfg)), \
                can.Bus(interface="virtual", channel="status-doc") as stranger:
            assert sub.wait_for(lambda: any(s["fps"] for s in sub.statuses))
            stranger.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x00"))
            assert sub.wait_for(lambda: any(s["decode_errors"] for s in sub.statuses))
        assert sub.wait_for(lambda: sub.statuses[-1].get("final") is True)
    finally:
        sub.close()

    seen: set[str] = set()
    for message in sub.statuses:
        for path, value in leaves(message):
            matches = [name for name, (pattern, _) in fields.items() if pattern.fullmatch(path)]
            assert len(matches) == 1, f"status field {path} = {value!r}: in docs/status.md as {matches}"
            name = matches[0]
            assert type_ok(fields[name][1], value), f"status field {path} = {value!r} is not {fields[name][1]}"
            seen.add(name)
    assert set(fields) - seen == set(), "in docs/status.md but never sent"
    assert sub.statuses[-1]["decode_errors"] == {"unknown_id": 1} and sub.statuses[-1]["fps"]
