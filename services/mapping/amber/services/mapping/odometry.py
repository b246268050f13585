"""A short history of wheel-odometry poses, interpolated at scan stamps."""

from __future__ import annotations

import bisect
import math
import threading

from amber.common.geometry import SE2, wrap_angle


class OdometryBuffer:
    """Odometry poses (``odom`` frame) by sim stamp, thread-safe.

    Args:
        horizon_s: History kept, sim s.
    """

    def __init__(self, horizon_s: float = 5.0) -> None:
        self.horizon_s = horizon_s
        self._stamps: list[float] = []
        self._poses: list[SE2] = []
        self._lock = threading.Lock()

    def add(self, stamp: float, pose: SE2) -> None:
        """Append a pose; a stamp earlier than the last means the sim was reset."""
        with self._lock:
            if self._stamps and stamp < self._stamps[-1]:
                self._stamps.clear()
                self._poses.clear()
            self._stamps.append(stamp)
            self._poses.append(pose)
            cut = bisect.bisect_left(self._stamps, stamp - self.horizon_s)
            if cut > 0:
                del self._stamps[:cut]
                del self._poses[:cut]

    def ready(self, stamp: float) -> bool:
        """True once a pose at or after ``stamp`` has arrived."""
        with self._lock:
            return bool(self._stamps) and self._stamps[-1] >= stamp

    def at(self, stamp: float) -> SE2 | None:
        """The pose at ``stamp``, linearly interpolated (the newest if ``stamp`` is later,
        None if the buffer is empty or ``stamp`` is older than the history)."""
        with self._lock:
            if not self._stamps or stamp < self._stamps[0] - 1e-9:
                return None
            k = bisect.bisect_left(self._stamps, stamp)
            if k >= len(self._stamps):
                return self._poses[-1]
            if k == 0 or math.isclose(self._stamps[k], stamp):
                return self._poses[k]
            t0, t1 = self._stamps[k - 1], self._stamps[k]
            a, b = self._poses[k - 1], self._poses[k]
            f = (stamp - t0) / (t1 - t0)
            return SE2(
                a.x + f * (b.x - a.x),
                a.y + f * (b.y - a.y),
                wrap_angle(a.yaw + f * wrap_angle(b.yaw - a.yaw)),
            )
