"""`dead-reckoning`: the robot's own wheel odometry alone, the baseline every comparison is made against.

The trailer pose is only placed from the robot pose and the last hitch angle (for display); nothing
from the trailer or the joint corrects the robot. A robot wheel whose delta is not trusted this sample
is assumed to have moved like the other one (straight motion), the best a lone odometer can guess.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ipecd.core.base import EstimatorBase
from ipecd.core.geometry import wrap_angle
from ipecd.core.odometry import integrate_arc
from ipecd.core.types import Estimate, Pose2D, Sample

if TYPE_CHECKING:  # only annotations: the core imports no I/O (ipecd.config reads YAML)
    from ipecd.config import Config


class DeadReckoning(EstimatorBase):
    method = "dead-reckoning"

    def __init__(self, cfg: Config, start: Pose2D = Pose2D(0.0, 0.0, 0.0)) -> None:
        super().__init__(cfg)
        self._x, self._y, self._theta = start
        self._phi = 0.0

    def set_pose(self, pose: Pose2D) -> None:
        self._x, self._y, self._theta = pose

    def step(self, sample: Sample) -> Estimate:
        t = self._clock(sample)
        phi = self._joint(sample.joint, t)
        if phi is not None:
            self._phi = phi
        if sample.robot is None:
            self.stats.deferred_samples += 1
        else:
            dl, dr = self._robot_odo.update(sample.robot, t)
            if dl is None:
                dl = dr
            elif dr is None:
                dr = dl
            if dl is not None and dr is not None:
                self._x, self._y, self._theta = integrate_arc(self._x, self._y, self._theta, 0.5 * (dl + dr),
                                                              (dr - dl) / self._b_r)
        robot = Pose2D(self._x, self._y, wrap_angle(self._theta))
        return self._estimate(sample, robot, self._trailer_pose(robot, self._phi), phi)
