"""WorldSim: one run of a scenario, stepped one SYNC period at a time, yielding (Sample, Truth).

Pure: no clock, bus or file. The world's clock is the sample count (stamp = seq * dt), so a run is
the same whatever drives it (a test, `ipecd simulate`, the emulator at any speed).
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterator

from ipecd.config import Config
from ipecd.core.types import JointReading, Pose2D, Sample, Truth, WheelReading
from ipecd.errors import ConfigError
from ipecd.world import bumps as bump_model
from ipecd.world.kinematics import RK4_STEP_M, advance_trailer, trailer_pose, wrap
from ipecd.world.path import Motion, Segment, SpeedProfile, plan, segment_index
from ipecd.world.scenario import WHEELS, BumpSpec, Run, Scenario
from ipecd.world.sensors import JointEncoder, WheelEncoder, wheel_diameters_m


class WorldSim:
    """The true robot and trailer driving one run of `scenario`, and what their sensors latch.

    `hitch_rad`: the hitch angle phi at the start, taken as it is (a robot driving the path again
    from where it stopped, `ipecd emulate --loop`); None: the scenario's `start.hitch_deg`, mirrored
    with the path in a mirrored run. `follows`: the lap this one drives on from (`--loop`): the
    counters go on from what its wheels rolled, as in one long run, and this lap's bumps and joint
    noise draw from their own seed (the run's and the lap number's), not the same as every lap.
    `rk4_step_m` is the trailer's integration step (smaller only to check convergence)."""

    def __init__(self, scenario: Scenario, cfg: Config, run: int = 0, *, hitch_rad: float | None = None,
                 follows: WorldSim | None = None, rk4_step_m: float = RK4_STEP_M) -> None:
        if not 0 <= run < len(scenario.runs):
            raise ConfigError(f"scenario {scenario.name}: run {run} does not exist "
                              f"(it has runs 0..{len(scenario.runs) - 1})")
        self.scenario = scenario
        self.run: Run = scenario.runs[run]
        self.lap: int = 0 if follows is None else follows.lap + 1
        seed = f"{self.run.seed}:lap{self.lap}" if self.lap else f"{self.run.seed}"
        self.rate_hz = scenario.rate_hz or cfg.sync.rate_hz
        self.dt = 1.0 / self.rate_hz
        sys_r, sys_t = scenario.systematic.robot, scenario.systematic.trailer
        self._b_robot = scenario.robot.wheelbase_m * sys_r.E_b
        self._b_trailer = scenario.trailer.wheelbase_m * sys_t.E_b
        self._offset = scenario.hitch.offset_m
        self._link = scenario.hitch.link_length_m
        self._rk4_step_m = rk4_step_m

        motions = scenario.motions
        if self.run.mirror:
            motions = tuple(Motion(m.kind, m.length_m, -m.angle_rad, m.reverse) for m in motions)
        start = scenario.start
        self._segments: list[Segment] = plan(motions, (start.x_m, start.y_m, math.radians(start.theta_deg)),
                                             self._b_robot)
        sp = scenario.speed
        self._profile = SpeedProfile(self._segments, sp.cruise_mps, sp.accel_mps2, stop_between=sp.stop_between,
                                     hold_start_s=sp.hold_start_s, hold_end_s=sp.hold_end_s)
        self.duration_s = self._profile.duration_s
        self.n_samples = math.ceil(self.duration_s * self.rate_hz - 1e-9) + 1

        travel_bound = self._travel_bound()
        counts = scenario.initial_counts
        encoders = {}
        for wheel in WHEELS:
            vehicle, systematic = ((scenario.robot, sys_r) if wheel.startswith("robot") else (scenario.trailer, sys_t))
            left_d, right_d = wheel_diameters_m(vehicle.wheel_radius_m, systematic.E_d)
            rng = random.Random(f"{seed}:bumps:{wheel}")
            track = bump_model.BumpTrack(self._bumps_for(wheel, travel_bound, rng),
                                         vehicle.wheel_radius_m)
            rolled_m = 0.0 if follows is None else follows.wheels[wheel].rolled_m
            encoders[wheel] = WheelEncoder(left_d if wheel.endswith("left") else right_d, vehicle.ticks_per_rev,
                                           getattr(counts, wheel), track, rolled_m)
        self.wheels: dict[str, WheelEncoder] = encoders
        self._joint = JointEncoder(cfg.joint.bits, cfg.joint.zero, cfg.joint.direction, scenario.joint.noise_rad,
                                   random.Random(f"{seed}:joint"), scenario.joint.bias_rad)
        self._seq = 0
        self._u = 0.0
        self._seg_i = 0
        if hitch_rad is None:
            hitch_rad = math.radians(-start.hitch_deg if self.run.mirror else start.hitch_deg)
        self._trailer_theta = self._segments[0].theta0_rad - hitch_rad

    # ------------------------------------------------------------------ setup
    def _travel_bound(self) -> float:
        """More floor than any wheel can cover in this run: bumps are generated up to here."""
        turning = sum(abs(s.a_w_per_m) * s.u_len_m for s in self._segments)
        return (self._profile.length_m + turning * (self._offset + self._link + self._b_robot + self._b_trailer)
                + 1.0)

    def _bumps_for(self, wheel: str, travel_bound: float, rng: random.Random) -> list[bump_model.Bump]:
        vehicle, side = wheel.split("_")
        bumps_decl = self.scenario.bumps
        if self.run.bump_side is None:
            specs: list[BumpSpec] = list(getattr(bumps_decl, wheel))
        elif side == self.run.bump_side:
            specs = list(getattr(bumps_decl, f"{vehicle}_left")) + list(getattr(bumps_decl, f"{vehicle}_right"))
        else:
            specs = []
        out: list[bump_model.Bump] = []
        for spec in specs:
            end = travel_bound if spec.end_m is None else spec.end_m
            if spec.every_m is not None:
                out += bump_model.periodic(spec.every_m, spec.start_m, spec.count, end, spec.height_m,
                                           spec.jitter_m, rng)
            elif spec.per_m is not None:
                lo, hi = spec.height_range_m
                out += bump_model.poisson(spec.per_m, spec.start_m, spec.count, end, lo, hi, rng)
        return out

    # ------------------------------------------------------------------ stepping
    @property
    def path_length_m(self) -> float:
        """Progress along the path: the robot centre's distance plus the wheels' distance in turns in place."""
        return self._profile.length_m

    def step(self) -> tuple[Sample, Truth] | None:
        """The next SYNC: the sensors' readings and the true state. None once the run is over."""
        if self._seq >= self.n_samples:
            return None
        seq = self._seq
        stamp = seq / self.rate_hz  # = seq * dt, correctly rounded
        self._advance(self._profile.progress(stamp))
        seg = self._segments[self._seg_i]
        x, y, theta = seg.pose_at(self._u)
        tx, ty = trailer_pose(x, y, theta, self._trailer_theta, self._offset, self._link)
        phi = wrap(theta - self._trailer_theta)
        w = self.wheels
        sample = Sample(seq, stamp,
                        WheelReading(w["robot_left"].count, w["robot_right"].count, 0),
                        WheelReading(w["trailer_left"].count, w["trailer_right"].count, 0),
                        JointReading(self._joint.raw(phi), 0))
        truth = Truth(seq, stamp, Pose2D(x, y, wrap(theta)), Pose2D(tx, ty, wrap(self._trailer_theta)), phi)
        self._seq += 1
        return sample, truth

    def __iter__(self) -> Iterator[tuple[Sample, Truth]]:
        while (item := self.step()) is not None:
            yield item

    def _advance(self, u_to: float) -> None:
        """Move robot, trailer and wheels from the current progress to `u_to`, one segment at a time."""
        w = self.wheels
        while self._u < u_to:
            self._seg_i = segment_index(self._segments, self._u, self._seg_i)
            seg = self._segments[self._seg_i]
            last = self._seg_i == len(self._segments) - 1
            piece_end = u_to if last else min(u_to, seg.u0_m + seg.u_len_m)
            du = piece_end - self._u
            if du <= 0.0:
                break
            half_b = self._b_robot / 2
            w["robot_left"].move((seg.a_v - seg.a_w_per_m * half_b) * du)
            w["robot_right"].move((seg.a_v + seg.a_w_per_m * half_b) * du)
            theta_t, travel = advance_trailer(seg, self._u, piece_end, self._trailer_theta, self._offset,
                                              self._link, self._rk4_step_m)
            turned = theta_t - self._trailer_theta
            w["trailer_left"].move(travel - turned * self._b_trailer / 2)
            w["trailer_right"].move(travel + turned * self._b_trailer / 2)
            self._trailer_theta = theta_t
            self._u = piece_end
