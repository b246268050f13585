"""The localised pose brought forward to "now" with wheel odometry (REP-105 chaining).

Localisation publishes ``map → base_link`` at the stamp of the scan it used, which lags
the control loop by the scan period plus the filter's processing time (more sim time at a
high real-time factor). As TF does with ``map → odom → base_link``, the latest map pose
fixes the correction ``T_map_odom = T_map_base(t_scan) · T_odom_base(t_scan)⁻¹``, and
the control pose is ``T_map_odom · T_odom_base(t_now)`` from the newest odometry.
"""

from __future__ import annotations

from amber.common.geometry import SE2
from amber.common.history import StampedHistory, interpolate_se2

ODOM_KEEP_S = 5.0
"""Odometry kept for bringing poses forward, sim s (a localised pose is never older)."""
ODOM_TOLERANCE_S = 0.1
"""A map stamp this far outside the odometry history still pairs with its end, s."""


def odometry_history() -> StampedHistory[SE2]:
    """The ``odom``-frame poses :func:`forward_pose` reads, by sim stamp."""
    return StampedHistory(interpolate_se2, capacity=100_000, keep_s=ODOM_KEEP_S)


def forward_pose(
    map_pose: SE2, map_stamp: float, odometry: StampedHistory[SE2]
) -> tuple[SE2, float]:
    """The map pose brought forward to the newest odometry: (pose, its stamp).

    Falls back to ``(map_pose, map_stamp)`` when odometry does not cover ``map_stamp``.
    """
    then = odometry.at(map_stamp, before=ODOM_TOLERANCE_S, after=ODOM_TOLERANCE_S)
    newest = odometry.newest()
    if then is None or newest is None or newest[0] < map_stamp:
        return map_pose, map_stamp
    correction = map_pose * then.inverse()
    return correction * newest[1], newest[0]
