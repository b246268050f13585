"""Synthetic rooms and lidar scans for the mapping unit tests (no sim)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2

FloatArray = NDArray[np.float64]

BEAMS = 1081
FOV = 1.5 * math.pi
ANGLE_MIN = -FOV / 2
ANGLE_INC = FOV / (BEAMS - 1)


def room_segments(
    outline: list[tuple[float, float]], boxes: list[tuple[float, float, float, float]] = ()
) -> FloatArray:
    """(S, 4) wall segments (x0, y0, x1, y1) of a closed outline plus axis-aligned boxes
    (xmin, ymin, xmax, ymax)."""
    segs = []
    n = len(outline)
    for i in range(n):
        (x0, y0), (x1, y1) = outline[i], outline[(i + 1) % n]
        segs.append((x0, y0, x1, y1))
    for x0, y0, x1, y1 in boxes:
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for i in range(4):
            segs.append((*corners[i], *corners[(i + 1) % 4]))
    return np.array(segs, dtype=np.float64)


def raycast(
    segments: FloatArray,
    sensor: SE2,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    range_max: float = 30.0,
) -> FloatArray:
    """Ranges (BEAMS,) of a 270° lidar at ``sensor`` against ``segments``; +inf = no return."""
    a = sensor.yaw + ANGLE_MIN + ANGLE_INC * np.arange(BEAMS)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    p = np.array([sensor.x, sensor.y])
    q = segments[:, :2]
    e = segments[:, 2:] - q
    # p + t d = q + u e  →  solve per beam/segment
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    w = q[None, :, :] - p[None, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf)
    r = t.min(axis=1)
    if noise > 0 and rng is not None:
        r = r + rng.normal(0.0, noise, size=r.shape)
    r[r > range_max] = np.inf
    return r
