"""Wire messages of the arm planner: round trip and validation on decode."""

from __future__ import annotations

import math

import msgpack
import pytest

from amber.common.codec import decode, encode
from amber.common.errors import CodecError
from amber.common.messages.arm_planner import MoveGoal, PlanRequest
from amber.common.messages.core import Pose, Vector3


def test_plan_request_round_trip() -> None:
    request = PlanRequest(
        goal_pose=Pose(position=Vector3(0.8, 0.1, 1.0)), planner="cartesian", mode="6dof"
    )
    assert decode(encode(request), PlanRequest) == request


@pytest.mark.parametrize(
    "field, value",
    [
        ("planner", "teleport"),
        ("mode", "7dof"),
        ("goal_joints", [math.nan] * 6),
        ("position_tolerance", -1.0),
    ],
)
def test_bad_values_are_rejected(field: str, value: object) -> None:
    raw = msgpack.unpackb(encode(MoveGoal(goal_joints=[0.0] * 6)))
    raw[field] = value
    with pytest.raises(CodecError):
        decode(msgpack.packb(raw), MoveGoal)
