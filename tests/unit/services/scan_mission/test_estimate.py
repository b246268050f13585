"""Source estimation on synthetic readings from the sim's realistic radiation physics
(which the estimator does not share): whole fits and each model move."""

from __future__ import annotations

import math

import numpy as np

from amber.common.world import Room, World
from amber.services.scan_mission.estimate import (
    EstimatorConfig,
    PoissonMLEstimator,
    Readings,
    _Context,
    _Fit,
)
from amber.services.scan_mission.scan_points import Wall, layout_chain
from amber.services.sim.radiation import PointSource, RadiationField, RealisticPhysics

# A room of the tests' own: 4 × 3 m, concrete-like walls.
OUTLINE = ((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0))
ROOM = Room(outline=OUTLINE, wall_height=2.0, wall_thickness=0.15, attenuation_per_m=15.0)
WALLS = [Wall(i, a, b) for i, (a, b) in enumerate(ROOM.walls())]
#: A 0.1 µSv/h isotropic background as the realistic detector records it.
SEEN_BACKGROUND = 0.1 * (1.0 - RealisticPhysics().angular_contrast / 2.0)


class _Truth(RadiationField):
    """The realistic field of ``sources`` (given as map points) in ``room``."""

    def __init__(self, room: Room, sources: list[PointSource], background: float) -> None:
        super().__init__(World(name="t", room=room, background=background))
        self.sources = list(sources)
        self._points = np.array([s.position for s in sources]).reshape(-1, 3)
        self._strengths = np.array([s.dose_rate_1m for s in sources])


def _readings(
    field: RadiationField, layout_points: list, seed: int, dwell: float = 1.0
) -> Readings:
    positions = np.array([p.position for p in layout_points])
    axes = np.array([[p.into_wall[0], p.into_wall[1], 0.0] for p in layout_points])
    rng = np.random.default_rng(seed)
    counts = rng.poisson(field.count_rate(positions, axes) * dwell).astype(np.float64)
    return Readings(
        positions,
        counts,
        np.full(len(counts), dwell),
        np.array([p.wall_id for p in layout_points]),
    )


def _simulate(
    sources: list[PointSource],
    walls: list[Wall],
    *,
    seed: int,
    background: float = 0.1,
    spacing: float = 0.1,
    room: Room = ROOM,
    standoff: float = 0.08,
) -> Readings:
    layout = layout_chain(
        walls, spacing=spacing, heights=[0.5, 0.9, 1.3], standoff=standoff, closed=len(walls) == 4
    )
    return _readings(_Truth(room, sources, background), layout.points, seed)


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
    # The background as the detector sees it: isotropic, so at its mean angular response.
    assert abs(estimate.background - SEEN_BACKGROUND) < 0.03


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
        assert abs(estimate.background - SEEN_BACKGROUND) < 0.005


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
    readings = _readings(_Truth(ROOM, truth, 0.1), layout.points, seed=4)
    config = EstimatorConfig()
    estimate = PoissonMLEstimator(config).estimate(readings, WALLS)
    assert all(s.position_uncertainty <= config.max_position_sigma for s in estimate.sources)


# ----------------------------------------------------------------------------- moves


def _fit_of(
    estimator: PoissonMLEstimator,
    readings: Readings,
    sources: list[tuple[int, float, float, float, float]],
) -> tuple[_Context, _Fit]:
    """A refitted model from starting sources (wall, u, z, depth, D1m)."""
    ctx = _Context(readings, WALLS, estimator.config)
    estimator._log_n = math.log(ctx.n)
    mu = estimator.config.attenuation_per_m
    theta = [x for w, u, z, d, s in sources for x in (u, z, d, math.log(s))]
    tail = ([] if mu is not None or not sources else [12.0]) + [math.log(0.1)]
    return ctx, estimator._fit(ctx, [s[0] for s in sources], np.array(theta + tail))


def test_birth_finds_a_source_from_background_only() -> None:
    east = WALLS[1]
    truth = [PointSource(_behind(east, 1.3, 1.0, 0.02), 3.0)]
    readings = _simulate(truth, [east], seed=21, standoff=0.12)
    estimator = PoissonMLEstimator()
    ctx, empty = _fit_of(estimator, readings, [])
    born = estimator._birth(ctx, empty)
    assert born is not None and len(born.walls) == 1
    assert born.bic < empty.bic - estimator.config.bic_margin
    u, z = born.theta[0], born.theta[1]
    assert math.hypot(u - 1.3, z - 1.0) < 0.03


def test_split_separates_a_close_pair_fitted_as_one() -> None:
    east = WALLS[1]
    truth = [
        PointSource(_behind(east, 1.35, 0.9, 0.02), 3.0),
        PointSource(_behind(east, 1.60, 0.9, 0.02), 3.0),
    ]
    readings = _simulate(truth, [east], seed=22, standoff=0.12)
    estimator = PoissonMLEstimator()
    ctx, one = _fit_of(estimator, readings, [(1, 1.475, 0.9, 0.02, 6.0)])
    split = estimator._best_split(ctx, one)
    assert split is not None and len(split.walls) == 2
    assert split.bic < one.bic - estimator.config.bic_margin
    found = sorted(float(split.theta[4 * k]) for k in range(2))
    assert abs(found[0] - 1.35) < 0.03 and abs(found[1] - 1.60) < 0.03


def test_merge_joins_one_source_fitted_as_two() -> None:
    east = WALLS[1]
    truth = [PointSource(_behind(east, 1.5, 0.9, 0.02), 4.0)]
    readings = _simulate(truth, [east], seed=23, standoff=0.12)
    estimator = PoissonMLEstimator()
    ctx, two = _fit_of(estimator, readings, [(1, 1.47, 0.9, 0.02, 2.0), (1, 1.53, 0.9, 0.02, 2.0)])
    merged = estimator._best_merge(ctx, two)
    assert merged is not None and len(merged.walls) == 1
    assert merged.bic < two.bic
    assert abs(float(merged.theta[0]) - 1.5) < 0.02


def test_death_removes_a_source_the_data_do_not_need() -> None:
    east = WALLS[1]
    truth = [PointSource(_behind(east, 1.0, 0.9, 0.02), 4.0)]
    readings = _simulate(truth, [east], seed=24, standoff=0.12)
    estimator = PoissonMLEstimator()
    ctx, fit = _fit_of(estimator, readings, [(1, 1.0, 0.9, 0.02, 4.0), (1, 2.4, 1.3, 0.02, 0.01)])
    reduced = estimator._eliminate(ctx, fit)
    assert len(reduced.walls) == 1
    assert abs(float(reduced.theta[0]) - 1.0) < 0.02


def test_sources_stay_where_the_detector_looked() -> None:
    # Only the middle of the east wall is measured: a fit started beyond it is held at
    # the edge of the seen range (plus the margin), never in unseen wall.
    east = WALLS[1]
    layout = layout_chain([east], spacing=0.1, heights=[0.5, 0.9, 1.3], standoff=0.12, closed=False)
    points = [p for p in layout.points if 1.0 <= p.u <= 2.0]
    truth = [PointSource(_behind(east, 2.6, 0.9, 0.02), 5.0)]
    readings = _readings(_Truth(ROOM, truth, 0.1), points, seed=25)
    estimate = PoissonMLEstimator().estimate(readings, WALLS)
    margin = EstimatorConfig().u_margin
    assert all(1.0 - margin - 1e-6 <= s.u <= 2.0 + margin + 1e-6 for s in estimate.sources)
    assert all(0.0 <= s.depth <= EstimatorConfig().max_depth + 1e-9 for s in estimate.sources)


def test_covariance_is_calibrated_on_a_seeded_set() -> None:
    # 16 single sources at random places, depths and strengths; the squared Mahalanobis
    # distance of the true position averages 3 (three axes) if the covariance is right.
    # This checks the Fisher part on a survey's layout; the systematic floors on top of it
    # are fitted to the mission's layout by the characterisation bench (test_calibration).
    east = WALLS[1]
    rng = np.random.default_rng(30)
    d2, inside = [], 0
    for seed in range(16):
        u, z = rng.uniform(0.5, 2.5), rng.uniform(0.6, 1.2)
        depth, strength = rng.uniform(0.0, 0.05), rng.uniform(1.0, 8.0)
        truth = PointSource(_behind(east, u, z, depth), strength)
        readings = _simulate([truth], [east], seed=100 + seed, standoff=0.12)
        estimate = PoissonMLEstimator().estimate(readings, WALLS)
        assert len(estimate.sources) == 1
        found = estimate.sources[0]
        delta = np.subtract(truth.position, found.position)
        m = math.sqrt(
            float(delta @ np.linalg.solve(found.statistical_position_covariance(), delta))
        )
        d2.append(m * m)
        inside += m <= math.sqrt(8.02)  # the 2σ (95.45 %) region of a 3-D Gaussian
    assert 1.0 < float(np.mean(d2)) < 6.0
    assert inside >= 12
