"""The occupancy grid of the SLAM map: log-odds (Thrun et al. 2005, §9.2, the inverse
sensor model reduced to a hit and a pass-through value), built from keyframe scans at
their optimised poses.

Alignment: the grid's axes are the ``map`` axes and its cell *centres* lie on a lattice
through the start position, so the grid follows from the start pose alone (never from a
world outline). The grid is allocated ``extent_m`` around the start and cropped to the
observed area (keeping the lattice) when it is turned into a map.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.geometry import SE2
from amber.common.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from amber.services.mapping.config import GridConfig

FloatArray = NDArray[np.float64]


class LogOddsGrid:
    """A log-odds grid anchored at the start pose (see module docstring)."""

    def __init__(self, start: SE2, config: GridConfig) -> None:
        self.config = config
        res = config.resolution_m
        half = math.ceil(config.extent_m / res)
        self.origin = SE2(start.x - (half + 0.5) * res, start.y - (half + 0.5) * res, 0.0)
        size = 2 * half + 1
        self.logodds = np.zeros((size, size), dtype=np.float32)
        self.observed = np.zeros((size, size), dtype=bool)
        self.hits = np.zeros((size, size), dtype=np.float32)

    def clear(self) -> None:
        """Forget every observation (before a rebuild)."""
        self.logodds[:] = 0.0
        self.observed[:] = False
        self.hits[:] = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in cells."""
        return (int(self.logodds.shape[0]), int(self.logodds.shape[1]))

    def integrate(self, sensor: SE2, ends_local: FloatArray) -> None:
        """Add one scan: beam end points ``ends_local`` (N, 2) in the frame of ``sensor``
        (the lidar's pose in ``map``). Cells a beam passes get ``l_free``, the end cell
        ``l_occ``; each ray is sampled every half cell."""
        cfg = self.config
        res = cfg.resolution_m
        h, w = self.shape
        rng = np.hypot(ends_local[:, 0], ends_local[:, 1])
        keep = rng <= cfg.max_range_m
        ends_local, rng = ends_local[keep], rng[keep]
        if len(rng) == 0:
            return
        ends = sensor.apply(ends_local)
        # Work in the window that holds the sensor and every end point: the bincounts
        # then cost the window's size, not the whole grid's.
        ox, oy = self.origin.x, self.origin.y
        xs = np.append(ends[:, 0], sensor.x)
        ys = np.append(ends[:, 1], sensor.y)
        c0 = max(0, math.floor((xs.min() - ox) / res) - 1)
        r0 = max(0, math.floor((ys.min() - oy) / res) - 1)
        c1 = min(w, math.floor((xs.max() - ox) / res) + 2)
        r1 = min(h, math.floor((ys.max() - oy) / res) + 2)
        if c1 <= c0 or r1 <= r0:
            return
        ww, wh = c1 - c0, r1 - r0
        wx, wy = ox + c0 * res, oy + r0 * res
        end_c = np.floor((ends[:, 0] - wx) / res).astype(np.int64)
        end_r = np.floor((ends[:, 1] - wy) / res).astype(np.int64)
        step = res / 2.0
        samples = math.ceil(rng.max() / step)
        t = np.arange(samples, dtype=np.float64) * step
        dirs = (ends - np.array([sensor.x, sensor.y])) / rng[:, None]
        cc = np.floor((sensor.x - wx + t[None, :] * dirs[:, 0:1]) / res).astype(np.int64)
        rr = np.floor((sensor.y - wy + t[None, :] * dirs[:, 1:2]) / res).astype(np.int64)
        valid = (t[None, :] < rng[:, None]) & (cc >= 0) & (cc < ww) & (rr >= 0) & (rr < wh)
        valid &= (cc != end_c[:, None]) | (rr != end_r[:, None])
        flat = np.where(valid, rr * ww + cc, -1)
        # a straight ray never re-enters a cell: count a cell once per ray by keeping
        # only the first of its consecutive samples
        first = valid.copy()
        first[:, 1:] &= flat[:, 1:] != flat[:, :-1]
        free_hits = np.bincount(flat[first], minlength=wh * ww).reshape(wh, ww)
        inside = (end_c >= 0) & (end_c < ww) & (end_r >= 0) & (end_r < wh)
        occ_hits = np.bincount(end_r[inside] * ww + end_c[inside], minlength=wh * ww).reshape(
            wh, ww
        )
        win = self.logodds[r0:r1, c0:c1]
        win += (cfg.l_free * free_hits + cfg.l_occ * occ_hits).astype(np.float32)
        np.clip(win, -cfg.l_clamp, cfg.l_clamp, out=win)
        self.observed[r0:r1, c0:c1] |= (free_hits > 0) | (occ_hits > 0)
        self.hits[r0:r1, c0:c1] += occ_hits.astype(np.float32)

    def clear_footprint(self, base: SE2, half_length: float, half_width: float) -> None:
        """Free evidence under the chassis at ``base``: the robot stands there, and the
        lidar (ahead of the axle, 270°) never sees the floor under or behind it."""
        cfg = self.config
        res = cfg.resolution_m
        h, w = self.shape
        xs = np.arange(-half_length, half_length + 1e-9, res / 2)
        ys = np.arange(-half_width, half_width + 1e-9, res / 2)
        gx, gy = np.meshgrid(xs, ys)
        pts = base.apply(np.column_stack([gx.ravel(), gy.ravel()]))
        cc = np.floor((pts[:, 0] - self.origin.x) / res).astype(np.int64)
        rr = np.floor((pts[:, 1] - self.origin.y) / res).astype(np.int64)
        inside = (cc >= 0) & (cc < w) & (rr >= 0) & (rr < h)
        flat = np.unique(rr[inside] * w + cc[inside])
        view = self.logodds.reshape(-1)
        view[flat] = np.minimum(view[flat], 3 * cfg.l_free)
        self.observed.reshape(-1)[flat] = True

    def to_map(self) -> OccupancyMap:
        """Trinary map cropped to the observed cells plus ``crop_margin_m``."""
        cfg = self.config
        data = np.full(self.shape, UNKNOWN, dtype=np.int8)
        data[self.observed & (self.logodds < cfg.free_logodds)] = FREE
        occupied = self.observed & (self.logodds > cfg.occupied_logodds)
        if cfg.weak_hit_ratio > 0:
            # A cell just behind a wall face collects the noise tail of its returns and
            # never a pass-through (no beam reaches it), so a handful of hits makes it
            # occupied and the wall one cell thick too many. Keep only cells with a
            # fair share of their strongest neighbour's hits.
            strongest = ndimage.maximum_filter(self.hits, size=3, mode="constant")
            occupied &= self.hits >= cfg.weak_hit_ratio * strongest
        data[occupied] = OCCUPIED
        rows = np.nonzero(self.observed.any(axis=1))[0]
        cols = np.nonzero(self.observed.any(axis=0))[0]
        res = cfg.resolution_m
        if len(rows) == 0:
            return OccupancyMap(data=data[:1, :1].copy(), resolution=res, origin=self.origin)
        m = math.ceil(cfg.crop_margin_m / res)
        r0, r1 = max(0, int(rows[0]) - m), min(self.shape[0], int(rows[-1]) + m + 1)
        c0, c1 = max(0, int(cols[0]) - m), min(self.shape[1], int(cols[-1]) + m + 1)
        origin = SE2(float(self.origin.x + c0 * res), float(self.origin.y + r0 * res), 0.0)
        return OccupancyMap(data=data[r0:r1, c0:c1].copy(), resolution=res, origin=origin)
