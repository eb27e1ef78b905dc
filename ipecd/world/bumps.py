"""Bumps as in the paper's Table I: a wheel rolling over a bump turns more than it progresses.

A bump of height h under a wheel of radius R: the wheel first touches the bump's edge a horizontal
distance c = sqrt(2Rh - h^2) before it, its centre then rises linearly by h over that span and falls
back over the next one. Each half is a path of sqrt(c^2 + h^2) = sqrt(2Rh) for c of progress, so the
wheel rolls dD = 2 * (sqrt(2Rh) - sqrt(2Rh - h^2)) more than the ground it covers, spread evenly over
the horizontal span 2c. A 10 mm bump under a 75 mm wheel: dD = 2.6267 mm.

Bumps lie along one wheel's own travel (its cumulative distance over the floor, whatever the
direction), which is how the paper places them: "under the left wheel, every 0.5 m".
"""

from __future__ import annotations

import bisect
import math
import random
from collections.abc import Iterable
from dataclasses import dataclass


def extra_roll_m(wheel_radius_m: float, height_m: float) -> float:
    """dD: how much more a wheel of `wheel_radius_m` rolls than it progresses over a bump of `height_m`."""
    two_rh = 2 * wheel_radius_m * height_m
    return 2 * (math.sqrt(two_rh) - math.sqrt(two_rh - height_m * height_m))


def half_span_m(wheel_radius_m: float, height_m: float) -> float:
    """c: the horizontal distance over which the wheel centre rises (and then falls) on a bump."""
    return math.sqrt(2 * wheel_radius_m * height_m - height_m * height_m)


def table1(wheel_radius_m: float, wheelbase_m: float, height_m: float,
           distance_m: float = 10.0) -> tuple[float, float, float]:
    """The paper's Table I: (dD m, heading error rad, lateral error after `distance_m` m)."""
    d_d = extra_roll_m(wheel_radius_m, height_m)
    dtheta = d_d / wheelbase_m
    return d_d, dtheta, distance_m * math.sin(dtheta)


@dataclass(frozen=True)
class Bump:
    start_m: float  # wheel travel at which the wheel begins to climb
    height_m: float


def periodic(every_m: float, start_m: float, count: int | None, end_m: float, height_m: float,
             jitter_m: float, rng: random.Random) -> list[Bump]:
    """Bumps every `every_m` from `start_m`, at most `count` and not beyond `end_m`, each moved by a
    uniform random offset of at most `jitter_m` (so that repeated runs differ)."""
    bumps = []
    i = 0
    while count is None or i < count:
        at = start_m + i * every_m
        if at > end_m:
            break
        if jitter_m > 0:
            at = max(0.0, at + rng.uniform(-jitter_m, jitter_m))
        bumps.append(Bump(at, height_m))
        i += 1
    return bumps


def poisson(per_m: float, start_m: float, count: int | None, end_m: float, height_min_m: float,
            height_max_m: float, rng: random.Random) -> list[Bump]:
    """Bumps at random, on average `per_m` per metre of travel, heights uniform in [min, max]."""
    bumps: list[Bump] = []
    at = start_m
    while count is None or len(bumps) < count:
        at += rng.expovariate(per_m)
        if at > end_m:
            break
        bumps.append(Bump(at, rng.uniform(height_min_m, height_max_m)))
    return bumps


class BumpTrack:
    """The bumps under one wheel: the extra roll accumulated up to any travel, in O(log n)."""

    def __init__(self, bumps: Iterable[Bump], wheel_radius_m: float) -> None:
        ordered = sorted(bumps, key=lambda b: b.start_m)
        self.bumps = ordered
        self._starts = [b.start_m for b in ordered]
        self._spans = [2 * half_span_m(wheel_radius_m, b.height_m) for b in ordered]
        self._extras = [extra_roll_m(wheel_radius_m, b.height_m) for b in ordered]
        self._before = [0.0]  # _before[k]: total extra of the first k bumps
        for e in self._extras:
            self._before.append(self._before[-1] + e)
        self._longest_span = max(self._spans, default=0.0)

    def extra_at(self, travel_m: float) -> float:
        """Total extra roll (m) the wheel has made when it has travelled `travel_m` over the floor."""
        k = bisect.bisect_right(self._starts, travel_m)
        total = self._before[k]
        j = k - 1
        while j >= 0 and self._starts[j] > travel_m - self._longest_span:
            into = travel_m - self._starts[j]
            span = self._spans[j]
            if into < span:
                total -= self._extras[j] * (1.0 - into / span)
            j -= 1
        return total
