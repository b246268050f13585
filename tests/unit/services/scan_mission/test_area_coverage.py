"""Area coverage on synthetic measurement grids: the share of a band's 10 × 10 cm cells with
a measurement (a sweep reading's path, or a stop point) within 7.5 cm of the centre."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.scan_mission.report import area_coverage, coverage_cells, wall_samples
from amber.services.scan_mission.scan_points import Wall

WALL = Wall(0, (0.0, 0.0), (2.0, 0.0))  # room on the left: +y
STANDOFF = 0.12
BAND = (0.4, 1.6)


def _points(us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    gu, gv = np.meshgrid(us, vs)
    return np.column_stack([gu.ravel(), np.full(gu.size, STANDOFF), gv.ravel()])


def _coverage(start: np.ndarray, end: np.ndarray | None = None) -> float:
    end = start if end is None else end
    samples = wall_samples(WALL, start, end, np.ones(len(start)), max_distance=STANDOFF + 0.1)
    covered, total = area_coverage(samples, WALL.length, BAND)
    return covered / total


def test_a_point_at_every_cell_centre_covers_everything() -> None:
    cu, cv = coverage_cells(WALL.length, BAND, 0.10)
    assert len(cu) == 20 * 12
    xyz = np.column_stack([cu, np.full(len(cu), STANDOFF), cv])
    assert _coverage(xyz) == 1.0


def test_the_seed_three_rows_cover_only_their_own_cells() -> None:
    # Three rows 0.4 m apart (0.5, 0.9, 1.3 m) every 10 cm: each row lies on the border
    # of two cell rows (5 cm from both centres), so 6 of the band's 12 cell rows.
    xyz = _points(np.arange(0.05, 2.0, 0.1), np.array([0.5, 0.9, 1.3]))
    assert abs(_coverage(xyz) - 6 / 12) < 1e-9


def test_a_sweep_row_covers_its_cells_between_sparse_readings() -> None:
    # One row at 1.05 m swept in 3.5 cm readings: start→end paths, not only their midpoints.
    edges = np.arange(0.0, 2.0 + 1e-9, 0.035)
    start = np.column_stack(
        [edges[:-1], np.full(len(edges) - 1, STANDOFF), np.full(len(edges) - 1, 1.05)]
    )
    end = start.copy()
    end[:, 0] = edges[1:]
    assert abs(_coverage(start, end) - 1 / 12) < 1e-9
    # Rows at 1.0 and 1.15 m: cells centred at 0.95, 1.05 (5 cm from the first) and 1.15
    # are covered; 1.25 is 10 cm from the second row, not covered.
    xyz = _points(np.arange(0.0, 2.0, 0.02), np.array([1.0, 1.15]))
    assert abs(_coverage(xyz) - 3 / 12) < 1e-9


def test_readings_far_from_the_wall_do_not_count() -> None:
    cu, cv = coverage_cells(WALL.length, BAND, 0.10)
    far = np.column_stack([cu, np.full(len(cu), STANDOFF + 0.3), cv])
    assert _coverage(far) == 0.0


@given(
    st.floats(0.0, 0.074),
    st.floats(0.0, 0.074),
    st.integers(0, 19),
    st.integers(0, 11),
)
@settings(max_examples=60, deadline=None, derandomize=True)
def test_one_measurement_covers_exactly_the_cells_within_the_radius(
    du: float, dv: float, i: int, j: int
) -> None:
    cu, cv = coverage_cells(WALL.length, BAND, 0.10)
    centre = np.array([(i + 0.5) * 0.1, BAND[0] + (j + 0.5) * 0.1])
    where = centre + np.array([du, dv]) / np.sqrt(2.0)
    xyz = np.array([[where[0], STANDOFF, where[1]]])
    samples = wall_samples(WALL, xyz, xyz, np.ones(1), max_distance=STANDOFF + 0.1)
    covered, total = area_coverage(samples, WALL.length, BAND)
    expected = int(np.count_nonzero(np.hypot(cu - where[0], cv - where[1]) <= 0.075))
    assert covered == expected >= 1 and total == 240
