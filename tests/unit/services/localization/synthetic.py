"""Synthetic worlds for localisation tests: an analytic ray caster over line segments and
a rasteriser that turns the same segments into an occupancy grid (no simulator needed)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2
from amber.common.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from amber.common.world import point_in_polygon

FloatArray = NDArray[np.float64]

#: An L-shaped room (inner faces, CCW) with a box — asymmetric so global localisation
#: has a unique answer.
ROOM = [(0.0, 0.0), (6.0, 0.0), (6.0, 3.0), (3.5, 3.0), (3.5, 5.0), (0.0, 5.0)]
BOX = [(1.2, 3.6), (1.8, 3.6), (1.8, 4.1), (1.2, 4.1)]


def polygon_segments(polygon: list[tuple[float, float]]) -> FloatArray:
    """(S, 4) segments x1, y1, x2, y2 of a closed polygon."""
    pts = np.asarray(polygon, dtype=np.float64)
    return np.hstack([pts, np.roll(pts, -1, axis=0)])


#: Two 3 × 3 m rooms joined by a 1 m door in a 0.15 m partition (x = 3.0–3.15 m), whose
#: two faces a pose one wall thickness off along x confuses.
TWO_ROOMS = [
    (0.0, 0.0), (3.0, 0.0), (3.0, 1.0), (3.15, 1.0), (3.15, 0.0), (6.15, 0.0),
    (6.15, 3.0), (3.15, 3.0), (3.15, 2.0), (3.0, 2.0), (3.0, 3.0), (0.0, 3.0),
]  # fmt: skip


def scene_segments() -> FloatArray:
    """Every segment of the room and the box."""
    return np.vstack([polygon_segments(ROOM), polygon_segments(BOX)])


def raycast(
    pose: SE2,
    angles: FloatArray,
    segments: FloatArray,
    range_max: float,
    sensor: tuple[float, float, float] = (0.0, 0.0, 0.0),
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Ranges (m) from the sensor at ``sensor`` in ``pose``'s frame; inf for no hit."""
    sensor_pose = pose * SE2(*sensor)
    ox, oy = sensor_pose.x, sensor_pose.y
    heading = sensor_pose.yaw + angles
    dx, dy = np.cos(heading)[:, None], np.sin(heading)[:, None]
    x1, y1, x2, y2 = (segments[:, i][None, :] for i in range(4))
    ex, ey = x2 - x1, y2 - y1
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((x1 - ox) * ey - (y1 - oy) * ex) / denom
        u = ((x1 - ox) * dy - (y1 - oy) * dx) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf)
    ranges = t.min(axis=1)
    if noise > 0 and rng is not None:
        ranges = ranges + rng.normal(0.0, noise, len(ranges))
    ranges[ranges >= range_max] = np.inf
    return ranges


def rasterize(
    resolution: float = 0.05,
    margin: float = 0.5,
    room: list[tuple[float, float]] = ROOM,
    boxes: tuple[list[tuple[float, float]], ...] = (BOX,),
) -> OccupancyMap:
    """Occupancy grid of ``room`` and ``boxes`` (default :func:`scene_segments`): occupied
    where a segment passes, free inside the room, unknown outside. Cell centres are
    aligned with the room's vertices."""
    xs = [p[0] for p in room]
    ys = [p[1] for p in room]
    origin = SE2(min(xs) - margin - resolution / 2, min(ys) - margin - resolution / 2)
    width = math.ceil((max(xs) - min(xs) + 2 * margin) / resolution) + 1
    height = math.ceil((max(ys) - min(ys) + 2 * margin) / resolution) + 1
    rows, cols = np.mgrid[0:height, 0:width]
    centers = np.column_stack(
        [(cols.ravel() + 0.5) * resolution + origin.x, (rows.ravel() + 0.5) * resolution + origin.y]
    )
    inside = np.array(
        [
            point_in_polygon((x, y), room) and not any(point_in_polygon((x, y), b) for b in boxes)
            for x, y in centers
        ]
    )
    data = np.where(inside, FREE, UNKNOWN).astype(np.int8).reshape(height, width)
    segments = np.vstack([polygon_segments(room), *(polygon_segments(b) for b in boxes)])
    for x1, y1, x2, y2 in segments:
        length = math.hypot(x2 - x1, y2 - y1)
        for s in np.linspace(0.0, 1.0, int(length / (resolution / 4)) + 2):
            px, py = x1 + s * (x2 - x1), y1 + s * (y2 - y1)
            c = math.floor((px - origin.x) / resolution)
            r = math.floor((py - origin.y) / resolution)
            data[r, c] = OCCUPIED
    return OccupancyMap(data=data, resolution=resolution, origin=origin)
