"""A start within the padding of a voxel seen after the last plan is repaired (MoveIt's
FixStartStateCollision): a short move to the nearest valid state, then the plan."""

from __future__ import annotations

import numpy as np
import pytest

from amber.services.arm_planner.core import ArmPlanner, ArmPlannerConfig
from amber.services.arm_planner.errors import CollisionError

from .scene import facing_wall

RESOLUTION = 0.04


def wall_cells(x_wall: float) -> np.ndarray:
    """Voxel centres (``base_link``, on a ``RESOLUTION`` grid) of a wall face at x_wall."""
    ys, zs = np.meshgrid(
        np.arange(-1.0, 1.0, RESOLUTION) + RESOLUTION / 2,
        np.arange(0.2, 2.0, RESOLUTION) + RESOLUTION / 2,
    )
    return np.stack([np.full(ys.size, x_wall), ys.ravel(), zs.ravel()], axis=1)


def arm_within_the_padding_of_a_wall(planner: ArmPlanner) -> np.ndarray:
    """An arm reaching towards a wall face at x = 1 m (voxels on the octree's grid),
    moved up to it in 2 mm steps until it is just invalid: inside the environment
    padding, clear of the voxels themselves (a new voxel seen beside a parked arm)."""
    planner.collision.set_environment_cells(wall_cells(1.0 + RESOLUTION / 2), np.eye(4), RESOLUTION)
    q = planner.arm.home
    for x in np.arange(0.55, 1.0, 0.002):
        q = planner.ik.solve(facing_wall(float(x), 0.0, 0.9), q, check_collisions=False)[0].q
        if not planner.collision.is_valid(q):
            return np.asarray(q)
    raise AssertionError("the arm never reached the wall's padding")


def test_a_start_in_the_padding_of_the_environment_is_repaired_and_the_stow_planned() -> None:
    planner = ArmPlanner(seed=3)
    start = arm_within_the_padding_of_a_wall(planner)
    assert all("environment" in pair for pair in planner.collision.contacts(start))
    result = planner.plan(goal_q=planner.arm.home, start=start)
    positions = result.trajectory.positions
    # It starts where the arm stands and ends stowed.
    assert np.allclose(positions[0], start) and np.allclose(positions[-1], planner.arm.home)
    repair = result.path.details["start_repair_rad"]
    assert 0.0 < repair <= planner.config.start_repair_radii[-1]
    # Only the short escape is unchecked: every sample beyond it keeps the padding.
    beyond = np.max(np.abs(positions - start), axis=1) > repair + 1e-9
    assert np.count_nonzero(~beyond) < len(positions) // 4
    assert all(planner.collision.is_valid(q) for q in positions[beyond])
    # The timed trajectory is continuous: no joint jumps between samples.
    steps = np.max(np.abs(np.diff(positions, axis=0)), axis=1)
    assert steps.max() < planner.arm.velocity_limit.max() * planner.config.sample_dt * 1.01


def test_without_repair_radii_a_start_in_collision_fails() -> None:
    planner = ArmPlanner(ArmPlannerConfig(start_repair_radii=()), seed=3)
    start = arm_within_the_padding_of_a_wall(planner)
    with pytest.raises(CollisionError, match="start configuration is in collision"):
        planner.plan(goal_q=planner.arm.home, start=start)


def test_a_start_in_self_collision_is_never_repaired() -> None:
    planner = ArmPlanner(seed=3)
    folded = planner.arm.home.copy()
    for elbow in np.linspace(1.5, 3.1, 33):  # fold the forearm onto the upper arm
        folded[2] = elbow
        contacts = planner.collision.contacts(folded)
        if contacts and all("environment" not in pair for pair in contacts):
            break
    else:
        pytest.fail("no self-colliding fold found")
    with pytest.raises(CollisionError, match="start configuration is in collision"):
        planner.plan(goal_q=planner.arm.home, start=folded)
