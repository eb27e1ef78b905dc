"""The configuration contract: every key declared once, with type, unit, default, bounds and meaning.

A file is read with `read_yaml` (YAML's safe loader, refusing a key given twice) and checked against
these frozen dataclasses. A file may give only some keys; the rest take their defaults. An unknown
key, a wrong type or a value out of bounds raises `ConfigError` naming the key's full path, the value
seen and what was expected.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import os
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ipecd.errors import ConfigError


def key(default: Any, doc: str, *, unit: str = "", gt: float | None = None, ge: float | None = None,
        le: float | None = None, choices: tuple[Any, ...] | None = None, pattern: str | None = None,
        can_id: bool = False) -> Any:
    """Declare one configuration key: its default, meaning, unit and bounds, in one place. `can_id`: an
    11-bit identifier, shown in hexadecimal (0x181) as CAN tools and the DBC write it."""
    meta = {"doc": doc, "unit": unit, "gt": gt, "ge": ge, "le": le, "choices": choices, "pattern": pattern,
            "can_id": can_id}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


# the first wait before ipecd.bus reopens a lost bus: can.reopen_max_s below it would not be the longest wait
FIRST_RETRY_S = 0.1


@dataclass(frozen=True)
class CanIds:
    sync: int = key(0x080, "SYNC frame identifier", ge=0, le=0x7FF, can_id=True)
    robot: int = key(0x181, "ROBOT_WHEELS frame identifier", ge=0, le=0x7FF, can_id=True)
    trailer: int = key(0x182, "TRAILER_WHEELS frame identifier", ge=0, le=0x7FF, can_id=True)
    joint: int = key(0x183, "JOINT_ANGLE frame identifier", ge=0, le=0x7FF, can_id=True)


@dataclass(frozen=True)
class Can:
    interface: str = key("socketcan", "python-can interface name (socketcan, virtual, udp_multicast, pcan, ...); "
                                       "another name stops the start")
    channel: str = key("vcan0", "python-can channel; `--iface` overrides. Not empty; for socketcan a Linux "
                                "interface name (1 to 15 bytes, no '/', ':' or whitespace), for udp_multicast an "
                                "IP multicast address (e.g. 239.74.163.2)")
    ids: CanIds = key(CanIds(), "11-bit identifiers of the four protocol v1 frames")
    reopen_max_s: float = key(5.0, "longest wait between attempts to reopen a lost bus; the first wait is "
                                   f"{FIRST_RETRY_S:g} s, doubling up to this", unit="s", ge=FIRST_RETRY_S, le=300)


@dataclass(frozen=True)
class Sync:
    produce: bool = key(True, "the daemon sends SYNC; false: follow another master's SYNC")
    rate_hz: float = key(100.0, "SYNC (sampling) rate", unit="Hz", gt=0, le=5000)
    timer: str = key("daemon", "who keeps the SYNC schedule when produce is true: the daemon's loop, or the kernel "
                               "(SocketCAN's broadcast manager sends the 256 counters in turn; socketcan only)",
                     choices=("daemon", "kernel"))
    stale_after_s: float = key(0.5, "a node none of whose answers is used this long makes the status `stale`; "
                               "at least 2 SYNC periods plus the answer window (answer_window_s in whole "
                               "periods, 3..100), the longest a healthy node goes between two used answers: one "
                               "answer lost, the next as late as the window takes (0.07 s at 100 Hz, 5 s at 1 Hz)",
                               unit="s", gt=0, le=60)
    answer_window_s: float = key(0.05, "how long a sample waits for late answers before it is used incomplete "
                                 "(a longer wait costs latency only for samples with a missing answer); "
                                 "3..100 SYNC periods whatever the value",
                                 unit="s", gt=0, le=2)


@dataclass(frozen=True)
class Vehicle:
    wheelbase_m: float = key(0.340, "distance between the two wheels' contact points", unit="m", gt=0, le=10)
    wheel_radius_m: float = key(0.075, "nominal wheel radius", unit="m", gt=0, le=2)
    ticks_per_rev: int = key(8000, "quadrature counts per wheel revolution", unit="counts", gt=0, le=10_000_000)


@dataclass(frozen=True)
class Hitch:
    offset_m: float = key(0.300, "hitch joint behind the robot centre, on its axis", unit="m", ge=0, le=10)
    link_length_m: float = key(0.500, "hitch joint to trailer axle centre", unit="m", gt=0, le=10)


@dataclass(frozen=True)
class Joint:
    bits: int = key(14, "significant low bits of angle_raw (absolute encoder resolution)", ge=1, le=16)
    zero: int = key(0, "angle_raw reading when robot and trailer are aligned; below 2^joint.bits", unit="counts",
                    ge=0, le=65535)
    direction: int = key(1, "+1 if angle_raw grows counter-clockwise (phi = theta_robot - theta_trailer), else -1",
                         choices=(1, -1))


@dataclass(frozen=True)
class Estimator:
    method: str = key("ipec", "estimation method", choices=("ipec", "ipec-1994", "dead-reckoning"))
    max_speed_mps: float = key(3.0, "plausibility gate: a wheel delta above this speed times dt is rejected",
                               unit="m/s", gt=0, le=100)


@dataclass(frozen=True)
class Zenoh:
    mode: str = key("peer", "Zenoh session mode", choices=("peer", "client", "router"))
    connect: list[str] = key([], "endpoints to connect to, e.g. tcp/192.0.2.1:7447")
    listen: list[str] = key([], "endpoints to listen on")
    multicast_scouting: bool = key(True, "discover peers by UDP multicast")
    config_file: str | None = key(None, "a full Zenoh JSON5 config file; the keys above that differ from "
                                        "their defaults are applied on top. A relative path is relative to the "
                                        "directory of the configuration file that gives it; ~ and $VARIABLE "
                                        "are not expanded (refused)")


@dataclass(frozen=True)
class Publish:
    rate_hz: float | None = key(None, "decimate poses to this rate; null: one per sample. One sample in N is "
                                      "published, N = sync.rate_hz / rate_hz rounded to the nearest whole number "
                                      "(at least 1), so the rate is sync.rate_hz / N: 60 at 100 Hz publishes 50; "
                                      "check-config prints it", unit="Hz", gt=0, le=5000)


@dataclass(frozen=True)
class Config:
    name: str = key("robot1", "robot name; the Zenoh key prefix is ipecd/<name>/", pattern=r"[A-Za-z0-9_\-]+")
    can: Can = key(Can(), "the CAN bus")
    sync: Sync = key(Sync(), "SYNC-driven sampling")
    robot: Vehicle = key(Vehicle(), "the towing robot's differential drive")
    trailer: Vehicle = key(Vehicle(), "the Smart Encoder Trailer's wheels")
    hitch: Hitch = key(Hitch(), "hitch geometry")
    joint: Joint = key(Joint(), "absolute hitch-angle encoder")
    estimator: Estimator = key(Estimator(), "pose estimation")
    zenoh: Zenoh = key(Zenoh(), "the Zenoh session poses are published on")
    publish: Publish = key(Publish(), "pose publishing")
    state_file: str | None = key(None, "where the last pose is saved; null: $STATE_DIRECTORY/pose.json under "
                                       "systemd, else nowhere. A relative path is relative to the directory of "
                                       "the configuration file that gives it; ~ and $VARIABLE are not expanded "
                                       "(refused: null for $STATE_DIRECTORY). A directory that does not exist is "
                                       "a warning (check-config, the daemon's start); the daemon makes it at "
                                       "its first save where it may")
    resume: bool = key(False, "start from the pose in state_file instead of the origin")
    state_save_interval_s: float = key(5.0, "how often the pose is saved", unit="s", gt=0, le=3600)

    @property
    def key_prefix(self) -> str:
        return f"ipecd/{self.name}"


_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list"}
_PLURALS = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


def _expected(tp: Any) -> str:
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_expected(a) for a in args) + " or null"
    if typing.get_origin(tp) is list:
        return f"a list of {_PLURALS.get(args[0], _expected(args[0]))}"
    return _TYPE_NAMES.get(tp, getattr(tp, "__name__", str(tp)))


def _number_hint(value: str, tp: Any) -> str:
    """How to write a number that YAML read as text. YAML 1.1 (PyYAML) takes an exponent only after a
    '.' and with a sign: 5e-2 is the string '5e-2', refused with no word of why. The way to write it
    is the one PyYAML itself writes, which it reads back as a number."""
    try:
        number = float(value)
    except ValueError:
        return ""
    if not math.isfinite(number) or tp is int and not number.is_integer():
        return ""
    written = yaml.safe_dump(int(number) if tp is int else number).split("\n")[0]
    if isinstance(yaml.safe_load(value), str):  # the digits themselves read as text
        return f" (YAML reads {value} as text: write {written})"
    return f" (it is text: write {written}, without quotes)"


def _coerce(path: str, value: Any, tp: Any) -> Any:
    """Check `value` against the annotated type `tp`; ints are accepted where floats are declared."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(path, value, inner)
    if origin is list:
        (inner,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{path}: {value!r} is not {_expected(tp)}{_list_hint(value, inner)}")
        return [_coerce(f"{path}[{i}]", v, inner) for i, v in enumerate(value)]
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float) and isinstance(value, bool) or not isinstance(value, tp):
        hint = _number_hint(value, tp) if tp in (int, float) and isinstance(value, str) else ""
        if tp is int and isinstance(value, float) and math.isfinite(value):
            hint = f" (write {int(value)}, without the '.')" if value.is_integer() else \
                " (it takes a whole number, without a fraction)"
        raise ConfigError(f"{path}: {value!r} is not {_expected(tp)}{hint}")
    return value


def _list_hint(value: Any, inner: Any) -> str:
    """How to write a list given as one item (`listen: tcp/0.0.0.0:7447`, or with commas) or as null,
    in YAML's flow style: plain where that reads back as the items, else as PyYAML writes it."""
    if value is None:
        return " (write [] for none)"
    if not isinstance(value, inner) or isinstance(value, bool) and inner is not bool:
        return ""
    items = [v.strip() for v in value.split(",") if v.strip()] if isinstance(value, str) else [value]
    plain = f"[{', '.join(map(str, items))}]"  # as the README writes them: PyYAML's writer quotes 'tcp/a:1'
    try:
        reads_back = yaml.safe_load(plain) == items
    except yaml.YAMLError:
        reads_back = False
    return f" (write it as a list: {plain if reads_back else yaml.safe_dump(items, default_flow_style=True).strip()})"


def _check_bounds(path: str, value: Any, meta: Mapping[str, Any]) -> None:
    if value is None:
        return
    if meta["choices"] is not None and value not in meta["choices"]:
        raise ConfigError(f"{path}: {value!r} is not one of {', '.join(map(repr, meta['choices']))}")
    if meta["pattern"] is not None and not re.fullmatch(meta["pattern"], value):
        raise ConfigError(f"{path}: {value!r} does not match {meta['pattern']}")
    for bound, ok, word in (("gt", lambda v, b: v > b, ">"), ("ge", lambda v, b: v >= b, ">="),
                            ("le", lambda v, b: v <= b, "<=")):
        b = meta[bound]
        if b is not None and not ok(value, b):
            raise ConfigError(f"{path}: {shown(value, meta)} is not {word} {shown(b, meta)}")


def build(cls: Any, data: Any, prefix: str = "") -> Any:
    """Check `data` against the declared dataclass `cls` (also used for scenario files); ConfigError names the key."""
    if data is None:
        data = {}
    where = prefix or "the configuration"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: {data!r} is not a mapping of keys")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        path = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(f"{path}: unknown key (expected one of: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        if name not in data:
            continue
        path = f"{prefix}.{name}" if prefix else name
        values[name] = _coerce(path, data[name], hints[name])
        _check_bounds(path, values[name], f.metadata)
    return cls(**values)


def _check_relations(cfg: Config) -> None:
    """Constraints between keys, which no single key's bounds can say."""
    if cfg.joint.zero >= 1 << cfg.joint.bits:
        raise ConfigError(f"joint.zero: {cfg.joint.zero} is not < 2^joint.bits = {1 << cfg.joint.bits}")
    from can.interfaces import VALID_INTERFACES  # python-can's own and its plugins' names

    if cfg.can.interface not in VALID_INTERFACES:
        raise ConfigError(f"can.interface: {cfg.can.interface!r} is not a python-can interface (one of "
                          f"{', '.join(sorted(VALID_INTERFACES))})")
    _check_channel(cfg.can)
    ids, defaults = dataclasses.asdict(cfg.can.ids), dataclasses.asdict(CanIds())
    seen: dict[int, str] = {}
    for name, value in ids.items():
        if value in seen:
            given, other = name, seen[value]
            if defaults[given] == value and defaults[other] != value:
                given, other = other, given  # name the key the file changed, not the one left at its default
            its = " (its default)" if defaults[other] == value else ""
            raise ConfigError(f"can.ids.{given}: {can_id_text(value)} is already used by can.ids.{other}{its}: "
                              f"give each frame an identifier of its own")
        seen[value] = name


def _check_channel(can: Can) -> None:
    """A channel the interface can never open is refused here rather than retried for ever at the start
    ("Name or service not known"); an empty socketcan channel would bind to every CAN interface at once.
    Other interfaces' channels are the vendors' formats, left to python-can."""
    ch = can.channel
    default = " (the default)" if ch == Can().channel else ""
    if not ch.strip():
        raise ConfigError(f"can.channel: {ch!r} is empty: name the bus with --iface CH or the key can.channel "
                          f"(for socketcan an empty name listens to every CAN interface at once)")
    if can.interface == "socketcan" and (len(ch.encode()) > 15 or ch in (".", "..")
                                         or any(c in "/:" or c.isspace() for c in ch)):
        # the kernel's dev_valid_name(): under IFNAMSIZ (16) bytes, no '/', ':' or space, not . or ..
        raise ConfigError(f"can.channel: {ch!r} is not a Linux network interface name, which can.interface "
                          f"'socketcan' needs (1 to 15 bytes, no '/', ':' or whitespace, not '.' or '..'): give "
                          f"one with --iface CH (e.g. --iface can0) or the key can.channel")
    if can.interface == "udp_multicast":
        try:
            multicast = ipaddress.ip_address(ch).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise ConfigError(f"can.channel: {ch!r}{default} is not an IP multicast address, which can.interface "
                              f"'udp_multicast' needs (224.0.0.0/4 or ff00::/8): give one with --iface ADDRESS "
                              f"(e.g. --iface 239.74.163.2) or the key can.channel")


def least_stale_after_s(sync: Sync) -> float:
    """The shortest sync.stale_after_s that a healthy node never trips. The count of a node's used
    answers grows as each arrives; an answer is used until the SYNC `window` periods after its own
    (the sampler's window). So a lost answer, then the next one as late as the window takes it, leave
    2 + window periods between two used answers; a shorter stale_after_s flips `stale` and `ok` with
    nothing wrong (every period at 1 Hz with 0.5 s)."""
    from ipecd.sampler import window_syncs  # the sampler's own rule for the window

    return (2 + window_syncs(sync.rate_hz, sync.answer_window_s)) / sync.rate_hz


def check_stale_after(sync: Sync) -> None:
    """sync.stale_after_s against the SYNC rate and the answer window (`least_stale_after_s`)."""
    from ipecd.sampler import window_syncs

    least = least_stale_after_s(sync)
    longest = next(f for f in dataclasses.fields(Sync) if f.name == "stale_after_s").metadata["le"]
    if least > longest + 1e-9:  # no value the key takes will do: the rate is what must change
        slowest = (2 + window_syncs(0.0, sync.answer_window_s)) / longest  # that slow, the window is its 3 SYNCs
        raise ConfigError(f"sync.rate_hz: {sync.rate_hz:g} is too low for any allowed sync.stale_after_s: a "
                          f"healthy node goes up to {least:.3g} s between two used answers at this rate (2 SYNC "
                          f"periods plus the answer window's {window_syncs(sync.rate_hz, sync.answer_window_s)}), "
                          f"and sync.stale_after_s is at most {longest:g} s; make sync.rate_hz at least "
                          f"{math.ceil(slowest * 1e4) / 1e4:g}")
    if sync.stale_after_s < least - 1e-9:
        window = window_syncs(sync.rate_hz, sync.answer_window_s)
        raise ConfigError(f"sync.stale_after_s: {sync.stale_after_s!r} is shorter than {least:.3g} s at "
                          f"sync.rate_hz {sync.rate_hz:g} (2 SYNC periods plus the answer window's {window}): a "
                          f"healthy node would go stale and back; make it at least {least:.3g}")


def check_for_daemon(cfg: Config) -> None:
    """What only the daemon needs of a configuration. The emulator, the demo and replay read the same
    file for its bus, IDs and geometry, on other interfaces too, and keep no SYNC schedule. The Zenoh
    configuration must be one Zenoh accepts (a missing `zenoh.config_file`, an endpoint it cannot
    parse): no retry would mend it. sync.stale_after_s must outlast what a healthy node takes between
    two used answers (`check_stale_after`)."""
    from ipecd import zenoh_io  # the daemon's only; zenoh_io imports this module

    zenoh_io.zenoh_config(cfg.zenoh)
    check_stale_after(cfg.sync)
    if cfg.sync.timer == "kernel" and not cfg.sync.produce:
        raise ConfigError("sync.timer: 'kernel' keeps the daemon's SYNC schedule, and sync.produce is false: a "
                          "daemon that follows another master's SYNC keeps none; set sync.timer: daemon (the default)")
    if cfg.sync.timer == "kernel" and cfg.can.interface != "socketcan":
        raise ConfigError(f"sync.timer: 'kernel' needs can.interface 'socketcan' (the kernel's CAN broadcast "
                          f"manager); {cfg.can.interface!r} has none: use 'daemon'")


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = data
    for i, p in enumerate(parents):
        child = node.get(p)
        if child is None:
            child = node[p] = {}
        elif not isinstance(child, dict):  # the file's mistake: an override must not paper over it
            raise ConfigError(f"{'.'.join(parents[:i + 1])}: {child!r} is not a mapping of keys")
        node = child
    node[last] = value


def from_mapping(data: Any, overrides: Mapping[str, Any] | None = None) -> Config:
    """Build a validated `Config` from parsed YAML; `overrides` maps dotted keys (CLI flags) to values."""
    data = dict(data) if isinstance(data, Mapping) else data
    if overrides and data is not None and not isinstance(data, Mapping):
        raise ConfigError(f"the configuration: {data!r} is not a mapping of keys")
    if overrides:
        data = _deep_copy(data or {})
        for dotted, value in overrides.items():
            if value is not None:
                _set_dotted(data, dotted, value)
    cfg = build(Config, data)
    if cfg.state_file == "":  # was taken as null: a cleared value is more likely a slip than the default meant
        raise ConfigError("state_file: '' names no file: write null for the default ($STATE_DIRECTORY/pose.json "
                          "under systemd, else nowhere), or a path")
    for dotted in PATH_KEYS:  # a file's were refused before they were made absolute (_relative_to)
        node: Any = cfg
        for part in dotted.split("."):
            node = getattr(node, part)
        check_unexpanded(dotted, node)
    _check_relations(cfg)
    return cfg


def _deep_copy(data: Any) -> Any:
    if isinstance(data, Mapping):
        return {k: _deep_copy(v) for k, v in data.items()}
    return data


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: Any, line: int, first: int) -> None:
        super().__init__(f"line {line}: duplicate key {key!r} (first at line {first})")


class _NoDuplicateKeys(yaml.constructor.SafeConstructor):
    """A safe loader's mappings, but a key given twice in one mapping is an error: plain YAML keeps the
    last, so a second `can:` block silently replaced the first one whole."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        first: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base`: overriding merged keys is its purpose
                continue
            key_value, line = self.construct_object(key_node, deep=True), key_node.start_mark.line + 1
            try:
                if key_value in first:
                    raise _DuplicateKey(key_value, line, first[key_value])
                first[key_value] = line
            except TypeError:  # unhashable: the safe loader's own error says so
                continue
        return super().construct_mapping(node, deep=deep)


class _StrictLoader(_NoDuplicateKeys, yaml.SafeLoader):
    """Pure Python: its errors quote the line, with a caret under the fault."""


# libyaml's parser where PyYAML has it: a tenth of the time (a SIGHUP's reload parses on the loop
# thread: ~5 ms of pure-Python YAML for the shipped config, ~0.5 ms with libyaml); its errors say
# where but not the line, so a file it refuses is read again by _StrictLoader for the message
_FastStrictLoader: type = (type("_FastStrictLoader", (_NoDuplicateKeys, yaml.CSafeLoader), {})
                           if yaml.__with_libyaml__ else _StrictLoader)


def read_yaml(path: str | Path, what: str = "configuration") -> Any:
    """Parse a YAML file a user writes (a configuration, a scenario): ConfigError names the file and
    why it is not read, e.g. `F: line 6: duplicate key 'can' (first at line 1)`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:  # a comment saved in Latin-1 (a degree sign) is enough
        raise ConfigError(f"{path}: not UTF-8 text: byte {exc.start} ({exc.object[exc.start:exc.end]!r}) "
                          f"{exc.reason}; save the file as UTF-8") from exc
    try:
        return yaml.load(text, Loader=_FastStrictLoader)  # noqa: S506 (a SafeLoader)
    except (yaml.YAMLError, RecursionError):
        pass  # said below, by the loader whose messages quote the line
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader)
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    except RecursionError:  # the parser recurses per level: '[' x 2000 is beyond Python's stack
        raise ConfigError(f"{path}: not read: nested too deeply (lists or mappings inside each other "
                          f"deeper than the YAML parser goes; ipecd's keys are at most 3 deep)") from None


# keys naming a file: written relative in a configuration file, they are relative to that file
PATH_KEYS = ("zenoh.config_file", "state_file")


def check_unexpanded(dotted: str, value: Any) -> None:
    """A path key's value is a path as written: no shell reads the file, so `~` and `$VARIABLE` are not
    expanded. `~/ipecd/pose.json` was taken as `<the file's directory>/~/ipecd/pose.json`, and
    `$STATE_DIRECTORY/pose.json` as a directory named `$STATE_DIRECTORY`; both are refused, saying what
    to write (null for the state file under systemd, which is $STATE_DIRECTORY/pose.json)."""
    if not isinstance(value, str) or not (value.startswith("~") or "$" in value):
        return
    what = "~" if value.startswith("~") else "$VARIABLE"
    if dotted == "state_file" and re.search(r"\$\{?STATE_DIRECTORY\b", value):
        instead = "write null, which under systemd is $STATE_DIRECTORY/pose.json, or the absolute path"
    else:
        example = os.path.expandvars(os.path.expanduser(value))
        instead = "write the absolute path" + (f" (here: {example})" if example != value and "$" not in example
                                               and "~" not in example[:1] else "")
        instead += ", or one relative to the configuration file's directory"
    raise ConfigError(f"{dotted}: {value!r}: paths are not expanded ({what} is taken as written): {instead}")


def _relative_to(base: Path, data: Any) -> Any:
    """The file's relative paths made absolute from its directory: the daemon runs in `/` under
    systemd, so against the working directory check-config's verdict depended on where it ran.
    `~` and `$VARIABLE` are refused first (check_unexpanded): the file's directory is no home."""
    for dotted in PATH_KEYS:
        *parents, last = dotted.split(".")
        node = data
        for p in parents:
            node = node.get(p) if isinstance(node, Mapping) else None
        value = node.get(last) if isinstance(node, dict) else None
        check_unexpanded(dotted, value)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            node[last] = str(base / value)
    return data


def warnings(cfg: Config) -> list[str]:
    """What is valid but likely not meant, for check-config to print and the daemon to log at start: a
    state_file whose directory does not exist (the daemon makes it at its first save, where it may: a
    typo goes unnoticed, and `resume: true` finds no pose there); a Zenoh session no one can find."""
    from ipecd import zenoh_io  # the daemon's and check-config's only (both have read the Zenoh keys so)

    found = []
    if zenoh_io.unfindable(zenoh_io.zenoh_config(cfg.zenoh)):
        found.append("zenoh: multicast scouting is off and the session has no endpoint to connect to and none it "
                     "listens on at a known port: no other Zenoh session can find this daemon, and its poses reach "
                     "no one; give zenoh.listen (e.g. [tcp/0.0.0.0:7447]) or zenoh.connect (a router's), or set "
                     "zenoh.multicast_scouting: true")
    if cfg.state_file:
        directory = Path(cfg.state_file).parent
        if not directory.is_dir():
            what = "is not a directory" if directory.exists() else "does not exist"
            found.append(f"state_file: {cfg.state_file}: the directory {directory} {what}: the daemon "
                         f"tries to make it at its first save, and resume finds no saved pose there; "
                         f"check the path, or make the directory")
    return found


def blame(message: str, path: str | Path | None, overrides: Mapping[str, Any],
           flags: Mapping[str, str]) -> str:
    """Where a refused value came from: a key given on the command line is not the file's fault
    (`name (from --name): ...`); a file's key refused because of a flag says the flag
    (`F (with --interface 'udp_multicast'): can.channel: ...`); anything else is the file's."""
    given = {k: v for k, v in overrides.items() if v is not None}
    lead, sep, rest = message.partition(": ")
    key = lead.partition("[")[0]  # zenoh.connect[0]: the list's key
    if sep and key in given:
        return f"{lead} (from {flags.get(key, 'the command line')}): {rest}"
    # a relation names its other keys dotted (can.interface), never the bare top-level words (name)
    mentioned = [k for k in given if "." in k and re.search(rf"(?<![\w.]){re.escape(k)}(?![\w.])", message)]
    with_flags = ", ".join(f"{flags.get(k, k + ' from the command line')} {given[k]!r}" for k in mentioned)
    where = f"{path} (with {with_flags})" if path is not None and mentioned else \
        f"with {with_flags}" if mentioned else path
    return message if where is None else f"{where}: {message}"


def load(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None, *,
         daemon: bool = False, flags: Mapping[str, str] | None = None) -> Config:
    """Load a configuration file (None: the built-in defaults), then apply `overrides`; `daemon`:
    also check what only the daemon needs (`check_for_daemon`). `flags` names the command-line option
    each override came from (dotted key -> `--iface`), for the error that refuses one."""
    data: Any = {} if path is None else read_yaml(path)
    try:
        if path is not None:
            data = _relative_to(Path(path).absolute().parent, data)
        cfg = from_mapping(data, overrides)
        if daemon:
            check_for_daemon(cfg)
        return cfg
    except ConfigError as exc:
        raise ConfigError(blame(str(exc), path, overrides or {}, flags or {})) from None


def decimation(cfg: Config) -> int:
    """N, for one sample in N published: publish.rate_hz as the nearest whole divisor of sync.rate_hz
    (the samples come at that rate and a pose is one sample's), never above it; 1 when null."""
    rate = cfg.publish.rate_hz
    return 1 if rate is None else max(1, round(cfg.sync.rate_hz / rate))


def to_mapping(cfg: Any) -> Any:
    """The effective configuration as plain data, for printing and for `check-config`."""
    return dataclasses.asdict(cfg)


def can_id_text(frame_id: int) -> str:
    """An 11-bit identifier as candump, the DBC and config/ipecd.yaml write it: 0x181."""
    return f"0x{frame_id:03X}"


def shown(value: Any, meta: Mapping[str, Any]) -> str:
    """A key's value as the documentation and the errors write it: a CAN identifier in hexadecimal."""
    return can_id_text(value) if meta["can_id"] and isinstance(value, int) else repr(value)


class CanId(int):
    """A `can_id` key's value in `to_yaml`: written 0x181, which YAML reads back as the number."""


class _YamlOut(yaml.SafeDumper):
    pass


_YamlOut.add_representer(CanId, lambda dumper, value: dumper.represent_scalar("tag:yaml.org,2002:int",
                                                                                can_id_text(value)))


def to_yaml(cfg: Any) -> str:
    """The effective configuration as YAML, for `check-config`: `to_mapping`'s, its CAN ids in hexadecimal."""
    return yaml.dump(_ids_in_hex(cfg, to_mapping(cfg)), Dumper=_YamlOut, sort_keys=False)


def _ids_in_hex(cfg: Any, data: dict[str, Any]) -> dict[str, Any]:
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            _ids_in_hex(value, data[f.name])
        elif f.metadata["can_id"]:
            data[f.name] = CanId(data[f.name])
    return data


def bounds(meta: Mapping[str, Any]) -> str:
    """A key's declared bounds in words, e.g. `> 0, <= 10` or `one of 1, -1`."""
    parts = [f"{word} {shown(meta[b], meta)}" for b, word in (("gt", ">"), ("ge", ">="), ("le", "<="))
             if meta[b] is not None]
    if meta["choices"] is not None:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    if meta["pattern"] is not None:
        parts.append(f"matches {meta['pattern']}")
    return ", ".join(parts)


def describe(cls: Any = Config, prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """Every key as (path, default as written, unit, bounds, doc): the contract's documentation, derived
    from the code."""
    rows = []
    defaults = cls()
    for f in dataclasses.fields(cls):
        path = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(defaults, f.name)
        if dataclasses.is_dataclass(value):
            rows.extend(describe(type(value), path))
        else:
            rows.append((path, shown(value, f.metadata), f.metadata["unit"], bounds(f.metadata), f.metadata["doc"]))
    return rows
