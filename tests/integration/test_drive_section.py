"""One wall section in drive mode, as separate processes over Zenoh: the base planner's
``follow`` drives the base along the default room's south wall while the arm planner's
``servo`` holds the detector on a map-frame row; scored on the sim's ground truth."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, Stack

from amber.common.bus import ActionClient, Latest, subscribe
from amber.common.geometry import SE2, matrix_to_pose, se2_to_matrix3d
from amber.common.messages.arm_planner import MoveGoal, MoveResult, ServoGoal, ServoResult
from amber.common.messages.base_planner import FollowGoal, FollowResult
from amber.common.messages.core import JointState, Odometry, PoseWithCovariance
from amber.common.robot import ARM_JOINTS
from amber.services.scan_mission.kinematics import DetectorKinematics
from amber.services.scan_mission.scan_points import detector_pose

pytestmark = pytest.mark.integration

STANDOFF = 0.12
BASE_Y = 0.57  # base centre from the south wall's face (y = 0): detector 0.45 m to its right
AHEAD = 0.5  # detector ahead of base_link, m
X0, X1 = 1.2, 3.2  # base centre along the pass, m
ROW_Z = 0.9
SPEED = 0.3


def _world(tmp_path: Path) -> Path:
    """default_room with the robot starting at the pass's start, heading along the wall."""
    text = (ROOT / "worlds" / "default_room.toml").read_text()
    text = text.replace("start = [3.0, 2.5, 0.0]", f"start = [{X0}, {BASE_Y}, 0.0]")
    path = tmp_path / "south_pass.toml"
    path.write_text(text)
    return path


def test_one_wall_section_driven_with_the_detector_on_the_row(stack: Stack, tmp_path: Path) -> None:
    world = _world(tmp_path)
    stack.start("sim", "--world", str(world), "--rtf", "2")
    stack.start(
        "localization",
        "--map",
        "maps/default_room.yaml",
        "--initial-pose",
        str(X0),
        str(BASE_Y),
        "0.0",
    )
    stack.start("base_planner", "--map", "maps/default_room.yaml")
    # Unknown space free: the cameras look ahead, and this test is about the servo and the
    # follower, not about what the cameras have seen of the wall beside the robot.
    stack.start("arm_planner", "--unknown-space", "free")
    for service in ("sim", "localization", "base_planner", "arm_planner"):
        stack.wait_alive(service)
    session, keys = stack.session, stack.keys
    pose: Latest[PoseWithCovariance] = Latest()
    samples: list[tuple[float, SE2]] = []
    joints: list[tuple[float, list[float]]] = []
    lock = threading.Lock()

    def on_truth(message: Odometry) -> None:
        with lock:
            samples.append((message.stamp, SE2.from_pose(message.pose.pose)))

    def on_joints(message: JointState) -> None:
        with lock:
            joints.append((message.stamp, list(message.position[:6])))

    subs = [
        subscribe(session, keys.localization_pose, PoseWithCovariance, pose),
        subscribe(session, keys.sim_ground_truth, Odometry, on_truth),
        subscribe(session, keys.sim_joint_states, JointState, on_joints),
    ]
    pose.wait(timeout=30.0)

    # The detector to the row's start, 0.45 m to the base's right, facing the wall (−y).
    start_map = detector_pose(np.array([X0 + AHEAD, STANDOFF, ROW_Z]), np.array([0.0, -1.0]))
    in_base = np.linalg.inv(se2_to_matrix3d(SE2(X0, BASE_Y, 0.0))) @ start_map
    arm: ActionClient[MoveResult] = ActionClient(session, keys.arm_planner_move, MoveResult)
    moved = arm.wait(arm.send(MoveGoal(goal_pose=matrix_to_pose(in_base))), timeout=120.0)
    assert moved.state == "succeeded", (moved.error_code, moved.error_message)

    end_map = detector_pose(np.array([X1 + AHEAD, STANDOFF, ROW_Z]), np.array([0.0, -1.0]))
    servo: ActionClient[ServoResult] = ActionClient(session, keys.arm_planner_servo, ServoResult)
    follow: ActionClient[FollowResult] = ActionClient(
        session, keys.base_planner_follow, FollowResult
    )
    servo_id = servo.send(
        ServoGoal(
            poses=[matrix_to_pose(start_map), matrix_to_pose(end_map)],
            anchor=[AHEAD, -(BASE_Y - STANDOFF), 0.0],
            hold_s=0.2,
            settle_s=1.0,
            max_error=0.2,  # as the mission: the along-row lag under load is no failure
            timeout=60.0,
        )
    )
    follow_id = follow.send(
        FollowGoal(
            path=[SE2(X0, BASE_Y, 0.0).to_pose(), SE2(X1, BASE_Y, 0.0).to_pose()], speed=SPEED
        )
    )
    followed = follow.wait(follow_id, timeout=120.0)
    assert followed.state == "succeeded", (followed.error_code, followed.error_message)
    served = servo.wait(servo_id, timeout=60.0)
    assert served.state == "succeeded", (served.error_code, served.error_message)
    base_result = follow.result(followed)
    servo_result = servo.result(served)
    assert base_result.max_lateral_error <= 0.01  # localised pose
    assert servo_result.halts.get("collision", 0) == 0, servo_result.halts

    # Ground truth: the detector's distance from the wall face while the base cruised.
    kinematics = DetectorKinematics()
    with lock:
        truth = list(samples)
        states = list(joints)
    t_truth = np.array([t for t, _ in truth])
    t_joint = np.array([t for t, _ in states])
    # the base's cruise: from 1 s after the follow started to 0.5 s before it ended
    cruise = (base_result.stamp - base_result.duration + 1.0, base_result.stamp - 0.5)
    travelled = [p.x for t, p in truth if cruise[0] <= t <= cruise[1]]
    assert max(travelled) - min(travelled) > 1.2
    errors = []
    for t, q in states:
        if not (cruise[0] <= t <= cruise[1]):
            continue
        k = int(np.argmin(np.abs(t_truth - t)))
        if abs(t_truth[k] - t) > 0.03:
            continue
        base = truth[k][1]
        detector = se2_to_matrix3d(base) @ kinematics.detector_in_base(
            JointState(stamp=t, name=list(ARM_JOINTS), position=q)
        )
        errors.append(abs(detector[1, 3] - STANDOFF))
    assert len(errors) > 100 and len(t_joint) > 0
    assert float(np.percentile(errors, 95)) <= 0.01, np.percentile(errors, [50, 95, 100])
    del subs
