"""The servo's moving target: a polyline of detector poses travelled at a constant speed.

Positions are interpolated linearly along the polyline by arc length; the orientation of
the target is that of the segment's start pose until it reaches the next one (the rows a
servo follows keep one orientation, so no rotation is interpolated). Before the start the
target is the first pose, after the end the last one, both at rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from amber.services.arm_planner.model import FloatArray


class ServoPath:
    """Detector poses (4×4, one frame) travelled at ``speed`` m/s from time 0."""

    def __init__(self, poses: Sequence[FloatArray], speed: float) -> None:
        if not poses:
            raise ValueError("a servo path needs at least one pose")
        if speed < 0.0:
            raise ValueError("speed must be >= 0")
        self.poses = [np.asarray(p, dtype=np.float64) for p in poses]
        self.speed = float(speed)
        points = np.array([p[:3, 3] for p in self.poses])
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1) if len(points) > 1 else []
        self.cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
        self.length = float(self.cumulative[-1])

    @property
    def duration(self) -> float:
        """Time to travel the polyline, s (0 for a single pose or speed 0)."""
        return self.length / self.speed if self.speed > 0.0 and self.length > 0.0 else 0.0

    def at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """(pose 4×4, twist (v, ω)) of the target ``t`` s after the start."""
        twist = np.zeros(6)
        if self.duration == 0.0 or t <= 0.0:
            return self.poses[0].copy(), twist
        s = t * self.speed
        if s >= self.length:
            return self.poses[-1].copy(), twist
        k = int(np.searchsorted(self.cumulative, s, side="right") - 1)
        k = min(max(k, 0), len(self.poses) - 2)
        a, b = self.poses[k], self.poses[k + 1]
        span = self.cumulative[k + 1] - self.cumulative[k]
        f = (s - self.cumulative[k]) / span if span > 0 else 1.0
        pose = a.copy()
        pose[:3, 3] = a[:3, 3] + f * (b[:3, 3] - a[:3, 3])
        if span > 0:
            twist[:3] = (b[:3, 3] - a[:3, 3]) / span * self.speed
        return pose, twist
