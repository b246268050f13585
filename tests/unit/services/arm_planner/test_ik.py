"""IK: FK(IK(pose)) round trip, ranking, 5-DoF roll freedom, limits."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.ik import pose_error

from .scene import facing_wall

joint = st.floats(min_value=-2.8, max_value=2.8, allow_nan=False)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(q=st.lists(joint, min_size=6, max_size=6))
def test_ik_round_trip_within_1mm_and_0_01_rad(planner: ArmPlanner, q: list[float]) -> None:
    target = planner.arm.frame_pose(np.array(q))
    solutions = planner.ik.solve(
        target,
        planner.arm.home,
        mode="6dof",
        max_solutions=1,
        max_attempts=32,
        check_collisions=False,
    )
    assert solutions, "a pose produced by FK must be solvable"
    achieved = planner.arm.frame_pose(solutions[0].q)
    assert np.linalg.norm(achieved[:3, 3] - target[:3, 3]) < 1e-3
    assert np.linalg.norm(pin.log3(achieved[:3, :3].T @ target[:3, :3])) < 0.01
    assert planner.arm.within_limits(solutions[0].q)


def test_solutions_are_ranked_by_distance_from_the_seed(planner: ArmPlanner) -> None:
    target = facing_wall(0.8, 0.1, 1.0)
    solutions = planner.ik.solve(
        target, planner.arm.home, mode="6dof", max_solutions=4, max_attempts=40
    )
    assert len(solutions) >= 2
    distances = [s.distance for s in solutions]
    assert distances == sorted(distances)
    for s in solutions:
        assert abs(s.distance - np.linalg.norm(s.q - planner.arm.home)) < 1e-9


def test_5dof_leaves_the_roll_about_the_detector_axis_free(planner: ArmPlanner) -> None:
    seed = planner.ik.solve(
        facing_wall(0.8, 0.0, 1.0), planner.arm.home, mode="6dof", max_solutions=1
    )[0].q
    # The same point and axis with the roll turned by 90°: 6-DoF must move the wrist roll,
    # 5-DoF is already satisfied at the seed.
    rolled = facing_wall(0.8, 0.0, 1.0)
    rolled[:3, :3] = rolled[:3, :3] @ pin.exp3(np.array([0.0, 0.0, np.pi / 2]))
    five = planner.ik.solve(rolled, seed, mode="5dof", max_solutions=1)[0]
    six = planner.ik.solve(rolled, seed, mode="6dof", max_solutions=1)[0]
    assert five.distance < 1e-3
    assert six.distance > 1.0
    position_error, axis_error = pose_error(planner.arm, five.q, rolled, "5dof")
    assert position_error < 1e-3 and axis_error < 0.01


def test_unreachable_pose_gives_no_solution(planner: ArmPlanner) -> None:
    assert (
        planner.ik.solve(facing_wall(2.5, 0.0, 1.0), planner.arm.home, mode="5dof", max_attempts=6)
        == []
    )
