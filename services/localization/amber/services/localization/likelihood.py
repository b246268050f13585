"""Likelihood-field sensor model from a distance transform of the map.

The likelihood-field ("end point") model of Probabilistic Robotics (Thrun, Burgard, Fox
2005, §6.4, table 6.3): a beam's end point ``z`` is scored by its distance ``d`` to the
mapped surface, ``p(z) = z_hit · N(d; 0, σ_hit²) + z_rand / z_max``. Beams at or beyond
the range limit carry no end point and are skipped (as in ROS AMCL). End points off the
map get the distance ``max_distance``, i.e. only the random term. ``d`` is precomputed
for every cell with ``scipy.ndimage.distance_transform_edt`` (distances between cell
centres, m; inside walls and behind them, the depth from the face: see
:class:`DistanceField`), so scoring a beam is one table lookup.

The same distance field, bilinearly interpolated with its gradient, is the cost that the
scan-to-map refinement (:mod:`.refine`) minimises.

**Faces seen from behind.** The end-point model scores where a beam ends, not the path it
took, so both faces of a thin wall score a hit alike: on two_rooms' 0.15 m partition a pose
one wall thickness off along the wall's normal put the hits on the right face onto the
left face and scored as well as the truth, and the filter settled there (a station 148 mm
off, twice in two runs). A beam can only end on a face whose free side it comes from, so
the particle filter scores with one table per beam direction (``direction_bins`` of them):
each keeps only the surface cells whose normal (towards free space) does not point along
that direction by more than ``backface_cos``; a beam ending on a face it would have had to
pass through first is scored by its distance to the nearest face it could have hit. The
beam model (ray casting, Thrun et al. §6.3) has this property built in but costs a ray
per beam and particle; these tables cost one more index per lookup.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.occupancy import OccupancyMap
from amber.common.params import require

FloatArray = NDArray[np.float64]


class LikelihoodParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Mixture parameters of the likelihood field.

    Attributes:
        sigma_hit: Std dev of the end-point distance, m.
        z_hit: Weight of the Gaussian term.
        z_rand: Weight of the uniform term (spread over ``range_max``).
        max_distance: Distances are clipped here (and unknown/off-map points get it), m.
        direction_bins: Beam directions the particle filter keeps a table for (module
            docstring: faces seen from behind); 1 scores every face for every beam (the
            plain end-point model).
        backface_cos: A surface cell is left out of a direction's table when the cosine
            between the beam direction and the cell's normal exceeds this (the beam would
            have come through the wall): 0.5 leaves out faces seen from behind at more than
            30° from grazing, wide enough for a bin's half width (180° / bins) plus the
            normal's error on a 5 cm grid.
        normal_radius_cells: Half side of the window whose free cells give a surface cell's
            normal, cells.
    """

    sigma_hit: float = 0.08
    z_hit: float = 0.9
    z_rand: float = 0.1
    max_distance: float = 1.0
    direction_bins: int = 16
    backface_cos: float = 0.5
    normal_radius_cells: int = 2

    def __post_init__(self) -> None:
        require(self.sigma_hit > 0, "sigma_hit", "must be > 0")
        require(self.z_hit >= 0 and self.z_rand >= 0, "z_hit", "and z_rand must be >= 0")
        require(self.z_hit + self.z_rand > 0, "z_hit", "+ z_rand must be > 0")
        require(self.max_distance > 0, "max_distance", "must be > 0")
        require(self.direction_bins >= 1, "direction_bins", "must be >= 1")
        require(-1.0 <= self.backface_cos <= 1.0, "backface_cos", "must be in [-1, 1]")
        require(self.normal_radius_cells >= 1, "normal_radius_cells", "must be >= 1")


class DistanceField:
    """Distance (m) from every cell centre to the mapped surface.

    The surface is the layer of occupied cells that faces free space (the cells a beam
    from free space ends in). Walls in a lidar map are usually two or more cells thick —
    returns with positive range noise land in the cell behind the face, and nothing ever
    clears it — so a plain distance to the nearest occupied cell would be zero throughout
    the wall's thickness: points *behind* the face would cost nothing while points in
    front of it would, and alignment would pull every pose towards the wall by about the
    range noise (measured: 5–10 mm forward at every station). Hence:

    * free cells: distance to the nearest occupied cell centre;
    * occupied cells: distance to the nearest free cell centre minus one cell, i.e. zero
      on the face layer and growing with depth into the wall;
    * unknown cells: the larger of the two (behind a wall: depth; an unobserved hole in
      free space: the plain distance, so it does not act as a wall).

    ``distance[row, col]``, clipped at ``max_distance``; off-map queries return
    ``max_distance``.
    """

    def __init__(
        self,
        grid: OccupancyMap,
        max_distance: float = 1.0,
        occupied: NDArray[np.bool_] | None = None,
    ) -> None:
        """``occupied``: the surface cells to measure to, if not every occupied cell of
        ``grid`` (an occupied cell left out counts as unknown)."""
        self.grid = grid
        self.max_distance = float(max_distance)
        res = grid.resolution
        if occupied is None:
            occupied = grid.occupied()
        free = grid.free()
        unknown = ~(occupied | free)
        if occupied.any():
            to_occupied = ndimage.distance_transform_edt(~occupied) * res
        else:
            to_occupied = np.full(occupied.shape, self.max_distance)
        if free.any():
            depth = np.maximum(ndimage.distance_transform_edt(~free) * res - res, 0.0)
        else:
            depth = np.zeros(occupied.shape)
        distance = np.where(occupied, depth, to_occupied)
        distance = np.where(unknown, np.maximum(to_occupied, depth), distance)
        distance = np.minimum(distance, self.max_distance)
        self.distance: FloatArray = np.ascontiguousarray(distance, dtype=np.float64)
        self._flat = self.distance.ravel()
        c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
        self._rot = np.array([[c, -s], [s, c]])

    def nearest(self, cols: NDArray[np.int64], rows: NDArray[np.int64]) -> FloatArray:
        """Distances at integer cells; off-map cells give ``max_distance``."""
        h, w = self.distance.shape
        valid = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        out = np.full(cols.shape, self.max_distance)
        out[valid] = self.distance[rows[valid], cols[valid]]
        return out

    def interpolate(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Bilinear distance (N,) and its gradient in ``map`` (N, 2) at ``map`` points (N, 2).

        Points whose interpolation square leaves the map get ``max_distance`` and a zero
        gradient.
        """
        o = self.grid.origin
        res = self.grid.resolution
        r = self._rot
        lx, ly = points[:, 0] - o.x, points[:, 1] - o.y
        # Grid coordinates with cell centres at integers.
        gx = (r[0, 0] * lx + r[1, 0] * ly) / res - 0.5
        gy = (r[0, 1] * lx + r[1, 1] * ly) / res - 0.5
        h, w = self.distance.shape
        c0 = np.floor(gx).astype(np.int64)
        r0 = np.floor(gy).astype(np.int64)
        inside = (c0 >= 0) & (c0 < w - 1) & (r0 >= 0) & (r0 < h - 1)
        a = gx - c0
        b = gy - r0
        flat = np.where(inside, r0 * w + c0, 0)
        table = self._flat
        d00 = table[flat]
        d10 = table[flat + 1]
        d01 = table[flat + w]
        d11 = table[flat + w + 1]
        top = d00 + a * (d10 - d00)
        bottom = d01 + a * (d11 - d01)
        dist = np.where(inside, top + b * (bottom - top), self.max_distance)
        # Analytic derivative of the bilinear interpolant (exact for the piecewise-linear
        # field, so Gauss-Newton sees the true local slope), rotated into ``map``.
        dx = np.where(inside, ((d10 - d00) * (1 - b) + (d11 - d01) * b) / res, 0.0)
        dy = np.where(inside, (bottom - top) / res, 0.0)
        grad = np.empty((len(points), 2))
        grad[:, 0] = r[0, 0] * dx + r[0, 1] * dy
        grad[:, 1] = r[1, 0] * dx + r[1, 1] * dy
        return np.asarray(dist, dtype=np.float64), grad


class LikelihoodField:
    """Per-cell log-likelihood table of the end-point model for fast particle scoring."""

    def __init__(self, grid: OccupancyMap, params: LikelihoodParams, range_max: float) -> None:
        self.grid = grid
        self.params = params
        self.field = DistanceField(grid, params.max_distance)
        bins = params.direction_bins
        if bins == 1:
            self.directional: list[DistanceField] = [self.field]
        else:
            nx, ny, has_normal = surface_normals(grid, params.normal_radius_cells)
            occupied = grid.occupied()
            self.directional = []
            for k in range(bins):
                theta = 2.0 * math.pi * k / bins
                along = nx * math.cos(theta) + ny * math.sin(theta)
                seen = occupied & (~has_normal | (along <= params.backface_cos))
                self.directional.append(DistanceField(grid, params.max_distance, seen))
        self.range_max = float(range_max)
        self._table = np.zeros(0)
        self._stride = 0
        self._off_map = 0.0
        self.set_range_max(range_max)
        c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
        self._origin_rot_inv = np.array([[c, s], [-s, c]])

    def set_range_max(self, range_max: float) -> None:
        """Rebuild the tables for a sensor range limit (m) (the uniform term depends on it)."""
        self.range_max = float(range_max)
        self._off_map = float(self._log_pz(np.array([self.params.max_distance]))[0])
        tables = []
        for field in self.directional:
            padded = np.full((self.grid.height + 2, self.grid.width + 2), self._off_map)
            padded[1:-1, 1:-1] = self._log_pz(field.distance)
            tables.append(padded.ravel())
        self._stride = len(tables[0])
        self._table = np.concatenate(tables)

    def _log_pz(self, distance: FloatArray) -> FloatArray:
        p = self.params
        gauss = np.exp(-0.5 * (distance / p.sigma_hit) ** 2)
        return np.asarray(np.log(p.z_hit * gauss + p.z_rand / self.range_max), dtype=np.float64)

    def log_likelihood(
        self,
        poses: FloatArray,
        sensor_pose: tuple[float, float, float],
        ranges: FloatArray,
        angles: FloatArray,
    ) -> FloatArray:
        """Sum over beams of log p(z_k | pose) for every pose.

        Args:
            poses: (N, 3) base poses (x, y, yaw) in ``map``.
            sensor_pose: Lidar pose (x, y, yaw) in ``base_link``.
            ranges, angles: (B,) valid beam ranges (m) and angles (rad, sensor frame).

        Returns:
            (N,) log-likelihoods.
        """
        sx, sy, syaw = sensor_pose
        res = self.grid.resolution
        h, w = self.grid.height, self.grid.width
        # End points in base_link (B,), in cells.
        bx = (sx + ranges * np.cos(angles + syaw)) / res
        by = (sy + ranges * np.sin(angles + syaw)) / res
        # Particle poses in the grid frame (cells, rad), then end points (N, B) in cells.
        o = self.grid.origin
        r = self._origin_rot_inv
        lx, ly = poses[:, 0] - o.x, poses[:, 1] - o.y
        px = ((r[0, 0] * lx + r[0, 1] * ly) / res)[:, None]
        py = ((r[1, 0] * lx + r[1, 1] * ly) / res)[:, None]
        yaw = poses[:, 2] - o.yaw
        c = np.cos(yaw)[:, None]
        s = np.sin(yaw)[:, None]
        gx = px + c * bx[None, :] - s * by[None, :]
        gy = py + s * bx[None, :] + c * by[None, :]
        # The table has a one-cell border holding the off-map value: clipping to it and
        # truncating replaces a validity mask (values in [-1, 0) land on the border).
        np.clip(gx, -1.0, w, out=gx)
        np.clip(gy, -1.0, h, out=gy)
        gx += 1.0
        gy += 1.0
        flat = gy.astype(np.int64)
        flat *= w + 2
        flat += gx.astype(np.int64)
        bins = len(self.directional)
        if bins > 1:
            # The beam's direction in the grid frame, rounded to the nearest table's.
            heading = yaw[:, None] + (angles + syaw)[None, :]
            k = np.rint(heading * (bins / (2.0 * math.pi))).astype(np.int64) % bins
            flat += k * self._stride
        logp = self._table[flat]
        return np.asarray(logp.sum(axis=1), dtype=np.float64)


#: Smallest length of a surface cell's summed unit vectors to its free neighbours, per
#: neighbour, for its normal to count (1: all on one ray). A straight face's free half
#: window gives about 0.75; a one-cell post's vectors cancel to 0; a two-cell-thick wall
#: seen from both sides within the window gives about 0.2, too mixed to orient.
NORMAL_MIN_COHERENCE = 0.25


def surface_normals(
    grid: OccupancyMap, radius: int
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Unit normal (towards free space, grid frame: x along columns, y along rows) of each
    occupied cell that has free cells within ``radius`` cells, from the mean direction to
    those free cells; ``has_normal`` False where there is none or the free cells lie all
    around (a one-cell post, the normal undefined).

    Returns:
        ``(nx, ny, has_normal)``, each shaped like the grid.
    """
    free = grid.free().astype(np.float64)
    h, w = free.shape
    padded = np.pad(free, radius)
    sx = np.zeros((h, w))
    sy = np.zeros((h, w))
    count = np.zeros((h, w))
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            window = padded[radius + dr : radius + dr + h, radius + dc : radius + dc + w]
            norm = math.hypot(dr, dc)
            sx += window * (dc / norm)
            sy += window * (dr / norm)
            count += window
    length = np.hypot(sx, sy)
    coherent = length > NORMAL_MIN_COHERENCE * np.maximum(count, 1.0)
    has_normal = grid.occupied() & (count > 0) & coherent
    safe = np.where(length > 0, length, 1.0)
    return (
        np.where(has_normal, sx / safe, 0.0),
        np.where(has_normal, sy / safe, 0.0),
        has_normal,
    )
