"""The localised pose brought forward to "now" with wheel odometry (REP-105 chaining).

Localisation publishes ``map → base_link`` at the stamp of the scan it used, which lags
the control loop by the scan period plus the filter's processing time (more sim time at a
high real-time factor). As TF does with ``map → odom → base_link``, the latest map pose
fixes the correction ``T_map_odom = T_map_base(t_scan) · T_odom_base(t_scan)⁻¹``, and
the control pose is ``T_map_odom · T_odom_base(t_now)`` from the newest odometry.
"""

from __future__ import annotations

import bisect
import threading
from collections import deque

from amber.common.geometry import SE2, wrap_angle


class OdometryHistory:
    """Recent odometry poses (``odom`` frame) by sim stamp; thread-safe."""

    def __init__(self, keep_s: float = 5.0) -> None:
        self.keep_s = keep_s
        self._lock = threading.Lock()
        self._stamps: deque[float] = deque()
        self._poses: deque[SE2] = deque()

    def add(self, stamp: float, pose: SE2) -> None:
        """Append a pose; a stamp going backwards (sim reset) clears the history."""
        with self._lock:
            if self._stamps and stamp < self._stamps[-1]:
                self._stamps.clear()
                self._poses.clear()
            self._stamps.append(stamp)
            self._poses.append(pose)
            while self._stamps and self._stamps[0] < stamp - self.keep_s:
                self._stamps.popleft()
                self._poses.popleft()

    def newest(self) -> tuple[float, SE2] | None:
        """(stamp, pose) of the newest odometry, or None."""
        with self._lock:
            if not self._stamps:
                return None
            return self._stamps[-1], self._poses[-1]

    def at(self, stamp: float, tolerance: float = 0.1) -> SE2 | None:
        """Odometry pose interpolated at ``stamp`` (None if outside the history ± tolerance)."""
        with self._lock:
            stamps = list(self._stamps)
            poses = list(self._poses)
        if not stamps or stamp < stamps[0] - tolerance or stamp > stamps[-1] + tolerance:
            return None
        i = bisect.bisect_left(stamps, stamp)
        if i <= 0:
            return poses[0]
        if i >= len(stamps):
            return poses[-1]
        t0, t1 = stamps[i - 1], stamps[i]
        p0, p1 = poses[i - 1], poses[i]
        f = 0.0 if t1 <= t0 else (stamp - t0) / (t1 - t0)
        return SE2(
            p0.x + f * (p1.x - p0.x),
            p0.y + f * (p1.y - p0.y),
            wrap_angle(p0.yaw + f * wrap_angle(p1.yaw - p0.yaw)),
        )


def forward_pose(map_pose: SE2, map_stamp: float, odometry: OdometryHistory) -> tuple[SE2, float]:
    """The map pose brought forward to the newest odometry: (pose, its stamp).

    Falls back to ``(map_pose, map_stamp)`` when odometry does not cover ``map_stamp``.
    """
    then = odometry.at(map_stamp)
    newest = odometry.newest()
    if then is None or newest is None or newest[0] < map_stamp:
        return map_pose, map_stamp
    correction = map_pose * then.inverse()
    return correction * newest[1], newest[0]
