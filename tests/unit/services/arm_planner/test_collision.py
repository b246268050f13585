"""Collision model: known contacts, a clear home, the depth environment and its self filter."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from amber.common.robot import BASE
from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.core import ArmPlanner

from .scene import facing_wall, wall_cloud


def test_home_is_collision_free(planner: ArmPlanner) -> None:
    assert planner.collision.contacts(planner.arm.home) == []
    assert planner.collision.is_valid(planner.arm.home)


def test_stowed_arm_lies_inside_the_chassis_footprint(planner: ArmPlanner) -> None:
    """The base planner plans the chassis outline only, so the base drives only with the
    whole arm (detector included) over the chassis: every point of every arm body's
    collision shape at the stow, inside the footprint by a margin and above the chassis."""
    collision = planner.collision
    pin.forwardKinematics(planner.arm.model, collision.data, planner.arm.home)
    points = np.vstack(
        [
            local @ collision.data.oMi[joint].rotation.T + collision.data.oMi[joint].translation
            for joint, local in collision._link_points()
        ]
    )
    margin = 0.07
    assert np.all(np.abs(points[:, 0]) <= BASE.length / 2 - margin)
    assert np.all(np.abs(points[:, 1]) <= BASE.width / 2 - margin)
    assert points[:, 2].min() > BASE.chassis_top + 0.2


def test_arm_pointing_down_hits_the_chassis(planner: ArmPlanner) -> None:
    # Shoulder lift +π/2 swings the upper arm straight down past the pedestal into the chassis.
    q = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0])
    bodies = {name for pair in planner.collision.contacts(q) for name in pair}
    assert bodies & {"chassis", "pedestal"}
    assert planner.collision.in_collision(q)


def test_folded_arm_collides_with_itself(planner: ArmPlanner) -> None:
    # Elbow folded fully back with the wrist turned in: the wrist hits the upper arm/shoulder.
    q = np.array([0.0, -1.57, 3.1, -1.57, 0.0, 0.0])
    pairs = planner.collision.contacts(q)
    assert any(
        {"wrist_1_link", "wrist_2_link", "wrist_3_link", "detector"} & set(p)
        and {"upper_arm_link", "shoulder_link", "ur5_base"} & set(p)
        for p in pairs
    ), pairs


def test_wall_cloud_blocks_a_reach_through_it(planner: ArmPlanner) -> None:
    model = CollisionModel(planner.arm)
    in_front = planner.ik.solve(
        facing_wall(0.8, 0.0, 1.0),
        planner.arm.home,
        mode="5dof",
        max_solutions=1,
        check_collisions=False,
    )[0].q
    through = planner.ik.solve(
        facing_wall(0.93, 0.0, 1.0),
        planner.arm.home,
        mode="5dof",
        max_solutions=1,
        check_collisions=False,
    )[0].q
    model.set_environment(wall_cloud(0.9), planner.arm.home)
    assert not model.in_collision(in_front)  # detector face 10 cm from the wall
    assert ("detector", "environment") in model.contacts(
        through
    )  # detector face 3 cm past the wall points
    model.clear_environment()
    assert not model.in_collision(through)


def test_points_on_the_robot_are_filtered_out(planner: ArmPlanner) -> None:
    model = CollisionModel(planner.arm)
    q = planner.arm.home
    # A cloud sampled on the arm's own links (what the depth sensor sees of the arm).
    model.data = planner.arm.create_data()
    import pinocchio as pin

    pin.forwardKinematics(planner.arm.model, model.data, q)
    rng = np.random.default_rng(0)
    own = []
    for capsule in model.capsules:
        joint = model.data.oMi[capsule.joint]
        for t in rng.uniform(0, 1, 50):
            local = capsule.a + t * (capsule.b - capsule.a)
            own.append(joint.rotation @ local + joint.translation)
    stats = model.set_environment(np.array(own), q)
    assert stats.points_on_robot == len(own)
    assert stats.points_kept == 0
    assert not model.in_collision(q)


def test_dense_path_check_finds_the_blocked_segment(planner: ArmPlanner) -> None:
    free = planner.arm.home
    blocked = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0])
    assert planner.collision.first_invalid(np.array([free, free + 0.05])) is None
    assert planner.collision.first_invalid(np.array([free, free + 0.05, blocked])) == 1
    assert not planner.collision.motion_valid(free, blocked)
