"""`ipecd simulate`: drive a scenario's runs through the estimators and compare them with the paper.

Everything runs in this process on the pure world and the pure core, as fast as the CPU goes; the
table printed depends on the scenario's `report` kind (table1, final, return, umbmark).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ipecd.cli import common
from ipecd.errors import ConfigError, IpecdError


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "simulate", help="run a simulated scenario through the estimators and compare them with the paper",
        description="Drive every run of a scenario (config/scenarios/NAME.yaml or a file) through the chosen "
        "estimators, as fast as the CPU allows, and print the scenario's report beside the figures of "
        "Borenstein (IROS '94): table1, final errors, return errors, or UMBmark's E_max,syst.",
        epilog="Examples: ipecd simulate --scenario table1; ipecd simulate --scenario paper-square "
        "--estimator ipec --estimator dead-reckoning --plot square.png")
    parser.add_argument("--scenario", required=True, metavar="NAME|FILE.yaml",
                        help="a shipped scenario (table1, paper-square, rectangle-7x4, umbmark, random-50m, ...) "
                        "or a scenario file")
    parser.add_argument("--estimator", dest="methods", action="append", choices=common.METHODS, metavar="M",
                        help=f"estimation method, repeatable ({', '.join(common.METHODS)}; default: all three)")
    parser.add_argument("--plot", metavar="OUT.png", help="also draw the first run's paths (needs matplotlib)")
    parser.add_argument("--link-error-m", type=float, metavar="M",
                        help="make the TRUE hitch link M longer (negative: shorter) than the scenario's, the "
                        "estimator keeping the nominal one: what an error in the measured link costs")
    parser.add_argument("--joint-noise-rad", type=float, metavar="S",
                        help="Gaussian noise of S rad on the hitch encoder, instead of the scenario's joint.noise_rad")
    parser.add_argument("--joint-bias-rad", type=float, metavar="B",
                        help="mount the TRUE hitch encoder B rad off the joint.zero the estimator is given: what "
                        "a zero set that far off costs (instead of the scenario's joint.bias_rad)")
    common.add_config_option(parser)
    return parser


@dataclass
class RunResult:
    """One run through one estimator: the final error, the RMS position error, and the path if kept."""

    name: str
    dx_m: float
    dy_m: float
    dtheta_rad: float
    rms_m: float
    sense: str  # "cw", "ccw" or "none": which way the run turns overall (UMBmark groups by it)
    path: list[tuple[float, float]] = field(default_factory=list)
    max_abs_phi_rad: float = 0.0  # of the true hitch angle: the world does not stop a jackknife

    @property
    def distance_m(self) -> float:
        return math.hypot(self.dx_m, self.dy_m)


def simulate(scenario: Any, cfg: Any, methods: list[str], keep_paths: bool = False,
             factory: Callable[[Any, str, Any], Any] | None = None
             ) -> tuple[dict[str, list[RunResult]], list[list[tuple[float, float]]]]:
    """Every run of `scenario` through every method: results per method, and the true paths if kept.
    `factory(cfg, method, start)` builds each estimator (default: make_estimator; a benchmark passes
    its own for a variant that is no method of the config)."""
    from ipecd.core import make_estimator
    from ipecd.world import WorldSim, metrics

    make = factory or (lambda c, m, start: make_estimator(c, m, start=start))

    results: dict[str, list[RunResult]] = {m: [] for m in methods}
    truths: list[list[tuple[float, float]]] = []
    for index, run in enumerate(scenario.runs):
        data = list(WorldSim(scenario, cfg, run=index))
        max_phi = max(abs(truth.phi) for _, truth in data)
        if keep_paths and index == 0:
            truths.append([(t.robot.x, t.robot.y) for _, t in data])
        for method in methods:
            est = make(cfg, method, data[0][1].robot)
            pairs = [(est.step(sample), truth) for sample, truth in data]
            err = metrics.final_error(pairs)
            path = [(e.robot.x, e.robot.y) for e, _ in pairs] if keep_paths and index == 0 else []
            results[method].append(RunResult(run.name, err.dx_m, err.dy_m, err.dtheta_rad,
                                             metrics.rms_position_error(pairs), scenario.rotation_sense(index), path,
                                             max_phi))
    return results, truths


def imperfect(scenario: Any, link_error_m: float | None, joint_noise_rad: float | None,
              joint_bias_rad: float | None = None) -> Any:
    """`scenario` with its true link `link_error_m` longer, its joint noise `joint_noise_rad` and its
    encoder `joint_bias_rad` off its zero (None: as declared): the shipped scenarios take all three as
    exact (docs/estimator.md, Sensitivity)."""
    if link_error_m is not None:
        link_m = scenario.hitch.link_length_m + link_error_m
        if not 0 < link_m <= 10:
            raise ConfigError(f"--link-error-m: the true link would be {link_m:g} m, not in (0, 10]")
        scenario = dataclasses.replace(scenario, hitch=dataclasses.replace(scenario.hitch, link_length_m=link_m))
    if joint_noise_rad is not None:
        if not 0 <= joint_noise_rad <= 1:
            raise ConfigError(f"--joint-noise-rad: {joint_noise_rad:g} is not in [0, 1]")
        scenario = dataclasses.replace(scenario, joint=dataclasses.replace(scenario.joint, noise_rad=joint_noise_rad))
    if joint_bias_rad is not None:
        if not -0.1 <= joint_bias_rad <= 0.1:
            raise ConfigError(f"--joint-bias-rad: {joint_bias_rad:g} is not in [-0.1, 0.1]")
        scenario = dataclasses.replace(scenario, joint=dataclasses.replace(scenario.joint, bias_rad=joint_bias_rad))
    return scenario


def _cm(v_m: float) -> str:
    return f"{v_m * 100:8.2f} cm"


def _deg(v_rad: float) -> str:
    return f"{math.degrees(v_rad):8.3f} deg"


def report_table1(scenario: Any, results: dict[str, list[RunResult]]) -> list[str]:
    from ipecd.world import bumps

    radius, wheelbase, height = scenario.table1_inputs()
    d_d, dtheta, e_lat = bumps.table1(radius, wheelbase, height)
    lines = [f"Table I: b = {wheelbase * 1000:.0f} mm, R = {radius * 1000:.0f} mm, h = {height * 1000:.0f} mm",
             f"  linear error      dD          {d_d * 1000:6.2f} mm    (paper: 2.63 mm)",
             f"  orientation error dtheta_a    {math.degrees(dtheta):6.2f} deg   (paper: 0.44 deg)",
             f"  lateral error     e_lat(10 m) {e_lat * 1000:6.0f} mm    (paper: 77 mm)",
             "Driven over that bump and then 10 m straight (lateral error = final y error):"]
    for method, runs in results.items():
        r = runs[0]
        lines.append(f"  {method:15s} e_lat {r.dy_m * 1000:8.1f} mm   heading {_deg(r.dtheta_rad)}")
    return lines


def report_final(scenario: Any, results: dict[str, list[RunResult]]) -> list[str]:
    lines = [f"{'method':15s} {'final dx':>11s} {'final dy':>11s} {'position':>11s} {'heading':>12s} "
             f"{'RMS position':>13s}"]
    for method, runs in results.items():
        for r in runs:
            label = method if len(runs) == 1 else f"{method} {r.name}"
            lines.append(f"{label:15s} {_cm(r.dx_m)} {_cm(r.dy_m)} {_cm(r.distance_m)} {_deg(r.dtheta_rad)} "
                         f"{_cm(r.rms_m)}")
    if scenario.name == "paper-square":
        from ipecd.world import bumps

        lines.append("paper (Fig. 5): dead reckoning 110 cm, 90 cm, 26.0 deg; IPEC 4.2 cm, 4.8 cm, 1.0 deg")
        dr = results.get("dead-reckoning")
        if dr:
            radius, wheelbase, height = scenario.robot.wheel_radius_m, scenario.robot.wheelbase_m, 0.010
            per_bump = bumps.table1(radius, wheelbase, height)[1]
            n_here = abs(dr[0].dtheta_rad) / per_bump
            lines.append(f"why our dead reckoning differs: each Table I bump turns it by {math.degrees(per_bump):.3f}"
                         f" deg and its {math.degrees(abs(dr[0].dtheta_rad)):.1f} deg are {n_here:.0f} of them (the"
                         " left wheel, inside every corner, rolls 16.9 m of the 18 m: 33 bumps at 0.5 m)"
                         f"; the paper's 26.0 deg would take "
                         f"{math.radians(26.0) / per_bump:.0f} such bumps, so its simulator must have made each "
                         "disturbance larger than Table I's (the paper does not say how); positions follow "
                         "the heading.")
    return lines


def report_return(scenario: Any, results: dict[str, list[RunResult]]) -> list[str]:
    lines = [f"{'method':15s} {'worst return':>13s} {'mean return':>12s} {'avg |orientation|':>18s}"]
    avg = {}
    for method, runs in results.items():
        worst = max(r.distance_m for r in runs)
        mean = sum(r.distance_m for r in runs) / len(runs)
        avg[method] = sum(abs(r.dtheta_rad) for r in runs) / len(runs)
        lines.append(f"{method:15s} {_cm(worst):>13s} {_cm(mean):>12s} {_deg(avg[method]):>18s}")
    if "dead-reckoning" in avg and "ipec" in avg and avg["ipec"] > 0:
        ratio = avg["dead-reckoning"] / avg["ipec"]
        lines.append(f"orientation error reduction dead-reckoning / ipec: {ratio:.0f}-fold")
    lines.append("paper (Fig. 7, MDOF vehicle): every IPEC run under 5 cm, 0.3 deg average, more than 20-fold "
                 "reduction of the orientation error")
    return lines


def report_umbmark(scenario: Any, results: dict[str, list[RunResult]]) -> list[str]:
    from ipecd.world import metrics

    lines = [f"{'method':15s} {'E_max,syst':>11s}"]
    emax = {}
    for method, runs in results.items():
        cw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in runs if r.sense == "cw"]
        ccw = [metrics.PoseError(r.dx_m, r.dy_m, r.dtheta_rad) for r in runs if r.sense == "ccw"]
        if not cw or not ccw:
            raise IpecdError(f"scenario {scenario.name}: the umbmark report needs runs turning each way")
        emax[method] = metrics.umbmark_emax_syst(cw, ccw)
        lines.append(f"{method:15s} {_cm(emax[method]):>11s}")
    if "dead-reckoning" in emax and "ipec" in emax and emax["ipec"] > 0:
        lines.append(f"reduction dead-reckoning / ipec: {emax['dead-reckoning'] / emax['ipec']:.0f}-fold")
    return lines


REPORTS = {"table1": report_table1, "final": report_final, "return": report_return, "umbmark": report_umbmark}


def _check_plot(path: str) -> None:
    """--plot's file, checked before the run rather than by savefig after it: matplotlib installed, a
    format it writes (by the suffix, as savefig picks it; none is PNG), and a directory to write in."""
    try:
        from matplotlib.backend_bases import FigureCanvasBase
    except ImportError:
        raise IpecdError("--plot needs matplotlib, which is not installed (pip install matplotlib)") from None
    suffix = Path(path).suffix[1:].lower()
    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix and suffix not in formats:
        raise ConfigError(f"--plot {path}: matplotlib writes no .{suffix} file (it writes "
                          f"{', '.join(sorted(formats))})")
    if not Path(path).parent.is_dir():
        raise ConfigError(f"--plot {path}: {Path(path).parent} is not a directory")


def _plot(path: str, scenario: Any, results: dict[str, list[RunResult]], truth: list[tuple[float, float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(*zip(*truth, strict=True), "k-", lw=2, label="truth")
    for method, runs in results.items():
        ax.plot(*zip(*runs[0].path, strict=True), lw=1, label=method)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{scenario.name}, run {scenario.runs[0].name}")
    ax.legend()
    try:
        fig.savefig(path, dpi=120)
    except (OSError, ValueError) as exc:  # what _check_plot cannot know: a full disk, a directory of that name
        said = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise IpecdError(f"--plot {path}: cannot write: {said}") from exc
    finally:
        plt.close(fig)


def hitch_angle_line(runs: list[RunResult]) -> str:
    """How far the true hitch angle swung: the world follows the link's kinematics past any angle a
    real trailer could reach (a turn in place of more than 66 deg takes the default geometry past 90)."""
    widest = max(runs, key=lambda r: r.max_abs_phi_rad)
    line = f"true hitch angle up to {math.degrees(widest.max_abs_phi_rad):.1f} deg (run {widest.name})"
    if widest.max_abs_phi_rad > math.pi / 2:
        line += ": beyond 90 deg the link swings past the robot's rear; check that the hardware can"
    return line


def run(args: argparse.Namespace) -> int:
    from ipecd.world import load_scenario

    if args.plot:
        _check_plot(args.plot)
    cfg = common.load_config(args)
    scenario = imperfect(load_scenario(args.scenario, cfg), args.link_error_m, args.joint_noise_rad,
                         args.joint_bias_rad)
    methods = list(dict.fromkeys(args.methods)) if args.methods else list(common.METHODS[::-1])
    results, truths = simulate(scenario, cfg, methods, keep_paths=bool(args.plot))
    print(f"scenario {scenario.name}: {scenario.description} ({len(scenario.runs)} run(s))")
    if args.link_error_m is not None or args.joint_noise_rad is not None or args.joint_bias_rad is not None:
        print(f"imperfect: true link {scenario.hitch.link_length_m:g} m (the estimator's "
              f"{cfg.hitch.link_length_m:g} m), joint noise {scenario.joint.noise_rad:g} rad, "
              f"joint bias {scenario.joint.bias_rad:g} rad")
    for line in REPORTS.get(scenario.report, report_final)(scenario, results):
        print(line)
    print(hitch_angle_line(next(iter(results.values()))))
    if args.plot:
        _plot(args.plot, scenario, results, truths[0])
        print(f"plot written to {args.plot}")
    return 0
