"""Errors of the scan mission service (each with a machine-readable ``code``)."""

from __future__ import annotations

from amber.common.errors import AmberError


class MissionError(AmberError):
    """Base of the scan mission's errors."""

    code = "mission_error"


class PlanningError(MissionError):
    """The map or the spec does not allow a plan (no room, no wall, out of reach)."""

    code = "planning_failed"


class StoreError(MissionError):
    """The results store is unusable or inconsistent."""

    code = "store_error"


class DiskFull(StoreError):
    """The results store's file system is full: nothing more can be stored.

    The message names the directory, the file system it is on and its free space. The
    mission stops (its stored state stays resumable: ``resume`` once space is freed).
    """

    code = "disk_full"


class UnknownMission(MissionError):
    """No mission with that id is stored."""

    code = "unknown_mission"


class MissionBusy(MissionError):
    """A mission is already running."""

    code = "mission_busy"


class DependencyUnavailable(MissionError):
    """A service the mission needs (base, arm, sensors) does not answer; the runner pauses."""

    code = "dependency_unavailable"


class MoveFailed(MissionError):
    """A base or arm move ended without reaching its goal (the reason is the message).

    ``code`` is the mover's own failure code when it gave one (``goal_unreachable``,
    ``localization_stale``, ``ik_failed``, ...): the runner uses it to tell a genuine
    planning failure from a dependency being stale or away (see
    :data:`BASE_DEPENDENCY_CODES` and :data:`ARM_DEPENDENCY_CODES`).
    """

    code = "move_failed"


#: Base-planner failure codes that say a *dependency* is stale or away, not that the
#: station is unreachable: the mission pauses and retries the same goal.
BASE_DEPENDENCY_CODES = frozenset(
    {"localization_stale", "service_unavailable", "timeout", "dependency_unavailable"}
)
#: Arm-planner failure codes of the same kind (``ik_failed``/``plan_failed`` are honest).
ARM_DEPENDENCY_CODES = frozenset({"service_unavailable", "timeout", "dependency_unavailable"})
