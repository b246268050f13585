"""Bus-side helpers of the node that hold logic: pose interpolation, dwell integration."""

from __future__ import annotations

import math

import pytest

from amber.common.geometry import SE2
from amber.common.messages.core import RadiationReading
from amber.services.scan_mission.errors import DependencyUnavailable, MoveFailed
from amber.services.scan_mission.node import (
    DriverLink,
    MoveGuards,
    OperatorLink,
    RadiationIntegrator,
    pose_at,
    pose_history,
    wait_goal,
)


def test_pose_history_interpolates_and_wraps_yaw() -> None:
    history = pose_history()
    history.add(1.0, SE2(0.0, 0.0, math.pi - 0.1))
    history.add(2.0, SE2(1.0, 2.0, -math.pi + 0.1))
    mid = pose_at(history, 1.5, wall_timeout=0.0)
    assert math.isclose(mid.x, 0.5) and math.isclose(mid.y, 1.0)
    assert math.isclose(abs(math.remainder(mid.yaw, 2 * math.pi)), math.pi, abs_tol=1e-9)
    with pytest.raises(DependencyUnavailable):
        pose_at(history, 5.0, wall_timeout=0.0)


def test_radiation_integrator_sums_the_dwell_after_the_start() -> None:
    integrator = RadiationIntegrator()
    for k in range(1, 31):  # 10 Hz readings of 0.1 s
        counts = 10 if k <= 10 else 100
        integrator.add(
            RadiationReading(
                stamp=0.1 * k, dose_rate_usv_h=counts / 10.0, counts=counts, dwell_s=0.1
            )
        )
    reading = integrator.integrate(1.0, 1.0, wall_timeout=0.0)
    # Readings from 1.0 s on only (the arm had arrived): 10 × 100 counts.
    assert reading.counts == 1000 and math.isclose(reading.dwell_s, 1.0)
    assert math.isclose(reading.dose_rate_usv_h, 10.0)
    with pytest.raises(DependencyUnavailable):
        integrator.integrate(2.5, 1.0, wall_timeout=0.0)


class _ScriptedClient:
    """Stands in for an ActionClient: rejects with a RemoteError or ends with a status."""

    def __init__(self, reject_code: str = "", status: object = None) -> None:
        self.reject_code, self.final = reject_code, status

    def send(self, goal: object) -> str:
        from amber.common.errors import RemoteError

        if self.reject_code:
            raise RemoteError("rejected", code=self.reject_code)
        return "g1"

    def wait(self, goal_id: str, *, timeout: float) -> object:
        return self.final


@pytest.mark.parametrize(
    ("reject", "state", "code", "pauses"),
    [
        ("localization_stale", "", "", True),
        ("", "aborted", "localization_stale", True),
        ("goal_unreachable", "", "", False),
        ("", "aborted", "stuck", False),
    ],
)
def test_base_adapter_keeps_the_planner_code_so_stale_localisation_pauses(
    reject: str, state: str, code: str, pauses: bool
) -> None:
    from amber.common.messages.actions import ActionStatus
    from amber.services.scan_mission.errors import BASE_DEPENDENCY_CODES, MoveFailed
    from amber.services.scan_mission.node import BusBase
    from amber.services.scan_mission.runner import Tolerances

    base = BusBase.__new__(BusBase)
    status = ActionStatus(goal_id="g1", state=state, error_code=code) if state else None  # type: ignore[arg-type]
    base.client = _ScriptedClient(reject, status)  # type: ignore[assignment]
    base.wall_timeout = 1.0
    base.guard = OperatorLink(None, required=False)
    base.safety = None
    with pytest.raises(MoveFailed) as failure:
        base.navigate(SE2(1.0, 1.0, 0.0), Tolerances())
    assert (failure.value.code in BASE_DEPENDENCY_CODES) is pauses
    assert (reject or code) in failure.value.message


def test_base_adapter_cancels_the_drive_when_a_protective_stop_fires() -> None:
    """The arm touched something while the base drives: the drive is canceled at the next
    poll (a stop latched before the drive began, already handled, does not cancel it)."""
    from amber.common.messages.actions import ActionStatus
    from amber.common.messages.core import SafetyStatus
    from amber.services.scan_mission.errors import MoveFailed
    from amber.services.scan_mission.node import BusBase, SafetyTracker
    from amber.services.scan_mission.runner import Tolerances

    tracker = SafetyTracker()
    tracker(SafetyStatus(protective_stop=True, protective_stops=1, fault="old stop"))
    polls: list[str] = []
    canceled: list[str] = []

    class Driving:
        def send(self, goal: object) -> str:
            return "g1"

        def status(self, goal_id: str, *, wait_s: float) -> ActionStatus:
            polls.append(goal_id)
            if len(polls) == 3:  # the detector touches a wall during the drive
                tracker(
                    SafetyStatus(protective_stop=True, protective_stops=2, fault="probe/wall_2")
                )
            return ActionStatus(goal_id=goal_id, state="executing")

        def cancel(self, goal_id: str) -> None:
            canceled.append(goal_id)

        def wait(self, goal_id: str, *, timeout: float) -> ActionStatus:
            return ActionStatus(goal_id=goal_id, state="canceled")

    base = BusBase.__new__(BusBase)
    base.client = Driving()  # type: ignore[assignment]
    base.wall_timeout = 30.0
    base.guard = OperatorLink(None, required=False)
    base.safety = tracker
    with pytest.raises(MoveFailed) as failure:
        base.navigate(SE2(1.0, 1.0, 0.0), Tolerances())
    assert failure.value.code == "protective_stop" and "probe/wall_2" in failure.value.message
    assert canceled == ["g1"] and len(polls) == 3


def test_arm_adapter_keeps_ik_failed_honest_and_unavailable_a_pause() -> None:
    from amber.common.messages.actions import ActionStatus
    from amber.services.scan_mission.errors import ARM_DEPENDENCY_CODES, MoveFailed
    from amber.services.scan_mission.node import BusArm

    arm = BusArm.__new__(BusArm)
    arm.wall_timeout = 1.0
    arm.guard = OperatorLink(None, required=False)
    arm.client = _ScriptedClient(
        status=ActionStatus(goal_id="g1", state="aborted", error_code="ik_failed")
    )  # type: ignore[assignment]
    with pytest.raises(MoveFailed) as failure:
        arm.stow()
    assert failure.value.code == "ik_failed" and failure.value.code not in ARM_DEPENDENCY_CODES
    arm.client = _ScriptedClient(reject_code="service_unavailable")  # type: ignore[assignment]
    with pytest.raises(MoveFailed) as failure:
        arm.stow()
    assert failure.value.code in ARM_DEPENDENCY_CODES


def test_pose_history_at_a_stamp_just_past_the_newest_pose() -> None:
    # Seen on the stack: a dwell's mid-stamp within the tolerance after the newest pose.
    history = pose_history()
    history.add(1.0, SE2(0.0, 0.0, 0.0))
    history.add(2.0, SE2(1.0, 0.0, 0.0))
    pose = pose_at(history, 2.0 + 5e-10, wall_timeout=0.0)
    assert math.isclose(pose.x, 1.0)


def test_joint_history_interpolates_the_arm_joints_at_a_reading_window() -> None:
    import numpy as np

    from amber.services.scan_mission.node import joint_history, joints_at

    history = joint_history()
    history.add(1.00, np.zeros(6))
    history.add(1.02, np.full(6, 0.2))
    at = joints_at(history, 1.005, wall_timeout=0.1)
    assert at.stamp == 1.005 and np.allclose(at.position, 0.05)
    with pytest.raises(DependencyUnavailable):
        joints_at(history, 0.5, wall_timeout=0.1)  # older than the history
    with pytest.raises(DependencyUnavailable):
        joints_at(history, 2.0, wall_timeout=0.1)  # not arrived


def test_radiation_between_takes_the_windows_inside_the_interval() -> None:
    integrator = RadiationIntegrator()
    for k in range(1, 11):
        integrator.add(RadiationReading(dose_rate_usv_h=1.0, counts=k, dwell_s=0.1, stamp=k / 10))
    inside = integrator.between(0.3, 0.7, wall_timeout=0.1)
    assert [r.counts for r in inside] == [4, 5, 6, 7]
    with pytest.raises(DependencyUnavailable):
        integrator.between(0.3, 1.5, wall_timeout=0.1)


class _RunningGoal:
    """An ActionClient whose goal executes until canceled (or for ``polls`` status polls)."""

    def __init__(self, polls: int = 1_000_000) -> None:
        self.polls, self.canceled = polls, False

    def status(self, goal_id: str, *, wait_s: float = 0.0) -> object:
        from amber.common.messages.actions import ActionStatus

        self.polls -= 1
        state = "canceled" if self.canceled else "succeeded" if self.polls <= 0 else "executing"
        return ActionStatus(goal_id=goal_id, state=state)  # type: ignore[arg-type]

    def cancel(self, goal_id: str) -> object:
        self.canceled = True
        return self.status(goal_id)


def _required_link(present: bool) -> OperatorLink:
    link = OperatorLink(None, required=False)
    link.required = True  # as with --require-operator, without a bus
    if present:
        link._consoles.add("itest/operator/c1/console")
    return link


def test_a_lost_operator_console_cancels_the_move_and_pauses() -> None:
    client = _RunningGoal()
    link = _required_link(present=True)
    link._consoles.clear()  # the console's token vanished while the goal runs
    with pytest.raises(DependencyUnavailable, match="operator console lost"):
        wait_goal(client, "g1", timeout=5.0, guard=link)  # type: ignore[arg-type]
    assert client.canceled


def test_with_a_console_the_move_runs_to_its_end_and_without_one_none_starts() -> None:
    client = _RunningGoal(polls=3)
    status = wait_goal(client, "g1", timeout=5.0, guard=_required_link(present=True))  # type: ignore[arg-type]
    assert status.state == "succeeded" and not client.canceled
    with pytest.raises(DependencyUnavailable, match="no operator console"):
        _required_link(present=False).check()
    OperatorLink(None, required=False).check()  # not required: never in the way


def test_the_driver_going_down_cancels_the_move_and_pauses_and_no_move_starts_without_it() -> None:
    driver = DriverLink(None)
    driver.required = True  # as on the bus, without one
    driver._tokens.add("itest/sim/alive")
    guards = MoveGuards(_required_link(present=True), driver)
    client = _RunningGoal(polls=3)
    assert wait_goal(client, "g1", timeout=5.0, guard=guards).state == "succeeded"  # type: ignore[arg-type]
    driver._tokens.clear()  # the sim died (kill -9): its token vanished
    client = _RunningGoal()
    with pytest.raises(DependencyUnavailable, match="driver"):
        wait_goal(client, "g2", timeout=5.0, guard=guards)  # type: ignore[arg-type]
    assert client.canceled
    with pytest.raises(DependencyUnavailable, match="not running"):
        guards.check()


class _ArmGoal(_RunningGoal):
    """An arm goal that executes until canceled, then ends ``canceled`` after ``lag`` polls
    (the arm planner stops the execution); it records who asked what, in order."""

    def __init__(self, lag: int = 2) -> None:
        super().__init__()
        self.lag, self.events = lag, []

    def status(self, goal_id: str, *, wait_s: float = 0.0) -> object:
        from amber.common.messages.actions import ActionStatus

        if self.canceled:
            self.lag -= 1
        state = "canceled" if self.canceled and self.lag <= 0 else "executing"
        return ActionStatus(goal_id=goal_id, state=state)  # type: ignore[arg-type]

    def wait(self, goal_id: str, *, timeout: float) -> object:
        while True:
            status = self.status(goal_id)
            if status.state == "canceled":  # type: ignore[attr-defined]
                self.events.append("ended")
                return status

    def cancel(self, goal_id: str) -> object:
        self.events.append("cancel")
        self.canceled = True
        return self.status(goal_id)


def test_a_protective_stop_ends_the_arm_move_at_once_and_waits_for_its_goal_to_end() -> None:
    client = _ArmGoal()
    polls = {"n": 0}

    def halted() -> str | None:
        polls["n"] += 1
        return "probe touched obstacle_2" if polls["n"] >= 3 else None

    with pytest.raises(MoveFailed, match="protective stop: probe touched") as failure:
        wait_goal(
            client, "g1", timeout=5.0, guard=OperatorLink(None, required=False), halted=halted
        )  # type: ignore[arg-type]
    assert failure.value.code == "protective_stop"
    # Canceled, and ended before the runner may unlock the stop and back the arm off.
    assert client.events == ["cancel", "ended"]
    # Without a stop the move runs to its end (polled, not waited for blindly).
    client = _RunningGoal(polls=3)
    status = wait_goal(
        client,  # type: ignore[arg-type]
        "g2",
        timeout=5.0,
        guard=OperatorLink(None, required=False),
        halted=lambda: None,
    )
    assert status.state == "succeeded" and not client.canceled
