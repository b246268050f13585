"""Planners: no plan passes through a wall point cloud; Cartesian lines stay straight; every
returned plan is collision-free under an independent dense check; errors carry codes."""

from __future__ import annotations

import numpy as np
import pytest

from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.planners import ArmPlannerError

from .scene import facing_wall, wall_cloud

X_WALL = 0.9  # wall face in base_link, m (0.7 m in front of the arm base)


@pytest.fixture(scope="module")
def walled() -> tuple[ArmPlanner, CollisionModel]:
    """A planner and an independent checker that both see the wall cloud."""
    planner = ArmPlanner(seed=5)
    planner.collision.set_environment(wall_cloud(X_WALL), planner.arm.home)
    checker = CollisionModel(planner.arm)
    checker.set_environment(wall_cloud(X_WALL), planner.arm.home)
    return planner, checker


def _detector_x_max(planner: ArmPlanner, positions: np.ndarray) -> float:
    return max(float(planner.arm.frame_pose(q)[0, 3]) for q in positions)


@pytest.mark.parametrize("name", ["rrt_connect", "auto"])
def test_no_plan_passes_through_the_wall(
    walled: tuple[ArmPlanner, CollisionModel], name: str
) -> None:
    planner, checker = walled
    start = planner.solve_ik(facing_wall(0.8, 0.35, 1.3), planner.arm.home)[0].q
    result = planner.plan(goal_pose=facing_wall(0.8, -0.35, 0.7), start=start, planner=name)
    assert checker.first_invalid(result.path.waypoints, 0.005) is None
    assert checker.first_invalid(result.trajectory.positions, 0.005) is None
    # The detector tip never crosses the wall face.
    assert _detector_x_max(planner, result.trajectory.positions) < X_WALL


def test_goal_behind_the_wall_is_refused(walled: tuple[ArmPlanner, CollisionModel]) -> None:
    planner, _ = walled
    with pytest.raises(ArmPlannerError) as error:
        planner.plan(goal_pose=facing_wall(X_WALL + 0.02, 0.0, 1.0), planner="rrt_connect")
    assert error.value.code in ("ik_failed", "collision")


def test_joint_goal_in_collision_is_refused(walled: tuple[ArmPlanner, CollisionModel]) -> None:
    planner, _ = walled
    with pytest.raises(ArmPlannerError) as error:
        planner.plan(goal_q=np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0]), planner="rrt_connect")
    assert error.value.code == "collision"


def test_cartesian_neighbour_move_is_a_straight_tool_line(
    walled: tuple[ArmPlanner, CollisionModel],
) -> None:
    planner, checker = walled
    start = planner.solve_ik(facing_wall(0.8, 0.05, 1.0), planner.arm.home)[0].q
    goal = facing_wall(0.8, -0.03, 1.0)
    result = planner.plan(goal_pose=goal, start=start, planner="cartesian")
    assert result.path.planner == "cartesian" and result.path.fraction == 1.0
    positions = np.array([planner.arm.frame_pose(q)[:3, 3] for q in result.path.waypoints])
    # Every waypoint on the line x = 0.8, z = 1.0 (within the IK tolerance), y decreasing.
    assert np.max(np.abs(positions[:, 0] - 0.8)) < 1e-3
    assert np.max(np.abs(positions[:, 2] - 1.0)) < 1e-3
    assert np.all(np.diff(positions[:, 1]) < 0)
    assert np.linalg.norm(positions[-1] - goal[:3, 3]) < 1e-3
    assert checker.first_invalid(result.trajectory.positions, 0.005) is None
    # No detour in joint space on a 8 cm move.
    straight = np.linalg.norm(result.path.waypoints[-1] - result.path.waypoints[0])
    assert result.path.length <= 1.3 * straight


def test_rrt_paths_are_shortcut(walled: tuple[ArmPlanner, CollisionModel]) -> None:
    planner, _ = walled
    start = planner.solve_ik(facing_wall(0.8, 0.3, 0.6), planner.arm.home)[0].q
    result = planner.plan(goal_pose=facing_wall(0.8, -0.3, 1.4), start=start, planner="rrt_connect")
    assert result.path.length <= result.path.details["raw_length"] + 1e-9
    straight = np.linalg.norm(result.path.waypoints[-1] - result.path.waypoints[0])
    assert result.path.length <= 2.0 * straight


def test_unknown_planner_is_an_invalid_request(planner: ArmPlanner) -> None:
    with pytest.raises(ArmPlannerError) as error:
        planner.plan(goal_q=planner.arm.home, planner="teleport")
    assert error.value.code == "invalid_request"
