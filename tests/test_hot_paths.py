"""The hot-spot fixes of issue 7 keep behaviour: the pose line, the non-finite check, the sampler window.

`pose.dumps` now writes with orjson; the old writer was `json.dumps(msg, separators=(",", ":"),
allow_nan=False)`. Every line must parse to the values the old one did, and NaN/inf must still raise.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
from typing import NamedTuple

import pytest

from ipecd import pose
from ipecd.core.types import Estimate, JointReading, Pose2D, WheelReading
from ipecd.pipeline import _finite
from ipecd.sampler import Sampler


def old_dumps(msg: dict) -> str:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False)


def random_float(rng: random.Random) -> float:
    kind = rng.randrange(6)
    if kind == 0:
        return rng.choice([0.0, -0.0, 1.0, -1.0, math.pi, -math.pi, 5e-324, 1.7976931348623157e308])
    if kind == 1:
        return rng.uniform(-1e-5, 1e-5)  # json writes 1e-06, orjson 0.000001: the same number
    if kind == 2:
        return rng.uniform(-1e6, 1e6)
    if kind == 3:
        return math.ldexp(rng.random(), rng.randrange(-1070, 1020)) * rng.choice([1, -1])
    return rng.uniform(-math.pi, math.pi)


def random_estimate(rng: random.Random) -> Estimate:
    f = lambda: random_float(rng)  # noqa: E731
    covariance = tuple(f() for _ in range(9)) if rng.random() < 0.5 else None
    phi = float("nan") if rng.random() < 0.1 else f()  # no joint reading: phi is written as null
    return Estimate(rng.randrange(2**40), 1.7e9 + rng.random() * 1e6, Pose2D(f(), f(), f()), Pose2D(f(), f(), f()),
                    phi, f(), f(), rng.choice(["ipec", "ipec-1994", "dead-reckoning"]), covariance)


def test_dumps_parses_to_what_json_dumps_wrote_for_many_random_estimates():
    rng = random.Random(7)
    for _ in range(3000):
        msg = pose.estimate_message(random_estimate(rng))
        if rng.random() < 0.2:
            msg["stale"] = ["joint", "trailer"][: rng.randrange(1, 3)]
        text = pose.dumps(msg)
        assert isinstance(text, str) and "\n" not in text and ", " not in text and ": " not in text
        assert json.loads(text) == json.loads(old_dumps(msg))


def test_a_hand_worked_line_reads_back_exactly():
    est = Estimate(3, 12.5, Pose2D(1.0, -2e-05, 0.5), Pose2D(0.25, 0.0, -0.0), float("nan"), 1e-4, 0.0, "ipec")
    text = pose.dumps(pose.estimate_message(est))
    assert json.loads(text) == {
        "stamp": 12.5, "seq": 3, "frame_id": "odom", "robot": {"x": 1.0, "y": -2e-05, "theta": 0.5},
        "trailer": {"x": 0.25, "y": 0.0, "theta": -0.0}, "phi": None,
        "correction": {"robot": 1e-4, "trailer": 0.0}, "method": "ipec"}
    assert list(json.loads(text)) == ["stamp", "seq", "frame_id", "robot", "trailer", "phi", "correction", "method"]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("where", ["robot", "covariance", "stamp"])
def test_nan_and_inf_still_raise_value_error(bad, where):
    est = Estimate(1, 0.0, Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0), 0.0, 0.0, 0.0, "ipec", (0.0,) * 9)
    msg = pose.estimate_message(est)
    if where == "robot":
        msg["robot"]["x"] = bad
    elif where == "covariance":
        msg["covariance"][4] = bad
    else:
        msg["stamp"] = bad
    with pytest.raises(ValueError):
        old_dumps(msg)
    with pytest.raises(ValueError):
        pose.dumps(msg)


def test_what_orjson_refuses_or_would_accept_is_left_to_json_dumps():
    big = {"frames": 2**70, "nested": {"ok": [1, 2.5, None, True, "é"]}}  # orjson refuses ints over 64 bits
    assert json.loads(pose.dumps(big)) == big

    @dataclasses.dataclass
    class NotJson:
        x: float = 1.0

    with pytest.raises(TypeError):  # orjson would write a dataclass; json.dumps never did
        pose.dumps({"x": NotJson()})


def test_finite_checks_the_six_pose_values():
    ok = Estimate(0, 0.0, Pose2D(1.0, 2.0, 3.0), Pose2D(4.0, 5.0, 6.0), math.nan, 0.0, 0.0, "ipec")
    assert _finite(ok)  # phi is not one of them: NaN there is "no joint reading"
    assert _finite(ok._replace(robot=Pose2D(1e308, 1e308, 0.0)))  # the sum overflows; every value is finite
    for i in range(6):
        for bad in (math.nan, math.inf, -math.inf):
            values = [1.0] * 6
            values[i] = bad
            assert not _finite(ok._replace(robot=Pose2D(*values[:3]), trailer=Pose2D(*values[3:])))
    assert not _finite(ok._replace(robot=Pose2D(math.inf, -math.inf, 0.0)))


@pytest.mark.parametrize(("rate_hz", "window"), [(10, 3), (50, 3), (90, 5), (100, 5), (250, 13), (1000, 50),
                                                 (2000, 100), (5000, 100)])
def test_sampler_window_by_rate(rate_hz, window):
    # ceil(0.05 s * rate), at least 3 and at most 100 SYNCs: 90 Hz was 4 (44 ms), 250 Hz 12 (48 ms)
    assert Sampler.for_rate(rate_hz).window_syncs == window


def test_sampler_window_is_never_under_50_ms_below_the_cap_and_20_ms_at_5_khz():
    for tenth_hz in range(1, 50001, 7):
        rate_hz = tenth_hz / 10
        s = Sampler.for_rate(rate_hz)
        assert s.window_syncs / rate_hz >= min(0.05, 100 / rate_hz) - 1e-12, rate_hz
        assert s.window_syncs == 3 or (s.window_syncs - 1) / rate_hz < 0.05  # rounded up by less than a SYNC
        assert s.window_syncs < s.recent_syncs < 128
    assert Sampler.for_rate(5000).window_syncs / 5000 == pytest.approx(0.020)


class Frame(NamedTuple):
    node: str
    counter: int
    reading: object


def test_a_frame_is_late_until_recent_syncs_have_passed_then_an_orphan():
    # emitted samples are no longer forgotten per SYNC: the age is checked where they are looked up
    s = Sampler(window_syncs=1, recent_syncs=3)
    s.on_sync(0, 0.0)
    s.on_node(Frame("robot", 0, WheelReading(1, 1)), 0.001)
    (x,) = s.on_sync(1, 0.01)  # the window is one SYNC: seq 0 leaves without trailer and joint
    assert x.seq == 0 and x.trailer is None
    s.on_sync(2, 0.02)
    s.on_node(Frame("trailer", 0, WheelReading(1, 1)), 0.021)  # seq 0 is 2 SYNCs back: late
    s.on_node(Frame("robot", 0, WheelReading(1, 1)), 0.022)  # it had answered: a duplicate
    assert (s.stats.late, s.stats.duplicates, s.stats.orphans) == (1, 1, 0)
    s.on_sync(3, 0.03)
    s.on_node(Frame("joint", 0, JointReading(5)), 0.031)  # 3 SYNCs back: no recent SYNC had counter 0
    s.on_node(Frame("robot", 0, WheelReading(1, 1)), 0.032)
    assert (s.stats.late, s.stats.duplicates, s.stats.orphans) == (1, 1, 2)
