"""The mission's evaluation block takes the sim's safety figures over the mission only."""

from __future__ import annotations

from amber.common.messages.core import SafetyStatus
from amber.services.scan_mission.node import SafetyTracker


def status(contacts: int, stops: int, window: float) -> SafetyStatus:
    return SafetyStatus(
        arm_contacts=contacts, protective_stops=stops, window_min_arm_clearance_m=window
    )


def test_counts_and_clearance_are_taken_since_the_mission_began() -> None:
    tracker = SafetyTracker()
    tracker(status(3, 1, -0.01))  # an earlier run's contact
    assert tracker.evaluation() is None  # no mission yet
    tracker.begin()
    tracker(status(3, 1, 0.2))
    tracker(status(3, 1, 0.04))
    tracker(status(4, 2, 0.0))
    result = tracker.evaluation()
    assert result is not None
    assert result["arm_contacts"] == 1 and result["protective_stops"] == 1
    assert result["min_arm_clearance_m"] == 0.0
    tracker.begin()
    tracker(status(4, 2, 0.3))
    again = tracker.evaluation()
    assert again is not None and again["arm_contacts"] == 0
    assert again["min_arm_clearance_m"] == 0.3
