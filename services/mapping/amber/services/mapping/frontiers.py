"""Frontier exploration (Yamauchi, "A frontier-based approach for autonomous
exploration", CIRA 1997), choosing the nearest reachable frontier first with a bonus
for long frontiers and remembering goals that failed or saw nothing new.

A *frontier cell* is a known-free cell with an unknown 4-neighbour; frontier cells are
grouped 8-connected into frontiers. A goal for a frontier is a free cell

* at least ``goal_clearance_m`` from every occupied cell (the base can turn there),
* at least ``unknown_clearance_m`` from every unknown cell (the footprint stays on known
  floor: unknown space is never free),
* connected to the robot through such cells (so the base planner, which plans only on
  known free cells, can reach it),
* within ``view_distance_m`` of the frontier,

minimising the path length from the robot plus the distance to the frontier; its yaw
faces the frontier's centroid. No bus here: :class:`Explorer` is driven by the node.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.geometry import SE2
from amber.common.occupancy import OccupancyMap
from amber.services.mapping.config import ExploreConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_FOUR = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool)
_EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class Frontier:
    """One frontier: its cells and where it is.

    Attributes:
        cells: (N, 2) int (col, row) grid cells.
        centroid: Mean of the cell centres in ``map`` (x, y), m.
        length_m: Cell count × resolution, m.
    """

    cells: NDArray[np.int64]
    centroid: tuple[float, float]
    length_m: float


@dataclass(frozen=True)
class ExploreGoal:
    """A navigation goal chosen for a frontier (``map``, m / rad)."""

    pose: SE2
    frontier: Frontier
    path_length_m: float


def frontier_mask(grid: OccupancyMap) -> BoolArray:
    """Free cells with an unknown 4-neighbour (cells beyond the grid count as unknown)."""
    free = grid.free()
    unknown = np.pad(grid.unknown(), 1, constant_values=True)
    near_unknown = ndimage.binary_dilation(unknown, structure=_FOUR)[1:-1, 1:-1]
    return np.asarray(free & near_unknown, dtype=bool)


def extract_frontiers(grid: OccupancyMap, min_length_m: float) -> list[Frontier]:
    """Frontiers of at least ``min_length_m``, longest first."""
    mask = frontier_mask(grid)
    labels, count = ndimage.label(mask, structure=_EIGHT)
    out = []
    for k in range(1, count + 1):
        rows, cols = np.nonzero(labels == k)
        length = len(rows) * grid.resolution
        if length < min_length_m:
            continue
        centres = grid.grid_to_world(np.column_stack([cols + 0.5, rows + 0.5]))
        cx, cy = centres.mean(axis=0)
        out.append(Frontier(np.column_stack([cols, rows]), (float(cx), float(cy)), length))
    out.sort(key=lambda f: -f.length_m)
    return out


def safe_cells(grid: OccupancyMap, config: ExploreConfig) -> BoolArray:
    """Free cells far enough from occupied and from unknown cells to be goals."""
    free = grid.free()
    res = grid.resolution
    d_occ = ndimage.distance_transform_edt(~grid.occupied()) * res
    d_unk = ndimage.distance_transform_edt(~np.pad(grid.unknown(), 1, constant_values=True))
    d_unk = d_unk[1:-1, 1:-1] * res
    return np.asarray(
        free & (d_occ >= config.goal_clearance_m) & (d_unk >= config.unknown_clearance_m),
        dtype=bool,
    )


def path_lengths(passable: BoolArray, start: tuple[int, int]) -> FloatArray:
    """8-connected path length (cells) from ``start`` (col, row) over ``passable``
    cells; inf where unreachable. Dijkstra with the octile step costs."""
    h, w = passable.shape
    dist = np.full((h, w), np.inf)
    c0, r0 = start
    if not (0 <= c0 < w and 0 <= r0 < h) or not passable[r0, c0]:
        return dist
    dist[r0, c0] = 0.0
    heap: list[tuple[float, int, int]] = [(0.0, r0, c0)]
    steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0)] + [
        (dr, dc, math.sqrt(2.0)) for dr in (-1, 1) for dc in (-1, 1)
    ]
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr, dc, cost in steps:
            rr, cc = r + dr, c + dc
            if 0 <= rr < h and 0 <= cc < w and passable[rr, cc]:
                nd = d + cost
                if nd < dist[rr, cc]:
                    dist[rr, cc] = nd
                    heapq.heappush(heap, (nd, rr, cc))
    return dist


def _nearest_cell(mask: BoolArray, col: float, row: float) -> tuple[int, int] | None:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return None
    k = int(np.argmin(np.hypot(cols + 0.5 - col, rows + 0.5 - row)))
    return int(cols[k]), int(rows[k])


@dataclass
class Explorer:
    """Chooses frontier goals and remembers what failed (see module docstring).

    Attributes:
        config: Exploration tunables.
        failed: Goal positions that the navigator rejected or aborted, ``map`` m.
        reached: (goal position, frontier centroid) of goals reached, ``map`` m.
        failures_in_row: Consecutive failed goals.
    """

    config: ExploreConfig = field(default_factory=ExploreConfig)
    failed: list[tuple[float, float]] = field(default_factory=list)
    reached: list[tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=list)
    failures_in_row: int = 0

    def next_goal(self, grid: OccupancyMap, robot: SE2) -> ExploreGoal | None:
        """The best goal on ``grid`` for a robot at ``robot``; None when no reachable
        frontier is left (exploration is complete) or too many goals failed in a row."""
        cfg = self.config
        if self.failures_in_row >= cfg.max_goal_failures:
            return None
        frontiers = [f for f in extract_frontiers(grid, cfg.min_frontier_m) if not self._spent(f)]
        if not frontiers:
            return None
        safe = safe_cells(grid, cfg)
        rc = grid.world_to_grid(np.array([[robot.x, robot.y]]))[0]
        # the robot itself may stand closer to a wall than the goal clearance: start the
        # search from the nearest cell that qualifies and is connected on free cells
        start = _nearest_cell(safe, float(rc[0]), float(rc[1]))
        if start is None:
            return None
        lengths = path_lengths(safe, start) * grid.resolution
        lengths += math.hypot(start[0] + 0.5 - rc[0], start[1] + 0.5 - rc[1]) * grid.resolution
        reachable = np.isfinite(lengths)
        for fx, fy in self.failed:
            near = self._disc(grid, fx, fy, cfg.blacklist_radius_m)
            reachable &= ~near
        if not reachable.any():
            return None
        best: ExploreGoal | None = None
        best_cost = math.inf
        for frontier in frontiers:
            seed = np.ones(grid.data.shape, dtype=bool)
            seed[frontier.cells[:, 1], frontier.cells[:, 0]] = False
            to_frontier = ndimage.distance_transform_edt(seed) * grid.resolution
            ok = reachable & (to_frontier <= cfg.view_distance_m)
            if not ok.any():
                continue
            cost = np.where(ok, lengths + to_frontier, np.inf)
            cell = self._visible_best(grid, cost, frontier)
            if cell is None:
                continue
            r, c = cell
            total = float(cost[r, c]) - cfg.size_weight_m * frontier.length_m
            if total < best_cost:
                x, y = grid.grid_to_world(np.array([[c + 0.5, r + 0.5]]))[0]
                yaw = math.atan2(frontier.centroid[1] - y, frontier.centroid[0] - x)
                best_cost = total
                best = ExploreGoal(SE2(float(x), float(y), yaw), frontier, float(lengths[r, c]))
        return best

    def _visible_best(
        self, grid: OccupancyMap, cost: FloatArray, frontier: Frontier
    ) -> tuple[int, int] | None:
        """The cheapest cell (row, col) with a line of sight over free cells to some
        frontier cell (a goal behind an obstacle would not see the frontier); among the
        ``max_sight_checks`` cheapest."""
        flat = np.argsort(cost, axis=None)[: self.config.max_sight_checks]
        free = grid.free()
        fc = frontier.cells
        for k in flat:
            if not np.isfinite(cost.flat[k]):
                break
            r, c = np.unravel_index(int(k), cost.shape)
            d = np.hypot(fc[:, 0] - c, fc[:, 1] - r)
            # the nearest few frontier cells: one visible is enough
            for j in np.argsort(d)[:5]:
                if _line_free(free, (int(c), int(r)), (int(fc[j, 0]), int(fc[j, 1]))):
                    return int(r), int(c)
        return None

    def report(self, goal: ExploreGoal, succeeded: bool) -> None:
        """Record a goal's outcome."""
        if succeeded:
            self.failures_in_row = 0
            self.reached.append(((goal.pose.x, goal.pose.y), goal.frontier.centroid))
        else:
            self.failures_in_row += 1
            self.failed.append((goal.pose.x, goal.pose.y))

    def _spent(self, frontier: Frontier) -> bool:
        """A frontier that two reached goals already looked at without resolving it (out
        of the lidar's reach, e.g. under a table) is not worth a third visit."""
        r = self.config.blacklist_radius_m
        fx, fy = frontier.centroid
        visits = sum(1 for _, (cx, cy) in self.reached if math.hypot(cx - fx, cy - fy) <= r)
        return visits >= 2

    @staticmethod
    def _disc(grid: OccupancyMap, x: float, y: float, radius: float) -> BoolArray:
        rows, cols = np.indices(grid.data.shape)
        centres = grid.grid_to_world(np.column_stack([cols.ravel() + 0.5, rows.ravel() + 0.5]))
        d = np.hypot(centres[:, 0] - x, centres[:, 1] - y).reshape(grid.data.shape)
        return np.asarray(d <= radius, dtype=bool)


def _line_free(free: BoolArray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """True if every cell on the segment a → b (col, row), sampled every half cell, is
    free."""
    n = max(2, int(2 * math.hypot(b[0] - a[0], b[1] - a[1])) + 1)
    cols = np.round(np.linspace(a[0], b[0], n)).astype(np.int64)
    rows = np.round(np.linspace(a[1], b[1], n)).astype(np.int64)
    return bool(free[rows, cols].all())


def explored_area_m2(grid: OccupancyMap) -> float:
    """Known-free area of ``grid``, m²."""
    return float(grid.free().sum()) * grid.resolution**2


__all__ = [
    "ExploreGoal",
    "Explorer",
    "Frontier",
    "explored_area_m2",
    "extract_frontiers",
    "frontier_mask",
    "path_lengths",
    "safe_cells",
]
