"""The planned path of the robot centre and the speed profile along it: the robot's ground truth.

A path is a chain of segments, each of which moves the robot centre at a constant ratio of forward
speed to turn rate. Every segment is parametrised by its *progress* u (m): the centre's distance for
a straight or an arc, the wheels' distance for a turn in place (|angle| * wheelbase / 2), so that one
speed profile (cruise speed, acceleration limit) drives all of them and a turn in place moves its
wheels no faster than a straight. Within a segment v = a_v * du/dt and w = a_w * du/dt with constant
a_v (+1 forward, -1 reverse, 0 turning in place) and a_w (rad/m), so the pose along it is exact.

Consecutive segments that move the same way (all forward or all reverse) share one trapezoidal
speed profile and are driven through without stopping, unless `stop_between` is set; a reversal or
a turn in place always starts from and ends at a stop.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Motion:
    """One planned segment, as it is driven: the signed heading change and forward/reverse sense."""

    kind: str  # "straight" | "arc" | "turn"
    length_m: float  # centre distance (>= 0) of a straight or arc; 0 for a turn in place
    angle_rad: float  # signed heading change (counter-clockwise positive); 0 for a straight
    reverse: bool = False


@dataclass(frozen=True)
class Segment:
    """A motion placed on the path: where it starts (pose and progress) and how it moves per metre of u."""

    u0_m: float
    u_len_m: float
    a_v: float  # forward speed per unit progress speed: +1, -1 or 0
    a_w_per_m: float  # turn rate per unit progress speed, rad/m
    x0_m: float
    y0_m: float
    theta0_rad: float

    def pose_at(self, u_m: float) -> tuple[float, float, float]:
        """Exact robot-centre pose (x, y, unwrapped theta) at global progress `u_m` inside this segment."""
        s = u_m - self.u0_m
        dtheta = self.a_w_per_m * s
        theta = self.theta0_rad + dtheta
        if self.a_w_per_m == 0.0:
            dist = self.a_v * s
            return self.x0_m + dist * math.cos(theta), self.y0_m + dist * math.sin(theta), theta
        if self.a_v == 0.0:
            return self.x0_m, self.y0_m, theta
        radius = self.a_v / self.a_w_per_m  # signed: positive when the centre of the turn is on the left
        return (self.x0_m + radius * (math.sin(theta) - math.sin(self.theta0_rad)),
                self.y0_m - radius * (math.cos(theta) - math.cos(self.theta0_rad)), theta)


def plan(motions: Sequence[Motion], start: tuple[float, float, float], wheelbase_m: float) -> list[Segment]:
    """Chain `motions` from the `start` pose (x, y, theta rad) into segments of global progress."""
    segments: list[Segment] = []
    u = 0.0
    x, y, theta = start
    for m in motions:
        if m.kind == "turn":
            u_len = abs(m.angle_rad) * wheelbase_m / 2
            a_v, a_w = 0.0, math.copysign(2.0 / wheelbase_m, m.angle_rad)
        else:
            u_len = m.length_m
            a_v = -1.0 if m.reverse else 1.0
            a_w = m.angle_rad / m.length_m if m.kind == "arc" and m.length_m > 0 else 0.0
        if u_len <= 0.0:
            continue
        seg = Segment(u, u_len, a_v, a_w, x, y, theta)
        segments.append(seg)
        u += u_len
        x, y, theta = seg.pose_at(u)
    return segments


@dataclass(frozen=True)
class _Ramp:
    """One trapezoidal (or triangular) speed profile over `u_len_m` of progress, from rest to rest."""

    t0_s: float
    u0_m: float
    u_len_m: float
    v_peak: float
    accel: float

    @property
    def t_accel_s(self) -> float:
        return self.v_peak / self.accel

    @property
    def t_cruise_s(self) -> float:
        return (self.u_len_m - self.v_peak * self.t_accel_s) / self.v_peak

    @property
    def duration_s(self) -> float:
        return 2 * self.t_accel_s + self.t_cruise_s

    def progress(self, t_s: float) -> float:
        """Progress (m, global) at time `t_s`, clamped to the ramp's start and end."""
        t = t_s - self.t0_s
        ta, tc = self.t_accel_s, self.t_cruise_s
        if t <= 0.0:
            return self.u0_m
        if t < ta:
            return self.u0_m + 0.5 * self.accel * t * t
        if t < ta + tc:
            return self.u0_m + 0.5 * self.v_peak * ta + self.v_peak * (t - ta)
        left = max(0.0, self.duration_s - t)
        return self.u0_m + self.u_len_m - 0.5 * self.accel * left * left


class SpeedProfile:
    """Progress u(t) along a planned path: rest for `hold_start_s`, the ramps, rest for `hold_end_s`."""

    def __init__(self, segments: Sequence[Segment], cruise_mps: float, accel_mps2: float, *,
                 stop_between: bool = False, hold_start_s: float = 0.0, hold_end_s: float = 0.0) -> None:
        self._ramps: list[_Ramp] = []
        t = hold_start_s
        for u0, u_len in _groups(segments, stop_between):
            v_peak = min(cruise_mps, math.sqrt(accel_mps2 * u_len))
            ramp = _Ramp(t, u0, u_len, v_peak, accel_mps2)
            self._ramps.append(ramp)
            t += ramp.duration_s
        self._starts = [r.t0_s for r in self._ramps]
        self.length_m = sum(s.u_len_m for s in segments)
        self.duration_s = t + hold_end_s

    def progress(self, t_s: float) -> float:
        """Global progress (m) at time `t_s`; 0 before the first ramp, the total length after the last."""
        i = bisect.bisect_right(self._starts, t_s) - 1
        if i < 0:
            return 0.0
        return self._ramps[i].progress(t_s)


def _groups(segments: Sequence[Segment], stop_between: bool) -> list[tuple[float, float]]:
    """(u0, length) of each stretch driven without stopping: same non-zero a_v, no turn in place."""
    groups: list[tuple[float, float]] = []
    previous: Segment | None = None
    for seg in segments:
        joins = (previous is not None and not stop_between and seg.a_v != 0.0 and seg.a_v == previous.a_v)
        if joins:
            u0, length = groups[-1]
            groups[-1] = (u0, length + seg.u_len_m)
        else:
            groups.append((seg.u0_m, seg.u_len_m))
        previous = seg
    return groups


def segment_index(segments: Sequence[Segment], u_m: float, hint: int = 0) -> int:
    """Index of the segment containing progress `u_m` (the last one at or beyond the end); `hint` speeds
    up the monotone scans of the simulation."""
    i = hint
    while i + 1 < len(segments) and u_m >= segments[i + 1].u0_m:
        i += 1
    while i > 0 and u_m < segments[i].u0_m:
        i -= 1
    return i
