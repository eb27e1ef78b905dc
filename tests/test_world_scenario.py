"""Scenario files: every shipped one loads; a wrong one fails with the key's path."""

import dataclasses

import pytest

from ipecd import config
from ipecd.errors import ConfigError
from ipecd.world import Faults, WorldSim, load_scenario
from ipecd.world.scenario import available, from_mapping

CFG = config.load()
PATH = [{"straight": 1.0}]


def test_every_shipped_scenario_loads_and_runs_its_first_samples():
    names = available()
    for name in ("table1", "paper-square", "rectangle-7x4", "umbmark", "random-50m", "fault-drops",
                 "fault-restart", "fault-silent-joint", "fault-garbage", "fault-wrap", "fault-mixed"):
        assert name in names
    for name in names:
        sc = load_scenario(name, CFG)
        assert sc.description and sc.runs
        sim = WorldSim(sc, CFG)
        assert sim.step()[0].seq == 0


def test_shipped_campaigns_and_reports():
    rect = load_scenario("rectangle-7x4", CFG)
    assert (len(rect.runs), rect.report) == (20, "return")
    assert sum(r.mirror for r in rect.runs) == 10
    assert sum(r.bump_side == "right" for r in rect.runs) == 10
    assert [r.name for r in rect.runs[:2]] == ["cw-right-1", "cw-right-2"]
    assert [rect.rotation_sense(i) for i in (0, 9, 10, 19)] == ["cw", "cw", "ccw", "ccw"]
    umb = load_scenario("umbmark", CFG)
    assert (len(umb.runs), umb.report) == (10, "umbmark")
    assert (umb.systematic.robot.E_d, umb.systematic.robot.E_b) == (1.01, 1.02)
    assert [umb.rotation_sense(i) for i in range(10)] == ["cw"] * 5 + ["ccw"] * 5
    assert load_scenario("table1", CFG).rotation_sense(0) == "none"
    assert load_scenario("paper-square", CFG).report == "final"
    t1 = load_scenario("table1", CFG)
    assert t1.report == "table1" and t1.table1_inputs() == (0.075, 0.340, 0.010)


def test_table1_reports_the_bumped_vehicle_with_its_true_wheelbase():
    # the robot's radius and nominal wheelbase were reported whichever wheel was bumped, and E_b ignored
    periodic = [{"every_m": 1.0, "count": 1, "height_m": 0.008}]
    on_trailer = from_mapping({"path": PATH, "report": "table1", "trailer": {"wheelbase_m": 0.5, "wheel_radius_m": 0.1},
                               "systematic": {"trailer": {"E_b": 1.02}}, "bumps": {"trailer_left": periodic}}, CFG)
    assert on_trailer.table1_inputs() == (0.1, pytest.approx(0.5 * 1.02, abs=1e-15), 0.008)
    on_robot = from_mapping({"path": PATH, "report": "table1", "systematic": {"robot": {"E_b": 1.03}},
                             "bumps": {"robot_right": periodic}}, CFG)
    assert on_robot.table1_inputs() == (0.075, pytest.approx(0.340 * 1.03, abs=1e-15), 0.008)


def test_table1_refuses_random_bumps_when_the_scenario_is_loaded():
    # a per_m spec has no single height: its unused height_m (10 mm) was reported as Table I's bump
    with pytest.raises(ConfigError, match=r"^bumps\.trailer_left\[0\]: report table1 needs a periodic bump"):
        from_mapping({"path": PATH, "report": "table1", "bumps": {"trailer_left": [{"per_m": 0.5}]}}, CFG)
    from_mapping({"path": PATH, "bumps": {"trailer_left": [{"per_m": 0.5}]}}, CFG)  # fine in other reports


def test_faults_section_is_parsed_and_defaults_to_none():
    assert not load_scenario("paper-square", CFG).faults.any
    mixed = load_scenario("fault-mixed", CFG).faults
    assert mixed.any and mixed.reorder and mixed.drop.robot == 0.02
    assert mixed.restarts[0].node == "trailer" and mixed.restarts[0].at_s == 5.0
    assert mixed.encoder_faults[0].wheel == "right" and mixed.implausible[0].ticks == -150000
    assert dataclasses.is_dataclass(mixed) and isinstance(mixed, Faults)
    with pytest.raises(dataclasses.FrozenInstanceError):
        mixed.reorder = False  # type: ignore[misc]


def test_a_name_or_a_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("path: [{straight: 2.0}]\nseed: 3\n")
    sc = load_scenario(str(f), CFG)
    assert (sc.name, sc.seed, len(sc.runs)) == ("mine", 3, 1)
    with pytest.raises(ConfigError, match=r"no such scenario.*paper-square"):
        load_scenario("no-such-thing", CFG)


def test_a_bare_name_is_the_shipped_scenario_whatever_the_current_directory_holds(tmp_path, monkeypatch):
    """Review M: a directory or file named like a shipped scenario in the current directory was taken
    instead of it (docs/scenarios.md: a bare name is config/scenarios/<name>.yaml)."""
    (tmp_path / "umbmark").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("umbmark", CFG).name == "umbmark"


def test_the_runs_of_one_count_share_their_name_and_no_two_runs_share_a_seed():
    """Review M: the k-th of a `count` was named after the running index (run0-1, run1-2, run2-3), and
    an explicit seed equal to a derived one made two runs one draw."""
    sc = from_mapping({"path": PATH, "seed": 1, "runs": [{"count": 3}, {"name": "x"}]}, CFG)
    assert [r.name for r in sc.runs] == ["run0-1", "run0-2", "run0-3", "x"]
    with pytest.raises(ConfigError, match=r"^runs: run0 and run1 have the same seed 1000"):
        from_mapping({"path": PATH, "seed": 1, "runs": [{}, {"seed": 1000}]}, CFG)


@pytest.mark.parametrize("data,message", [
    ({"path": PATH, "sped": {}}, r"^sped: unknown key"),
    ({"path": PATH, "speed": {"cruise_mps": "fast"}}, r"^speed.cruise_mps: 'fast' is not a number"),
    ({"path": PATH, "speed": {"cruise_mps": 0}}, r"^speed.cruise_mps: 0.0 is not > 0"),
    ({"path": PATH, "systematic": {"robot": {"E_d": 3}}}, r"^systematic.robot.E_d: 3.0 is not <= 2"),
    ({"path": [{"straight": 1.0, "arc": {}}]}, r"^path\[0\]: give exactly one of"),
    ({"path": [{"straight": 1.0}, {"arc": {"radius_m": -1}}]}, r"^path\[1\].arc.radius_m: -1.0 is not >= 0"),
    ({"path": [{"arc": {"radius_m": 0, "angle_deg": 90, "reverse": True}}]}, r"^path\[0\].arc.reverse"),
    ({"path": []}, r"^path: the scenario has no segment"),
    # a segment of length 0 was an IndexError in the world's stepping
    ({"path": [{"straight": 0.0}]}, r"^path\[0\].straight: 0 moves nothing"),
    ({"path": [{"straight": 1.0}, {"arc": {"radius_m": 1.0, "angle_deg": 0}}]}, r"^path\[1\].arc.angle_deg: 0 moves"),
    ({"path": [{"arc": {"radius_m": 0, "angle_deg": 0}}]}, r"^path\[0\].arc.angle_deg: 0 moves nothing"),
    ({"path": PATH, "bumps": {"robot_left": [{"every_m": 1, "hieght_m": 0.01}]}},
     r"^bumps.robot_left\[0\].hieght_m: unknown key"),
    ({"path": PATH, "bumps": {"robot_left": [{"height_m": 0.01}]}}, r"^bumps.robot_left\[0\]: give exactly one"),
    ({"path": PATH, "bumps": {"trailer_right": [{"every_m": 1, "height_m": 0.08}]}},
     r"^bumps.trailer_right\[0\]: a bump of 0.08 m is not lower than the wheel radius"),
    ({"path": PATH, "bumps": {"robot_right": [{"per_m": 1, "height_range_m": [0.02, 0.01]}]}},
     r"^bumps.robot_right\[0\].height_range_m"),
    ({"path": PATH, "initial_counts": {"robot_left": 1 << 24}}, r"^initial_counts.robot_left: 16777216 is not <="),
    ({"path": PATH, "runs": [{"bump_side": "up"}]}, r"^runs\[0\].bump_side: 'up' is not one of"),
    ({"path": PATH, "report": "pretty"}, r"^report: 'pretty' is not one of"),
    ({"path": PATH, "faults": {"drop": {"robot": 1.5}}}, r"^faults.drop.robot: 1.5 is not <= 1"),
    ({"path": PATH, "faults": {"restarts": [{"node": "wheel", "at_s": 1}]}}, r"^faults.restarts\[0\].node: 'wheel'"),
    ({"path": PATH, "faults": {"silent": [{"node": "joint", "from_s": 3, "to_s": 2}]}},
     r"^faults.silent\[0\].to_s: 2.0 is not > from_s = 3.0"),
    ({"path": PATH, "faults": {"encoder_faults": [{"node": "joint"}]}}, r"^faults.encoder_faults\[0\].node"),
    ({"path": PATH, "faults": {"garbage": 1}}, r"^faults.garbage: unknown key"),
    ({"path": PATH, "seed": True}, r"^seed: True is not an integer"),
    ([1, 2], r"is not a mapping"),
])
def test_validation_errors_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        from_mapping(data, CFG)


def test_file_errors_name_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("path: [{straight: 1.0}]\nspeed: {cruise_mps: -1}\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: speed.cruise_mps: -1.0 is not > 0"):
        load_scenario(f, CFG)
    f.write_text("path: [straight: 1.0\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML"):
        load_scenario(f, CFG)
    with pytest.raises(ConfigError, match=r"cannot read the scenario"):
        load_scenario(tmp_path / "missing.yaml", CFG)


def test_a_scenario_key_given_twice_is_refused(tmp_path):
    """A scenario is a file a user writes like a configuration: a second `speed:` must not silently
    replace the first."""
    f = tmp_path / "twice.yaml"
    f.write_text("path: [{straight: 1.0}]\nspeed: {cruise_mps: 0.2}\nseed: 3\nspeed: {accel_mps2: 0.5}\n")
    with pytest.raises(ConfigError, match=r"twice.yaml: line 4: duplicate key 'speed' \(first at line 2\)$"):
        load_scenario(f, CFG)


def test_a_run_that_does_not_exist():
    sc = from_mapping({"path": PATH}, CFG)
    with pytest.raises(ConfigError, match="run 1 does not exist"):
        WorldSim(sc, CFG, run=1)


def test_docs_describe_every_key_and_every_shipped_scenario():
    import re
    from pathlib import Path

    from ipecd.world.scenario import describe
    text = (Path(__file__).resolve().parent.parent / "docs" / "scenarios.md").read_text()
    for path, *_ in describe():
        documented = re.sub(r"^bumps\.(robot|trailer)_(left|right)", "bumps.<wheel>", path)
        assert f"`{documented}`" in text, documented
    for name in available():
        assert f"| `{name}` |" in text, name
