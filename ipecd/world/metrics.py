"""Error metrics of an estimate against the truth, as the paper and UMBmark report them. Pure.

Every function takes the run as a sequence of (estimate, truth) pairs, where the estimate is an
`Estimate` (its robot pose is used, or the trailer's with part="trailer"; its seq must be the truth's)
or a bare `Pose2D`. Errors
are estimate minus truth ("perceived minus actual"), headings wrapped to (-pi, pi]: the opposite sign of
the paper's and UMBmark's epsilon (absolute minus perceived); the magnitudes are the same.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

from ipecd.core.types import Estimate, Pose2D, Truth
from ipecd.world.kinematics import wrap

Pair = tuple[Estimate | Pose2D, Truth]


class PoseError(NamedTuple):
    dx_m: float
    dy_m: float
    dtheta_rad: float

    @property
    def distance_m(self) -> float:
        return math.hypot(self.dx_m, self.dy_m)


def _pose(item: Estimate | Pose2D | Truth, part: str) -> Pose2D:
    if isinstance(item, Pose2D):
        return item
    return item.trailer if part == "trailer" else item.robot


def pose_error(estimate: Estimate | Pose2D, truth: Truth, part: str = "robot") -> PoseError:
    """Estimate minus truth of the robot (or trailer) pose at one sample. An Estimate of another
    sample than the truth's is an error: a pairing one sample off would still give small errors."""
    if isinstance(estimate, Estimate) and estimate.seq != truth.seq:
        raise ValueError(f"pose_error: the estimate of sample {estimate.seq} is paired with the truth of "
                         f"sample {truth.seq}")
    e, t = _pose(estimate, part), _pose(truth, part)
    return PoseError(e.x - t.x, e.y - t.y, wrap(e.theta - t.theta))


def final_error(pairs: Sequence[Pair], part: str = "robot") -> PoseError:
    """The error at the last sample of the run (the paper's Fig. 5 figures). On a closed path it is
    the return error (Fig. 7, UMBmark's epsilon), taken against the truth at the end rather than the
    start, so that a path which ends slightly off its start does not count against the estimator."""
    if not pairs:
        raise ValueError("final_error: the run has no samples")
    estimate, truth = pairs[-1]
    return pose_error(estimate, truth, part)


def average_abs_orientation_error(heading_errors_rad: Iterable[float]) -> float:
    """The paper's epsilon_theta,avrg = (1/n) sum |epsilon_theta,i| over runs (rad)."""
    errors = [abs(wrap(e)) for e in heading_errors_rad]
    if not errors:
        raise ValueError("average_abs_orientation_error: no runs")
    return sum(errors) / len(errors)


def centre_of_gravity(errors: Sequence[PoseError]) -> tuple[float, float]:
    """Mean (x, y) of a set of return errors."""
    if not errors:
        raise ValueError("centre_of_gravity: no runs")
    return (sum(e.dx_m for e in errors) / len(errors), sum(e.dy_m for e in errors) / len(errors))


def umbmark_emax_syst(cw: Sequence[PoseError], ccw: Sequence[PoseError]) -> float:
    """UMBmark's measure of systematic odometry error (Borenstein & Feng 1996): the larger of the
    distances from the origin of the centres of gravity of the cw and of the ccw return errors (m)."""
    return max(math.hypot(*centre_of_gravity(cw)), math.hypot(*centre_of_gravity(ccw)))


def rms_position_error(pairs: Sequence[Pair], part: str = "robot") -> float:
    """Root mean square of the position error over every sample of the run (m)."""
    if not pairs:
        raise ValueError("rms_position_error: the run has no samples")
    total = 0.0
    for estimate, truth in pairs:
        err = pose_error(estimate, truth, part)
        total += err.dx_m * err.dx_m + err.dy_m * err.dy_m
    return math.sqrt(total / len(pairs))


def max_position_error(pairs: Sequence[Pair], part: str = "robot") -> float:
    """The largest position error over the run (m)."""
    return max(pose_error(e, t, part).distance_m for e, t in pairs)
