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
    """A base or arm move ended without reaching its goal (the reason is the message)."""

    code = "move_failed"
