"""Cost-aware A* on an 8-connected costmap grid, and path smoothing.

Cost model (shared with the exact Dijkstra check in the benchmark): moving between
8-neighbours ``a`` and ``b`` costs ``step · (m(a) + m(b)) / 2`` in m, with
``m(c) = 1 + cost_weight · cost(c) / 252``, ``step`` the resolution (orthogonal) or
√2 · resolution (diagonal) and ``cost(c)`` the costmap value (0–252; cells ≥ 253 and
unknown cells are not traversable) — the trapezoid rule along the edge, so the graph is
undirected. Every edge costs at least its octile length, so the octile distance is a
consistent heuristic; so is the landmark (ALT, Goldberg & Harrelson 2005) bound
``max_L |d(L, goal) − d(L, n)|`` on an undirected graph, and the max of both. A*
therefore returns an optimal path of this graph.

Speed: the search is a tight ``heapq`` loop over flat cell indices of a grid padded by
one blocked cell (so neighbours need no bounds checks), with per-map precomputed
tables (``array`` of half multipliers and cell coordinates, landmark cost fields), a
``bytearray`` closed set initialised from the blocked mask in one copy, and ties
broken toward the goal (lower h first). The landmark fields are exact cost fields
computed once per map by a vectorised Dial's-bucket Dijkstra; with them A* expands
little more than the path even behind walls, where the octile bound floods rooms. Unreachable goals
are refused before searching by an 8-connected component label of the free space,
computed once per costmap.
"""

from __future__ import annotations

import heapq
import math
from array import array
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from amber.services.base_planner.costmap import INSCRIBED, Costmap
from amber.services.base_planner.errors import (
    InObstacle,
    OffMap,
    StartInObstacle,
    StartOffMap,
    Unreachable,
)

SQRT2 = math.sqrt(2.0)
ACTIVE_LANDMARKS = 2
"""Landmarks consulted per query (the best at the start)."""
Cell = tuple[int, int]


@dataclass
class GridPath:
    """A grid path: cells (col, row) from start to goal and its cost (m, cost model)."""

    cells: list[Cell]
    cost: float
    expansions: int = 0


class GridPlanner(Protocol):
    """Global planner slot (``GLOBAL_PLANNERS``): plans between two cells of a costmap."""

    def prepare(self, costmap: Costmap) -> None:
        """Precompute what plans on ``costmap`` need (the navigator calls it once per map)."""
        ...

    def check_endpoints(self, costmap: Costmap, start: Cell, goal: Cell) -> None:
        """Raise the matching :class:`BasePlannerError` if no plan can join the cells."""
        ...

    def plan(self, costmap: Costmap, start: Cell, goal: Cell) -> GridPath:
        """An optimal (or best-effort) path; raises a :class:`BasePlannerError` subclass."""
        ...


def edge_multiplier(cost: NDArray[np.uint8], cost_weight: float) -> NDArray[np.float64]:
    """Per-cell multiplier ``m(c)`` of the step length (inf if not traversable)."""
    mult = 1.0 + cost_weight * cost.astype(np.float64) / float(INSCRIBED - 1)
    mult[cost >= INSCRIBED] = np.inf
    return mult


class _Prepared:
    """Per-costmap tables of the A* loop (padded flat layout) and its landmark heuristic."""

    def __init__(self, costmap: Costmap, cost_weight: float, landmarks: int) -> None:
        h, w = costmap.cost.shape
        self.width = w
        self.height = h
        self.pw = w + 2
        mult = np.full((h + 2, w + 2), np.inf)
        mult[1:-1, 1:-1] = edge_multiplier(costmap.cost, cost_weight)
        blocked = ~np.isfinite(mult)
        self.blocked_np = blocked.ravel()
        self.half_np = np.where(blocked, 0.0, 0.5 * mult).ravel()
        self.half = array("d", self.half_np.tobytes())
        self.blocked = bytes(self.blocked_np.astype(np.uint8))
        cols, rows = np.meshgrid(np.arange(w + 2), np.arange(h + 2))
        self.xs = array("l", cols.ravel().astype(np.int64).tobytes())
        self.ys = array("l", rows.ravel().astype(np.int64).tobytes())
        padded_labels = np.zeros((h + 2, w + 2), dtype=np.int32)
        padded_labels[1:-1, 1:-1] = costmap.labels()
        self.labels = padded_labels.ravel()
        self.landmark_fields, self.landmark_label = self._landmarks(landmarks)

    def index(self, cell: Cell) -> int:
        return (cell[1] + 1) * self.pw + (cell[0] + 1)

    def cell(self, index: int) -> Cell:
        row, col = divmod(index, self.pw)
        return (col - 1, row - 1)

    def _landmarks(self, count: int) -> tuple[list[array[float]], int]:
        """Exact cost fields (cells) of ``count`` farthest-point landmarks in the largest
        free component, for the ALT lower bound ``|d(L, goal) − d(L, n)|``."""
        if count <= 0 or not self.labels.any():
            return [], 0
        sizes = np.bincount(self.labels)
        sizes[0] = 0
        label = int(sizes.argmax())
        members = np.flatnonzero(self.labels == label)
        fields: list[array[float]] = []
        nearest = np.full(self.labels.size, np.inf)
        # first landmark: the member farthest (octile) from the component's first cell
        seed = members[0]
        dx = np.abs(self.xs_np()[members] - self.xs[seed])
        dy = np.abs(self.ys_np()[members] - self.ys[seed])
        current = int(members[np.argmax(np.maximum(dx, dy) + (SQRT2 - 1) * np.minimum(dx, dy))])
        for _ in range(count):
            dist = dijkstra_field(self, current)
            fields.append(array("d", np.where(np.isfinite(dist), dist, 0.0).tobytes()))
            nearest = np.minimum(nearest, dist)
            masked = np.where(self.labels == label, nearest, -1.0)
            current = int(np.argmax(masked))
        return fields, label

    def xs_np(self) -> NDArray[np.int64]:
        return np.frombuffer(self.xs, dtype=np.int64)

    def ys_np(self) -> NDArray[np.int64]:
        return np.frombuffer(self.ys, dtype=np.int64)


def dijkstra_field(prep: _Prepared, source: int) -> NDArray[np.float64]:
    """Exact cost (cells) from flat index ``source`` to every cell, vectorised.

    Dial's bucket algorithm with unit-wide buckets: every edge costs ≥ 1 cell, so all
    nodes whose tentative cost lies in ``[k, k+1)`` are final when bucket ``k`` is
    reached and are expanded together in one numpy pass.
    """
    n = prep.blocked_np.size
    pw = prep.pw
    offsets = np.array([1, -1, pw, -pw, pw + 1, pw - 1, -pw + 1, -pw - 1], dtype=np.int64)
    steps = np.array([1.0] * 4 + [SQRT2] * 4)
    half = prep.half_np
    dist = np.full(n, np.inf)
    settled = prep.blocked_np.copy()
    dist[source] = 0.0
    buckets: dict[int, list[NDArray[np.int64]]] = {0: [np.array([source], dtype=np.int64)]}
    k = 0
    while buckets:
        pending = buckets.pop(k, None)
        k += 1
        if pending is None:
            continue
        nodes = np.unique(np.concatenate(pending)) if len(pending) > 1 else pending[0]
        nodes = nodes[~settled[nodes]]
        if nodes.size == 0:
            continue
        settled[nodes] = True
        nb = nodes[:, None] + offsets[None, :]
        cand = dist[nodes][:, None] + steps[None, :] * (half[nodes][:, None] + half[nb])
        open_ = ~settled[nb]
        nb, cand = nb[open_], cand[open_]
        better = cand < dist[nb]
        nb, cand = nb[better], cand[better]
        if nb.size == 0:
            continue
        np.minimum.at(dist, nb, cand)
        won = cand == dist[nb]
        nb, cand = nb[won], cand[won]
        ids = cand.astype(np.int64)
        for b in np.unique(ids).tolist():
            buckets.setdefault(b, []).append(nb[ids == b])
    return dist


class AStarPlanner:
    """8-connected, cost-aware A* with an octile + landmark (ALT) heuristic.

    Attributes:
        cost_weight: How much the inflation cost lengthens a step (0 = shortest path;
            1 doubles the length of a step between cells of cost 252).
        landmarks: Number of ALT landmarks prepared per costmap (0 = octile only).
    """

    def __init__(self, cost_weight: float = 3.0, landmarks: int = 6) -> None:
        self.cost_weight = cost_weight
        self.landmarks = landmarks
        self._cache: tuple[int, _Prepared] | None = None

    def prepare(self, costmap: Costmap) -> None:
        """Build the per-map tables now (otherwise done on the first plan)."""
        self._prepare(costmap)

    def _prepare(self, costmap: Costmap) -> _Prepared:
        if self._cache is None or self._cache[0] != id(costmap):
            self._cache = (id(costmap), _Prepared(costmap, self.cost_weight, self.landmarks))
        return self._cache[1]

    def check_endpoints(self, costmap: Costmap, start: Cell, goal: Cell) -> None:
        """Raise the matching error if start/goal is off the map, blocked or disconnected."""
        if not costmap.contains(*start):
            raise StartOffMap(
                f"start cell {start} is outside the {costmap.width}×{costmap.height} map"
            )
        if not costmap.contains(*goal):
            raise OffMap(f"goal cell {goal} is outside the {costmap.width}×{costmap.height} map")
        labels = costmap.labels()
        if labels[start[1], start[0]] == 0:
            cost = costmap.cost[start[1], start[0]]
            raise StartInObstacle(f"start cell {start} has cost {cost} (obstacle or inscribed)")
        if labels[goal[1], goal[0]] == 0:
            cost = costmap.cost[goal[1], goal[0]]
            raise InObstacle(f"goal cell {goal} has cost {cost} (obstacle or inscribed)")
        if labels[start[1], start[0]] != labels[goal[1], goal[0]]:
            raise Unreachable(f"goal cell {goal} is not connected to start cell {start}")

    def plan(self, costmap: Costmap, start: Cell, goal: Cell) -> GridPath:
        """Optimal path from ``start`` to ``goal`` (cells (col, row)) under the cost model.

        Raises:
            StartOffMap, OffMap, StartInObstacle, InObstacle, Unreachable.
        """
        self.check_endpoints(costmap, start, goal)
        prep = self._prepare(costmap)
        res = costmap.resolution
        s, g = prep.index(start), prep.index(goal)
        use_alt = prep.labels[g] == prep.landmark_label and prep.landmark_fields
        parents, cost_cells, expansions = _search(
            prep, s, g, prep.landmark_fields if use_alt else []
        )
        if g not in parents:
            raise Unreachable(f"no path from {start} to {goal}")  # labels make this unlikely
        chain = [g]
        while chain[-1] != s:
            chain.append(parents[chain[-1]])
        chain.reverse()
        return GridPath(
            cells=[prep.cell(i) for i in chain], cost=cost_cells * res, expansions=expansions
        )


def _search(
    prep: _Prepared, start: int, goal: int, fields: list[array[float]]
) -> tuple[dict[int, int], float, int]:
    """The A* loop in cell units. Returns (parents, path cost in cells, expansions)."""
    pw = prep.pw
    half, xs, ys = prep.half, prep.xs, prep.ys
    closed = bytearray(prep.blocked)
    gx, gy = xs[goal], ys[goal]
    neighbours = (
        (1, 1.0),
        (-1, 1.0),
        (pw, 1.0),
        (-pw, 1.0),
        (pw + 1, SQRT2),
        (pw - 1, SQRT2),
        (-pw + 1, SQRT2),
        (-pw - 1, SQRT2),
    )
    k = SQRT2 - 2.0
    # "Active" landmarks (Goldberg & Harrelson): only the few giving the best bound at the
    # start are consulted per push, which keeps the inner loop short.
    ranked = sorted(fields, key=lambda f: -abs(f[start] - f[goal]))
    landmark_pairs = [(field, field[goal]) for field in ranked[:ACTIVE_LANDMARKS]]
    best: dict[int, float] = {start: 0.0}
    parents: dict[int, int] = {start: start}
    heap: list[tuple[float, float, int]] = [(0.0, 0.0, start)]
    push, pop = heapq.heappush, heapq.heappop
    expansions = 0
    inf = math.inf
    while heap:
        _, _, node = pop(heap)
        if closed[node]:
            continue
        closed[node] = 1
        expansions += 1
        if node == goal:
            return parents, best[goal], expansions
        g_node = best[node]
        h_node = half[node]
        for offset, step in neighbours:
            nb = node + offset
            if closed[nb]:
                continue
            g_new = g_node + step * (h_node + half[nb])
            if g_new < best.get(nb, inf):
                best[nb] = g_new
                parents[nb] = node
                dx = xs[nb] - gx
                dy = ys[nb] - gy
                if dx < 0:
                    dx = -dx
                if dy < 0:
                    dy = -dy
                h = dx + dy + k * (dx if dx < dy else dy)
                for field, at_goal in landmark_pairs:
                    diff = field[nb] - at_goal
                    if diff < 0:
                        diff = -diff
                    if diff > h:
                        h = diff
                push(heap, (g_new + h, h, nb))
    return parents, inf, expansions


def path_cost(costmap: Costmap, cells: list[Cell], cost_weight: float) -> float:
    """Cost (m) of a cell path under the A* cost model (consecutive cells must touch)."""
    mult = edge_multiplier(costmap.cost, cost_weight)
    pts = np.asarray(cells, dtype=np.int64)
    if len(pts) < 2:
        return 0.0
    steps = np.where(np.all(np.diff(pts, axis=0) != 0, axis=1), SQRT2, 1.0)
    m = mult[pts[:, 1], pts[:, 0]]
    return float(np.sum(steps * 0.5 * (m[:-1] + m[1:]))) * costmap.resolution


def _segment_cost(
    costmap: Costmap, mult: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> float:
    """Cost (m) of the straight segment a→b (cell coordinates), sampled at ≤ 1/4 cell."""
    length = float(np.hypot(*(b - a)))
    n = max(2, math.ceil(length * 4) + 1)
    t = np.linspace(0.0, 1.0, n)
    pts = a[None, :] + t[:, None] * (b - a)[None, :]
    cols = np.floor(pts[:, 0] + 0.5).astype(np.int64)
    rows = np.floor(pts[:, 1] + 0.5).astype(np.int64)
    values = mult[rows, cols]
    if not np.all(np.isfinite(values)):
        return math.inf
    return float(0.5 * (values[1:] + values[:-1]).mean()) * length * costmap.resolution


def smooth_path(costmap: Costmap, cells: list[Cell], cost_weight: float) -> NDArray[np.float64]:
    """Shortcut a grid path into a polyline of cell-centre vertices (N, 2) in cell units.

    From each vertex, the farthest later vertex is taken (exponential then binary
    search) whose straight segment stays on traversable cells and costs no more than
    the grid path it replaces, so smoothing never trades clearance for length beyond
    what the cost model allows.
    """
    pts = np.asarray(cells, dtype=np.float64)
    if len(pts) <= 2:
        return pts
    mult = edge_multiplier(costmap.cost, cost_weight)
    steps = np.where(np.all(np.diff(pts, axis=0) != 0, axis=1), SQRT2, 1.0)
    m = mult[pts[:, 1].astype(int), pts[:, 0].astype(int)]
    cumulative = (
        np.concatenate([[0.0], np.cumsum(steps * 0.5 * (m[:-1] + m[1:]))]) * costmap.resolution
    )

    def ok(i: int, j: int) -> bool:
        return (
            _segment_cost(costmap, mult, pts[i], pts[j])
            <= (cumulative[j] - cumulative[i]) * 1.0001 + 1e-9
        )

    out = [0]
    i = 0
    last = len(pts) - 1
    while i < last:
        # exponential search for a failing shortcut, then binary search between
        lo, step = i + 1, 1
        hi = None
        while True:
            probe = i + step * 2
            if probe >= last:
                if ok(i, last):
                    lo = last
                else:
                    hi = last
                break
            if ok(i, probe):
                lo = probe
                step *= 2
            else:
                hi = probe
                break
        if hi is not None:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if ok(i, mid):
                    lo = mid
                else:
                    hi = mid
        out.append(lo)
        i = lo
    return pts[out]
