"""Node helpers without a bus: trajectory messages and the joint-state history."""

from __future__ import annotations

import numpy as np
import pytest

from amber.common.codec import decode, encode
from amber.common.messages.core import JointTrajectory
from amber.common.robot import ARM_JOINTS
from amber.services.arm_planner.node import _joints, _pose_goal, trajectory_message
from amber.services.arm_planner.planners import ArmPlannerError
from amber.services.arm_planner.timing import TrapezoidalParameterization


def test_trajectory_message_carries_every_sample_and_decodes() -> None:
    timed = TrapezoidalParameterization(np.full(6, np.pi), np.full(6, 4.0)).parameterize(
        np.array([np.zeros(6), np.full(6, 0.4)])
    )
    message = decode(encode(trajectory_message(timed)), JointTrajectory)
    assert message.joint_names == list(ARM_JOINTS)
    assert len(message.points) == len(timed.times)
    assert message.points[-1].positions == pytest.approx([0.4] * 6)
    assert message.points[-1].time_from_start == pytest.approx(timed.duration)
    assert all(len(p.velocities) == 6 and len(p.accelerations) == 6 for p in message.points)


def test_requests_in_other_frames_or_with_wrong_joint_counts_are_invalid() -> None:
    from amber.common.messages.core import Pose

    with pytest.raises(ArmPlannerError) as error:
        _pose_goal("map", Pose())
    assert error.value.code == "invalid_request"
    with pytest.raises(ArmPlannerError):
        _joints([0.0] * 5, "goal_joints")
    assert _joints([], "start") is None
