"""Frontier extraction and goal choice on synthetic grids."""

from __future__ import annotations

import math

import numpy as np

from amber.common.geometry import SE2
from amber.common.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from amber.services.mapping.config import ExploreConfig
from amber.services.mapping.frontiers import (
    Explorer,
    explored_area_m2,
    extract_frontiers,
    frontier_mask,
    safe_cells,
)

RES = 0.05


def _room(width_m: float, height_m: float) -> np.ndarray:
    """A walled room, all known: free inside, a one-cell wall, unknown outside."""
    w, h = round(width_m / RES) + 4, round(height_m / RES) + 4
    data = np.full((h, w), UNKNOWN, dtype=np.int8)
    data[1:-1, 1:-1] = OCCUPIED
    data[2:-2, 2:-2] = FREE
    return data


def test_a_closed_room_has_no_frontier_and_exploration_is_done() -> None:
    grid = OccupancyMap(_room(4.0, 3.0), RES)
    assert not frontier_mask(grid).any()
    assert extract_frontiers(grid, 0.3) == []
    assert Explorer().next_goal(grid, SE2(2.0, 1.5, 0.0)) is None
    assert math.isclose(explored_area_m2(grid), 4.0 * 3.0, rel_tol=0.01)


def test_an_open_doorway_is_a_frontier_with_a_goal_in_front_of_it() -> None:
    data = _room(6.0, 4.0)
    # the right half of the room is still unknown, seen only up to x = 3 m
    data[2:-2, 2 + 60 :] = UNKNOWN
    data[:, -1] = UNKNOWN
    grid = OccupancyMap(data, RES)
    frontiers = extract_frontiers(grid, 0.3)
    assert len(frontiers) == 1
    f = frontiers[0]
    assert abs(f.centroid[0] - (60 + 1.5) * RES) < 0.06  # the last free column
    assert f.length_m > 3.5
    goal = Explorer().next_goal(grid, SE2(1.0, 1.0, 0.0))
    assert goal is not None
    # on known free space, clear of walls and of the unknown, facing the frontier
    cfg = ExploreConfig()
    c, r = np.floor(grid.world_to_grid(np.array([[goal.pose.x, goal.pose.y]]))[0]).astype(int)
    assert safe_cells(grid, cfg)[r, c]
    assert goal.pose.x < f.centroid[0] - cfg.unknown_clearance_m + 1e-9
    assert (
        abs(
            math.cos(
                goal.pose.yaw - math.atan2(f.centroid[1] - goal.pose.y, f.centroid[0] - goal.pose.x)
            )
            - 1
        )
        < 1e-6
    )


def test_small_gaps_are_ignored_and_unreachable_frontiers_get_no_goal() -> None:
    data = _room(6.0, 4.0)
    data[40, 2] = UNKNOWN  # a one-cell hole in the free space by the wall: too short
    grid = OccupancyMap(data, RES)
    assert extract_frontiers(grid, 0.3) == []
    # a second, sealed room whose far side is unknown: no path to it
    data2 = np.full((84, 250), UNKNOWN, dtype=np.int8)
    data2[:, :124] = _room(6.0, 4.0)
    sealed = _room(4.0, 4.0)
    sealed[2:-2, 50:] = UNKNOWN
    data2[:, 130 : 130 + sealed.shape[1]] = sealed
    grid2 = OccupancyMap(data2, RES)
    assert len(extract_frontiers(grid2, 0.3)) == 1
    assert Explorer().next_goal(grid2, SE2(1.0, 1.0, 0.0)) is None


def test_failed_goals_are_not_retried_and_repeated_failures_stop() -> None:
    data = _room(6.0, 4.0)
    data[2:-2, 62:] = UNKNOWN
    grid = OccupancyMap(data, RES)
    explorer = Explorer(ExploreConfig(max_goal_failures=3))
    seen = []
    for _ in range(3):
        goal = explorer.next_goal(grid, SE2(1.0, 1.0, 0.0))
        assert goal is not None
        assert all(math.hypot(goal.pose.x - x, goal.pose.y - y) > 0.4 for x, y in seen)
        seen.append((goal.pose.x, goal.pose.y))
        explorer.report(goal, succeeded=False)
    assert explorer.next_goal(grid, SE2(1.0, 1.0, 0.0)) is None
