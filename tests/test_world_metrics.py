"""Error metrics on hand-made runs."""

import math

import pytest

from ipecd.core.types import Estimate, Pose2D, Truth
from ipecd.world.metrics import (
    PoseError,
    average_abs_orientation_error,
    centre_of_gravity,
    final_error,
    max_position_error,
    pose_error,
    rms_position_error,
    umbmark_emax_syst,
)


def truth(seq, x, y, theta=0.0):
    return Truth(seq, seq * 0.01, Pose2D(x, y, theta), Pose2D(x - 0.8, y, theta), 0.0)


def estimate(seq, x, y, theta=0.0):
    return Estimate(seq, seq * 0.01, Pose2D(x, y, theta), Pose2D(x - 0.8, y + 0.1, theta), 0.0, 0.0, 0.0, "test")


def test_final_error_is_estimate_minus_truth():
    pairs = [(estimate(0, 0, 0), truth(0, 0, 0)), (estimate(1, 1.03, -0.04, 0.1), truth(1, 1.0, 0.0, -0.05))]
    err = final_error(pairs)
    assert err == pytest.approx(PoseError(0.03, -0.04, 0.15))
    assert err.distance_m == pytest.approx(0.05)
    assert final_error(pairs, part="trailer").dy_m == pytest.approx(0.06)


def test_heading_error_wraps():
    err = pose_error(Pose2D(0, 0, math.pi - 0.01), truth(0, 0, 0, -math.pi + 0.01))
    assert err.dtheta_rad == pytest.approx(-0.02)


def test_rms_and_max_position_error():
    pairs = [(Pose2D(3, 0, 0), truth(0, 0, 0)), (Pose2D(0, 4, 0), truth(1, 0, 0))]
    assert rms_position_error(pairs) == pytest.approx(math.sqrt((9 + 16) / 2))
    assert max_position_error(pairs) == 4.0


def test_average_absolute_orientation_error():
    assert average_abs_orientation_error([0.01, -0.03, 0.02]) == pytest.approx(0.02)


def test_umbmark_emax_syst_is_the_larger_centre_of_gravity_distance():
    cw = [PoseError(1, 0, 0), PoseError(3, 0, 0)]  # centre (2, 0)
    ccw = [PoseError(0, 1, 0), PoseError(0, -3, 0)]  # centre (0, -1)
    assert centre_of_gravity(cw) == (2, 0)
    assert umbmark_emax_syst(cw, ccw) == 2.0
    assert umbmark_emax_syst([PoseError(3, 4, 0)], ccw) == 5.0


def test_empty_runs_are_a_clear_error():
    with pytest.raises(ValueError, match="no samples"):
        final_error([])
    with pytest.raises(ValueError, match="no runs"):
        umbmark_emax_syst([], [PoseError(0, 0, 0)])


def test_an_estimate_paired_with_another_samples_truth_is_an_error():
    """One sample off, the error would look small and be wrong: the pairing is checked, not trusted."""
    with pytest.raises(ValueError, match="estimate of sample 2 is paired with the truth of sample 1"):
        pose_error(estimate(2, 1.0, 0.0), truth(1, 1.0, 0.0))
    with pytest.raises(ValueError, match="sample 0 is paired with the truth of sample 1"):
        rms_position_error([(estimate(0, 0, 0), truth(0, 0, 0)), (estimate(0, 0, 0), truth(1, 0, 0))])
    assert pose_error(Pose2D(1.0, 0.0, 0.0), truth(1, 1.0, 0.0)).distance_m == 0.0  # a bare pose has no seq
