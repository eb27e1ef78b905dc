"""The data that flows through the core: one synchronized sample in, poses out.

These are the only types shared by the protocol, the sampler, the estimators and the simulated world,
so that each can be tested alone. Ticks are the raw cumulative 24-bit counts the encoder nodes latch
at a SYNC; the core takes their deltas itself (modulo 2^24, signed) so that counter wrap, arbitrary
start counts and lost frames are all invisible to it.
"""

from __future__ import annotations

from typing import NamedTuple

TICKS_MODULUS = 1 << 24

# status bits of the node frames (protocol v1)
WHEEL_LEFT_FAULT = 0x01
WHEEL_RIGHT_FAULT = 0x02
JOINT_SENSOR_FAULT = 0x01
NODE_RESTARTED = 0x80


class WheelReading(NamedTuple):
    """A wheels node's latched cumulative counts (mod 2^24) and status bits."""

    left_ticks: int
    right_ticks: int
    status: int = 0


class JointReading(NamedTuple):
    """The hitch encoder's raw absolute reading (low `joint.bits` bits significant) and status bits."""

    angle_raw: int
    status: int = 0


class Sample(NamedTuple):
    """What the three nodes answered to one SYNC. A node that did not answer is None."""

    seq: int  # sample number: the SYNC counter unwrapped, so a gap in seq is a lost SYNC
    stamp: float  # time of the SYNC, s (any monotonic origin; only differences are used)
    robot: WheelReading | None
    trailer: WheelReading | None
    joint: JointReading | None


class Pose2D(NamedTuple):
    """x forward, y left (m), theta counter-clockwise (rad, wrapped to (-pi, pi]): REP 103."""

    x: float
    y: float
    theta: float


class Estimate(NamedTuple):
    """The estimator's answer to one sample."""

    seq: int
    stamp: float
    robot: Pose2D
    trailer: Pose2D
    phi: float  # measured hitch angle used (rad); nan if the sample had no joint reading
    correction_robot: float  # heading correction applied to the robot at this sample (rad)
    correction_trailer: float  # heading correction applied to the trailer at this sample (rad)
    method: str
    covariance: tuple[float, ...] | None = None  # robot (x, y, theta) 3x3 row-major, if the method has one


class Truth(NamedTuple):
    """The simulated world's true state at a sample, in the same frame and units as Estimate."""

    seq: int
    stamp: float
    robot: Pose2D
    trailer: Pose2D
    phi: float
