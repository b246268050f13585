"""Frontier exploration (Yamauchi, "A frontier-based approach for autonomous
exploration", CIRA 1997) with goals ranked by information gain (González-Baños and
Latombe, "Navigation strategies for exploring indoor environments", IJRR 2002: utility
= expected new area × exp(−λ · path length)).

A *frontier cell* is a known-free cell with an unknown 4-neighbour; frontier cells are
grouped 8-connected into frontiers. While frontiers are left, a goal is a free cell

* at least ``goal_clearance_m`` from every occupied cell (the base can turn there),
* at least ``unknown_clearance_m`` from every unknown cell (the footprint stays on known
  floor: unknown space is never free),
* connected to the robot through known free cells at least ``passage_clearance_m`` from
  occupied ones (so the base planner, which plans only on known free cells, can reach it,
  through a door narrower than twice the goal clearance),

maximising its utility, where the expected new area is the unknown cells a ray fan from
the goal reaches over known free cells (through a frontier) and at most
``unknown_depth_m`` into the unknown, within ``gain_range_m``. Ranking by what a pose
would *see* rather than by the nearest frontier matters in the shadow of an obstacle: a
frontier along the shadow's edge is close to the robot, but only a viewpoint beside the
obstacle looks into it. Unknown cells that ``max_looks`` reached goals expected to see
and did not resolve (out of the lidar's plane, e.g. under a table) no longer count, so
exploration ends. It ends when no reachable goal expects at least ``min_gain_m2``, or
after ``max_fruitless_goals`` reached goals in a row that each resolved less than
``fruitful_share`` of what they expected.
The yaw faces the mean direction of the expected cells (the lidar sees 270°).
No bus here: :class:`Explorer` is driven by the node.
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


def safe_cells(
    grid: OccupancyMap, config: ExploreConfig, clearance_m: float | None = None
) -> BoolArray:
    """Free cells far enough from occupied and from unknown cells to be goals (or, with
    ``clearance_m`` from occupied cells instead of the goal clearance, to drive
    through)."""
    free = grid.free()
    res = grid.resolution
    d_occ = ndimage.distance_transform_edt(~grid.occupied()) * res
    d_unk = ndimage.distance_transform_edt(~np.pad(grid.unknown(), 1, constant_values=True))
    d_unk = d_unk[1:-1, 1:-1] * res
    return np.asarray(
        free
        & (d_occ >= (config.goal_clearance_m if clearance_m is None else clearance_m))
        & (d_unk >= config.unknown_clearance_m),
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


@dataclass(frozen=True)
class GainModel:
    """Where a ray fan from a cell reaches on a grid (shared by every candidate of one
    goal choice).

    Attributes:
        occupied, unknown: Cell masks of the grid.
        offsets: (K, S, 2) float sample offsets (col, row) of K rays at S half-cell
            steps, cells.
        step_m: Distance between samples along a ray, m.
    """

    occupied: BoolArray
    unknown: BoolArray
    offsets: FloatArray
    step_m: float

    @classmethod
    def for_grid(cls, grid: OccupancyMap, config: ExploreConfig) -> GainModel:
        """The fan of ``config.gain_rays`` rays out to ``config.gain_range_m``."""
        res = grid.resolution
        steps = np.arange(1, int(config.gain_range_m / (0.5 * res)) + 1) * 0.5
        angles = np.linspace(0.0, 2.0 * math.pi, config.gain_rays, endpoint=False)
        offsets = np.stack(
            [
                np.cos(angles)[:, None] * steps[None, :],
                np.sin(angles)[:, None] * steps[None, :],
            ],
            axis=-1,
        )
        return cls(grid.occupied(), grid.unknown(), offsets, 0.5 * res)

    def visible_unknown(self, cell: tuple[int, int], unknown_depth_m: float) -> NDArray[np.int64]:
        """Flat indices of the unknown cells the fan from ``cell`` (row, col) reaches:
        each ray stops at the first occupied cell, at the grid's edge, or
        ``unknown_depth_m`` after it first enters the unknown."""
        h, w = self.occupied.shape
        r0, c0 = cell
        cols = np.floor(c0 + 0.5 + self.offsets[..., 0]).astype(np.int64)
        rows = np.floor(r0 + 0.5 + self.offsets[..., 1]).astype(np.int64)
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        cols_c = np.clip(cols, 0, w - 1)
        rows_c = np.clip(rows, 0, h - 1)
        blocked = self.occupied[rows_c, cols_c] | ~inside
        alive = np.cumsum(blocked, axis=1) == 0
        unknown = self.unknown[rows_c, cols_c] & alive
        depth = np.cumsum(unknown, axis=1) * self.step_m
        seen = unknown & (depth <= unknown_depth_m)
        return np.unique(rows_c[seen] * w + cols_c[seen])


@dataclass
class Explorer:
    """Chooses goals by information gain and remembers what failed or stayed unknown
    (see module docstring).

    Attributes:
        config: Exploration tunables.
        failed: Goal positions that the navigator rejected or aborted, ``map`` m.
        reached: (goal position, expected-cells centroid) of goals reached, ``map`` m.
        failures_in_row: Consecutive failed goals.
        fruitless_in_row: Consecutive reached goals after which less than
            ``fruitful_share`` of the cells they expected became known.
        looks: How many reached goals expected to see each unknown cell, keyed by the
            cell centre's lattice index in ``map`` (x, y) / resolution (the SLAM grid's
            lattice is fixed by the start pose, so the key survives re-cropping).
    """

    config: ExploreConfig = field(default_factory=ExploreConfig)
    failed: list[tuple[float, float]] = field(default_factory=list)
    reached: list[tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=list)
    failures_in_row: int = 0
    looks: dict[tuple[int, int], int] = field(default_factory=dict)
    fruitless_in_row: int = 0
    _pending: list[tuple[int, int]] = field(default_factory=list)

    def next_goal(self, grid: OccupancyMap, robot: SE2) -> ExploreGoal | None:
        """The best goal on ``grid`` for a robot at ``robot``; None when no reachable
        goal expects enough new area (exploration is complete) or too many goals failed
        in a row."""
        cfg = self.config
        if self.failures_in_row >= cfg.max_goal_failures:
            return None
        if self._pending:
            self._judge_last_goal(grid)
        if self.fruitless_in_row >= cfg.max_fruitless_goals:
            return None
        frontiers = extract_frontiers(grid, cfg.min_frontier_m)
        if not frontiers:
            return None
        safe = safe_cells(grid, cfg)
        # paths may pass narrower places than a goal may sit in (a 1.2 m door leaves
        # 0.6 m to each side: less than the goal clearance, more than the base needs)
        passable = safe_cells(grid, cfg, cfg.passage_clearance_m) | safe
        rc = grid.world_to_grid(np.array([[robot.x, robot.y]]))[0]
        # the robot itself may stand closer to a wall than the clearance: start the
        # search from the nearest cell that qualifies and is connected on free cells
        start = _nearest_cell(passable, float(rc[0]), float(rc[1]))
        if start is None:
            return None
        lengths = path_lengths(passable, start) * grid.resolution
        lengths += math.hypot(start[0] + 0.5 - rc[0], start[1] + 0.5 - rc[1]) * grid.resolution
        reachable = np.isfinite(lengths) & safe
        for fx, fy in self.failed:
            reachable &= ~self._disc(grid, fx, fy, cfg.blacklist_radius_m)
        # candidates on a coarse lattice (neighbouring cells see nearly the same)
        stride = max(1, round(cfg.candidate_spacing_m / grid.resolution))
        lattice = np.zeros_like(reachable)
        lattice[::stride, ::stride] = True
        model = GainModel.for_grid(grid, cfg)
        countable = model.unknown & ~self._exhausted(grid)
        # a ray reaches the unknown through a frontier cell: only cells within the fan's
        # range of a frontier next to a countable unknown cell can expect anything
        near_countable = ndimage.binary_dilation(
            np.pad(countable, 1, constant_values=False), structure=_EIGHT
        )[1:-1, 1:-1]
        mask = frontier_mask(grid) & near_countable
        if not mask.any():
            return None
        to_frontier = ndimage.distance_transform_edt(~mask) * grid.resolution
        rows, cols = np.nonzero(reachable & lattice & (to_frontier <= cfg.gain_range_m))
        if len(rows) == 0:
            return None
        area = grid.resolution**2
        best: tuple[float, int, int, NDArray[np.int64]] | None = None
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            seen = model.visible_unknown((r, c), cfg.unknown_depth_m)
            seen = seen[countable.flat[seen]]
            gain = len(seen) * area
            if gain < cfg.min_gain_m2:
                continue
            utility = gain * math.exp(-cfg.distance_decay_per_m * float(lengths[r, c]))
            if best is None or utility > best[0]:
                best = (utility, r, c, seen)
        if best is None:
            return None
        _, r, c, seen = best
        w = grid.data.shape[1]
        cells = np.column_stack([seen % w, seen // w])
        centres = grid.grid_to_world(cells + 0.5)
        x, y = grid.grid_to_world(np.array([[c + 0.5, r + 0.5]]))[0]
        direction = centres - np.array([x, y])
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
        yaw = math.atan2(float(direction[:, 1].sum()), float(direction[:, 0].sum()))
        cx, cy = centres.mean(axis=0)
        target = Frontier(cells, (float(cx), float(cy)), len(seen) * grid.resolution)
        return ExploreGoal(SE2(float(x), float(y), yaw), target, float(lengths[r, c]))

    def report(self, goal: ExploreGoal, succeeded: bool, grid: OccupancyMap | None = None) -> None:
        """Record a goal's outcome; a reached goal counts one look at each cell it
        expected to see (``grid`` is the map the goal was chosen on)."""
        if succeeded:
            self.failures_in_row = 0
            self.reached.append(((goal.pose.x, goal.pose.y), goal.frontier.centroid))
            if grid is not None:
                self._pending = self._keys(grid, goal.frontier.cells)
                for key in self._pending:
                    self.looks[key] = self.looks.get(key, 0) + 1
        else:
            self.failures_in_row += 1
            self.failed.append((goal.pose.x, goal.pose.y))

    def _judge_last_goal(self, grid: OccupancyMap) -> None:
        """Count the last reached goal as fruitless if little of what it expected to
        see is known on ``grid`` (the first map after it)."""
        centres = np.asarray(self._pending, dtype=np.float64) * grid.resolution
        cells = np.floor(grid.world_to_grid(centres)).astype(np.int64)
        h, w = grid.data.shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        unknown = np.ones(len(cells), dtype=bool)
        unknown[ok] = grid.unknown()[cells[ok, 1], cells[ok, 0]]
        resolved = 1.0 - float(unknown.mean())
        self._pending = []
        if resolved < self.config.fruitful_share:
            self.fruitless_in_row += 1
        else:
            self.fruitless_in_row = 0

    @staticmethod
    def _keys(grid: OccupancyMap, cells: NDArray[np.int64]) -> list[tuple[int, int]]:
        centres = grid.grid_to_world(np.asarray(cells, dtype=np.float64) + 0.5)
        lattice = np.round(centres / grid.resolution).astype(np.int64)
        return [(int(a), int(b)) for a, b in lattice]

    def _exhausted(self, grid: OccupancyMap) -> BoolArray:
        """Cells that ``max_looks`` reached goals expected to see."""
        mask = np.zeros(grid.data.shape, dtype=bool)
        keys = [k for k, n in self.looks.items() if n >= self.config.max_looks]
        if not keys:
            return mask
        centres = np.asarray(keys, dtype=np.float64) * grid.resolution
        cells = np.floor(grid.world_to_grid(centres)).astype(np.int64)
        h, w = grid.data.shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        mask[cells[ok, 1], cells[ok, 0]] = True
        return mask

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
    "GainModel",
    "explored_area_m2",
    "extract_frontiers",
    "frontier_mask",
    "path_lengths",
    "safe_cells",
]
