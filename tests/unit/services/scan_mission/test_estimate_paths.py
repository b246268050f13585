"""Readings integrated along a detector path (sweeps) and rows with or without paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.world import Room, Source, World
from amber.services.scan_mission.estimate import (
    PoissonMLEstimator,
    Readings,
    readings_from_rows,
)
from amber.services.scan_mission.scan_points import Wall
from amber.services.sim.radiation import RadiationField

ROOM = Room(
    outline=((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)),
    wall_thickness=0.15,
    attenuation_per_m=15.0,
)
WALLS = [Wall(i, a, b) for i, (a, b) in enumerate(ROOM.walls())]


@given(
    st.lists(
        st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.0, 0.5), st.booleans()),
        min_size=1,
        max_size=12,
    )
)
@settings(max_examples=60, deadline=None)
def test_sub_samples_cover_each_path_with_unit_weight(
    rows: list[tuple[float, float, float, bool]],
) -> None:
    start = np.array([[x, y, 1.0] for x, y, _, _ in rows])
    direction = np.array([[1.0, 0.0, 0.0]])
    end = (
        start + np.array([[length if moving else 0.0] for _, _, length, moving in rows]) * direction
    )
    readings = Readings.from_paths(
        start, end, np.ones(len(rows)), np.ones(len(rows)), np.zeros(len(rows), dtype=np.int64)
    )
    points, owner, weight = readings.sample_points(step=0.01)
    assert np.allclose(np.bincount(owner, weights=weight, minlength=len(rows)), 1.0)
    for i in range(len(rows)):
        mine = points[owner == i]
        # The sub-samples' mean is the path midpoint, and none leaves the path.
        assert np.allclose(mine.mean(axis=0), (start[i] + end[i]) / 2.0, atol=1e-9)
        assert np.all(mine[:, 0] >= start[i, 0] - 1e-9)
        assert np.all(mine[:, 0] <= end[i, 0] + 1e-9)
        length = float(np.linalg.norm(end[i] - start[i]))
        assert len(mine) == max(1, math.ceil(length / 0.01 - 1e-9))


def _swept_readings(
    truth: list[Source], seed: int, *, speed: float, window: float
) -> tuple[Readings, Readings]:
    """Counts of back-to-back windows along rows of the east wall, integrated finely
    (1 mm steps) from the sim's realistic model; as path readings and as midpoints."""
    east = WALLS[1]
    field = RadiationField(World(name="t", room=ROOM, sources=tuple(truth), background=0.1))
    standoff = 0.10
    rng = np.random.default_rng(seed)
    starts, ends, counts = [], [], []
    for height in (0.6, 0.9, 1.2):
        u = 0.3
        while u + speed * window <= 2.7:
            a = east.point(u) + standoff * east.normal
            b = east.point(u + speed * window) + standoff * east.normal
            fine = np.linspace(0.0, 1.0, 101)
            path = np.array([[*(a + t * (b - a)), height] for t in fine])
            axes = np.tile([-east.normal[0], -east.normal[1], 0.0], (len(path), 1))
            rate = field.count_rate(path, axes)
            mean = float(np.trapezoid(rate, fine))
            counts.append(rng.poisson(mean * window))
            starts.append([*a, height])
            ends.append([*b, height])
            u += speed * window
    n = len(counts)
    ids = np.full(n, east.wall_id, dtype=np.int64)
    paths = Readings.from_paths(
        np.array(starts), np.array(ends), np.array(counts), np.full(n, window), ids
    )
    points = Readings(paths.positions, paths.counts, paths.dwell_s, ids)
    return paths, points


def test_a_sweep_is_fitted_along_its_paths() -> None:
    east = WALLS[1]
    face = east.point(1.4)
    truth = [Source((float(face[0]), float(face[1]), 0.9), 4.0, depth=0.02)]
    paths, points = _swept_readings(truth, seed=5, speed=0.10, window=1.0)
    estimate = PoissonMLEstimator().estimate(paths, WALLS)
    assert len(estimate.sources) == 1
    found = estimate.sources[0]
    xy = face - 0.02 * east.normal
    assert math.dist(found.position, (xy[0], xy[1], 0.9)) < 0.02
    assert found.dose_rate_1m == pytest.approx(4.0, rel=0.15)
    # The point approximation of the same 10 cm windows fits worse (it ignores the
    # smearing of the peak over the window).
    naive = PoissonMLEstimator().estimate(points, WALLS)
    assert naive.nll > estimate.nll


def test_rows_with_and_without_paths_and_live_time() -> None:
    base = {"status": "measured", "counts": 10, "dwell_s": 1.0, "wall_id": 1}
    point_rows = [
        {**base, "x": 3.9, "y": 1.0, "z": 0.9},
        {**base, "x": 3.9, "y": 1.1, "z": 0.9, "status": "unreachable"},
    ]
    readings = readings_from_rows(point_rows)
    assert len(readings) == 1
    assert readings.path_start is None and readings.live_time_s is None
    sweep = {
        **base,
        "x": 3.9,
        "y": 1.05,
        "z": 0.9,
        "start_x": 3.9,
        "start_y": 1.0,
        "start_z": 0.9,
        "end_x": 3.9,
        "end_y": 1.1,
        "end_z": 0.9,
    }
    mixed = readings_from_rows([point_rows[0], sweep])
    assert mixed.path_start is not None and mixed.path_end is not None
    # The point row is a zero-length path at its position; the sweep keeps its ends.
    assert np.allclose(mixed.path_start[0], mixed.path_end[0])
    assert np.allclose(mixed.path_start[1], [3.9, 1.0, 0.9])
    assert np.allclose(mixed.path_end[1], [3.9, 1.1, 0.9])
    _, owner, _ = mixed.sample_points(step=0.01)
    assert np.sum(owner == 0) == 1 and np.sum(owner == 1) == 10
    live = readings_from_rows(
        [{**point_rows[0], "live_time_s": 0.9}, {**sweep, "live_time_s": 0.8}]
    )
    assert live.live_time_s is not None and np.allclose(live.live_time_s, [0.9, 0.8])
    partial = readings_from_rows([{**point_rows[0], "live_time_s": 0.9}, sweep])
    assert partial.live_time_s is None
