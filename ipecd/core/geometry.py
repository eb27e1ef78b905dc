"""Geometry of the robot and its Smart Encoder Trailer: angle wrap, the hitch encoder, the rigid link.

The hitch H sits `offset_m` (d) behind the robot centre on the robot's axis; the trailer's axle centre
T sits `link_length_m` (L) behind H on the trailer's axis (the link is rigid with the trailer); the
hitch angle is phi = theta_robot - theta_trailer, counter-clockwise positive. So given the robot pose
and phi the trailer pose is fixed: this is the constraint every estimator here uses to place the
trailer (ipec-1994 also holds its dead-reckoned trailer axle to it after every correction).
"""

from __future__ import annotations

import math

from ipecd.core.types import Pose2D

# once per sample (every estimator step): tuple.__new__ skips the NamedTuple constructor's Python frame
_new = tuple.__new__

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """`a` wrapped to (-pi, pi], the range every published heading is in (REP 103)."""
    if -math.pi < a <= math.pi:
        return a
    a = math.fmod(a, TWO_PI)
    if a > math.pi:
        a -= TWO_PI
    elif a <= -math.pi:
        a += TWO_PI
    return a


def joint_lsb_rad(bits: int) -> float:
    """The absolute encoder's resolution 2*pi/2^bits: the smallest heading discrepancy it can see."""
    return TWO_PI / (1 << bits)


def phi_from_raw(angle_raw: int, bits: int, zero: int, direction: int) -> float:
    """Hitch angle (rad, (-pi, pi]) from the encoder's raw reading; protocol v1:
    phi = wrap(direction * (angle_raw - zero) * 2*pi / 2^bits). Bits above `bits` are ignored."""
    modulus = 1 << bits
    counts = ((angle_raw & (modulus - 1)) - zero) % modulus  # 0 .. 2^bits - 1
    if counts > modulus >> 1:  # the half-turn code maps to +pi, so the result is in (-pi, pi]
        counts -= modulus
    return wrap_angle(direction * counts * TWO_PI / modulus)


def hitch_point(robot: Pose2D, offset_m: float) -> tuple[float, float]:
    """The hitch joint: `offset_m` behind the robot centre on its axis."""
    return robot.x - offset_m * math.cos(robot.theta), robot.y - offset_m * math.sin(robot.theta)


def trailer_from_robot(robot: Pose2D, phi: float, offset_m: float, link_length_m: float) -> Pose2D:
    """The trailer pose that the rigid link and the hitch angle imply for this robot pose."""
    theta_t = wrap_angle(robot.theta - phi)
    hx, hy = hitch_point(robot, offset_m)
    return _new(Pose2D, (hx - link_length_m * math.cos(theta_t), hy - link_length_m * math.sin(theta_t), theta_t))
