"""Requests, replies, goals, feedback and results of the base planner service.

* ``<robot>/base_planner/srv/plan``: :class:`PlanRequest` → ``Path`` (``core.Path``) or an
  error reply (``goal_off_map``, ``goal_in_obstacle``, ``goal_unreachable``,
  ``start_off_map``, ``start_in_obstacle``, ``localization_stale``).
* ``<robot>/base_planner/srv/navigate``: action with goal :class:`NavigateGoal`, feedback
  :class:`NavigateFeedback`, result :class:`NavigateResult`.

Poses are in ``map`` (m, yaw from the quaternion); times are sim seconds.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from amber.common.messages._base import FrameId, Message, Name, NonNegative, Stamp
from amber.common.messages.core import Pose

Tolerance = Annotated[float, Meta(gt=0.0, le=10.0)]


class PlanRequest(Message, kw_only=True):
    """Plan from ``start`` (or the current localised pose if None) to ``goal`` in ``frame_id``."""

    frame_id: FrameId = "map"
    start: Pose | None = None
    goal: Pose


class NavigateGoal(Message, kw_only=True):
    """Drive the base to ``goal`` (``map``).

    Attributes:
        xy_tolerance: Allowed final position error, m.
        yaw_tolerance: Allowed final yaw error, rad.
        timeout: Give up after this many sim seconds (0 = no limit).
    """

    frame_id: FrameId = "map"
    goal: Pose
    xy_tolerance: Tolerance = 0.03
    yaw_tolerance: Tolerance = 0.0175
    timeout: NonNegative = 0.0


#: ``dock``: retracing the arcs from a staging pose into a goal the footprint cannot turn
#: at (a corner); the other states as in the navigator's docstring.
NavigateState = Literal[
    "idle", "follow", "approach", "dock", "recovery", "waiting_for_pose", "succeeded", "aborted"
]


class NavigateFeedback(Message, kw_only=True):
    """Progress of a navigate goal, published ~2 Hz (sim)."""

    goal_id: Name
    stamp: Stamp
    state: NavigateState
    distance_remaining: NonNegative
    pose: Pose = msgspec.field(default_factory=Pose)
    linear: Annotated[float, Meta(ge=-10.0, le=10.0)] = 0.0
    angular: Annotated[float, Meta(ge=-10.0, le=10.0)] = 0.0
    recoveries: Annotated[int, Meta(ge=0)] = 0


class NavigateResult(Message, kw_only=True):
    """Result of a goal that succeeded.

    Attributes:
        final_pose: Localised pose at the end (``map``).
        position_error: Distance of ``final_pose`` from the goal, m.
        yaw_error: Signed goal yaw minus final yaw, rad.
        duration: Sim seconds from start to success.
        distance_travelled: Path length driven (from the localised pose), m.
        recoveries: Recoveries run.
        final_reversals: Sign changes of the yaw rate during the final alignment.
    """

    stamp: Stamp
    final_pose: Pose
    position_error: NonNegative
    yaw_error: Annotated[float, Meta(ge=-4.0, le=4.0)]
    duration: NonNegative
    distance_travelled: NonNegative
    recoveries: Annotated[int, Meta(ge=0)] = 0
    final_reversals: Annotated[int, Meta(ge=0)] = 0


class FollowGoal(Message, kw_only=True):
    """``base_planner/srv/follow``: drive ``path`` (``map``) at a constant ``speed``.

    The base follows the polyline through the poses' positions (their orientations are
    not used) at ``speed``, backwards when negative (facing against the path's
    direction), ramping up and down at the follower's acceleration, and succeeds at the
    end. It aborts (``off_path``) if the base gets farther from the path than the
    follower's bounds; on a stale pose it stops and waits for a fresh one.

    Attributes:
        path: At least two poses.
        speed: Signed speed along the path, m/s.
        timeout: Give up after this many sim seconds (0 = the path's duration × 5 + 30).
    """

    frame_id: FrameId = "map"
    path: Annotated[list[Pose], Meta(min_length=2, max_length=4096)]
    speed: Annotated[float, Meta(ge=-0.6, le=0.6)]
    timeout: NonNegative = 0.0


class FollowResult(Message, kw_only=True):
    """Result of a follow goal that reached the path's end.

    Attributes:
        final_pose: Localised pose at the end (``map``).
        duration: Sim seconds from start to the end.
        max_lateral_error: Largest |lateral error| of the localised pose once on the
            path (after the first 0.5 m), m.
        p95_lateral_error: Its 95th percentile, m.
    """

    stamp: Stamp
    final_pose: Pose
    duration: NonNegative
    max_lateral_error: NonNegative = 0.0
    p95_lateral_error: NonNegative = 0.0
