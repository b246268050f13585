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
    # on known free space, clear of walls and of the unknown, facing into the unknown half
    cfg = ExploreConfig()
    c, r = np.floor(grid.world_to_grid(np.array([[goal.pose.x, goal.pose.y]]))[0]).astype(int)
    assert safe_cells(grid, cfg)[r, c]
    assert goal.pose.x < f.centroid[0] - cfg.unknown_clearance_m + 1e-9
    assert math.cos(goal.pose.yaw) > math.cos(math.radians(45))
    expected = grid.grid_to_world(goal.frontier.cells + 0.5)
    assert (expected[:, 0] > f.centroid[0]).all()  # what it expects to see is unknown now
    assert len(expected) * RES**2 >= cfg.min_gain_m2


def _shadowed_room() -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """A 6 × 4 m room seen from its left half: a box at x 3.0–3.4 m, y 1.8–2.2 m and the
    wedge behind it (to the wall) still unknown. Returns the data and the wedge's
    (row0, row1, col0, col1) bounds."""
    data = _room(6.0, 4.0)
    box = (2 + 36, 2 + 44, 2 + 60, 2 + 68)  # rows, cols of the box's cells
    data[box[0] : box[1], box[2] : box[3]] = OCCUPIED
    wedge = (box[0] - 4, box[1] + 4, box[3], data.shape[1] - 2)
    data[wedge[0] : wedge[1], wedge[2] : wedge[3]] = UNKNOWN
    data[wedge[0] : wedge[1], -2] = UNKNOWN  # the wall behind it was not seen either
    return data, wedge


def test_a_shadow_behind_an_obstacle_gets_a_goal_beside_it() -> None:
    data, (r0, r1, c0, c1) = _shadowed_room()
    grid = OccupancyMap(data, RES)
    robot = SE2(1.0, 2.0, 0.0)  # where the shadow was cast from, in line with the box
    goal = Explorer().next_goal(grid, robot)
    assert goal is not None
    # a viewpoint off the robot–box line: from there the rays pass beside the box
    assert abs(goal.pose.y - 2.0) > 0.5 or goal.pose.x > (c0 + 2) * RES
    expected = np.floor(goal.frontier.cells).astype(int)
    inside = (
        (expected[:, 1] >= r0)
        & (expected[:, 1] < r1)
        & (expected[:, 0] >= c0)
        & (expected[:, 0] < c1)
    )
    assert inside.mean() > 0.5
    # once the wedge is seen, nothing is left
    data[r0:r1, c0:c1] = FREE
    data[r0:r1, -2] = OCCUPIED
    assert Explorer().next_goal(OccupancyMap(data, RES), robot) is None


def test_unknown_that_a_visit_did_not_resolve_stops_counting() -> None:
    data, _ = _shadowed_room()
    grid = OccupancyMap(data, RES)
    explorer = Explorer()
    robot = SE2(1.0, 2.0, 0.0)
    goals = []
    for _ in range(10):
        goal = explorer.next_goal(grid, robot)
        if goal is None:
            break
        goals.append(goal)
        # the robot got there but saw nothing new (the cells lie out of the lidar's plane)
        explorer.report(goal, succeeded=True, grid=grid)
        robot = goal.pose
    assert 1 <= len(goals) <= ExploreConfig().max_fruitless_goals
    assert explorer.next_goal(grid, robot) is None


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


def test_a_goal_through_a_door_narrower_than_twice_the_goal_clearance() -> None:
    """Two 4 × 4 m rooms joined by a 1.2 m door: the unknown corner behind the partition
    is seen only from the second room, and the path there passes the door (0.6 m to each
    jamb, less than the 0.62 m a goal keeps)."""
    room = _room(8.15, 4.0)
    wall0, wall1 = 2 + 80, 2 + 83  # the partition's cells, x 4.0–4.15 m
    room[2:-2, wall0:wall1] = OCCUPIED
    door0, door1 = 2 + 28, 2 + 52  # y 1.4–2.6 m
    room[door0:door1, wall0:wall1] = FREE
    corner = (2 + 66, 2 + 80, wall1, wall1 + 14)  # rows y 3.3–4.0, cols x 4.15–4.85 m
    room[corner[0] : corner[1], corner[2] : corner[3]] = UNKNOWN
    room[corner[0] : corner[1], wall1 - 1] = UNKNOWN  # the partition's face there too
    grid = OccupancyMap(room, RES)
    goal = Explorer().next_goal(grid, SE2(1.5, 2.0, 0.0))
    assert goal is not None
    assert goal.pose.x > (wall1 + 1) * RES  # in the second room
    # the same with the door closed: nothing reachable sees the corner
    room[door0:door1, wall0:wall1] = OCCUPIED
    assert Explorer().next_goal(OccupancyMap(room, RES), SE2(1.5, 2.0, 0.0)) is None
