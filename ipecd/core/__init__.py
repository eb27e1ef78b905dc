"""The pure estimation core: the standard library only; no bus, clock, file or network.

`make_estimator(cfg, method=None)` builds one of the methods of docs/estimator.md; every estimator has
`step(Sample) -> Estimate`, `set_pose(Pose2D)` and `stats` (an `EstimatorStats`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ipecd.config import Config
    from ipecd.core.base import EstimatorBase
    from ipecd.core.types import Pose2D

METHODS = ("ipec", "ipec-1994", "dead-reckoning")


def make_estimator(cfg: Config, method: str | None = None, start: Pose2D | None = None) -> EstimatorBase:
    """The estimator named by `method` (default: `cfg.estimator.method`), starting at `start` (default:
    the origin). The estimator modules are imported here, so that importing ipecd.core.types is cheap."""
    from ipecd.core.types import Pose2D
    from ipecd.errors import ConfigError

    name = cfg.estimator.method if method is None else method
    pose = Pose2D(0.0, 0.0, 0.0) if start is None else start
    if name == "ipec":
        from ipecd.core.ipec import Ipec

        return Ipec(cfg, pose)
    if name == "ipec-1994":
        from ipecd.core.ipec1994 import Ipec1994

        return Ipec1994(cfg, pose)
    if name == "dead-reckoning":
        from ipecd.core.dead_reckoning import DeadReckoning

        return DeadReckoning(cfg, pose)
    raise ConfigError(f"estimator.method: {name!r} is not one of {', '.join(map(repr, METHODS))}")
