"""The pose message: a contract that subscribers, log tools and `ipecd replay` are written against.

`<prefix>/pose` and `<prefix>/truth` carry one JSON object per sample, encoding application/json:
{"stamp", "seq", "frame_id": "odom", "robot": {"x", "y", "theta"}, "trailer": {"x", "y", "theta"},
 "phi", "correction": {"robot", "trailer"}, "method"} plus "covariance" (robot x, y, theta, 3x3
row-major) when the estimator has one. Metres and radians, x forward, y left, theta counter-clockwise
in (-pi, pi] (REP 103). New fields may be added; none is ever removed or renamed.
"""

from __future__ import annotations

import json
import math
from typing import Any

from ipecd.core.types import Estimate, Pose2D, Truth

FRAME_ID = "odom"


def _pose(p: Pose2D) -> dict[str, float]:
    return {"x": p.x, "y": p.y, "theta": p.theta}


def _number(v: float) -> float | None:
    return None if math.isnan(v) else v


def estimate_message(est: Estimate) -> dict[str, Any]:
    msg: dict[str, Any] = {
        "stamp": est.stamp, "seq": est.seq, "frame_id": FRAME_ID,
        "robot": _pose(est.robot), "trailer": _pose(est.trailer), "phi": _number(est.phi),
        "correction": {"robot": est.correction_robot, "trailer": est.correction_trailer},
        "method": est.method,
    }
    if est.covariance is not None:
        msg["covariance"] = list(est.covariance)
    return msg


def truth_message(truth: Truth) -> dict[str, Any]:
    return {
        "stamp": truth.stamp, "seq": truth.seq, "frame_id": FRAME_ID,
        "robot": _pose(truth.robot), "trailer": _pose(truth.trailer), "phi": truth.phi,
        "correction": {"robot": 0.0, "trailer": 0.0}, "method": "truth",
    }


def dumps(msg: dict[str, Any]) -> str:
    """One compact JSON line (NaN is never written: a missing value is null)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False)


def robot_pose(msg: dict[str, Any]) -> Pose2D:
    r = msg["robot"]
    return Pose2D(float(r["x"]), float(r["y"]), float(r["theta"]))
