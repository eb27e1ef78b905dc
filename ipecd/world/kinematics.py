"""True kinematics of the robot and its towed trailer.

The robot centre follows the planned path exactly (path.py). The hitch H is `offset_m` d behind the
centre on the robot's axis, the trailer axle centre T is `link_length_m` L behind H along the
trailer heading, and phi = theta_r - theta_t. With e the heading unit vector and n its left normal,
the hitch moves at v_H = v e_r - d w n_r; the trailer, which cannot slide sideways, turns at
theta_t' = (v_H . n_t) / L = (v sin phi - d w cos phi) / L and rolls forward at
v_t = v_H . e_t = v cos phi + d w sin phi.

Because the robot's v and w are a_v * u' and a_w * u' within a segment, the trailer's motion depends
on the progress u only, not on the speed: the equations are integrated in u with classical RK4 on
short steps, inside one segment at a time (where they are smooth), which is exact to ~1e-12 m per
metre at the default step.
"""

from __future__ import annotations

import math

from ipecd.world.path import Segment

RK4_STEP_M = 0.002  # progress per RK4 step; halving it changes a 20 m run by < 1e-11 m


def trailer_pose(robot_x_m: float, robot_y_m: float, robot_theta_rad: float, trailer_theta_rad: float,
                 offset_m: float, link_length_m: float) -> tuple[float, float]:
    """Trailer axle centre (x, y) from the robot pose and the trailer heading: T = P - d e_r - L e_t."""
    return (robot_x_m - offset_m * math.cos(robot_theta_rad) - link_length_m * math.cos(trailer_theta_rad),
            robot_y_m - offset_m * math.sin(robot_theta_rad) - link_length_m * math.sin(trailer_theta_rad))


def _rates(seg: Segment, u_m: float, trailer_theta_rad: float, offset_m: float,
           link_length_m: float) -> tuple[float, float]:
    """(d theta_t / du, d travel_t / du) at progress `u_m` of `seg`."""
    phi = seg.theta0_rad + seg.a_w_per_m * (u_m - seg.u0_m) - trailer_theta_rad
    s, c = math.sin(phi), math.cos(phi)
    d_w = offset_m * seg.a_w_per_m
    return (seg.a_v * s - d_w * c) / link_length_m, seg.a_v * c + d_w * s


def advance_trailer(seg: Segment, u_from_m: float, u_to_m: float, trailer_theta_rad: float,
                    offset_m: float, link_length_m: float, step_m: float = RK4_STEP_M) -> tuple[float, float]:
    """Integrate the trailer from `u_from_m` to `u_to_m` inside `seg`: (new theta_t, trailer travel)."""
    span = u_to_m - u_from_m
    if span <= 0.0:
        return trailer_theta_rad, 0.0
    steps = max(1, math.ceil(span / step_m))
    h = span / steps
    theta = trailer_theta_rad
    travel = 0.0
    u = u_from_m
    for _ in range(steps):
        k1t, k1s = _rates(seg, u, theta, offset_m, link_length_m)
        k2t, k2s = _rates(seg, u + h / 2, theta + h / 2 * k1t, offset_m, link_length_m)
        k3t, k3s = _rates(seg, u + h / 2, theta + h / 2 * k2t, offset_m, link_length_m)
        k4t, k4s = _rates(seg, u + h, theta + h * k3t, offset_m, link_length_m)
        theta += h / 6 * (k1t + 2 * k2t + 2 * k3t + k4t)
        travel += h / 6 * (k1s + 2 * k2s + 2 * k3s + k4s)
        u += h
    return theta, travel


def steady_hitch_angle(radius_m: float, offset_m: float, link_length_m: float) -> float:
    """phi of a trailer towed forward round a left circle of centre radius `radius_m` once it has
    settled: the link H-T is tangent to the trailer's circle, so R sin(phi) - d cos(phi) = L, i.e.
    phi = atan(d / R) + asin(L / sqrt(R^2 + d^2)); the trailer axle circles at R_t^2 = R^2 + d^2 - L^2."""
    hitch_radius = math.hypot(radius_m, offset_m)
    return math.atan2(offset_m, radius_m) + math.asin(link_length_m / hitch_radius)


def wrap(angle_rad: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped
