"""A* is optimal (checked against brute force) and refuses bad goals with clear codes."""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.base_planner.astar import AStarPlanner, edge_multiplier, path_cost, smooth_path
from amber.services.base_planner.costmap import INSCRIBED, Costmap
from amber.services.base_planner.errors import InObstacle, OffMap, StartInObstacle, Unreachable


def costmap_of(cost: np.ndarray) -> Costmap:
    return Costmap(
        cost=cost.astype(np.uint8),
        distance=np.ones(cost.shape),
        resolution=0.1,
        origin_x=0.0,
        origin_y=0.0,
    )


def brute_force(
    cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int], weight: float
) -> float:
    """Plain Dijkstra over all 8-neighbour edges (no heuristic, no tricks), m."""
    mult = edge_multiplier(cost.astype(np.uint8), weight)
    h, w = cost.shape
    best = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (c, r) = heapq.heappop(heap)
        if (c, r) == goal:
            return d * 0.1
        if d > best[(c, r)]:
            continue
        for dc in (-1, 0, 1):
            for dr in (-1, 0, 1):
                nc, nr = c + dc, r + dr
                if (
                    (dc, dr) == (0, 0)
                    or not (0 <= nc < w and 0 <= nr < h)
                    or not np.isfinite(mult[nr, nc])
                ):
                    continue
                nd = d + math.hypot(dc, dr) * 0.5 * (mult[r, c] + mult[nr, nc])
                if nd < best.get((nc, nr), math.inf):
                    best[(nc, nr)] = nd
                    heapq.heappush(heap, (nd, (nc, nr)))
    return math.inf


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), landmarks=st.sampled_from([0, 3]))
def test_astar_matches_brute_force(seed: int, landmarks: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = rng.integers(4, 14, size=2)
    cost = rng.choice([0, 0, 0, 40, 120, 252, INSCRIBED, 254], size=(h, w)).astype(np.uint8)
    free = np.argwhere(cost < INSCRIBED)
    if len(free) < 2:
        return
    (r0, c0), (r1, c1) = free[rng.choice(len(free), size=2, replace=False)]
    start, goal = (int(c0), int(r0)), (int(c1), int(r1))
    expected = brute_force(cost, start, goal, 3.0)
    planner = AStarPlanner(cost_weight=3.0, landmarks=landmarks)
    cm = costmap_of(cost)
    if not math.isfinite(expected):
        with pytest.raises(Unreachable):
            planner.plan(cm, start, goal)
        return
    path = planner.plan(cm, start, goal)
    assert path.cost == pytest.approx(expected, rel=1e-9)
    assert path.cells[0] == start and path.cells[-1] == goal
    assert path_cost(cm, path.cells, 3.0) == pytest.approx(expected, rel=1e-9)
    steps = np.abs(np.diff(np.asarray(path.cells), axis=0))
    assert steps.max() <= 1  # 8-connected moves only
    assert all(cost[r, c] < INSCRIBED for c, r in path.cells)


def test_bad_goals_get_clear_error_codes() -> None:
    cost = np.zeros((20, 20), dtype=np.uint8)
    cost[:, 10] = 254  # a wall splits the map
    cm = costmap_of(cost)
    planner = AStarPlanner()
    with pytest.raises(OffMap) as off:
        planner.plan(cm, (2, 2), (25, 2))
    assert off.value.code == "goal_off_map"
    with pytest.raises(InObstacle) as inside:
        planner.plan(cm, (2, 2), (10, 5))
    assert inside.value.code == "goal_in_obstacle"
    with pytest.raises(StartInObstacle):
        planner.plan(cm, (10, 2), (2, 2))
    with pytest.raises(Unreachable) as unreachable:
        planner.plan(cm, (2, 2), (15, 5))
    assert unreachable.value.code == "goal_unreachable"


def test_smoothing_shortens_without_crossing_obstacles() -> None:
    cost = np.zeros((30, 30), dtype=np.uint8)
    cost[5:25, 15] = 254
    cm = costmap_of(cost)
    path = AStarPlanner(cost_weight=0.0).plan(cm, (2, 15), (28, 15))
    smooth = smooth_path(cm, path.cells, 0.0)
    assert len(smooth) < len(path.cells)
    length = float(np.sum(np.hypot(*np.diff(smooth, axis=0).T)))
    assert length <= path.cost / 0.1 + 1e-9
    for a, b in itertools.pairwise(smooth):
        for t in np.linspace(0, 1, 50):
            c, r = np.floor(a + t * (b - a) + 0.5).astype(int)
            assert cost[r, c] < INSCRIBED
