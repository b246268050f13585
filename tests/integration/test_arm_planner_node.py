"""Sim + arm planner as separate processes: the move action plans, executes through the sim
and confirms arrival; the arrival is checked independently from the sim's joint states."""

from __future__ import annotations

import numpy as np
import pytest

from amber.common.bus import ActionClient, Latest, call, subscribe
from amber.common.geometry import matrix_to_pose
from amber.common.messages.arm_planner import (
    IkReply,
    IkRequest,
    MoveGoal,
    MoveResult,
    PlanRequest,
)
from amber.common.messages.core import JointState, Status
from amber.common.robot import ARM_JOINTS
from amber.services.arm_planner.model import ArmModel

pytestmark = pytest.mark.integration


def facing_wall(x: float, y: float, z: float) -> np.ndarray:
    """Detector pose at (x, y, z) in base_link, axis along +x (as if facing a wall)."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose[:3, 3] = (x, y, z)
    return pose


def test_move_to_three_wall_points_and_confirm_arrival(stack) -> None:  # type: ignore[no-untyped-def]
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "3")
    stack.start("arm_planner")
    stack.wait_alive("sim")
    stack.wait_alive("arm_planner")
    # The liveliness token comes up before the model is loaded; "ok" means serving.
    status: Latest[Status] = Latest()
    status_subscriber = subscribe(stack.session, stack.keys.status("arm_planner"), Status, status)
    status.wait(lambda m: m.state == "ok", timeout=60.0)
    joints: Latest[JointState] = Latest()
    subscriber = subscribe(stack.session, stack.keys.sim_joint_states, JointState, joints)
    joints.wait(timeout=30.0)
    arm = ArmModel.load()
    client = ActionClient(stack.session, stack.keys.arm_planner_move, MoveResult)

    # Two neighbours 8 cm apart on one scan row, then a row change 30 cm down.
    goals = [facing_wall(0.8, 0.08, 1.1), facing_wall(0.8, 0.0, 1.1), facing_wall(0.8, 0.0, 0.8)]
    planners = []
    for goal in goals:
        goal_id = client.send(
            MoveGoal(goal_pose=matrix_to_pose(goal), position_tolerance=0.01), timeout=10.0
        )
        status = client.wait(goal_id, timeout=60.0)
        assert status.state == "succeeded", f"{status.error_code}: {status.error_message}"
        result = client.result(status)
        assert result.joint_error <= 0.01
        planners.append(result.planner)
        # Independent evidence: the sim's own joint state after arrival puts the detector on
        # the goal (1 cm / 0.02 rad at a 0.01 rad joint tolerance).
        measured = joints.wait(lambda m, t=result.stamp: m.stamp >= t, timeout=10.0)
        index = {n: i for i, n in enumerate(measured.name)}
        q = np.array([measured.position[index[j]] for j in ARM_JOINTS])
        pose = arm.frame_pose(q)
        assert np.linalg.norm(pose[:3, 3] - goal[:3, 3]) < 0.01
        assert np.arccos(np.clip(pose[:3, 2] @ goal[:3, 2], -1, 1)) < 0.02
    assert planners[1] == "cartesian"  # the 8 cm neighbour move is a straight tool line

    # An unreachable goal is refused with a code, and the arm stays where it was.
    before = joints.get()
    assert before is not None
    goal_id = client.send(
        MoveGoal(goal_pose=matrix_to_pose(facing_wall(2.0, 0.0, 1.0))), timeout=10.0
    )
    status = client.wait(goal_id, timeout=60.0)
    assert status.state == "aborted" and status.error_code == "ik_failed"
    after = joints.wait(lambda m: m.stamp > before.stamp + 0.2, timeout=10.0)
    assert np.max(np.abs(np.array(after.position) - np.array(before.position))) < 0.01

    # The IK query answers too (solutions ranked from the current joints).
    reply = call(
        stack.session,
        stack.keys.arm_planner_srv_ik,
        IkRequest(pose=matrix_to_pose(goals[0])),
        IkReply,
        timeout=10.0,
    )
    assert reply.solutions and reply.joint_names == list(ARM_JOINTS)
    del subscriber, status_subscriber


def test_the_announced_next_move_is_planned_while_the_arm_moves(stack) -> None:  # type: ignore[no-untyped-def]
    """A transit that announces the sweep after it (``then``): the planner plans the sweep
    from the transit's end while the arm moves and serves the request from that plan; a
    move nobody announced is planned on request, as before."""
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "3")
    stack.start("arm_planner")
    stack.wait_alive("sim")
    stack.wait_alive("arm_planner")
    status: Latest[Status] = Latest()
    status_subscriber = subscribe(stack.session, stack.keys.status("arm_planner"), Status, status)
    status.wait(lambda m: m.state == "ok", timeout=60.0)
    joints: Latest[JointState] = Latest()
    subscriber = subscribe(stack.session, stack.keys.sim_joint_states, JointState, joints)
    joints.wait(timeout=30.0)
    client = ActionClient(stack.session, stack.keys.arm_planner_move, MoveResult)

    def move(goal: MoveGoal) -> MoveResult:
        goal_id = client.send(goal, timeout=10.0)
        done = client.wait(goal_id, timeout=60.0)
        assert done.state == "succeeded", f"{done.error_code}: {done.error_message}"
        return client.result(done)

    row = [matrix_to_pose(facing_wall(0.75, y, 1.0)) for y in np.linspace(0.15, -0.15, 16)]
    sweep = {
        "goal_pose": row[-1],
        "via_poses": row[1:-1],
        "planner": "cartesian",
        "mode": "5dof",
        "tool_speed": 0.2,
        "allow_partial": True,
    }
    transit = move(MoveGoal(goal_pose=row[0], planner="rrt_connect", then=[PlanRequest(**sweep)]))
    assert not transit.planned_ahead
    swept = move(MoveGoal(**sweep))
    assert swept.planned_ahead  # planned from the transit's end while the arm moved
    assert swept.poses_reached == len(row) - 1  # the whole row, as planned on request
    back = move(MoveGoal(goal_pose=row[0], planner="rrt_connect"))
    assert not back.planned_ahead
    del subscriber, status_subscriber
