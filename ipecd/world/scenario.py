"""Scenario files: the path, speed, disturbances, true geometry, runs and faults of a simulation.

A scenario is YAML checked against the frozen dataclasses below with the configuration's own
machinery (`ipecd.config`): an unknown key, a wrong type or a value out of bounds raises ConfigError
naming the key's path. `load_scenario(name_or_file, cfg)` resolves a bare name to
config/scenarios/<name>.yaml and merges the scenario's geometry overrides into the configuration's
nominal geometry, giving the TRUE vehicles (the estimator keeps the nominal ones). docs/scenarios.md
describes every key.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ipecd.config import Config, Hitch, Vehicle, build, key, read_yaml
from ipecd.core.types import TICKS_MODULUS
from ipecd.errors import ConfigError
from ipecd.resources import scenarios_dir
from ipecd.world.path import Motion

NODES = ("robot", "trailer", "joint")
WHEEL_NODES = ("robot", "trailer")
WHEELS = ("robot_left", "robot_right", "trailer_left", "trailer_right")


# ----------------------------------------------------------------------------- the path
@dataclass(frozen=True)
class Arc:
    radius_m: float = key(1.0, "radius of the robot centre's arc; 0 turns in place", unit="m", ge=0, le=1000)
    angle_deg: float = key(90.0, "heading change, counter-clockwise (left) positive", unit="deg", ge=-3600, le=3600)
    reverse: bool = key(False, "drive the arc backwards")


@dataclass(frozen=True)
class PathSegment:
    straight: float | None = key(None, "drive straight this far; negative drives in reverse", unit="m",
                                 ge=-1000, le=1000)
    arc: Arc | None = key(None, "drive an arc or turn in place")


@dataclass(frozen=True)
class Speed:
    cruise_mps: float = key(0.5, "cruise speed of the robot centre (wheel speed when turning in place)",
                            unit="m/s", gt=0, le=10)
    accel_mps2: float = key(0.5, "acceleration and deceleration limit", unit="m/s^2", gt=0, le=50)
    stop_between: bool = key(False, "stop at the end of every segment (a reversal or a turn in place always stops)")
    hold_start_s: float = key(0.0, "stand still this long before moving", unit="s", ge=0, le=3600)
    hold_end_s: float = key(0.0, "stand still this long after the path ends", unit="s", ge=0, le=3600)


@dataclass(frozen=True)
class Start:
    x_m: float = key(0.0, "robot centre x at the start", unit="m", ge=-1e6, le=1e6)
    y_m: float = key(0.0, "robot centre y at the start", unit="m", ge=-1e6, le=1e6)
    theta_deg: float = key(0.0, "robot heading at the start", unit="deg", ge=-360, le=360)
    hitch_deg: float = key(0.0, "hitch angle at the start: robot heading minus trailer heading (phi), "
                           "counter-clockwise positive; 0: the trailer straight behind", unit="deg", ge=-90, le=90)


# ----------------------------------------------------------------------------- the true vehicles
@dataclass(frozen=True)
class VehicleOverride:
    wheelbase_m: float | None = key(None, "true wheelbase; null: the configuration's", unit="m", gt=0, le=10)
    wheel_radius_m: float | None = key(None, "true average wheel radius; null: the configuration's", unit="m",
                                       gt=0, le=2)
    ticks_per_rev: int | None = key(None, "true counts per revolution; null: the configuration's", unit="counts",
                                    gt=0, le=10_000_000)


@dataclass(frozen=True)
class HitchOverride:
    offset_m: float | None = key(None, "true hitch offset behind the robot centre", unit="m", ge=0, le=10)
    link_length_m: float | None = key(None, "true hitch-to-trailer-axle length", unit="m", gt=0, le=10)


@dataclass(frozen=True)
class Systematic:
    E_d: float = key(1.0, "wheel diameter ratio D_right / D_left (average diameter kept)", ge=0.5, le=2)
    E_b: float = key(1.0, "wheelbase ratio actual / nominal", ge=0.5, le=2)


@dataclass(frozen=True)
class SystematicErrors:
    robot: Systematic = key(Systematic(), "the robot's systematic errors")
    trailer: Systematic = key(Systematic(), "the trailer's systematic errors")


# ----------------------------------------------------------------------------- disturbances and sensors
@dataclass(frozen=True)
class BumpSpec:
    every_m: float | None = key(None, "periodic bumps this far apart along the wheel's travel", unit="m",
                                gt=0, le=1e6)
    per_m: float | None = key(None, "random bumps, this many per metre of the wheel's travel on average",
                              unit="1/m", gt=0, le=100)
    start_m: float = key(0.0, "wheel travel of the first periodic bump / where random bumps begin", unit="m",
                         ge=0, le=1e6)
    end_m: float | None = key(None, "no bumps beyond this wheel travel; null: none beyond the path", unit="m",
                              ge=0, le=1e6)
    count: int | None = key(None, "at most this many bumps; null: as many as fit", ge=0, le=1_000_000)
    height_m: float = key(0.010, "height of periodic bumps", unit="m", gt=0, le=0.5)
    height_range_m: list[float] = key([0.002, 0.015], "[min, max] height of random bumps, uniform", unit="m")
    jitter_m: float = key(0.0, "periodic bumps moved by up to this much at random, seeded", unit="m", ge=0, le=100)


@dataclass(frozen=True)
class Bumps:
    robot_left: list[BumpSpec] = key([], "bumps under the robot's left wheel")
    robot_right: list[BumpSpec] = key([], "bumps under the robot's right wheel")
    trailer_left: list[BumpSpec] = key([], "bumps under the trailer's left wheel")
    trailer_right: list[BumpSpec] = key([], "bumps under the trailer's right wheel")


@dataclass(frozen=True)
class JointSim:
    noise_rad: float = key(0.0, "standard deviation of Gaussian noise on the true hitch angle", unit="rad",
                           ge=0, le=1)
    bias_rad: float = key(0.0, "the encoder mounted this far off the joint.zero the estimator is given: "
                          "a constant added to the true hitch angle", unit="rad", ge=-0.1, le=0.1)


@dataclass(frozen=True)
class InitialCounts:
    robot_left: int = key(0, "robot left counter at the start", unit="counts", ge=0, le=TICKS_MODULUS - 1)
    robot_right: int = key(0, "robot right counter at the start", unit="counts", ge=0, le=TICKS_MODULUS - 1)
    trailer_left: int = key(0, "trailer left counter at the start", unit="counts", ge=0, le=TICKS_MODULUS - 1)
    trailer_right: int = key(0, "trailer right counter at the start", unit="counts", ge=0, le=TICKS_MODULUS - 1)


@dataclass(frozen=True)
class RunSpec:
    name: str | None = key(None, "label of the run(s) in reports; null: run<N>")
    mirror: bool = key(False, "mirror the path left-right (every turn reversed: cw <-> ccw)")
    bump_side: str | None = key(None, "move every vehicle's bumps under its left or right wheels; null: as declared",
                                choices=("left", "right"))
    seed: int | None = key(None, "seed of this run; null: derived from the scenario seed and the run number")
    count: int = key(1, "expand into this many runs (seeds differ)", ge=1, le=10_000)


# ----------------------------------------------------------------------------- faults (the emulator's)
@dataclass(frozen=True)
class Drop:
    robot: float = key(0.0, "probability a ROBOT_WHEELS frame is lost", ge=0, le=1)
    trailer: float = key(0.0, "probability a TRAILER_WHEELS frame is lost", ge=0, le=1)
    joint: float = key(0.0, "probability a JOINT_ANGLE frame is lost", ge=0, le=1)
    sync: float = key(0.0, "probability a SYNC is lost (the nodes do not answer it)", ge=0, le=1)


@dataclass(frozen=True)
class Restart:
    node: str = key("trailer", "node that restarts (restart bit, counters to 0)", choices=NODES)
    at_s: float = key(0.0, "scenario time of the restart", unit="s", ge=0, le=1e6)


@dataclass(frozen=True)
class EncoderFault:
    node: str = key("robot", "wheels node", choices=WHEEL_NODES)
    wheel: str = key("left", "wheel whose fault bit is set and whose count freezes", choices=("left", "right"))
    from_s: float = key(0.0, "fault begins", unit="s", ge=0, le=1e6)
    to_s: float = key(0.0, "fault ends", unit="s", ge=0, le=1e6)


@dataclass(frozen=True)
class Interval:
    from_s: float = key(0.0, "begins", unit="s", ge=0, le=1e6)
    to_s: float = key(0.0, "ends", unit="s", ge=0, le=1e6)


@dataclass(frozen=True)
class Silence:
    node: str = key("joint", "node that sends nothing", choices=NODES)
    from_s: float = key(0.0, "silence begins", unit="s", ge=0, le=1e6)
    to_s: float = key(0.0, "silence ends", unit="s", ge=0, le=1e6)


@dataclass(frozen=True)
class Implausible:
    node: str = key("robot", "wheels node whose counts jump for one sample", choices=WHEEL_NODES)
    at_s: float = key(0.0, "time of the jump", unit="s", ge=0, le=1e6)
    ticks: int = key(200_000, "size of the jump added to both counts for that one sample", unit="counts",
                     ge=-(TICKS_MODULUS - 1), le=TICKS_MODULUS - 1)


@dataclass(frozen=True)
class Faults:
    drop: Drop = key(Drop(), "frame loss per node, probability per frame")
    duplicate: float = key(0.0, "probability a node frame is sent twice", ge=0, le=1)
    reorder: bool = key(False, "shuffle the three answers of each sample")
    jitter_s: float = key(0.0, "extra uniform random delay per answer", unit="s", ge=0, le=1)
    restarts: list[Restart] = key([], "nodes that restart")
    encoder_faults: list[EncoderFault] = key([], "encoder fault bit set and count frozen for a while")
    joint_faults: list[Interval] = key([], "hitch encoder sensor fault bit set for a while")
    silent: list[Silence] = key([], "nodes that fall silent for a while")
    garbage_hz: float = key(0.0, "wrong DLC, unknown IDs, RTR and extended frames at this rate", unit="Hz",
                            ge=0, le=10_000)
    error_frames_hz: float = key(0.0, "CAN error frames at this rate where the interface can carry them",
                                 unit="Hz", ge=0, le=10_000)
    implausible: list[Implausible] = key([], "one-sample jumps in a node's counts")

    @property
    def any(self) -> bool:
        """True when the section asks for any fault at all."""
        return self != Faults()


# ----------------------------------------------------------------------------- the file
@dataclass(frozen=True)
class ScenarioFile:
    description: str = key("", "what the scenario shows")
    seed: int = key(1, "seed of every random choice (bumps, noise, faults)")
    rate_hz: float | None = key(None, "sampling rate; null: the configuration's sync.rate_hz", unit="Hz",
                                gt=0, le=5000)
    start: Start = key(Start(), "start pose of the robot and hitch angle of the trailer")
    robot: VehicleOverride = key(VehicleOverride(), "TRUE robot geometry where it differs from the configuration")
    trailer: VehicleOverride = key(VehicleOverride(), "TRUE trailer geometry where it differs")
    hitch: HitchOverride = key(HitchOverride(), "TRUE hitch geometry where it differs")
    systematic: SystematicErrors = key(SystematicErrors(), "UMBmark systematic errors of the true vehicles")
    path: list[PathSegment] = key([], "segments of the robot centre's path, in order")
    speed: Speed = key(Speed(), "speed profile")
    repeat: int = key(1, "drive the path this many times", ge=1, le=10_000)
    bumps: Bumps = key(Bumps(), "bumps per wheel")
    joint: JointSim = key(JointSim(), "hitch encoder noise")
    initial_counts: InitialCounts = key(InitialCounts(), "counter values at the start (to exercise the wrap)")
    runs: list[RunSpec] = key([], "variants run one after another; empty: one run as declared")
    report: str = key("final", "how `ipecd simulate` summarises the runs",
                      choices=("table1", "final", "return", "umbmark"))
    faults: Faults = key(Faults(), "bus faults the emulator injects (the simulation ignores them)")


@dataclass(frozen=True)
class Run:
    """One expanded run of a scenario."""

    index: int
    name: str
    mirror: bool
    bump_side: str | None
    seed: int


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, with the TRUE geometry resolved against the configuration."""

    name: str
    source: Path | None
    description: str
    seed: int
    rate_hz: float | None
    start: Start
    robot: Vehicle  # true
    trailer: Vehicle  # true
    hitch: Hitch  # true
    systematic: SystematicErrors
    motions: tuple[Motion, ...]  # the path, repeated
    speed: Speed
    bumps: Bumps
    joint: JointSim
    initial_counts: InitialCounts
    runs: tuple[Run, ...]
    report: str
    faults: Faults

    def rotation_sense(self, run: int) -> str:
        """"ccw", "cw" or "none": which way run `run` turns overall (UMBmark groups its runs by it)."""
        turning = sum(m.angle_rad for m in self.motions) * (-1 if self.runs[run].mirror else 1)
        return "ccw" if turning > 1e-9 else "cw" if turning < -1e-9 else "none"

    def table1_inputs(self) -> tuple[float, float, float]:
        """(wheel radius, true wheelbase, bump height) of the first declared bump and the vehicle it is
        under, m: Table I's dtheta = dD / b is that vehicle's turn, so b carries its E_b. Table I is
        one bump of one height: a random (per_m) spec has none to report."""
        for wheel in WHEELS:
            specs = getattr(self.bumps, wheel)
            if specs:
                if specs[0].every_m is None:
                    raise ConfigError(f"bumps.{wheel}[0]: report table1 needs a periodic bump (every_m, one "
                                      "height_m), not random ones (per_m)")
                on_robot = wheel.startswith("robot")
                vehicle = self.robot if on_robot else self.trailer
                e_b = (self.systematic.robot if on_robot else self.systematic.trailer).E_b
                return vehicle.wheel_radius_m, vehicle.wheelbase_m * e_b, specs[0].height_m
        raise ConfigError(f"scenario {self.name}: report table1 needs at least one bump")


def _motions(segments: list[PathSegment], repeat: int) -> tuple[Motion, ...]:
    motions = []
    for i, seg in enumerate(segments):
        where = f"path[{i}]"
        if (seg.straight is None) == (seg.arc is None):
            raise ConfigError(f"{where}: give exactly one of `straight` or `arc`")
        if seg.straight == 0.0 or (seg.arc is not None and seg.arc.angle_deg == 0.0):
            key_path = f"{where}.straight" if seg.straight is not None else f"{where}.arc.angle_deg"
            raise ConfigError(f"{key_path}: 0 moves nothing")
        if seg.straight is not None:
            motions.append(Motion("straight", abs(seg.straight), 0.0, reverse=seg.straight < 0))
        elif seg.arc is not None:
            angle = math.radians(seg.arc.angle_deg)
            if seg.arc.radius_m == 0.0:
                if seg.arc.reverse:
                    raise ConfigError(f"{where}.arc.reverse: a turn in place (radius_m 0) has no direction")
                motions.append(Motion("turn", 0.0, angle))
            else:
                motions.append(Motion("arc", seg.arc.radius_m * abs(angle), angle, reverse=seg.arc.reverse))
    return tuple(motions) * repeat


def _check_bumps(bumps: Bumps, robot: Vehicle, trailer: Vehicle) -> None:
    for wheel in WHEELS:
        radius = (robot if wheel.startswith("robot") else trailer).wheel_radius_m
        for i, spec in enumerate(getattr(bumps, wheel)):
            where = f"bumps.{wheel}[{i}]"
            if (spec.every_m is None) == (spec.per_m is None):
                raise ConfigError(f"{where}: give exactly one of `every_m` (periodic) or `per_m` (random)")
            heights = [spec.height_m] if spec.every_m is not None else spec.height_range_m
            if spec.per_m is not None:
                lo_hi = spec.height_range_m
                if len(lo_hi) != 2 or not 0 < lo_hi[0] <= lo_hi[1]:
                    raise ConfigError(f"{where}.height_range_m: {lo_hi!r} is not [min, max] with 0 < min <= max")
            for h in heights:
                if h >= radius:
                    raise ConfigError(f"{where}: a bump of {h} m is not lower than the wheel radius {radius} m")


def _check_faults(faults: Faults) -> None:
    for name in ("encoder_faults", "joint_faults", "silent"):
        for i, item in enumerate(getattr(faults, name)):
            if item.to_s <= item.from_s:
                raise ConfigError(f"faults.{name}[{i}].to_s: {item.to_s} is not > from_s = {item.from_s}")


def _override(nominal: Any, override: Any) -> Any:
    given = {f.name: getattr(override, f.name) for f in dataclasses.fields(override)
             if getattr(override, f.name) is not None}
    return dataclasses.replace(nominal, **given)


def _runs(specs: list[RunSpec], seed: int) -> tuple[Run, ...]:
    runs: list[Run] = []
    for spec in specs or [RunSpec()]:
        base = spec.name or f"run{len(runs)}"  # one name for the spec's `count` runs: run0-1, run0-2, ...
        for k in range(spec.count):
            index = len(runs)
            name = f"{base}-{k + 1}" if spec.count > 1 else base
            run_seed = (spec.seed + k) if spec.seed is not None else seed * 1000 + index
            runs.append(Run(index, name, spec.mirror, spec.bump_side, run_seed))
    first: dict[int, Run] = {}
    for run in runs:  # a seed given twice would make two runs one draw of bumps, jitter and noise
        if run.seed in first:
            raise ConfigError(f"runs: {first[run.seed].name} and {run.name} have the same seed {run.seed}: "
                              "their bumps, jitter and noise would be one draw; give each its own seed")
        first[run.seed] = run
    return tuple(runs)


def from_mapping(data: Any, cfg: Config, name: str = "scenario", source: Path | None = None) -> Scenario:
    """Validate parsed YAML into a Scenario whose true geometry is `cfg`'s with the overrides applied."""
    raw: ScenarioFile = build(ScenarioFile, data)
    motions = _motions(raw.path, raw.repeat)
    if not motions:
        raise ConfigError("path: the scenario has no segment that moves")
    robot = _override(cfg.robot, raw.robot)
    trailer = _override(cfg.trailer, raw.trailer)
    hitch = _override(cfg.hitch, raw.hitch)
    _check_bumps(raw.bumps, robot, trailer)
    _check_faults(raw.faults)
    scenario = Scenario(name=name, source=source, description=raw.description, seed=raw.seed, rate_hz=raw.rate_hz,
                        start=raw.start, robot=robot, trailer=trailer, hitch=hitch, systematic=raw.systematic,
                        motions=motions, speed=raw.speed, bumps=raw.bumps, joint=raw.joint,
                        initial_counts=raw.initial_counts, runs=_runs(raw.runs, raw.seed), report=raw.report,
                        faults=raw.faults)
    if scenario.report == "table1":
        scenario.table1_inputs()  # its bump is checked at load, not after the runs
    return scenario


def describe(cls: Any = ScenarioFile, prefix: str = "") -> list[tuple[str, Any, str, str]]:
    """Every scenario key as (path, default, unit, doc), list items as `key[]`: docs/scenarios.md's table."""
    rows: list[tuple[str, Any, str, str]] = []
    hints = typing.get_type_hints(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        path = f"{prefix}.{f.name}" if prefix else f.name
        tp = hints[f.name]
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = args[0] if args else None
        if dataclasses.is_dataclass(tp):
            rows += describe(tp, path)
        elif typing.get_origin(tp) is list and inner is not None and dataclasses.is_dataclass(inner):
            rows += describe(inner, f"{path}[]")
        elif inner is not None and dataclasses.is_dataclass(inner):
            rows += describe(inner, path)
        else:
            rows.append((path, getattr(defaults, f.name), f.metadata["unit"], f.metadata["doc"]))
    return rows


def available() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def resolve(name_or_path: str | Path) -> Path:
    """A bare name is a shipped scenario (config/scenarios/<name>.yaml), whatever the current directory
    holds; a name with a `/` or a .yaml/.yml suffix is a file path."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or "/" in text:
        return Path(text)
    path = scenarios_dir() / f"{text}.yaml"
    if not path.exists():
        raise ConfigError(f"scenario {text!r}: no such scenario (shipped: {', '.join(available())})")
    return path


def load_scenario(name_or_path: str | Path, cfg: Config) -> Scenario:
    """Load and validate a scenario by shipped name or file path; errors name the file and the key."""
    path = resolve(name_or_path)
    data = read_yaml(path, "scenario")  # a key given twice is refused, as in a configuration
    try:
        return from_mapping(data, cfg, name=path.stem, source=path)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
