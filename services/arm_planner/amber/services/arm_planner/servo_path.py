"""The servo's moving target: a polyline of detector poses, travelled at a constant speed
(:meth:`ServoPath.at`) or held at the point nearest a point carried by the base
(:meth:`ServoPath.nearest`, so the detector keeps pace with the base whatever its speed).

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

    def nearest(
        self, point: FloatArray, velocity: FloatArray
    ) -> tuple[FloatArray, FloatArray, float]:
        """The target nearest ``point`` (m, the path's frame) moving with ``velocity``:
        (pose 4×4, twist (v, ω), arc length s of the foot point from the start, m).

        The foot point on the polyline, with the orientation of its segment's start; its
        velocity is ``velocity`` projected on the segment (0 beyond the ends, where the
        foot point stays at the end)."""
        twist = np.zeros(6)
        p = np.asarray(point, dtype=np.float64)
        if len(self.poses) == 1 or self.length == 0.0:
            return self.poses[0].copy(), twist, 0.0
        best: tuple[float, int, float] | None = None
        for k in range(len(self.poses) - 1):
            a, b = self.poses[k][:3, 3], self.poses[k + 1][:3, 3]
            span = float(self.cumulative[k + 1] - self.cumulative[k])
            if span <= 0.0:
                continue
            direction = (b - a) / span
            along = float(np.clip((p - a) @ direction, 0.0, span))
            d = float(np.linalg.norm(p - (a + along * direction)))
            if best is None or d < best[0]:
                best = (d, k, along)
        assert best is not None
        _, k, along = best
        a, b = self.poses[k], self.poses[k + 1]
        span = float(self.cumulative[k + 1] - self.cumulative[k])
        direction = (b[:3, 3] - a[:3, 3]) / span
        pose = a.copy()
        pose[:3, 3] = a[:3, 3] + along * direction
        s = float(self.cumulative[k] + along)
        if 0.0 < s < self.length:
            twist[:3] = direction * float(np.asarray(velocity, dtype=np.float64) @ direction)
        return pose, twist, s
