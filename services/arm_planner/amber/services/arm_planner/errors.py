"""Errors of the arm planner (codes go on the wire in error replies, as Nav2/MoveIt
result codes do)."""

from __future__ import annotations

from amber.common.errors import AmberError, ConfigError


class ArmPlannerError(AmberError):
    """Base of the arm planner's errors."""

    code = "arm_planner_error"


class IkFailed(ArmPlannerError):
    """No collision-free IK solution for the goal pose."""

    code = "ik_failed"


class PlanFailed(ArmPlannerError):
    """No valid path was found within the planner's budget."""

    code = "plan_failed"


class CollisionError(ArmPlannerError):
    """The start or goal configuration is in collision (or outside the joint limits)."""

    code = "collision"


class InvalidRequest(ArmPlannerError):
    """The request is malformed (wrong joint count, unknown frame or planner)."""

    code = "invalid_request"


class ExecutionFailed(ArmPlannerError):
    """The sim rejected the trajectory or the arm did not arrive."""

    code = "execution_failed"


class TrackingError(ArmPlannerError):
    """The servoed detector fell farther behind its target than the goal allows."""

    code = "tracking_error"


class MissingExtra(ConfigError):
    """A configured plugin needs an optional dependency that is not installed; the message
    says which extra to install."""

    code = "missing_extra"


class CollisionModelError(RuntimeError):
    """The collision model could not be built (missing meshes, bad geometry)."""
