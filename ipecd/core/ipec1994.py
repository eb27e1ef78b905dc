"""`ipec-1994`: Internal Position Error Correction as the paper writes it (Borenstein, IROS '94, 3.2-3.4).

Robot and trailer each dead-reckon on their own wheels. At every sample with a hitch angle, the
direction psi from the dead-reckoned trailer axle centre to the dead-reckoned hitch point is the
*expected* trailer heading (the link is rigid with the trailer), and psi + phi the expected robot
heading. Each vehicle whose dead-reckoned heading differs from its expectation by more than the
absolute encoder's resolution 2*pi/2^bits is corrected to it (the growth-rate concept: a bump makes a
fast heading error, while the positions psi is computed from drift only slowly).

Section 3.4's composite translational correction: a heading correction caused by one wheel's bump
means that wheel also over-counted the distance by b*|correction|, so the vehicle's centre went
b*|correction|/2 less far than dead-reckoned; `composite=True` moves it back by that along its heading.
(docs/estimator.md has the measured effect; systematic heading errors trigger it too, wrongly.)

The link length is not enforced (the paper does not use it): the trailer keeps its own position.
"""

from __future__ import annotations

import math

from ipecd.config import Config
from ipecd.core.base import EstimatorBase
from ipecd.core.geometry import trailer_from_robot, wrap_angle
from ipecd.core.odometry import integrate_arc
from ipecd.core.types import Estimate, Pose2D, Sample


class Ipec1994(EstimatorBase):
    method = "ipec-1994"

    def __init__(self, cfg: Config, start: Pose2D = Pose2D(0.0, 0.0, 0.0), composite: bool = False) -> None:
        super().__init__(cfg)
        self.composite = composite
        self._xr, self._yr, self._thr = start
        self._xt = self._yt = self._tht = 0.0
        self._placed = False  # the trailer is placed from the robot and the first hitch angle
        self._phi = 0.0
        self._dir_r = self._dir_t = 1.0  # sign of the latest motion of each vehicle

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
            self.stats.deferred_samples += 1
        else:
            ds, dth = self._wheels(self._robot_odo.update(sample.robot, t), self._b_r)
            if ds != 0.0:
                self._dir_r = math.copysign(1.0, ds)
            self._xr, self._yr, self._thr = integrate_arc(self._xr, self._yr, self._thr, ds, dth)
        if sample.trailer is not None:
            ds, dth = self._wheels(self._trailer_odo.update(sample.trailer, t), self._b_t)
            if ds != 0.0:
                self._dir_t = math.copysign(1.0, ds)
            self._xt, self._yt, self._tht = integrate_arc(self._xt, self._yt, self._tht, ds, dth)

        corr_r = corr_t = 0.0
        if phi is not None:
            psi = math.atan2(self._yr - self._d * math.sin(self._thr) - self._yt,
                             self._xr - self._d * math.cos(self._thr) - self._xt)
            lsb = self.joint_lsb_rad
            err_r = wrap_angle(self._thr - (psi + phi))
            if abs(err_r) > lsb:
                corr_r = -err_r
                self._correct_robot(err_r)
            err_t = wrap_angle(self._tht - psi)
            if abs(err_t) > lsb:
                corr_t = -err_t
                self._correct_trailer(err_t)
        robot = Pose2D(self._xr, self._yr, wrap_angle(self._thr))
        trailer = Pose2D(self._xt, self._yt, wrap_angle(self._tht))
        return self._estimate(sample, robot, trailer, phi, corr_r, corr_t)

    def _wheels(self, deltas: tuple[float | None, float | None], wheelbase_m: float) -> tuple[float, float]:
        dl, dr = deltas
        if dl is None:
            dl = dr
        elif dr is None:
            dr = dl
        if dl is None or dr is None:
            return 0.0, 0.0
        return 0.5 * (dl + dr), (dr - dl) / wheelbase_m

    def _correct_robot(self, err: float) -> None:
        self.stats.corrections += 1
        self._thr -= err
        if self.composite:
            back = -self._dir_r * 0.5 * self._b_r * abs(err)
            self._xr += back * math.cos(self._thr)
            self._yr += back * math.sin(self._thr)

    def _correct_trailer(self, err: float) -> None:
        self.stats.corrections += 1
        self._tht -= err
        if self.composite:
            back = -self._dir_t * 0.5 * self._b_t * abs(err)
            self._xt += back * math.cos(self._tht)
            self._yt += back * math.sin(self._tht)
