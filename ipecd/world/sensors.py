"""The sensors as the nodes latch them: quadrature counters on the wheels and the absolute hitch encoder.

Wheel diameters carry UMBmark's systematic errors (Borenstein & Feng): E_d = D_R / D_L with the
average diameter D kept, so D_L = 2 / (E_d + 1) * D and D_R = 2 / (1 / E_d + 1) * D. The counter
holds floor(continuous count) plus its initial value, modulo 2^24, forward counting up, exactly as a
24-bit hardware counter would.
"""

from __future__ import annotations

import math
import random

from ipecd.core.types import TICKS_MODULUS
from ipecd.world.bumps import BumpTrack


def wheel_diameters_m(wheel_radius_m: float, e_d: float) -> tuple[float, float]:
    """(left, right) true diameters for the diameter ratio E_d = D_R / D_L, average kept."""
    d = 2 * wheel_radius_m
    return 2 / (e_d + 1) * d, 2 / (1 / e_d + 1) * d


class WheelEncoder:
    """One wheel: its ground travel, the bumps under it and the counter its encoder node latches."""

    def __init__(self, diameter_m: float, ticks_per_rev: int, initial_count: int, bumps: BumpTrack,
                 rolled_m: float = 0.0) -> None:
        """`rolled_m`: what the wheel had rolled before (a lap that continues another), so the counter
        goes on from that lap's continuous count, its fraction of a count not lost."""
        self._counts_per_m = ticks_per_rev / (math.pi * diameter_m)
        self._initial = initial_count
        self.bumps = bumps
        self.travel_m = 0.0  # cumulative distance over the floor (and these bumps), whatever the direction
        self.signed_m = 0.0  # forward minus reverse ground distance
        self.rolled_m = rolled_m  # signed distance the tread has rolled: ground plus the extra over bumps

    def move(self, ground_m: float) -> None:
        """The wheel covers `ground_m` of floor (negative: backwards) in one stretch of one direction."""
        if ground_m == 0.0:
            return
        before = self.bumps.extra_at(self.travel_m)
        self.travel_m += abs(ground_m)
        extra = self.bumps.extra_at(self.travel_m) - before
        self.signed_m += ground_m
        self.rolled_m += ground_m + math.copysign(extra, ground_m)

    @property
    def count(self) -> int:
        """The latched counter: floor of the continuous count, from the initial value, modulo 2^24 (a
        1e-6 count tolerance, 6e-11 m, keeps float rounding of an exact whole count from losing a tick)."""
        return (self._initial + math.floor(self.rolled_m * self._counts_per_m + 1e-6)) % TICKS_MODULUS


class JointEncoder:
    """The absolute hitch encoder: phi = wrap(direction * (angle_raw - zero) * 2 pi / 2^bits) inverted,
    rounded to the nearest code (the code is centred on its angle), with optional Gaussian noise and a
    constant bias (an encoder mounted off the zero the estimator is given)."""

    def __init__(self, bits: int, zero: int, direction: int, noise_rad: float, rng: random.Random,
                 bias_rad: float = 0.0) -> None:
        self._codes = 1 << bits
        self._zero = zero
        self._direction = direction
        self._noise_rad = noise_rad
        self._rng = rng
        self._bias_rad = bias_rad

    def raw(self, phi_rad: float) -> int:
        phi_rad += self._bias_rad
        if self._noise_rad > 0.0:
            phi_rad += self._rng.gauss(0.0, self._noise_rad)
        code = round(phi_rad * self._codes / (2 * math.pi))
        return (self._zero + self._direction * code) % self._codes
