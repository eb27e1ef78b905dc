"""How the daemon judges its own health: stale nodes, frame rates, latency, the poses' age, the state.

Pure bookkeeping with the time passed in, so the rules can be read (and tested) apart from the loop.
The states, as `<p>/status` reports them:
- `waiting`: the bus has never been open, or no node has answered yet;
- `degraded`: the bus was lost or its link is down, the controller is bus-off or error-passive,
  Zenoh is not up (poses are estimated but not published), or SYNCs of a second master came within
  sync.stale_after_s (its counters interleave with the daemon's, and samples lose answers);
- `stale`: the bus works but no answer of a node has been used for sync.stale_after_s;
- `ok`: otherwise.
The first that holds, in the order of `state()`: bus-off and a link down come before the nodes,
error-passive, Zenoh and a second master after them (an error-passive controller still carries
frames: a silent node says more).
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

# PoseAge: older than a socket's queue can hold at any SYNC rate, yet far below the 1.7e9 s an age
# comes to when a frame's stamp is on another clock (the demo's world time, a monotonic clock)
MAX_AGE_S = 3600.0


class StaleWatch:
    """A node is stale when its count (of answers used, or of frames heard) has not grown for
    `stale_after_s` while the bus works; a bus that is not working is its own state, and the timers
    start again when it is back. Until `armed` (a node's frame heard), none is stale: the daemon is
    still waiting for its nodes (its own state), and the timers start when the first is heard. Armed by
    frames heard, not by answers used: nodes heard but never usable are stale, not `ok`."""

    def __init__(self, nodes: Iterable[str]) -> None:
        self.nodes = tuple(nodes)
        self._seen: dict[str, tuple[int, float]] = {}  # node -> (frames counted, time the count last grew)

    def update(self, counts: Mapping[str, int], bus_working: bool, now: float, stale_after_s: float,
               armed: bool = True) -> list[str]:
        if not bus_working or not armed:
            self._seen.clear()
            return []
        stale = []
        for node in self.nodes:
            count = counts.get(node, 0)
            seen = self._seen.get(node)
            if seen is None or count != seen[0]:
                seen = self._seen[node] = (count, now)
            if now - seen[1] > stale_after_s:
                stale.append(node)
        return stale

    def still_stale(self, stale: Iterable[str], counts: Mapping[str, int]) -> list[str]:
        """Those of `stale` (the last update's) whose count has not grown since: a node whose answer
        went into a sample after the last update is not stale in that sample's pose."""
        return [node for node in stale if node in self._seen and counts.get(node, 0) == self._seen[node][0]]


def _in_ms(values: Iterable[float], max_too: bool = False) -> dict[str, Any]:
    """p50 and p99 (and the max) of durations in seconds, in milliseconds; None while there are none."""
    ordered = sorted(values)

    def pick(q: float) -> float | None:
        return 1000.0 * ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else None

    out = {"p50": pick(0.50), "p99": pick(0.99)}
    if max_too:
        out["max"] = pick(1.0)
    return {**out, "n": len(ordered)}


class Latency:
    """The last `window` frame -> publish processing times, as p50/p99 in milliseconds."""

    def __init__(self, window: int = 2048) -> None:
        self._values: deque[float] = deque(maxlen=window)

    def add(self, seconds: float) -> None:
        self._values.append(seconds)

    def as_dict(self) -> dict[str, Any]:
        return _in_ms(self._values)


class PoseAge:
    """How old the poses are when they leave: from the bus stamp of the frame that completed their
    sample (the kernel's receive stamp, on the wall clock) to the put. Unlike `Latency` it includes
    the time the frame waited in the socket's queue, so a daemon that cannot keep up with its bus
    shows here, and only here. `judge()` (at each status) looks at the poses put since its last call:
    behind when their median age exceeds `behind_s`, and until it is back under half of that (so that
    a daemon hovering at the limit does not flip every second); not behind when there were none (the
    state says why nothing came). An age outside [0, MAX_AGE_S) is not a queue but a stamp from
    another clock, or a clock stepped: it is not counted."""

    def __init__(self, behind_s: float, window: int = 2048) -> None:
        self.behind_s = behind_s
        self.behind = False
        self.median_s: float | None = None  # of the poses judged last
        self._values: deque[float] = deque(maxlen=window)
        self._since = 0  # poses put since the last judgment

    def add(self, seconds: float) -> None:
        if 0.0 <= seconds < MAX_AGE_S:
            self._values.append(seconds)
            self._since += 1

    def judge(self) -> bool:
        recent = sorted(itertools.islice(self._values, max(0, len(self._values) - self._since), None))
        self._since = 0
        self.median_s = recent[len(recent) // 2] if recent else None
        limit = 0.5 * self.behind_s if self.behind else self.behind_s
        self.behind = self.median_s is not None and self.median_s > limit
        return self.behind

    def as_dict(self) -> dict[str, Any]:
        return _in_ms(self._values, max_too=True)


class FrameRates:
    """Frames per second per identifier, over the interval between two updates at least `min_s` apart."""

    def __init__(self, now: float, min_s: float = 0.5) -> None:
        self._t0 = now
        self._base: dict[str, int] = {}
        self._min_s = min_s
        self.fps: dict[str, float] = {}

    def update(self, counts: Mapping[str, int], now: float) -> dict[str, float]:
        dt = now - self._t0
        if dt >= self._min_s:
            self.fps = {k: round((v - self._base.get(k, 0)) / dt, 2) for k, v in counts.items()}
            self._t0, self._base = now, dict(counts)
        return self.fps


def state(*, bus_open: bool, bus_ever_opened: bool, link_down: bool, controller: str, any_node_heard: bool,
          stale_nodes: list[str], zenoh_up: bool, second_master: bool) -> str:
    """The one-word state of the status message (see the module docstring)."""
    if not bus_open:
        return "degraded" if bus_ever_opened else "waiting"
    if link_down or controller == "bus-off":
        return "degraded"
    if not any_node_heard:
        return "waiting"
    if stale_nodes:
        return "stale"
    if controller == "error-passive" or not zenoh_up or second_master:
        return "degraded"
    return "ok"


def rejected_deltas(estimator_stats: Mapping[str, Any]) -> int | None:
    """The estimator's count of rejected wheel deltas, whatever its stats call it."""
    for name in ("rejected_deltas", "rejected"):
        value = estimator_stats.get(name)
        if isinstance(value, int):
            return value
        if isinstance(value, Mapping):
            return sum(v for v in value.values() if isinstance(v, int))
    return None
