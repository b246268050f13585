"""Synthetic inputs for the scan-mission tests: rasterised maps and lidar scans.

These are built from geometry written in the tests themselves (never the shipped
worlds) so the planner is checked on rooms it has never seen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.path import Path as PolygonPath

from amber.common.geometry import SE2
from amber.services.scan_mission.stations import GridMap

Point2 = tuple[float, float]


def rasterise(
    outline: Sequence[Point2],
    *,
    resolution: float = 0.05,
    wall_thickness: float = 0.15,
    boxes: Sequence[tuple[Point2, Point2]] = (),
    circles: Sequence[tuple[Point2, float]] = (),
    margin: float = 0.5,
) -> GridMap:
    """A ROS-style occupancy grid of a room: free inside, 100 in walls/obstacles, −1 beyond.

    ``boxes`` are axis-aligned (min corner, max corner); ``circles`` (centre, radius).
    """
    pts = np.asarray(outline, dtype=np.float64)
    # Faces mid-cell, as the typical (average) case of a map built from lidar hits.
    lo = pts.min(axis=0) - margin - resolution / 2
    hi = pts.max(axis=0) + margin
    width = math.ceil((hi[0] - lo[0]) / resolution)
    height = math.ceil((hi[1] - lo[1]) / resolution)
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    centres = np.column_stack(
        [lo[0] + (cols.ravel() + 0.5) * resolution, lo[1] + (rows.ravel() + 0.5) * resolution]
    )
    inside = PolygonPath(pts).contains_points(centres)
    # Wall band: outside the polygon but within the thickness of an edge.
    near = np.zeros(len(centres), dtype=bool)
    for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        ab = b - a
        t = np.clip(((centres - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        d = np.linalg.norm(centres - (a + t[:, None] * ab), axis=1)
        near |= d <= wall_thickness
    # Like a map built from lidar hits: the cell holding the face is occupied, so a cell
    # is free only if it lies wholly inside (its centre more than half a cell from a face).
    face_distance = np.full(len(centres), np.inf)
    for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        ab = b - a
        t = np.clip(((centres - a) @ ab) / float(ab @ ab), 0.0, 1.0)
        face_distance = np.minimum(
            face_distance, np.linalg.norm(centres - (a + t[:, None] * ab), axis=1)
        )
    free = inside & (face_distance > resolution / 2 + 1e-9)
    cells = np.full(len(centres), -1, dtype=np.int8)
    cells[(near & ~inside) | (inside & ~free)] = 100
    cells[free] = 0
    for (x0, y0), (x1, y1) in boxes:
        hit = (
            (centres[:, 0] >= x0)
            & (centres[:, 0] <= x1)
            & (centres[:, 1] >= y0)
            & (centres[:, 1] <= y1)
        )
        cells[hit] = 100
    for (cx, cy), r in circles:
        cells[np.hypot(centres[:, 0] - cx, centres[:, 1] - cy) <= r] = 100
    return GridMap(cells.reshape(height, width), resolution, SE2(float(lo[0]), float(lo[1]), 0.0))


def ray_scan(
    outline: Sequence[Point2],
    pose: SE2,
    *,
    beams: int = 720,
    max_range: float = 8.0,
    noise: float = 0.0,
    seed: int = 0,
    blank: tuple[float, float] | None = None,
) -> tuple[np.ndarray, float, float]:
    """Ranges of a 360° planar lidar at ``pose`` inside the polygon ``outline``.

    Returns (ranges, angle_min, angle_increment); beams whose angle (sensor frame) lies in
    ``blank`` return +inf (a dropout), ``noise`` is the range σ, m.
    """
    pts = np.asarray(outline, dtype=np.float64)
    rng = np.random.default_rng(seed)
    angle_min, inc = -math.pi, 2 * math.pi / beams
    angles = angle_min + inc * np.arange(beams)
    rays = np.column_stack([np.cos(pose.yaw + angles), np.sin(pose.yaw + angles)])
    origin = np.array([pose.x, pose.y])
    best = np.full(beams, math.inf)
    for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
        # origin + t·ray = a + s·(b − a): Cramer's rule for every beam at once.
        edge = b - a
        rel = a - origin
        det = rays[:, 1] * edge[0] - rays[:, 0] * edge[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rel[1] * edge[0] - rel[0] * edge[1]) / det
            s = (rays[:, 0] * rel[1] - rays[:, 1] * rel[0]) / det
        hit = (np.abs(det) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
        best = np.where(hit & (t < best), t, best)
    ranges = np.where(best < max_range, best, math.inf)
    if noise:
        ranges = np.where(np.isfinite(ranges), ranges + rng.normal(0, noise, beams), ranges)
    if blank is not None:
        ranges[(angles >= blank[0]) & (angles <= blank[1])] = math.inf
    return ranges, angle_min, inc
