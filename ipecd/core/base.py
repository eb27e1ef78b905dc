"""What every estimator shares: the clock taken from the samples, the hitch encoder, the wheel nodes.

Time comes only from `sample.stamp`. A stamp that does not advance (missing, zero, or out of order)
is replaced by the last good time plus the seq difference times the nominal SYNC period, so the
plausibility gate always has a positive dt and a replayed log with bad stamps still runs; and the
clock never advances by less than that nominal period per SYNC, so that SYNC jitter (a late SYNC,
then one on time) never makes a normal delta look implausible. The clock feeds only the gates.
A stamp that is not finite, or beyond MAX_STAMP_S, is refused the same way: taken, it would hold the
clock where no later stamp advances it (inf - inf, 1e300 + 0.01), and every later delta would fail
the gate. A stamp far ahead but finite is taken: a long outage (a link down, a stalled daemon) is one.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ipecd.core.geometry import joint_lsb_rad, phi_from_raw, trailer_from_robot, wrap_angle
from ipecd.core.odometry import EstimatorStats, WheelOdometry
from ipecd.core.types import JOINT_SENSOR_FAULT, Estimate, JointReading, Pose2D, Sample

if TYPE_CHECKING:  # only annotations: the core imports no I/O (ipecd.config reads YAML)
    from ipecd.config import Config

_new = tuple.__new__  # an Estimate per sample: without the NamedTuple constructor's Python frame

MAX_STAMP_S = 1e11  # no stamp beyond this is taken (year 5138 on the Unix epoch; 1e-5 s resolution left)


class EstimatorBase:
    """The shared front end. A subclass implements `step(sample) -> Estimate` and `set_pose(pose)`."""

    method = ""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.stats = EstimatorStats()
        est = cfg.estimator
        self._robot_odo = WheelOdometry(cfg.robot.wheel_radius_m, cfg.robot.ticks_per_rev, est.max_speed_mps,
                                        self.stats)
        self._trailer_odo = WheelOdometry(cfg.trailer.wheel_radius_m, cfg.trailer.ticks_per_rev, est.max_speed_mps,
                                          self.stats)
        self._b_r = cfg.robot.wheelbase_m
        self._b_t = cfg.trailer.wheelbase_m
        self._d = cfg.hitch.offset_m
        self._L = cfg.hitch.link_length_m
        self._bits, self._zero, self._dir = cfg.joint.bits, cfg.joint.zero, cfg.joint.direction
        self.joint_lsb_rad = joint_lsb_rad(cfg.joint.bits)
        self._period_s = 1.0 / cfg.sync.rate_hz
        # fastest physically possible hitch-angle rate: robot spinning at full wheel speed plus the
        # trailer's own turn; an absolute reading that moves faster than this is corrupt
        w_max = 2.0 * est.max_speed_mps / self._b_r
        self._max_phi_rate = w_max + (est.max_speed_mps + self._d * w_max) / self._L
        self._t: float | None = None
        self._seq = 0
        self._last_stamp = -math.inf  # the last stamp the clock took
        self._phi_t = 0.0
        self._phi_last: float | None = None  # last accepted hitch angle

    def step(self, sample: Sample) -> Estimate:
        """One sample in, the poses out (the first sample only sets the baselines)."""
        raise NotImplementedError

    def set_pose(self, pose: Pose2D) -> None:
        """Put the robot at `pose`; the trailer follows from the hitch angle."""
        raise NotImplementedError

    def _defer(self, sample: Sample, t: float) -> None:
        """A sample without the robot's reading: nothing advances, its motion arrives with the next
        robot reading (both vehicles' baselines stay). The trailer's status bits are taken now."""
        self.stats.deferred_samples += 1
        if sample.trailer is not None:
            self._trailer_odo.hold(sample.trailer, t)

    # -- the clock ---------------------------------------------------------------------------------
    def _clock(self, sample: Sample) -> float:
        stamp, seq = sample.stamp, sample.seq
        usable = 0.0 < stamp < MAX_STAMP_S  # not nan, not inf
        if self._t is None:
            t = stamp if usable else seq * self._period_s
        elif usable and stamp > self._last_stamp:
            # never less than the nominal period per SYNC: a SYNC sent late and the next on time must
            # not make a normal wheel delta look implausible (the clock only feeds the gates)
            t = max(stamp, self._t + (seq - self._seq) * self._period_s)
        else:
            t = self._t + max(seq - self._seq, 1) * self._period_s
        if usable and stamp > self._last_stamp:
            self._last_stamp = stamp
        self._t, self._seq = t, seq
        return t

    # -- the hitch encoder -------------------------------------------------------------------------
    def _joint(self, joint: JointReading | None, t: float) -> float | None:
        """The hitch angle of this sample, or None when it is missing, faulted or implausible."""
        if joint is None:
            return None
        if joint.status & JOINT_SENSOR_FAULT:
            self.stats.joint_faults += 1
            return None
        phi = phi_from_raw(joint.angle_raw, self._bits, self._zero, self._dir)
        last = self._phi_last
        if last is not None:
            limit = self._max_phi_rate * (t - self._phi_t) + 2.0 * self.joint_lsb_rad
            if abs(wrap_angle(phi - last)) > limit:
                self.stats.rejected_joint += 1
                return None
        self._phi_last, self._phi_t = phi, t
        return phi

    # -- output ------------------------------------------------------------------------------------
    def _trailer_pose(self, robot: Pose2D, phi: float) -> Pose2D:
        return trailer_from_robot(robot, phi, self._d, self._L)

    def _estimate(self, sample: Sample, robot: Pose2D, trailer: Pose2D, phi: float | None,
                  corr_r: float = 0.0, corr_t: float = 0.0, cov: tuple[float, ...] | None = None) -> Estimate:
        return _new(Estimate, (sample.seq, sample.stamp, robot, trailer, math.nan if phi is None else phi,
                               corr_r, corr_t, self.method, cov))
