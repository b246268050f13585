"""Footprint collision checks on a costmap's obstacle distance field, vectorised over poses.

The footprint polygon (``base_link``, m) is sampled along its outline every
``spacing`` m. A pose is free when every outline sample is farther than
``spacing / 2 + margin`` from the nearest obstacle cell centre: an obstacle point
between two samples is then at least ``margin`` away from the outline (an obstacle
cannot be inside the footprint without having crossed its outline). The centre
distance prunes the easy cases first: beyond the circumscribed radius plus the
threshold nothing can touch, below the inscribed radius everything does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amber.services.base_planner.costmap import Costmap


def outline_samples(polygon: list[tuple[float, float]], spacing: float) -> NDArray[np.float64]:
    """Points (N, 2) along a closed polygon, at most ``spacing`` apart, m."""
    out = []
    n = len(polygon)
    for i in range(n):
        a = np.asarray(polygon[i], dtype=np.float64)
        b = np.asarray(polygon[(i + 1) % n], dtype=np.float64)
        k = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing))
        t = np.arange(k) / k
        out.append(a[None, :] + t[:, None] * (b - a)[None, :])
    return np.concatenate(out)


@dataclass
class Footprint:
    """A robot footprint prepared for fast checks.

    Attributes:
        polygon: Outline in ``base_link`` (m).
        inscribed_radius, circumscribed_radius: About ``base_link``, m.
        spacing: Outline sample spacing, m.
        margin: Required clearance between outline and obstacles, m.
    """

    polygon: list[tuple[float, float]]
    inscribed_radius: float
    circumscribed_radius: float
    spacing: float = 0.05
    margin: float = 0.02

    def __post_init__(self) -> None:
        self.samples = outline_samples(self.polygon, self.spacing)
        self.threshold = self.spacing / 2 + self.margin

    def clearance(
        self, costmap: Costmap, poses: NDArray[np.float64], cap: float
    ) -> NDArray[np.float64]:
        """Footprint clearance (m) of each pose (…, 3) = (x, y, yaw) in ``map``, capped.

        Where contact is possible (centre closer than the circumscribed radius plus the
        threshold) it is min over outline samples of the obstacle distance minus
        ``spacing / 2`` (≤ 0 means collision); elsewhere the lower bound centre distance
        minus circumscribed radius, which is exact enough for scoring and never unsafe.
        """
        flat = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        centre = costmap.distance_xy(flat[:, 0], flat[:, 1])
        out = np.minimum(centre - self.circumscribed_radius, cap)
        check = (centre < self.circumscribed_radius + self.threshold) & (
            centre >= self.inscribed_radius
        )
        out[centre < self.inscribed_radius] = 0.0
        if np.any(check):
            out[check] = np.minimum(
                self._outline_distance(costmap, flat[check]) - self.spacing / 2, cap
            )
        return out.reshape(np.shape(poses)[:-1])

    def _outline_distance(self, costmap: Costmap, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Min obstacle distance (m) over the outline samples of each pose (M, 3).

        Works in grid units and float32 (the hot loop of DWA: ~10⁵ samples per step).
        """
        inv = 1.0 / costmap.resolution
        sx = (self.samples[:, 0] * inv).astype(np.float32)[None, :]
        sy = (self.samples[:, 1] * inv).astype(np.float32)[None, :]
        c = np.cos(p[:, 2]).astype(np.float32)[:, None]
        s = np.sin(p[:, 2]).astype(np.float32)[:, None]
        gx = ((p[:, 0] - costmap.origin_x) * inv + 1.0).astype(np.float32)[:, None]
        gy = ((p[:, 1] - costmap.origin_y) * inv + 1.0).astype(np.float32)[:, None]
        cols = (gx + c * sx - s * sy).astype(np.int32)
        rows = (gy + s * sx + c * sy).astype(np.int32)
        width = costmap.width + 2
        np.clip(cols, 0, width - 1, out=cols)
        np.clip(rows, 0, costmap.height + 1, out=rows)
        rows *= width
        rows += cols
        return costmap.padded_distance().take(rows).min(axis=1)

    def collides(self, costmap: Costmap, poses: NDArray[np.float64]) -> NDArray[np.bool_]:
        """True where the footprint at a pose (…, 3) is within ``margin`` of an obstacle."""
        return self.clearance(costmap, poses, cap=1.0) < self.margin
