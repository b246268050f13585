"""Costmaps with costmap_2d semantics: a static global costmap with inflation and a
rolling-window local costmap built from the lidar.

Cost values follow costmap_2d (http://wiki.ros.org/costmap_2d, "Inflation"; the
formula is ``InflationLayer::computeCost`` in costmap_2d's ``inflation_layer.h``):

* ``LETHAL`` (254): an obstacle cell — the robot's centre there means collision;
* ``INSCRIBED`` (253): within the inscribed radius of an obstacle — certain collision
  for any orientation;
* beyond the inscribed radius, up to ``inflation_radius``:
  ``(INSCRIBED − 1) · exp(−cost_scaling_factor · (d − inscribed_radius))``, where ``d`` is
  the Euclidean distance (m) between cell centres; cells between the inscribed and the
  circumscribed radius are "possibly in collision" depending on orientation, which is
  why the local controller checks the real footprint;
* ``FREE`` (0) beyond the inflation radius, and ``NO_INFORMATION`` (255) for unknown
  cells (not inflated, as ``inflate_unknown: false``).

Distances come from an exact Euclidean distance transform (scipy.ndimage), which gives
the same cell-centre distances costmap_2d's wavefront computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.params import require
from amber.common.robot import BASE
from amber.services.base_planner.grid import CellFrame, GridMap

FREE = 0
INSCRIBED = 253
LETHAL = 254
NO_INFORMATION = 255


class InflationConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Inflation of the static global costmap (costmap_2d's inflation layer names)."""

    inscribed_radius: float = BASE.inscribed_radius
    """Largest circle inside the footprint, m (the robot's, ``amber.common.robot.BASE``)."""
    circumscribed_radius: float = BASE.circumscribed_radius
    """Smallest circle around the footprint, m (the robot's)."""
    inflation_radius: float = 1.0
    """Distance from an obstacle beyond which the cost is 0, m."""
    cost_scaling_factor: float = 4.0
    """Exponential decay rate of the cost beyond the inscribed radius, 1/m."""
    occupied_thresh: int = 65
    """Occupancy, percent, at or above which a map cell is an obstacle."""

    def __post_init__(self) -> None:
        require(
            0 < self.inscribed_radius <= self.circumscribed_radius,
            "inscribed_radius",
            "must be > 0 and <= circumscribed_radius",
        )
        require(
            self.inflation_radius >= self.inscribed_radius,
            "inflation_radius",
            "must be >= inscribed_radius",
        )
        require(self.cost_scaling_factor > 0, "cost_scaling_factor", "must be > 0")
        require(0 <= self.occupied_thresh <= 100, "occupied_thresh", "must be in [0, 100]")


def inflation_cost(distance_m: NDArray[np.float64], config: InflationConfig) -> NDArray[np.uint8]:
    """costmap_2d cost of cells at ``distance_m`` (m) from the nearest obstacle cell."""
    d = np.asarray(distance_m, dtype=np.float64)
    decay = (INSCRIBED - 1) * np.exp(
        -config.cost_scaling_factor * np.maximum(d - config.inscribed_radius, 0.0)
    )
    # costmap_2d truncates to unsigned char
    eps = 1e-9  # cell distances are multiples of the resolution: 6 × 0.05 must count as 0.3
    cost = np.where(d <= config.inflation_radius + eps, np.floor(decay), 0.0)
    cost = np.where(d <= config.inscribed_radius + eps, INSCRIBED, cost)
    cost = np.where(d <= 0.0, LETHAL, cost)
    return cost.astype(np.uint8)


def obstacle_distance(obstacles: NDArray[np.bool_], resolution: float) -> NDArray[np.float64]:
    """Distance (m) from each cell centre to the nearest obstacle cell centre (inf if none)."""
    if not obstacles.any():
        return np.full(obstacles.shape, np.inf)
    return np.asarray(ndimage.distance_transform_edt(~obstacles), dtype=np.float64) * resolution


@dataclass
class Costmap(CellFrame):
    """A costmap_2d-style cost grid on the layout of a :class:`GridMap`.

    Attributes:
        cost: (height, width) uint8 costs (0–252 graded, 253 inscribed, 254 lethal, 255 unknown).
        distance: Distance (m) from each cell to the nearest obstacle cell.
        resolution, origin_x, origin_y: As in :class:`GridMap`.
    """

    cost: NDArray[np.uint8]
    distance: NDArray[np.float64]
    resolution: float
    origin_x: float
    origin_y: float
    _labels: NDArray[np.int32] | None = field(default=None, repr=False)
    _padded: NDArray[np.float32] | None = field(default=None, repr=False)

    def _shape(self) -> tuple[int, ...]:
        return self.cost.shape

    def traversable(self) -> NDArray[np.bool_]:
        """Cells the robot's centre may occupy: known and below ``INSCRIBED``."""
        return self.cost < INSCRIBED

    def labels(self) -> NDArray[np.int32]:
        """8-connected component label of every traversable cell (0 = not traversable).

        Computed once per costmap, so "is the goal reachable" is one lookup.
        """
        if self._labels is None:
            labels, _ = ndimage.label(self.traversable(), structure=np.ones((3, 3), dtype=bool))
            self._labels = np.asarray(labels, dtype=np.int32)
        return self._labels

    def distance_at(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Obstacle distance (m) at ``map`` points (N, 2); 0 off the grid (unknown = unsafe)."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.distance_xy(pts[:, 0], pts[:, 1])

    def distance_xy(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Obstacle distance (m) at points given as coordinate arrays (any equal shape).

        Uses a copy of the distance field padded with a 0 border, so lookups need only a
        clip, no masks (the hot path of footprint checks).
        """
        padded = self.padded_distance()
        inv = 1.0 / self.resolution
        cols = np.clip(((x - self.origin_x) * inv + 1.0).astype(np.int64), 0, self.width + 1)
        rows = np.clip(((y - self.origin_y) * inv + 1.0).astype(np.int64), 0, self.height + 1)
        # astype truncates toward zero: points left of/below the grid land in the border
        return padded.take(rows * (self.width + 2) + cols).astype(np.float64)

    def padded_distance(self) -> NDArray[np.float32]:
        """The distance field with a 0 (unsafe) border of one cell, flattened."""
        if self._padded is None:
            padded = np.zeros((self.height + 2, self.width + 2), dtype=np.float32)
            padded[1:-1, 1:-1] = np.minimum(self.distance, 1.0e6)
            self._padded = padded.ravel()
        return self._padded


def static_obstacles(
    grid: GridMap, occupied_thresh: int
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(obstacle, unknown) masks of an occupancy grid."""
    data = grid.data.astype(np.int16)
    unknown = data < 0
    return (data >= occupied_thresh) & ~unknown, unknown


def build_global_costmap(grid: GridMap, config: InflationConfig) -> Costmap:
    """Static layer + inflation layer over the whole map.

    Unknown cells stay ``NO_INFORMATION`` and are not inflated (``inflate_unknown: false``).
    """
    obstacles, unknown = static_obstacles(grid, config.occupied_thresh)
    distance = obstacle_distance(obstacles, grid.resolution)
    cost = inflation_cost(distance, config)
    cost[unknown] = NO_INFORMATION
    return Costmap(
        cost=cost,
        distance=distance,
        resolution=grid.resolution,
        origin_x=grid.origin_x,
        origin_y=grid.origin_y,
    )


class LocalCostmapConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Rolling-window local costmap from the lidar (costmap_2d's obstacle layer)."""

    size_m: float = 5.0
    """Window side length, m (centred on the robot, axis-aligned)."""
    resolution: float = 0.05
    """Cell size, m."""
    obstacle_range: float = 4.0
    """Returns farther than this are not marked, m."""
    raytrace_range: float = 4.5
    """Rays clear free space up to this range (beams with no return too), m."""
    use_static: bool = True
    """Also copy the static map's obstacles into the window."""
    static_snap_cells: int = 1
    """With ``use_static``: a return within this many cells (8-neighbourhood) of a static
    obstacle cell is that obstacle seen through the range noise and marks nothing (the
    window has the static cell already); 0 marks every return."""

    def __post_init__(self) -> None:
        require(self.resolution > 0, "resolution", "must be > 0")
        require(self.size_m >= 3 * self.resolution, "size_m", "must be >= 3 cells")
        require(self.obstacle_range > 0, "obstacle_range", "must be > 0")
        require(self.raytrace_range > 0, "raytrace_range", "must be > 0")
        require(self.static_snap_cells >= 0, "static_snap_cells", "must be >= 0")


class LocalCostmap:
    """A rolling window centred on the robot, with an obstacle layer from the lidar.

    Marking puts a lethal cell at each return closer than ``obstacle_range``; clearing
    ray-traces from the sensor to each return (or to ``raytrace_range`` for beams with
    no return) and frees the cells in between — the obstacle layer of costmap_2d. When
    the robot moves, the window rolls by whole cells and the cells that enter it start
    unmarked. The costmap the controller sees is the union of the lidar obstacles and
    (optionally) the static map, with an exact obstacle distance field.
    """

    def __init__(self, config: LocalCostmapConfig, static_map: Costmap | None = None) -> None:
        self.config = config
        self.static_map: Costmap | None = None
        self._static_near: NDArray[np.bool_] | None = None
        self.set_static_map(static_map)
        self.cells = max(3, round(config.size_m / config.resolution))
        self.marked = np.zeros((self.cells, self.cells), dtype=bool)
        self.origin_col = 0  # window cell (0, 0) in the global index frame of `resolution`
        self.origin_row = 0
        # Cells line up with the static map's (same grid, shifted by whole cells): with a
        # half-cell shift the copied walls would sit up to a cell off their true place
        # and footprint checks here and on the global costmap would disagree.
        res = config.resolution
        self.anchor_x = static_map.origin_x % res if static_map is not None else 0.0
        self.anchor_y = static_map.origin_y % res if static_map is not None else 0.0
        self._initialised = False

    @property
    def resolution(self) -> float:
        """Cell size, m."""
        return self.config.resolution

    def set_static(self, static_map: Costmap) -> None:
        """Use a new static map (same cell lattice: a grown SLAM map) from now on."""
        self.set_static_map(static_map)

    def set_static_map(self, static_map: Costmap | None) -> None:
        """The static map (or none) and its obstacles grown by ``static_snap_cells``."""
        self.static_map = static_map if self.config.use_static else None
        self._static_near = None
        n = self.config.static_snap_cells
        if self.static_map is not None and n > 0:
            lethal = self.static_map.cost == LETHAL
            self._static_near = ndimage.binary_dilation(
                lethal, structure=np.ones((3, 3), dtype=bool), iterations=n
            )

    def _index(self, x: float, y: float) -> tuple[int, int]:
        res = self.config.resolution
        return math.floor((x - self.anchor_x) / res), math.floor((y - self.anchor_y) / res)

    def move_to(self, x: float, y: float) -> None:
        """Roll the window so it is centred on ``map`` point (x, y)."""
        col, row = self._index(x, y)
        new_col, new_row = col - self.cells // 2, row - self.cells // 2
        if not self._initialised:
            self.origin_col, self.origin_row = new_col, new_row
            self._initialised = True
            return
        dc, dr = new_col - self.origin_col, new_row - self.origin_row
        if dc == 0 and dr == 0:
            return
        shifted = np.zeros_like(self.marked)
        n = self.cells
        if abs(dc) < n and abs(dr) < n:
            src_c = slice(max(dc, 0), n + min(dc, 0))
            dst_c = slice(max(-dc, 0), n + min(-dc, 0))
            src_r = slice(max(dr, 0), n + min(dr, 0))
            dst_r = slice(max(-dr, 0), n + min(-dr, 0))
            shifted[dst_r, dst_c] = self.marked[src_r, src_c]
        self.marked = shifted
        self.origin_col, self.origin_row = new_col, new_row

    def clear(self) -> None:
        """Forget every lidar obstacle (the "clear costmap" recovery)."""
        self.marked[:] = False

    def update(
        self,
        sensor_xy: tuple[float, float],
        sensor_yaw: float,
        angles: NDArray[np.float64],
        ranges: NDArray[np.float64],
        range_max: float,
    ) -> None:
        """Clear along and mark at the ends of the beams of one scan, all in ``map``.

        ``angles`` are beam angles relative to the sensor's x axis (rad), ``ranges`` in m
        (inf for no return).
        """
        res = self.config.resolution
        r = np.asarray(ranges, dtype=np.float64)
        a = np.asarray(angles, dtype=np.float64) + sensor_yaw
        valid = np.isfinite(r) & (r < range_max)
        clear_len = np.minimum(
            np.where(valid, r, self.config.raytrace_range), self.config.raytrace_range
        )
        # Clearing: sample each ray at half-cell steps up to (not including) its end cell.
        steps = np.arange(0.0, float(clear_len.max(initial=0.0)), res * 0.5)
        if steps.size:
            ray_len = steps[None, :]
            keep = ray_len < (clear_len[:, None] - res)
            px = sensor_xy[0] + np.cos(a)[:, None] * ray_len
            py = sensor_xy[1] + np.sin(a)[:, None] * ray_len
            self._set(px[keep], py[keep], False)
        # Marking: returns within obstacle_range, but not the static map's own obstacles:
        # the lidar's range noise (σ ≈ 1 cm) puts some returns off a mapped face into the
        # free cell in front of it, and marked there they would stand a cell nearer than
        # the static map the plans (arcs, lead-ins) were checked on, blocking them as
        # they run.
        mark = valid & (r <= self.config.obstacle_range)
        mx = sensor_xy[0] + np.cos(a[mark]) * r[mark]
        my = sensor_xy[1] + np.sin(a[mark]) * r[mark]
        if self._static_near is not None and self.static_map is not None:
            static = self.static_map
            cols = np.floor((mx - static.origin_x) / static.resolution).astype(np.int64)
            rows = np.floor((my - static.origin_y) / static.resolution).astype(np.int64)
            on = (cols >= 0) & (cols < static.width) & (rows >= 0) & (rows < static.height)
            near = np.zeros(len(mx), dtype=bool)
            near[on] = self._static_near[rows[on], cols[on]]
            mx, my = mx[~near], my[~near]
        self._set(mx, my, True)

    def _set(self, x: NDArray[np.float64], y: NDArray[np.float64], value: bool) -> None:
        res = self.config.resolution
        cols = np.floor((x - self.anchor_x) / res).astype(np.int64) - self.origin_col
        rows = np.floor((y - self.anchor_y) / res).astype(np.int64) - self.origin_row
        inside = (cols >= 0) & (cols < self.cells) & (rows >= 0) & (rows < self.cells)
        self.marked[rows[inside], cols[inside]] = value

    def obstacles(self) -> NDArray[np.bool_]:
        """Obstacle mask of the window: lidar marks, plus the static map if enabled."""
        out = self.marked.copy()
        if self.static_map is not None:
            out |= self._static_window()
        return out

    def _static_window(self) -> NDArray[np.bool_]:
        static = self.static_map
        assert static is not None
        res = self.config.resolution
        centres = (np.arange(self.cells) + 0.5) * res
        xs = self.anchor_x + self.origin_col * res + centres
        ys = self.anchor_y + self.origin_row * res + centres
        cols = np.floor((xs - static.origin_x) / static.resolution).astype(np.int64)
        rows = np.floor((ys - static.origin_y) / static.resolution).astype(np.int64)
        col_ok = (cols >= 0) & (cols < static.width)
        row_ok = (rows >= 0) & (rows < static.height)
        out = np.zeros((self.cells, self.cells), dtype=bool)
        sub = static.cost[np.ix_(rows[row_ok], cols[col_ok])]
        out[np.ix_(row_ok, col_ok)] = sub == LETHAL
        return out

    def costmap(self, config: InflationConfig) -> Costmap:
        """The window as an inflated :class:`Costmap` (unknown static cells are not obstacles)."""
        obstacles = self.obstacles()
        distance = obstacle_distance(obstacles, self.config.resolution)
        res = self.config.resolution
        return Costmap(
            cost=inflation_cost(distance, config),
            distance=distance,
            resolution=res,
            origin_x=self.anchor_x + self.origin_col * res,
            origin_y=self.anchor_y + self.origin_row * res,
        )
