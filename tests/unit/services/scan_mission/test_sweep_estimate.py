"""The path-integrated estimator against the mid-point model on synthetic sweep readings:
long windows (0.35 m/s over 1 s, a 35 cm path each) smear the peak; integrating the model
along each reading's path recovers the source where the mid-point model is biased."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.world import Source
from amber.services.scan_mission.estimate import EstimatorConfig, PoissonMLEstimator

from .test_estimate_paths import WALLS, _swept_readings


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_path_integration_recovers_a_source_the_mid_point_model_misplaces(seed: int) -> None:
    east = WALLS[1]
    face = east.point(1.4)
    xy = face - 0.02 * east.normal
    truth_xyz = (float(xy[0]), float(xy[1]), 0.9)
    truth = Source((float(face[0]), float(face[1]), 0.9), 4.0, depth=0.02)
    paths, points = _swept_readings([truth], seed=seed, speed=0.35, window=1.0)
    along_path = PoissonMLEstimator().estimate(paths, WALLS)
    mid_point = PoissonMLEstimator().estimate(points, WALLS)
    assert len(along_path.sources) == 1
    error_path = math.dist(along_path.sources[0].position, truth_xyz)
    assert error_path < 0.01
    # The mid-point model cannot explain the smeared peak with one source where it is:
    # it either misplaces it (2.0 cm, measured with the previous estimator) or, with the
    # split/birth moves, adds a second source to fit the smear.
    errors_mid = sorted(math.dist(s.position, truth_xyz) for s in mid_point.sources)
    assert len(mid_point.sources) != 1 or (
        errors_mid[0] > 0.015 and error_path < 0.5 * errors_mid[0]
    )


def test_births_scored_on_pooled_near_readings_find_the_same_sources() -> None:
    """A birth scores its atoms on the readings near the seed, pooled per few-cm cube
    (the cost of a whole wall's 1 cm sweep readings); it must find what scoring every
    reading one by one finds: the same sources, within a millimetre."""
    east = WALLS[1]
    truths = []
    for u, z, strength in ((0.9, 0.75, 5.0), (1.9, 1.1, 2.0)):
        face = east.point(u)
        truths.append(Source((float(face[0]), float(face[1]), z), strength, depth=0.015))
    paths, _ = _swept_readings(truths, seed=3, speed=0.10, window=0.1)
    exact = PoissonMLEstimator(
        EstimatorConfig(atom_support_radius=math.inf, atom_score_cell=1e-4)
    ).estimate(paths, WALLS)
    pooled = PoissonMLEstimator().estimate(paths, WALLS)
    assert len(pooled.sources) == len(exact.sources) == 2
    for truth in truths:
        xy = np.asarray(truth.position[:2]) - truth.depth * east.normal
        xyz = (float(xy[0]), float(xy[1]), truth.position[2])
        a = min(exact.sources, key=lambda s: math.dist(s.position, xyz))
        b = min(pooled.sources, key=lambda s: math.dist(s.position, xyz))
        assert math.dist(a.position, xyz) < 0.01
        assert math.dist(a.position, b.position) < 0.001
        assert b.dose_rate_1m == pytest.approx(a.dose_rate_1m, rel=0.01)
