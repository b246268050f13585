"""Source estimation on synthetic measurements simulated with amber.common.radiation."""

from __future__ import annotations

import math

import numpy as np

from amber.common.radiation import PointSource, dose_rate, sample_counts, wall_slabs
from amber.common.robot import MOUNTS
from amber.common.world import Room
from amber.services.scan_mission.estimate import EstimatorConfig, PoissonMLEstimator, Readings
from amber.services.scan_mission.scan_points import Wall, layout_chain

# A room of the tests' own: 4 × 3 m, concrete-like walls.
OUTLINE = ((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0))
ROOM = Room(outline=OUTLINE, wall_height=2.0, wall_thickness=0.15, attenuation_per_m=15.0)
WALLS = [Wall(i, a, b) for i, (a, b) in enumerate(ROOM.walls())]


def _simulate(
    sources: list[PointSource],
    walls: list[Wall],
    *,
    seed: int,
    background: float = 0.1,
    spacing: float = 0.1,
) -> Readings:
    layout = layout_chain(
        walls, spacing=spacing, heights=[0.5, 0.9, 1.3], standoff=0.08, closed=len(walls) == 4
    )
    positions = np.array([p.position for p in layout.points])
    rate = dose_rate(
        positions,
        sources,
        slabs=wall_slabs(ROOM),
        attenuation_per_m=ROOM.attenuation_per_m,
        background=background,
        detector_radius=MOUNTS.detector_radius,
    )
    rng = np.random.default_rng(seed)
    counts = np.array([sample_counts(r, 1.0, rng) for r in rate], dtype=np.float64)
    return Readings(
        positions, counts, np.ones(len(counts)), np.array([p.wall_id for p in layout.points])
    )


def _behind(wall: Wall, u: float, z: float, depth: float) -> tuple[float, float, float]:
    xy = wall.point(u) - depth * wall.normal
    return (float(xy[0]), float(xy[1]), z)


def test_recovers_known_sources_with_calibrated_uncertainty() -> None:
    east = WALLS[1]
    truth = [
        PointSource(_behind(east, 0.8, 0.7, 0.03), 5.0),
        PointSource(_behind(east, 2.1, 1.2, 0.04), 2.0),
    ]
    readings = _simulate(truth, [east], seed=11)
    estimate = PoissonMLEstimator().estimate(readings, WALLS)
    assert len(estimate.sources) == 2
    for true in truth:
        found = min(estimate.sources, key=lambda s: math.dist(s.position, true.position))
        error = math.dist(found.position, true.position)
        assert error < 0.03
        assert error < 5 * found.position_uncertainty + 0.005
        assert abs(found.dose_rate_1m - true.dose_rate_1m) < 0.25 * true.dose_rate_1m
    assert abs(estimate.background - 0.1) < 0.02


def test_known_attenuation_coefficient_tightens_the_strength() -> None:
    east = WALLS[1]
    truth = [PointSource(_behind(east, 1.5, 1.0, 0.03), 4.0)]
    readings = _simulate(truth, [east], seed=3)
    estimate = PoissonMLEstimator(EstimatorConfig(attenuation_per_m=15.0)).estimate(readings, WALLS)
    assert len(estimate.sources) == 1
    source = estimate.sources[0]
    assert math.dist(source.position, truth[0].position) < 0.02
    assert abs(source.dose_rate_1m - 4.0) < 0.1 * 4.0
    assert abs(source.depth - 0.03) < 0.015


def test_no_false_sources_on_background_only_data() -> None:
    for seed in (1, 2, 3):
        readings = _simulate([], WALLS, seed=seed, background=0.1, spacing=0.2)
        estimate = PoissonMLEstimator().estimate(readings, WALLS)
        assert estimate.sources == []
        assert abs(estimate.background - 0.1) < 0.005


def test_a_source_on_another_wall_is_attributed_to_it() -> None:
    north = WALLS[2]
    truth = [PointSource(_behind(north, 1.0, 1.0, 0.03), 3.0)]
    readings = _simulate(truth, WALLS, seed=8, spacing=0.2)
    estimate = PoissonMLEstimator().estimate(readings, WALLS)
    assert len(estimate.sources) == 1
    assert estimate.sources[0].wall_id == north.wall_id
    assert math.dist(estimate.sources[0].position, truth[0].position) < 0.05


def test_sources_the_data_cannot_localise_are_not_reported() -> None:
    # One row of heights: a source's height (and depth) is barely constrained.
    east = WALLS[1]
    truth = [PointSource(_behind(east, 1.5, 0.9, 0.03), 5.0)]
    layout = layout_chain([east], spacing=0.4, heights=[0.9], standoff=0.08, closed=False)
    positions = np.array([p.position for p in layout.points])
    rate = dose_rate(
        positions,
        truth,
        slabs=wall_slabs(ROOM),
        attenuation_per_m=15.0,
        background=0.1,
        detector_radius=MOUNTS.detector_radius,
    )
    rng = np.random.default_rng(4)
    counts = np.array([sample_counts(r, 1.0, rng) for r in rate], dtype=np.float64)
    readings = Readings(
        positions, counts, np.ones(len(counts)), np.array([p.wall_id for p in layout.points])
    )
    config = EstimatorConfig()
    estimate = PoissonMLEstimator(config).estimate(readings, WALLS)
    assert all(s.position_uncertainty <= config.max_position_sigma for s in estimate.sources)
