"""Errors of the base planner; each ``code`` goes on the wire in error replies/results."""

from __future__ import annotations

from amber.common.errors import AmberError


class BasePlannerError(AmberError):
    """Base of the base planner's errors."""

    code = "base_planner_error"


class OffMap(BasePlannerError):
    """The start or goal lies outside the map."""

    code = "goal_off_map"


class StartOffMap(OffMap):
    """The start lies outside the map."""

    code = "start_off_map"


class InObstacle(BasePlannerError):
    """The goal cell is an obstacle, unknown, or within the inscribed radius of one."""

    code = "goal_in_obstacle"


class StartInObstacle(InObstacle):
    """The start cell is in an obstacle (or its inscribed radius)."""

    code = "start_in_obstacle"


class Unreachable(BasePlannerError):
    """No collision-free path connects start and goal."""

    code = "goal_unreachable"


class NoPose(BasePlannerError):
    """No localised pose, or it went stale: the base was stopped."""

    code = "localization_stale"


class NoMap(BasePlannerError):
    """Live-map mode and no SLAM map has arrived yet."""

    code = "no_map"


class Stuck(BasePlannerError):
    """No progress after every recovery was tried."""

    code = "stuck"


class NavigationTimeout(BasePlannerError):
    """The goal was not reached within its time limit (sim s)."""

    code = "navigation_timeout"


class Canceled(BasePlannerError):
    """The goal was canceled or preempted."""

    code = "canceled"
