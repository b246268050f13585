"""Scan-to-submap matching: multi-resolution correlative search, then point-to-line
refinement.

1. **Correlative search** (Olson, "Real-time correlative scan matching", ICRA 2009):
   the reference points are rasterised into a lookup grid holding
   ``exp(-d² / 2σ²)`` of the distance ``d`` to the nearest reference point; every
   candidate pose on a lattice of (x, y, yaw) around the prior is scored by the mean
   lookup value under the transformed scan points. Two resolutions, as Olson's and
   Cartographer's branch and bound: a coarse grid whose cells hold the maximum of the
   fine cells they cover gives an upper bound of every fine score under it, so coarse
   candidates are expanded best first and the search stops once the best bound left is
   below the best fine score found. The result is exact for the lattice.
2. **Refinement**: Gauss-Newton on point-to-line distances (Censi, "An ICP variant using
   a point-to-line metric", ICRA 2008) with local lines fitted to the reference points'
   nearest neighbours, a Huber kernel, and optionally a Gaussian prior (the odometry)
   so directions the geometry does not constrain (a corridor's axis) stay at the prior
   instead of drifting. The lattice step limits step 1 to about a cell; step 2 brings
   the pose to the sub-centimetre level the range noise allows.

The covariance returned is the inverse Gauss-Newton Hessian scaled by the residual
variance (the Laplace approximation at the optimum).

Hand-written, not a library: no maintained Python package offers a 2D correlative
matcher (Cartographer's and Karto's are C++ inside ROS packages); the pieces used
(``scipy.spatial.cKDTree``, ``scipy.ndimage``) are library code.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from amber.common.geometry import SE2, wrap_angle
from amber.services.mapping.config import MatcherConfig

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MatchResult:
    """Outcome of one match.

    Attributes:
        pose: Pose of the scan's frame in the reference frame.
        covariance: 3×3 covariance of (x, y, yaw), m² / rad².
        score: Correlative score of the best lattice pose (0-1).
        inlier_share: Share of scan points with a reference line within reach.
        rms: Point-to-line RMS of the inliers, m.
        ok: The match passed the inlier and RMS checks.
    """

    pose: SE2
    covariance: FloatArray
    score: float
    inlier_share: float
    rms: float
    ok: bool


class Reference:
    """Reference points (a submap) in one frame, prepared for matching.

    Args:
        points: (N, 2) points in the reference frame, m.
        config: Matcher settings.
        margin: Extra border of the lookup grid beyond the points' bounding box, m (scan
            points that fall outside score 0).
    """

    def __init__(self, points: FloatArray, config: MatcherConfig, margin: float = 1.0) -> None:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts) < config.normal_neighbours:
            raise ValueError(f"a reference needs at least {config.normal_neighbours} points")
        self.points = pts
        self.config = config
        self.tree = cKDTree(pts)
        self.normals = _normals(pts, self.tree, config.normal_neighbours)
        res = config.search_resolution_m
        self.resolution = res
        lo = pts.min(axis=0) - margin
        hi = pts.max(axis=0) + margin
        self.origin = lo
        shape = (
            math.ceil((hi[1] - lo[1]) / res) + 1,
            math.ceil((hi[0] - lo[0]) / res) + 1,
        )
        hit = np.zeros(shape, dtype=bool)
        cells = np.floor((pts - lo) / res).astype(np.int64)
        hit[cells[:, 1], cells[:, 0]] = True
        dist = ndimage.distance_transform_edt(~hit) * res
        self.lookup = np.exp(-0.5 * (dist / config.search_sigma_m) ** 2).astype(np.float32)
        f = max(1, int(config.coarse_factor))
        self.coarse_factor = f
        padded = np.pad(self.lookup, ((0, f - 1), (0, f - 1)))
        coarse = self.lookup.copy()
        h, w = self.lookup.shape
        for dr in range(f):
            for dc in range(f):
                np.maximum(coarse, padded[dr : dr + h, dc : dc + w], out=coarse)
        self.coarse = coarse

    # ------------------------------------------------------------ correlative
    def _score_grid(
        self,
        grid: NDArray[np.float32],
        cells: NDArray[np.int64],
        rows: NDArray[np.int64],
        cols: NDArray[np.int64],
    ) -> NDArray[np.float64]:
        """Mean of ``grid`` under ``cells`` (P, 2 as col,row) shifted by every (row, col)
        offset pair: (len(rows), len(cols))."""
        h, w = grid.shape
        r = cells[:, 1][:, None, None] + rows[None, :, None]
        c = cells[:, 0][:, None, None] + cols[None, None, :]
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        vals = np.where(inside, grid[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)], 0.0)
        return np.asarray(vals.mean(axis=0), dtype=np.float64)

    def search(
        self, scan: FloatArray, prior: SE2, linear_window: float, angular_window: float
    ) -> tuple[SE2, float]:
        """Best lattice pose within the windows around ``prior`` and its score (0-1)."""
        cfg = self.config
        res = self.resolution
        f = self.coarse_factor
        n_lin = max(0, math.ceil(linear_window / res))
        n_coarse = math.ceil(n_lin / f)
        n_ang = max(0, math.ceil(angular_window / cfg.angular_step_rad))
        angles = prior.yaw + cfg.angular_step_rad * np.arange(-n_ang, n_ang + 1)
        coarse_offsets = f * np.arange(-n_coarse, n_coarse + 1)
        heap: list[tuple[float, int, int, int]] = []
        base_cells: list[NDArray[np.int64]] = []
        for k, yaw in enumerate(angles):
            c, s = math.cos(yaw), math.sin(yaw)
            rotated = scan @ np.array([[c, s], [-s, c]])
            xy = rotated + np.array([prior.x, prior.y]) - self.origin
            cells = np.floor(xy / res).astype(np.int64)
            base_cells.append(cells)
            bound = self._score_grid(self.coarse, cells, coarse_offsets, coarse_offsets)
            for i in range(len(coarse_offsets)):
                for j in range(len(coarse_offsets)):
                    heapq.heappush(heap, (-float(bound[i, j]), k, i, j))
        best = (-1.0, 0, 0, 0)
        while heap:
            neg_bound, k, i, j = heapq.heappop(heap)
            if -neg_bound <= best[0]:
                break
            rows = coarse_offsets[i] + np.arange(f)
            cols = coarse_offsets[j] + np.arange(f)
            rows = rows[np.abs(rows) <= n_lin]
            cols = cols[np.abs(cols) <= n_lin]
            if len(rows) == 0 or len(cols) == 0:
                continue
            fine = self._score_grid(self.lookup, base_cells[k], rows, cols)
            a, b = np.unravel_index(int(np.argmax(fine)), fine.shape)
            if fine[a, b] > best[0]:
                best = (float(fine[a, b]), k, int(rows[a]), int(cols[b]))
        score, k, dr, dc = best
        pose = SE2(prior.x + dc * res, prior.y + dr * res, wrap_angle(float(angles[k])))
        return pose, max(score, 0.0)

    # ------------------------------------------------------------ refinement
    def refine(
        self,
        scan: FloatArray,
        initial: SE2,
        prior: SE2 | None = None,
        prior_information: FloatArray | None = None,
    ) -> MatchResult:
        """Point-to-line Gauss-Newton from ``initial``; optional Gaussian prior on the
        pose (``prior`` with 3×3 ``prior_information``, in the reference frame)."""
        cfg = self.config
        x = np.array([initial.x, initial.y, initial.yaw], dtype=np.float64)
        h_mat = np.eye(3)
        rms, share, sigma2 = math.inf, 0.0, 0.0
        for _ in range(max(1, cfg.icp_iterations)):
            c, s = math.cos(x[2]), math.sin(x[2])
            moved = scan @ np.array([[c, s], [-s, c]]) + x[:2]
            dist, idx = self.tree.query(moved, distance_upper_bound=cfg.icp_max_distance_m)
            ok = np.isfinite(dist)
            share = float(ok.mean()) if len(ok) else 0.0
            if ok.sum() < 3:
                break
            q = self.points[idx[ok]]
            n = self.normals[idx[ok]]
            p = moved[ok]
            r = np.einsum("ij,ij->i", n, p - q)
            rel = p - x[:2]
            dtheta = n[:, 0] * -rel[:, 1] + n[:, 1] * rel[:, 0]
            jac = np.column_stack([n[:, 0], n[:, 1], dtheta])
            absr = np.abs(r)
            wgt = np.where(absr <= cfg.icp_huber_m, 1.0, cfg.icp_huber_m / np.maximum(absr, 1e-12))
            h_mat = (jac * wgt[:, None]).T @ jac
            g = (jac * wgt[:, None]).T @ r
            rms = float(math.sqrt(np.mean(r**2)))
            sigma2 = float(np.sum(wgt * r**2) / max(1.0, wgt.sum() - 3.0))
            if prior is not None and prior_information is not None:
                # the prior's weight is relative to the measurement noise: both terms
                # are in units of σ⁻², so scale the point term by 1/σ²
                scale = 1.0 / max(sigma2, 1e-6)
                e = np.array([x[0] - prior.x, x[1] - prior.y, wrap_angle(x[2] - prior.yaw)])
                h_tot = h_mat * scale + prior_information
                g_tot = g * scale + prior_information @ e
            else:
                h_tot = h_mat + 1e-9 * np.eye(3)
                g_tot = g
            step = -np.linalg.solve(h_tot, g_tot)
            x = x + step
            x[2] = wrap_angle(float(x[2]))
            if np.all(np.abs(step) < cfg.icp_converged_m):
                break
        info = h_mat / max(sigma2, 1e-6)
        if prior is not None and prior_information is not None:
            info = info + prior_information
        try:
            cov = np.asarray(np.linalg.inv(info + 1e-9 * np.eye(3)), dtype=np.float64)
        except np.linalg.LinAlgError:
            cov = np.diag([1.0, 1.0, 1.0])
        ok_match = share >= cfg.min_inlier_share and rms <= cfg.max_rms_m
        pose = SE2(float(x[0]), float(x[1]), float(x[2]))
        return MatchResult(pose, cov, 0.0, share, rms, bool(ok_match))

    def match(
        self,
        scan: FloatArray,
        prior: SE2,
        linear_window: float,
        angular_window: float,
        prior_information: FloatArray | None = None,
    ) -> MatchResult:
        """Correlative search around ``prior``, then refinement from its best pose."""
        coarse, score = self.search(scan, prior, linear_window, angular_window)
        result = self.refine(
            scan, coarse, prior if prior_information is not None else None, prior_information
        )
        return MatchResult(
            result.pose, result.covariance, score, result.inlier_share, result.rms, result.ok
        )


def _normals(points: FloatArray, tree: cKDTree, k: int) -> FloatArray:
    """Unit normals of lines fitted (PCA) to each point's ``k`` nearest neighbours."""
    k = min(k, len(points))
    _, idx = tree.query(points, k=k)
    nb = points[idx]
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]
    return np.asarray(normals, dtype=np.float64)


def scan_points(
    ranges: FloatArray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    sensor: SE2,
) -> FloatArray:
    """Beam end points (N, 2) of the valid returns, in the frame ``sensor`` is given in."""
    r = np.asarray(ranges, dtype=np.float64)
    a = angle_min + angle_increment * np.arange(len(r), dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    local = np.column_stack([r[valid] * np.cos(a[valid]), r[valid] * np.sin(a[valid])])
    return sensor.apply(local)


def subsample(points: FloatArray, count: int) -> FloatArray:
    """At most ``count`` points, evenly spread over the array order (beam order)."""
    if len(points) <= count:
        return points
    idx = np.linspace(0, len(points) - 1, count).round().astype(np.int64)
    return points[idx]


def voxel_filter(points: FloatArray, voxel: float) -> FloatArray:
    """One point (the mean) per ``voxel``-sized cell."""
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 2))
    np.add.at(sums, inverse, points)
    return np.asarray(sums / counts[:, None], dtype=np.float64)
