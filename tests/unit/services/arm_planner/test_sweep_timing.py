"""Constant-speed Cartesian sweeps: a row at the mission's station geometry is timed so the
detector holds the requested speed along it within the UR5 limits, stays on the line, and a
path that cannot continue is cut at the last pose it reaches (``allow_partial``)."""

from __future__ import annotations

import numpy as np
import pytest

from amber.common.robot import ARM_ACCELERATION_LIMIT, ARM_VELOCITY_LIMIT
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.errors import PlanFailed

from .scene import facing_wall

#: Detector x in base_link at a mission station (base front 0.45 m, front gap 0.44 m for
#: the 0.12 m standoff), m.
X = 0.77


def _row(z: float, half: float, step: float = 0.1) -> list[np.ndarray]:
    ys = np.linspace(half, -half, round(2 * half / step) + 1)
    return [facing_wall(X, float(y), z) for y in ys]


def _tool_speeds(planner: ArmPlanner, positions: np.ndarray, times: np.ndarray) -> np.ndarray:
    xyz = np.array([planner.arm.frame_pose(q)[:3, 3] for q in positions])
    return np.asarray(np.linalg.norm(np.diff(xyz, axis=0), axis=1) / np.diff(times))


# (At 0.4 m/s the UR5 limits already slow the middle of this row by up to 7 %.)
@pytest.mark.parametrize("speed", [0.1, 0.25, 0.35])
def test_a_row_is_swept_at_constant_tool_speed_within_the_limits(
    planner: ArmPlanner, speed: float
) -> None:
    row = _row(0.9, 0.35)
    start = planner.plan(goal_pose=row[0], planner="rrt_connect").goal_q
    result = planner.plan(
        goal_pose=row[-1], via_poses=row[1:-1], start=start, planner="cartesian", tool_speed=speed
    )
    trajectory = result.trajectory
    assert np.all(np.abs(trajectory.velocities) <= np.asarray(ARM_VELOCITY_LIMIT) * (1 + 1e-9))
    assert np.all(
        np.abs(trajectory.accelerations) <= np.asarray(ARM_ACCELERATION_LIMIT) * (1 + 1e-9)
    )
    xyz = np.array([planner.arm.frame_pose(q)[:3, 3] for q in trajectory.positions])
    # On the line: the detector keeps its height and distance to the wall.
    assert np.max(np.abs(xyz[:, 2] - 0.9)) < 0.002 and np.max(np.abs(xyz[:, 0] - X)) < 0.002
    speeds = _tool_speeds(planner, trajectory.positions, trajectory.times)
    mid = 0.5 * (xyz[1:, 1] + xyz[:-1, 1])
    # Away from the ends (where it accelerates and stops) the speed is the requested one.
    cruise = np.abs(mid) < 0.35 - 0.10
    assert cruise.sum() > 10
    assert np.all(np.abs(speeds[cruise] / speed - 1.0) < 0.03)
    assert np.max(speeds) <= speed * 1.03
    # And the whole row takes little more than its length at that speed.
    assert trajectory.duration < 0.7 / speed + 1.0


def test_rows_with_row_changes_in_one_path(planner: ArmPlanner) -> None:
    rows = [_row(1.0, 0.3), _row(0.9, 0.3)[::-1], _row(0.8, 0.3)]
    poses = [p for row in rows for p in row]
    start = planner.plan(goal_pose=poses[0], planner="rrt_connect").goal_q
    result = planner.plan(
        goal_pose=poses[-1],
        via_poses=poses[1:-1],
        start=start,
        planner="cartesian",
        tool_speed=0.25,
    )
    assert result.poses_reached == len(poses) - 1
    xyz = np.array([planner.arm.frame_pose(q)[:3, 3] for q in result.trajectory.positions])
    assert np.allclose(xyz[-1], poses[-1][:3, 3], atol=1e-3)
    speeds = _tool_speeds(planner, result.trajectory.positions, result.trajectory.times)
    mid = 0.5 * (xyz[1:] + xyz[:-1])
    on_rows = np.abs(mid[:, 1]) < 0.3 - 0.10
    on_rows &= np.min(np.abs(mid[:, 2:3] - np.array([[1.0, 0.9, 0.8]])), axis=1) < 0.002
    assert on_rows.sum() > 20
    assert np.all(np.abs(speeds[on_rows] / 0.25 - 1.0) < 0.03)
    # The turns between rows slow it down; the spline's corner cut may overshoot a little.
    assert np.max(speeds) <= 0.25 * 1.10


def test_a_path_that_cannot_continue_is_cut_at_the_last_pose_reached(planner: ArmPlanner) -> None:
    # The third pose is far out of reach: without allow_partial the plan fails, with it the
    # path ends at the second pose.
    poses = [facing_wall(X, 0.1, 0.9), facing_wall(X, 0.0, 0.9), facing_wall(X + 1.5, 0.0, 0.9)]
    start = planner.plan(goal_pose=poses[0], planner="rrt_connect").goal_q
    with pytest.raises(PlanFailed):
        planner.plan(
            goal_pose=poses[-1],
            via_poses=poses[1:-1],
            start=start,
            planner="cartesian",
            tool_speed=0.25,
        )
    result = planner.plan(
        goal_pose=poses[-1],
        via_poses=poses[1:-1],
        start=start,
        planner="cartesian",
        tool_speed=0.25,
        allow_partial=True,
    )
    assert result.poses_reached == 1
    end = planner.arm.frame_pose(result.trajectory.positions[-1])[:3, 3]
    assert np.allclose(end, poses[1][:3, 3], atol=1e-3)
