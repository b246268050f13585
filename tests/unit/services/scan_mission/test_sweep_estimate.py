"""The path-integrated estimator against the mid-point model on synthetic sweep readings:
long windows (0.35 m/s over 1 s, a 35 cm path each) smear the peak; integrating the model
along each reading's path recovers the source where the mid-point model is biased."""

from __future__ import annotations

import math

import pytest

from amber.common.radiation import PointSource
from amber.services.scan_mission.estimate import PoissonMLEstimator

from .test_estimate_paths import WALLS, _swept_readings


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_path_integration_recovers_a_source_the_mid_point_model_misplaces(seed: int) -> None:
    east = WALLS[1]
    xy = east.point(1.4) - 0.02 * east.normal
    truth = PointSource((float(xy[0]), float(xy[1]), 0.9), 4.0)
    paths, points = _swept_readings([truth], seed=seed, speed=0.35, window=1.0)
    along_path = PoissonMLEstimator().estimate(paths, WALLS)
    mid_point = PoissonMLEstimator().estimate(points, WALLS)
    assert len(along_path.sources) == 1 and len(mid_point.sources) == 1
    error_path = math.dist(along_path.sources[0].position, truth.position)
    error_mid = math.dist(mid_point.sources[0].position, truth.position)
    # Measured: 0.25–0.7 cm along the paths against 2.0 cm at the mid-points.
    assert error_path < 0.01
    assert error_mid > 0.015 and error_path < 0.5 * error_mid
