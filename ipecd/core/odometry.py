"""Differential-drive odometry from cumulative 24-bit counts: deltas, gating, and arc integration.

The encoder nodes send cumulative counts, so the core only ever takes differences: modulo 2^24 as a
signed value, which makes counter wrap and any start count invisible and lets a lost frame cost
nothing (the next delta covers it). What a wheel's delta may not be trusted for, and why:

- first reading, or first after the NODE_RESTARTED bit rises: it only sets the baseline (no jump);
- encoder fault bit set: the counts are frozen or wrong; the wheel re-baselines when the bit clears;
- implausible: the distance exceeds `max_speed_mps` times the time since that wheel's last accepted
  reading (plus two counts of quantisation slack): rejected, counted, and the baseline moves to the
  new count, so one corrupt frame costs one sample of that wheel and nothing more.

An untrusted wheel's delta is None; each estimator decides what to do without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipecd.core.types import NODE_RESTARTED, TICKS_MODULUS, WHEEL_LEFT_FAULT, WHEEL_RIGHT_FAULT, WheelReading

_HALF = TICKS_MODULUS >> 1
_MASK = TICKS_MODULUS - 1
SMALL_TURN_RAD = 1e-6  # below this the exact arc formula loses precision: use second-order Runge-Kutta


def tick_delta(now: int, before: int) -> int:
    """Signed count difference modulo 2^24, in [-2^23, 2^23)."""
    return ((now - before + _HALF) & _MASK) - _HALF


def integrate_arc(x: float, y: float, theta: float, ds: float, dtheta: float) -> tuple[float, float, float]:
    """Advance a pose by a travelled distance `ds` (m) and heading change `dtheta` (rad) along a circular
    arc: exact for constant curvature, second-order (midpoint heading) near zero turn, as ros2's
    diff_drive_controller does. Returns the new (x, y, theta), theta not wrapped."""
    if abs(dtheta) < SMALL_TURN_RAD:
        mid = theta + 0.5 * dtheta
        return x + ds * math.cos(mid), y + ds * math.sin(mid), theta + dtheta
    r = ds / dtheta
    new_theta = theta + dtheta
    return (x + r * (math.sin(new_theta) - math.sin(theta)),
            y - r * (math.cos(new_theta) - math.cos(theta)), new_theta)


@dataclass
class EstimatorStats:
    """What the estimator refused or repaired; the daemon publishes these counters in its status."""

    rejected_deltas: int = 0  # wheel deltas above the plausibility gate
    rejected_joint: int = 0  # hitch angle jumps faster than the vehicles can turn
    wheel_faults: int = 0  # rising edges of a wheel's fault bit
    joint_faults: int = 0  # joint samples with the sensor fault bit
    restarts: int = 0  # rising edges of NODE_RESTARTED (any node)
    deferred_samples: int = 0  # samples without a robot reading: their motion arrives with the next one
    corrections: int = 0  # heading corrections applied (ipec-1994: threshold crossings; ipec: bump events)


class WheelOdometry:
    """One wheels node (robot or trailer): turns its readings into per-wheel distances (m) or None."""

    __slots__ = ("m_per_tick", "_max_speed_mps", "_slack_m", "_stats", "_base_l", "_base_r", "_t_l", "_t_r",
                 "_restarted", "_fault_l", "_fault_r")

    def __init__(self, wheel_radius_m: float, ticks_per_rev: int, max_speed_mps: float,
                 stats: EstimatorStats) -> None:
        self.m_per_tick = 2.0 * math.pi * wheel_radius_m / ticks_per_rev
        self._max_speed_mps = max_speed_mps
        self._slack_m = 2.0 * self.m_per_tick
        self._stats = stats
        self._base_l: int | None = None
        self._base_r: int | None = None
        self._t_l = self._t_r = 0.0
        self._restarted = False
        self._fault_l = self._fault_r = False

    def rebaseline(self) -> None:
        """Forget the baselines: the next reading of each wheel gives no delta (used after a gap the
        estimator has already bridged some other way, so the next delta would count twice)."""
        self._base_l = self._base_r = None

    def update(self, reading: WheelReading, t: float) -> tuple[float | None, float | None]:
        """(left, right) distances (m) since each wheel's last accepted reading; None = not trusted."""
        status = reading.status
        base_l, base_r = self._base_l, self._base_r
        if not status and not self._restarted and base_l is not None and base_r is not None \
                and not (self._fault_l or self._fault_r):
            # the common case, nothing to count: both wheels healthy and baselined, no restart
            left, right, m = reading.left_ticks, reading.right_ticks, self.m_per_tick
            fl = (((left - base_l + _HALF) & _MASK) - _HALF) * m
            fr = (((right - base_r + _HALF) & _MASK) - _HALF) * m
            ok_l = abs(fl) <= self._max_speed_mps * (t - self._t_l) + self._slack_m
            ok_r = abs(fr) <= self._max_speed_mps * (t - self._t_r) + self._slack_m
            if not (ok_l and ok_r):
                self._stats.rejected_deltas += (not ok_l) + (not ok_r)
            self._base_l, self._t_l, self._base_r, self._t_r = left, t, right, t
            return (fl if ok_l else None), (fr if ok_r else None)
        _, fault_l, fault_r = self._take_status(status)
        if fault_l:
            dl = self._base_l = None
        elif self._base_l is None:
            dl, self._base_l, self._t_l = None, reading.left_ticks, t
        else:
            dl = tick_delta(reading.left_ticks, self._base_l) * self.m_per_tick
            if abs(dl) > self._max_speed_mps * (t - self._t_l) + self._slack_m:
                self._stats.rejected_deltas += 1
                dl = None
            self._base_l, self._t_l = reading.left_ticks, t

        if fault_r:
            dr = self._base_r = None
        elif self._base_r is None:
            dr, self._base_r, self._t_r = None, reading.right_ticks, t
        else:
            dr = tick_delta(reading.right_ticks, self._base_r) * self.m_per_tick
            if abs(dr) > self._max_speed_mps * (t - self._t_r) + self._slack_m:
                self._stats.rejected_deltas += 1
                dr = None
            self._base_r, self._t_r = reading.right_ticks, t
        return dl, dr

    def hold(self, reading: WheelReading, t: float) -> None:
        """A reading whose delta waits for the next `update` (a sample the estimator defers): the
        baselines stay, so the next delta covers this sample too, but its status is taken now. A restart
        or a fault seen only in deferred samples would otherwise be missed, and a delta taken across it."""
        status = reading.status
        if not status and not self._restarted and self._base_l is not None and self._base_r is not None \
                and not (self._fault_l or self._fault_r):
            return  # the common case: nothing to take, the baselines carry over
        restart_rose, fault_l, fault_r = self._take_status(status)
        if fault_l:
            self._base_l = None
        if fault_r:
            self._base_r = None
        # the first reading after a restart: the deltas start here (the counts before it are gone). A wheel
        # without a baseline otherwise (its fault cleared, or the estimator dropped it) keeps none until the
        # next update, which then gives it none: a delta from here would cover less of the deferred span
        # than the robot's or the other wheel's, a turn or a lag that was not driven
        if restart_rose:
            if not fault_l:
                self._base_l, self._t_l = reading.left_ticks, t
            if not fault_r:
                self._base_r, self._t_r = reading.right_ticks, t

    def _take_status(self, status: int) -> tuple[bool, bool, bool]:
        """Count the rising edges of the restart and fault bits; a restart drops both baselines.
        Returns (the restart bit rose, the left fault bit, the right fault bit)."""
        restarted = bool(status & NODE_RESTARTED)
        rose = restarted and not self._restarted
        if rose:
            self._stats.restarts += 1
            self._base_l = self._base_r = None
        self._restarted = restarted
        fault_l = bool(status & WHEEL_LEFT_FAULT)
        fault_r = bool(status & WHEEL_RIGHT_FAULT)
        if fault_l and not self._fault_l:
            self._stats.wheel_faults += 1
        if fault_r and not self._fault_r:
            self._stats.wheel_faults += 1
        self._fault_l, self._fault_r = fault_l, fault_r
        return rose, fault_l, fault_r
