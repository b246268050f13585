"""The detector servo against the in-process sim: the base drives along a wall while the
servo holds the detector on a map-frame row; a stale pose stops the arm.

The servo sees what it sees on the robot: the sim's wheel odometry (noisy, drifting) as
the base pose and the measured joint states; the score is the TRUE detector pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.robot import ARM_JOINTS
from amber.common.world import load_world
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.servo import (
    ArmServo,
    ServoConfig,
    relative_target,
    servo_trajectory,
)
from amber.services.arm_planner.servo_path import ServoPath
from amber.services.sim.core import SimConfig, Simulation

ROOT = Path(__file__).resolve().parents[4]
WALL_Y = 0.0  # inner face of the default room's south wall, map y, m
STANDOFF = 0.12
BASE_Y = 0.57  # base centre from the wall face: detector 0.45 m to the base's right
ROW_Z = 0.9
SPEED = 0.2  # base and detector along the wall, m/s
PERIOD = ServoConfig().period


def facing_south(x: float, z: float) -> np.ndarray:
    """Detector pose in map at (x, STANDOFF, z) with its axis along −y (into the wall)."""
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    pose[:3, 3] = (x, WALL_Y + STANDOFF, z)
    return pose


@pytest.fixture(scope="module")
def sim() -> Simulation:
    return Simulation(load_world(ROOT / "worlds/default_room.toml"), SimConfig(seed=5))


def _joints(sim: Simulation) -> tuple[np.ndarray, float]:
    message = sim.joint_states()
    index = {n: i for i, n in enumerate(message.name)}
    return np.array([message.position[index[j]] for j in ARM_JOINTS]), message.stamp


def _run(
    sim: Simulation,
    planner: ArmPlanner,
    seconds: float,
    *,
    stale_after: float = math.inf,
    target_speed: float = SPEED,
) -> tuple[list[float], list[float], list[float], list[str]]:
    """Drive along the wall for ``seconds`` with the servo on the row; returns per period
    (standoff error m, along-row error m, arm joint speed rad/s, servo status)."""
    x0 = 1.5
    sim.reset()
    sim.teleport_base(x0, BASE_Y, 0.0)
    start = facing_south(x0 + 0.5, ROW_Z)
    in_base = np.linalg.inv(_base_matrix(SE2(x0, BASE_Y, 0.0))) @ start
    q0 = planner.solve_ik(in_base, mode="5dof", max_solutions=1)[0].q
    sim.set_arm_configuration(q0)
    path = ServoPath([start, facing_south(x0 + 0.5 + 2.0, ROW_Z)], target_speed)
    servo = ArmServo(planner.arm, planner.collision)
    standoff, along, speeds, statuses = [], [], [], []
    t0 = sim.time
    pose_stamp = t0
    while sim.time - t0 < seconds:
        now = sim.time
        sim.set_base_velocity(SPEED, 0.0)
        odom = sim.odometry()
        base = SE2.from_pose(odom.pose.pose)
        if now - t0 < stale_after:
            pose_stamp = odom.stamp
        q, joint_stamp = _joints(sim)
        target, velocity = path.at(now - t0)
        rel, twist = relative_target(
            target, velocity, base, odom.twist.twist.linear.x, odom.twist.twist.angular.z
        )
        command = servo.step(q, rel, twist, now=now, pose_stamp=pose_stamp, joint_stamp=joint_stamp)
        sim.execute_trajectory(servo_trajectory(q, command, servo.config, planner.arm))
        sim.advance(PERIOD)
        true = sim.detector_pose()
        target_after, _ = path.at(sim.time - t0)
        standoff.append(abs(true[1, 3] - (WALL_Y + STANDOFF)))
        along.append(abs(true[0, 3] - target_after[0, 3]))
        speeds.append(float(np.linalg.norm(sim.joint_states().velocity[:6])))
        statuses.append(command.status)
    return standoff, along, speeds, statuses


def _base_matrix(pose: SE2) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:2, 3] = (pose.x, pose.y)
    return m


def test_servo_holds_the_detector_on_the_row_while_the_base_drives(
    sim: Simulation, planner: ArmPlanner
) -> None:
    standoff, along, _, statuses = _run(sim, planner, 4.0)
    settled = slice(int(1.0 / PERIOD), None)  # the base takes ~0.25 s to reach its speed
    assert np.percentile(standoff[settled], 95) <= 0.01
    assert np.max(along[settled]) <= 0.02
    assert "stale" not in statuses and "collision" not in statuses


def test_servo_stops_the_arm_when_the_pose_goes_stale(sim: Simulation, planner: ArmPlanner) -> None:
    # The detector moves along the row 0.1 m/s faster than the base: the arm is moving.
    _, _, speeds, statuses = _run(sim, planner, 3.0, stale_after=1.5, target_speed=SPEED + 0.1)
    k = int(1.5 / PERIOD)
    assert min(speeds[k - 10 : k]) > 0.05
    # 0.1 s of pose age allowed, then a halt every period and the arm at rest 0.2 s later
    first_stale = statuses.index("stale")
    assert first_stale * PERIOD <= 1.5 + 0.1 + PERIOD + 1e-9
    assert set(statuses[first_stale:]) == {"stale"}
    assert max(speeds[first_stale + 10 :]) < 0.01
