"""The pose message: a contract that subscribers, log tools and `ipecd replay` are written against.

`<prefix>/pose` and `<prefix>/truth` carry one JSON object per sample, encoding application/json:
{"stamp", "seq", "frame_id": "odom", "robot": {"x", "y", "theta"}, "trailer": {"x", "y", "theta"},
 "phi", "correction": {"robot", "trailer"}, "method"} plus "covariance" (robot x, y, theta, 3x3
row-major) when the estimator has one, "stale" (the silent nodes) while a node is silent, and
"decimation" (N: one sample in N is published, so seq steps by N; 2N or more is a lost pose) while
publish.rate_hz decimates. A truth's stamp and seq are those of the pose of the same sample (the SYNC's
time and number). Metres and radians, x forward, y left, theta counter-clockwise in
(-pi, pi] (REP 103). New fields may be added; none is ever removed or renamed.
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson

from ipecd.core.types import Estimate, Pose2D, Truth

FRAME_ID = "odom"
# Types orjson would write but json.dumps refuses: handed back to json.dumps, which raises as it always did.
_ORJSON_STRICT = orjson.OPT_PASSTHROUGH_DATACLASS | orjson.OPT_PASSTHROUGH_DATETIME | orjson.OPT_PASSTHROUGH_SUBCLASS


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
    """One compact JSON line (NaN is never written: a missing value is null; NaN or inf raises ValueError).

    orjson writes a pose in under a microsecond where json.dumps takes ~13 (float formatting), but it
    writes NaN and inf as null: so a line with a null in it, and anything orjson refuses, is made
    again by json.dumps, which raises on NaN and inf exactly as before. Same values either way."""
    try:
        out = orjson.dumps(msg, option=_ORJSON_STRICT)
    except TypeError:
        return _json_dumps(msg)
    if b"null" in out:
        return _json_dumps(msg)
    return out.decode()


def _json_dumps(msg: dict[str, Any]) -> str:
    return json.dumps(msg, separators=(",", ":"), allow_nan=False)

