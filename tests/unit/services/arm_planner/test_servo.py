"""The detector servo: tracking, stale inputs, limits, singularities, collisions (kinematic:
the arm follows the commanded velocities exactly)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.servo import (
    ArmServo,
    ServoConfig,
    relative_target,
    servo_trajectory,
)

from .scene import facing_wall

DT = ServoConfig().period


def _start(planner: ArmPlanner, x: float, y: float, z: float) -> np.ndarray:
    return planner.solve_ik(facing_wall(x, y, z), mode="5dof", max_solutions=1)[0].q


def _detector(planner: ArmPlanner, q: np.ndarray) -> np.ndarray:
    return planner.arm.frame_pose(q)


def test_tracks_a_target_moving_along_the_wall(planner: ArmPlanner) -> None:
    servo = ArmServo(planner.arm, planner.collision)
    q = _start(planner, 0.8, -0.25, 0.9)
    speed = 0.2  # m/s along +y
    errors = []
    for k in range(int(2.5 / DT)):
        t = k * DT
        target = facing_wall(0.8, -0.25 + speed * t, 0.9)
        cmd = servo.step(
            q,
            target,
            np.array([0.0, speed, 0.0, 0.0, 0.0, 0.0]),
            now=t,
            pose_stamp=t,
            joint_stamp=t,
        )
        assert cmd.status in ("ok", "slowed")
        q = q + cmd.velocity * DT
        pose = _detector(planner, q)
        errors.append(
            np.linalg.norm(pose[:3, 3] - facing_wall(0.8, -0.25 + speed * (t + DT), 0.9)[:3, 3])
        )
        # the detector keeps facing the wall (+x)
        assert pose[:3, 2] @ np.array([1.0, 0.0, 0.0]) > math.cos(0.02)
    assert max(errors[25:]) < 1e-3  # 1 mm once up to speed (0.5 s)


def test_stops_at_once_on_a_stale_pose_or_stale_joints(planner: ArmPlanner) -> None:
    servo = ArmServo(planner.arm, planner.collision)
    q = _start(planner, 0.8, 0.0, 0.9)
    moving = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    target = facing_wall(0.8, 0.05, 0.9)
    fresh = servo.step(q, target, moving, now=1.0, pose_stamp=0.99, joint_stamp=0.99)
    assert np.any(np.abs(fresh.velocity) > 0.05)
    stale_pose = servo.step(q, target, moving, now=1.0, pose_stamp=0.89, joint_stamp=1.0)
    stale_joints = servo.step(q, target, moving, now=1.0, pose_stamp=1.0, joint_stamp=0.85)
    for cmd in (stale_pose, stale_joints):
        assert cmd.status == "stale" and cmd.halted
        assert np.all(cmd.velocity == 0.0)
        np.testing.assert_array_equal(cmd.positions, q)
    # the trajectory of a halt holds the measured joints
    trajectory = servo_trajectory(q, stale_pose, servo.config, planner.arm)
    np.testing.assert_allclose(trajectory.points[-1].positions, q)


def test_respects_joint_velocity_and_acceleration_limits(planner: ArmPlanner) -> None:
    config = ServoConfig(max_tool_speed=5.0, position_gain=20.0)
    servo = ArmServo(planner.arm, planner.collision, config)
    q = _start(planner, 0.8, -0.1, 0.8)
    target = facing_wall(0.8, 0.1, 1.0)  # 0.28 m away: the raw command is 5.6 m/s
    previous = np.zeros(6)
    seen_limited = False
    for k in range(150):
        cmd = servo.step(q, target, now=k * DT, pose_stamp=k * DT, joint_stamp=k * DT)
        velocity_limit = config.velocity_scale * planner.arm.velocity_limit
        assert np.all(np.abs(cmd.velocity) <= velocity_limit + 1e-9)
        accel = np.abs(cmd.velocity - previous) / DT
        assert np.all(accel <= config.acceleration_scale * planner.arm.acceleration_limit + 1e-6)
        seen_limited |= bool(
            np.any(accel >= 0.99 * config.acceleration_scale * planner.arm.acceleration_limit)
        )
        previous = cmd.velocity
        q = q + cmd.velocity * DT
    assert seen_limited  # the limit was what held it back
    assert np.linalg.norm(_detector(planner, q)[:3, 3] - target[:3, 3]) < 0.01


def test_slows_down_and_halts_before_a_joint_limit(planner: ArmPlanner) -> None:
    servo = ArmServo(planner.arm, planner.collision)
    q = _start(planner, 0.8, 0.0, 0.9)
    # Put the shoulder pan near its upper limit, then ask for a turn that needs more of it.
    q[0] = planner.arm.upper[0] - 0.05
    pose = _detector(planner, q)
    turn = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    turn[:2, :2] = [[c, -s], [s, c]]
    target = turn @ pose
    cmd = servo.step(q, target, now=0.0, pose_stamp=0.0, joint_stamp=0.0)
    assert cmd.scale <= 0.05 / servo.config.joint_limit_margin + 1e-9
    for k in range(200):
        cmd = servo.step(q, target, now=k * DT, pose_stamp=k * DT, joint_stamp=k * DT)
        q = q + cmd.velocity * DT
        assert planner.arm.within_limits(q)
    assert cmd.status == "joint_limit" or cmd.scale < 0.05


def test_slows_near_a_singularity_and_never_passes_it(planner: ArmPlanner) -> None:
    config = ServoConfig()
    servo = ArmServo(planner.arm, planner.collision, config)
    q = _start(planner, 0.8, 0.0, 1.0)
    away = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # outwards, beyond the reach
    statuses = []
    speeds = []
    for k in range(int(6.0 / DT)):
        t = k * DT
        target = facing_wall(0.8 + 0.2 * t, 0.0, 1.0)
        cmd = servo.step(q, target, away, now=t, pose_stamp=t, joint_stamp=t)
        statuses.append(cmd.status)
        q = q + cmd.velocity * DT
        speeds.append(float(np.linalg.norm(cmd.velocity)))
        assert servo.manipulability(q) > config.singularity_stop * 0.5
    assert "slowed" in statuses
    assert statuses[-1] in ("singularity", "slowed")
    assert speeds[-1] < 0.25 * max(speeds)


def test_halts_before_the_floor(planner: ArmPlanner) -> None:
    servo = ArmServo(planner.arm, planner.collision)
    q = _start(planner, 0.8, 0.0, 0.5)
    down = np.array([0.0, 0.0, -0.3, 0.0, 0.0, 0.0])
    last = None
    for k in range(int(4.0 / DT)):
        t = k * DT
        target = facing_wall(0.8, 0.0, 0.5 - 0.3 * t)
        last = servo.step(q, target, down, now=t, pose_stamp=t, joint_stamp=t)
        q = q + last.velocity * DT
        assert not planner.collision.in_collision(q)
    assert last is not None and last.status == "collision"


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_relative_target_cancels_the_base_motion(yaw: float) -> None:
    # A target fixed in map, the base driving and turning: in base_link the target must
    # move by exactly what the relative twist says.
    target_map = facing_wall(2.0, 1.0, 0.9)
    v, w, dt = 0.3, 0.2, 1e-4
    base0 = SE2(1.0, 0.5, yaw)
    pose0, twist = relative_target(target_map, np.zeros(6), base0, v, w)
    base1 = SE2(base0.x + v * math.cos(yaw) * dt, base0.y + v * math.sin(yaw) * dt, yaw + w * dt)
    pose1, _ = relative_target(target_map, np.zeros(6), base1, v, w)
    np.testing.assert_allclose((pose1[:3, 3] - pose0[:3, 3]) / dt, twist[:3], atol=1e-3)
    np.testing.assert_allclose(twist[3:], [0.0, 0.0, -w])
