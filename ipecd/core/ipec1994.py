"""`ipec-1994`: Internal Position Error Correction as the paper writes it (Borenstein, IROS '94, 3.2-3.4).

Robot and trailer each dead-reckon on their own wheels. At every sample with a hitch angle, the
direction from the dead-reckoned trailer axle centre T to the dead-reckoned robot centre R gives the
*expected* trailer heading psi (the link is rigid with the trailer: R - T = L e(psi) + d e(psi + phi),
so psi = direction(R - T) - atan2(d sin phi, L + d cos phi); the robot's own heading does not enter),
and psi + phi the expected robot heading. Each vehicle whose dead-reckoned heading differs from its
expectation by more than the absolute encoder's resolution 2*pi/2^bits is corrected to it (the
growth-rate concept: a bump makes a fast heading error, while the positions psi is computed from
drift only slowly).

The two axles are "kinematically related ... so that the dead-reckoning information from one axle
could be used to compute the position of the other" (the paper's introduction): after the
corrections the trailer axle is moved along the line R - T to the distance |L e(psi) + d e(psi + phi)|
the rigid link gives (psi unchanged), so an along-track difference between the two odometers never
accumulates into psi. The robot keeps its dead-reckoned position (IPEC sees no translational error).

Section 3.4's composite translational correction: a heading correction caused by one wheel's bump
means that wheel also over-counted the distance by b*|correction|, so the vehicle's centre went
b*|correction|/2 less far than dead-reckoned; `composite=True` moves the robot back by that along its
heading, and the link is then held from the moved centre (so psi moves a little). The trailer's own
correction of that kind is not made: the link would undo it. docs/estimator.md has the measured
effect; systematic heading errors trigger it too, wrongly.

A sample without the robot reading advances nothing (the next deltas of both vehicles cover it); a
sample in which either vehicle did not advance (frame lost, neither wheel trusted) corrects nothing
and does not re-place the trailer: psi would compare poses of different times. Nor does a sample
whose centre distance |L e(psi) + d e(psi + phi)| is under 0.2 L (only a hitch offset d > 0.8 L,
jackknifed, gets there): psi would amplify the position errors more than 5-fold.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ipecd.core.base import EstimatorBase
from ipecd.core.geometry import trailer_from_robot, wrap_angle
from ipecd.core.odometry import integrate_arc
from ipecd.core.types import Estimate, Pose2D, Sample

if TYPE_CHECKING:  # only annotations: the core imports no I/O (ipecd.config reads YAML)
    from ipecd.config import Config


class Ipec1994(EstimatorBase):
    method = "ipec-1994"

    def __init__(self, cfg: Config, start: Pose2D = Pose2D(0.0, 0.0, 0.0), composite: bool = False) -> None:
        super().__init__(cfg)
        self.composite = composite
        self._xr, self._yr, self._thr = start
        self._xt = self._yt = self._tht = 0.0
        self._placed = False  # the trailer is placed from the robot and the first hitch angle
        self._phi = 0.0
        self._dir_r = 1.0  # sign of the robot's latest motion (the composite correction's sense)
        # phi -> (the angle of R - T from the trailer's axis, |R - T|) of the rigid link; phi is
        # quantised and often repeats, so the last one is kept
        self._link_phi = math.nan
        self._link_angle = self._link_len = 0.0

    def set_pose(self, pose: Pose2D) -> None:
        self._xr, self._yr, self._thr = pose
        self._place_trailer(self._phi)

    def _place_trailer(self, phi: float) -> None:
        self._xt, self._yt, self._tht = trailer_from_robot(Pose2D(self._xr, self._yr, self._thr), phi, self._d,
                                                           self._L)

    def step(self, sample: Sample) -> Estimate:
        t = self._clock(sample)
        phi = self._joint(sample.joint, t)
        if phi is not None:
            self._phi = phi
            if not self._placed:
                self._place_trailer(phi)
                self._placed = True
        if sample.robot is None:
            self._defer(sample, t)
            return self._output(sample, phi)
        move_r = _wheels(self._robot_odo.update(sample.robot, t), self._b_r)
        if move_r is not None:
            self._xr, self._yr, self._thr, self._dir_r = _advance(self._xr, self._yr, self._thr, self._dir_r, move_r)
        move_t = None if sample.trailer is None else _wheels(self._trailer_odo.update(sample.trailer, t), self._b_t)
        if move_t is not None:
            self._xt, self._yt, self._tht, _ = _advance(self._xt, self._yt, self._tht, 1.0, move_t)

        corr_r = corr_t = 0.0
        if phi is not None and move_r is not None and move_t is not None:
            # psi compares the two dead-reckoned positions: only when both are up to date with this sample
            # (a vehicle whose reading is missing or whose wheels are both untrusted lags behind the other)
            if phi != self._link_phi:
                self._link_phi = phi
                lever, side = self._L + self._d * math.cos(phi), self._d * math.sin(phi)
                self._link_angle, self._link_len = math.atan2(side, lever), math.hypot(lever, side)
            dx, dy = self._xr - self._xt, self._yr - self._yt
            dist = math.hypot(dx, dy)
            if dist > 0.0 and self._link_len >= 0.2 * self._L:
                psi = math.atan2(dy, dx) - self._link_angle
                lsb = self.joint_lsb_rad
                err_r = wrap_angle(self._thr - (psi + phi))
                if abs(err_r) > lsb:
                    corr_r = -err_r
                    self._correct_robot(err_r)
                err_t = wrap_angle(self._tht - psi)
                if abs(err_t) > lsb:
                    corr_t = -err_t
                    self._tht -= err_t
                    self.stats.corrections += 1
                if corr_r and self.composite:  # the robot's centre moved back: the link is held from there
                    dx, dy = self._xr - self._xt, self._yr - self._yt
                    dist = math.hypot(dx, dy)
                if dist > 0.0:  # the link: the trailer axle moved along R - T to the link's |R - T|
                    k = self._link_len / dist
                    self._xt = self._xr - k * dx
                    self._yt = self._yr - k * dy
        return self._output(sample, phi, corr_r, corr_t)

    def _output(self, sample: Sample, phi: float | None, corr_r: float = 0.0, corr_t: float = 0.0) -> Estimate:
        robot = Pose2D(self._xr, self._yr, wrap_angle(self._thr))
        trailer = Pose2D(self._xt, self._yt, wrap_angle(self._tht))
        return self._estimate(sample, robot, trailer, phi, corr_r, corr_t)

    def _correct_robot(self, err: float) -> None:
        self.stats.corrections += 1
        self._thr -= err
        if self.composite:
            back = -self._dir_r * 0.5 * self._b_r * abs(err)
            self._xr += back * math.cos(self._thr)
            self._yr += back * math.sin(self._thr)


def _wheels(deltas: tuple[float | None, float | None], wheelbase_m: float) -> tuple[float, float] | None:
    """(ds, dtheta) of a vehicle's centre; a wheel not trusted is assumed to have moved like the other
    one (straight motion); None when neither is."""
    dl, dr = deltas
    if dl is None:
        dl = dr
    elif dr is None:
        dr = dl
    if dl is None or dr is None:
        return None
    return 0.5 * (dl + dr), (dr - dl) / wheelbase_m


def _advance(x: float, y: float, theta: float, direction: float, move: tuple[float, float]
             ) -> tuple[float, float, float, float]:
    """A vehicle's pose after (ds, dtheta), and the sign of its latest motion."""
    ds, dth = move
    x, y, theta = integrate_arc(x, y, theta, ds, dth)
    return x, y, theta, (math.copysign(1.0, ds) if ds != 0.0 else direction)
