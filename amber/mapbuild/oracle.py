"""Occupancy mapping with known poses from simulated lidar (``amber map build``).

Log-odds occupancy grid mapping (Probabilistic Robotics, Thrun et al. 2005, §9.2,
table 9.1, with the inverse sensor model of table 9.2 reduced to its two values): every
cell a beam passes through gets ``l_free``, the cell holding the beam's end point gets
``l_occ``; log-odds are clamped to ``±l_clamp`` so a few stray returns cannot outvote
many observations. Beams without a return (``+inf``) add nothing. Cells never observed
stay unknown.

The survey is a breadth-first exploration of the map as it grows, like a person
driving a mapping robot around: starting from the world's start pose, the robot is
placed at sweep poses on a lattice over the *mapped* free space that keeps ``clearance``
from every mapped obstacle and unknown cell and is connected to the start, and scans at
four headings per pose (the lidar sees 270°). The sweep continues until no reachable
lattice point is left. Poses are known (the sim's ground truth): this builds the map, it
does not localise. The mapper reads the world file only for the start pose and the room's
bounding box (grid size and alignment); walls and obstacles enter the map only through
the lidar.

Grid alignment: a wall face that lies exactly on a cell boundary splits its returns
between two cells and shifts the mapped surface by half a cell. The grid is therefore
placed with cell *centres* on multiples of the resolution from the room outline's lower-
left corner, so axis-aligned faces at such positions (all shipped worlds) fall on cell
centres, which is where the likelihood field puts the surface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.geometry import SE2
from amber.common.messages.core import LaserScan
from amber.common.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from amber.common.robot import BASE
from amber.common.world import World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MappingParams:
    """Mapping settings.

    Attributes:
        resolution: Cell size, m.
        margin: Map border beyond the room's bounding box, m.
        l_occ, l_free: Log-odds added for a hit / a pass-through.
        l_clamp: Log-odds bound.
        occupied_logodds, free_logodds: Final classification thresholds (log-odds
            0.62 ≈ p 0.65, −0.62 ≈ p 0.35).
        spacing: Sweep lattice spacing, m.
        clearance: Minimum distance from a sweep pose to mapped obstacles/unknown, m.
        headings: Scans per sweep pose, evenly spread over 360°.
        max_poses: Safety bound on the number of sweep poses.
    """

    resolution: float = 0.05
    margin: float = 0.5
    l_occ: float = 0.85
    l_free: float = -0.4
    l_clamp: float = 6.0
    occupied_logodds: float = 0.62
    free_logodds: float = -0.62
    spacing: float = 0.5
    clearance: float = 0.5
    headings: int = 4
    max_poses: int = 2000


class LogOddsGrid:
    """A log-odds occupancy grid being built from scans at known sensor poses."""

    def __init__(self, origin: SE2, width: int, height: int, params: MappingParams) -> None:
        self.origin = origin
        self.params = params
        self.logodds = np.zeros((height, width), dtype=np.float64)
        self.observed = np.zeros((height, width), dtype=bool)
        self.scans = 0

    @classmethod
    def for_world(cls, world: World, params: MappingParams) -> LogOddsGrid:
        """A grid covering the room's bounding box plus ``margin``, aligned as explained
        in the module docstring."""
        res = params.resolution
        xs = [p[0] for p in world.room.outline]
        ys = [p[1] for p in world.room.outline]
        cells_below_x = math.ceil(params.margin / res)
        cells_below_y = math.ceil(params.margin / res)
        origin = SE2(min(xs) - (cells_below_x + 0.5) * res, min(ys) - (cells_below_y + 0.5) * res)
        width = math.ceil((max(xs) - origin.x + params.margin) / res) + 1
        height = math.ceil((max(ys) - origin.y + params.margin) / res) + 1
        return cls(origin, width, height, params)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return (int(self.logodds.shape[0]), int(self.logodds.shape[1]))

    def _cells(self, points: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        local = self.origin.inverse().apply(points) / self.params.resolution
        return np.floor(local[:, 0]).astype(np.int64), np.floor(local[:, 1]).astype(np.int64)

    def integrate(
        self,
        sensor: SE2,
        ranges: FloatArray,
        angles: FloatArray,
        range_min: float,
        range_max: float,
    ) -> None:
        """Add one scan taken by a sensor at ``sensor`` (pose in ``map``).

        Each ray is sampled every quarter cell; the distinct cells before the end point's
        cell are free evidence, the end point's cell is occupied evidence.
        """
        p = self.params
        h, w = self.shape
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(ranges) & (ranges >= range_min) & (ranges <= range_max)
        r, a = ranges[valid], angles[valid] + sensor.yaw
        if len(r) == 0:
            return
        self.scans += 1
        ends = np.column_stack([sensor.x + r * np.cos(a), sensor.y + r * np.sin(a)])
        end_c, end_r = self._cells(ends)
        step = p.resolution / 4.0
        samples = math.ceil(r.max() / step)
        t = np.arange(samples) * step
        # Grid coordinates (cells) of every sample of every ray, (rays, samples).
        inv = self.origin.inverse()
        c, s = math.cos(inv.yaw), math.sin(inv.yaw)
        ox = (c * sensor.x - s * sensor.y + inv.x) / p.resolution
        oy = (s * sensor.x + c * sensor.y + inv.y) / p.resolution
        dir_x = (c * np.cos(a) - s * np.sin(a)) / p.resolution
        dir_y = (s * np.cos(a) + c * np.sin(a)) / p.resolution
        cc = np.floor(ox + t[None, :] * dir_x[:, None]).astype(np.int64)
        rr = np.floor(oy + t[None, :] * dir_y[:, None]).astype(np.int64)
        valid = (t[None, :] < r[:, None]) & (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
        valid &= (cc != end_c[:, None]) | (rr != end_r[:, None])
        flat = np.where(valid, rr * w + cc, -1)
        # A straight ray never re-enters a cell, so a cell counts once per ray when only
        # the first of its consecutive samples is kept.
        first = valid.copy()
        first[:, 1:] &= flat[:, 1:] != flat[:, :-1]
        free_hits = np.bincount(flat[first], minlength=h * w).reshape(h, w)
        end_in = (end_c >= 0) & (end_c < w) & (end_r >= 0) & (end_r < h)
        occ_hits = np.bincount(end_r[end_in] * w + end_c[end_in], minlength=h * w).reshape(h, w)
        self.logodds += p.l_free * free_hits + p.l_occ * occ_hits
        np.clip(self.logodds, -p.l_clamp, p.l_clamp, out=self.logodds)
        self.observed |= (free_hits > 0) | (occ_hits > 0)

    def clear_footprint(self, base: SE2, half_length: float, half_width: float) -> None:
        """Free evidence for the cells under the robot's chassis at ``base``: the robot
        stands there, so nothing else does (and the lidar, mounted ahead of the axle, never
        sees the floor under the base)."""
        p = self.params
        h, w = self.shape
        res = p.resolution
        xs = np.arange(-half_length, half_length + 1e-9, res / 2)
        ys = np.arange(-half_width, half_width + 1e-9, res / 2)
        gx, gy = np.meshgrid(xs, ys)
        cc, rr = self._cells(base.apply(np.column_stack([gx.ravel(), gy.ravel()])))
        inside = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
        flat = np.unique(rr[inside] * w + cc[inside])
        view = self.logodds.reshape(-1)
        view[flat] = np.maximum(view[flat] + 3 * p.l_free, -p.l_clamp)
        self.observed.reshape(-1)[flat] = True

    def to_map(self) -> OccupancyMap:
        """Trinary grid: occupied / free by the log-odds thresholds, else unknown."""
        p = self.params
        data = np.full(self.shape, UNKNOWN, dtype=np.int8)
        data[self.observed & (self.logodds < p.free_logodds)] = FREE
        data[self.observed & (self.logodds > p.occupied_logodds)] = OCCUPIED
        return OccupancyMap(data=data, resolution=p.resolution, origin=self.origin)


ScanAt = Callable[[SE2], tuple[LaserScan, SE2]]
"""Places the robot at a base pose and returns (scan, true lidar pose in ``map``)."""


def next_sweep_poses(
    grid: OccupancyMap,
    start: tuple[float, float],
    visited: list[tuple[float, float]],
    params: MappingParams,
) -> list[tuple[float, float]]:
    """Lattice points on mapped free space with ``clearance``, connected to ``start``
    through such space, at least ``spacing`` × 0.7 from every visited pose."""
    free = grid.free()
    # Distance from each cell to the nearest non-free (occupied or unknown) cell.
    clearance = ndimage.distance_transform_edt(free) * grid.resolution
    safe = clearance >= params.clearance
    labels, _ = ndimage.label(safe)
    if not safe.any():
        return []
    # The connected safe region nearest to the start (the start itself may lie closer
    # than ``clearance`` to something).
    s = grid.world_to_grid(np.array([start]))[0]
    rows_safe, cols_safe = np.nonzero(safe)
    nearest = int(np.argmin(np.hypot(cols_safe + 0.5 - s[0], rows_safe + 0.5 - s[1])))
    region = labels == labels[rows_safe[nearest], cols_safe[nearest]]
    step = max(1, round(params.spacing / grid.resolution))
    rows, cols = np.mgrid[0 : grid.height : step, 0 : grid.width : step]
    ok = region[rows, cols]
    centers = grid.grid_to_world(np.column_stack([cols[ok] + 0.5, rows[ok] + 0.5]))
    out = []
    for x, y in centers:
        if all(math.hypot(x - vx, y - vy) >= 0.7 * params.spacing for vx, vy in visited):
            out.append((float(x), float(y)))
    return out


def build_map(
    world: World, scan_at: ScanAt, params: MappingParams | None = None
) -> tuple[OccupancyMap, int]:
    """Survey ``world`` with ``scan_at`` and return the map and the number of sweep poses."""
    p = params or MappingParams()
    grid = LogOddsGrid.for_world(world, p)
    start = (world.start[0], world.start[1])
    visited: list[tuple[float, float]] = []
    queue = [start]
    headings = [2.0 * math.pi * k / p.headings for k in range(p.headings)]
    while queue and len(visited) < p.max_poses:
        x, y = queue.pop(0)
        visited.append((x, y))
        for yaw in headings:
            grid.clear_footprint(SE2(x, y, yaw), BASE.length / 2, BASE.width / 2)
            scan, sensor = scan_at(SE2(x, y, yaw))
            ranges = np.asarray(scan.ranges, dtype=np.float64)
            angles = scan.angle_min + scan.angle_increment * np.arange(
                len(ranges), dtype=np.float64
            )
            grid.integrate(sensor, ranges, angles, scan.range_min, scan.range_max)
        if not queue:
            # Re-plan from the map so far: the lattice grows as space is discovered.
            queue = next_sweep_poses(grid.to_map(), start, visited, p)
            queue.sort(key=lambda q: math.hypot(q[0] - x, q[1] - y))
    return grid.to_map(), len(visited)


def simulated_scanner(world: World, *, seed: int = 0) -> ScanAt:
    """A :data:`ScanAt` backed by the MuJoCo sim (teleport, then scan; noise on)."""
    from amber.common.robot import MOUNTS
    from amber.services.sim.core import SimConfig, Simulation

    sim = Simulation(world, SimConfig(seed=seed))
    lidar = SE2(MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)

    def scan_at(pose: SE2) -> tuple[LaserScan, SE2]:
        sim.teleport_base(pose.x, pose.y, pose.yaw)
        x, y, yaw = sim.base_pose()
        return sim.scan(), SE2(x, y, yaw) * lidar

    return scan_at
