"""The arm planner's collision world remembers what the depth cameras saw, and refuses
unseen space; plans are replayed in the sim against the TRUE world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.geometry import SE2, se2_to_matrix3d
from amber.common.robot import DEPTH_SENSORS, DepthMount
from amber.common.world import parse_world
from amber.services.arm_planner.core import ArmPlanner, ArmPlannerConfig
from amber.services.arm_planner.node import trajectory_message
from amber.services.arm_planner.occupancy_world import OccupancyConfig
from amber.services.arm_planner.planners import ArmPlannerError
from amber.services.sim.core import SimConfig, Simulation

BOX = {"shape": "box", "center": [3.7, 2.7], "size": [0.3, 0.3, 0.7], "yaw": 0.0}
"""Top at 0.7 m, 0.7 m ahead of station A, 0.7 m on the right of station B."""
FRONT = DEPTH_SENSORS[0]
"""The front camera: it sees the box from A, not from B (the mast camera sees all around
the arm at both, by design, so the memory tests use the front camera alone)."""
STATION_A = SE2(3.0, 2.5, 0.0)
STATION_B = SE2(3.0, 2.5, math.pi / 2)


def room(obstacles: list[dict[str, object]]) -> Simulation:
    world = parse_world(
        {
            "name": "box_room",
            "room": {
                "outline": [[0.0, 0.0], [6.0, 0.0], [6.0, 5.0], [0.0, 5.0]],
                "attenuation_per_m": 15.0,
            },
            "robot": {"start": [3.0, 2.5, 0.0]},
            "obstacles": obstacles,
        }
    )
    return Simulation(world, SimConfig(seed=2).noiseless())


def look(
    sim: Simulation, planner: ArmPlanner, pose: SE2, mounts: tuple[DepthMount, ...] = DEPTH_SENSORS
) -> None:
    """Park at ``pose`` with the arm stowed; the cameras' clouds into the planner."""
    sim.teleport_base(pose.x, pose.y, pose.yaw)
    sim.set_arm_configuration(planner.arm.home)
    for mount in mounts:
        cloud = sim.points(mount)
        xyz = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
        planner.add_cloud(xyz, mount.transform(), pose, sim.time, planner.arm.home)
    planner.refresh_world(pose, planner.arm.home)


def box_in_base(pose: SE2) -> np.ndarray:
    """The box centre in ``base_link`` at ``pose`` (x, y)."""
    return pose.inverse().apply(np.array([BOX["center"]], dtype=np.float64))[0]


def down_at(x: float, y: float, z: float) -> np.ndarray:
    """Detector pose at (x, y, z) in base_link pointing straight down."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = (x, y, z)
    return pose


def replay(sim: Simulation, planner: ArmPlanner, trajectory: object) -> None:
    """Execute a planned trajectory in the sim (true world) to its end."""
    message = trajectory_message(trajectory)  # type: ignore[arg-type]
    end = sim.execute_trajectory(message)
    while sim.time < end + 0.2 and not sim.protective_stop:
        sim.advance(0.05)


@pytest.fixture(scope="module")
def remembered() -> tuple[Simulation, ArmPlanner]:
    sim = room([BOX])
    # Unknown space free here: these tests are about what was seen staying seen.
    planner = ArmPlanner(
        ArmPlannerConfig(occupancy=OccupancyConfig(unknown_is_occupied=False)), seed=4
    )
    look(sim, planner, STATION_A, (FRONT,))
    look(sim, planner, STATION_B, (FRONT,))
    return sim, planner


def test_a_box_seen_only_from_an_earlier_station_stays_in_the_collision_world(
    remembered: tuple[Simulation, ArmPlanner],
) -> None:
    sim, planner = remembered
    # Station B's camera looks along map +y: the box (on the base's right) is out of view.
    cloud = sim.points(FRONT)
    xyz = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
    in_base = xyz @ FRONT.transform()[:3, :3].T + FRONT.transform()[:3, 3]
    in_map = STATION_B.apply(in_base[:, :2])
    assert not np.any(np.hypot(in_map[:, 0] - 3.7, in_map[:, 1] - 2.7) < 0.25)
    top = np.array([[3.7, 2.7, 0.68], [3.65, 2.65, 0.68]])
    assert np.all(planner.world.labels(top) == 1)
    # The planner's environment at B holds the box top: a detector goal inside it is refused.
    bx, by = box_in_base(STATION_B)
    with pytest.raises(ArmPlannerError):
        planner.plan(goal_pose=down_at(bx, by, 0.55), start=planner.arm.home)


def test_the_plan_next_to_the_remembered_box_clears_it_in_the_true_world(
    remembered: tuple[Simulation, ArmPlanner],
) -> None:
    sim, planner = remembered
    bx, by = box_in_base(STATION_B)
    result = planner.plan(goal_pose=down_at(bx, by, 0.86), start=planner.arm.home)
    sim.safety.reset()
    replay(sim, planner, result.trajectory)
    status = sim.safety_status()
    assert not status.protective_stop and status.arm_contacts == 0
    assert status.min_arm_clearance_m >= 0.02


def test_without_the_memory_the_same_goal_inside_the_box_is_accepted() -> None:
    """The control: a world that forgets (only station B's clouds, unknown counted free)
    plans straight into the box, and the sim's protective stop catches it."""
    sim = room([BOX])
    planner = ArmPlanner(
        ArmPlannerConfig(occupancy=OccupancyConfig(unknown_is_occupied=False)), seed=4
    )
    look(sim, planner, STATION_B, (FRONT,))
    bx, by = box_in_base(STATION_B)
    result = planner.plan(goal_pose=down_at(bx, by, 0.55), start=planner.arm.home)
    replay(sim, planner, result.trajectory)
    assert sim.protective_stop and sim.safety_status().arm_contacts >= 1


def test_a_plan_into_unseen_space_is_refused_until_the_cameras_have_seen_it() -> None:
    sim = room([])
    planner = ArmPlanner(seed=5)
    goal = down_at(0.75, 0.0, 0.8)  # in front of the chassis
    planner.refresh_world(STATION_A, planner.arm.home)  # nothing seen yet
    assert planner.world.stats.last_cells_unknown > 10_000
    with pytest.raises(ArmPlannerError):
        planner.plan(goal_pose=goal, start=planner.arm.home)
    look(sim, planner, STATION_A)
    result = planner.plan(goal_pose=goal, start=planner.arm.home)
    # Every state it will execute keeps the environment padding from the unseen voxels
    # (the octree's unknown cells as boxes, minus the chassis'), checked on the
    # time-parameterised samples the sim will execute, not on the planner's path checks.
    # (The arm's bounding capsules are fatter than its collision shapes and may graze an
    # unseen voxel next to the stow that its own links hide from the cameras.)
    world = planner.world
    shoulder_odom = np.append(STATION_A.apply(planner._shoulder[None, :2])[0], planner._shoulder[2])
    cells, labels = world._region_labels(shoulder_odom)
    unknown = cells[labels == -1]
    unknown_base = np.column_stack([STATION_A.inverse().apply(unknown[:, :2]), unknown[:, 2]])
    unseen = unknown[~planner.collision.on_fixed_bodies(unknown_base, 0.05)]
    unseen = unseen[unseen[:, 2] > world.config.floor_margin + world.config.resolution]
    assert len(unseen) > 1000  # the room beyond the cameras' view is still unknown
    base_from_odom = np.linalg.inv(se2_to_matrix3d(STATION_A))
    planner.collision.set_environment_cells(unseen, base_from_odom, world.config.resolution)
    assert not any(planner.collision.in_collision(q) for q in result.trajectory.positions)


def test_a_localisation_correction_moves_no_cell_relative_to_the_base_and_costs_nothing() -> None:
    sim = room([BOX])
    planner = ArmPlanner(
        ArmPlannerConfig(occupancy=OccupancyConfig(unknown_is_occupied=False)), seed=4
    )
    look(sim, planner, STATION_A, (FRONT,))
    stats = planner.world.stats
    before = planner.collision.environment_points.copy()
    counts = (stats.rebuilds, stats.relabels, planner.world.version)
    # The localisation corrects the pose by 0.58 m / 0.3 rad (a lidar re-localisation):
    # the octree is in odom, so neither the octree nor the planning region's labels change
    # and the cells around the arm stay where they were relative to the base.
    correction = SE2(0.5, -0.3, 0.3)
    planner.set_map_from_odom(correction)
    planner.refresh_world(STATION_A, planner.arm.home)
    assert (stats.rebuilds, stats.relabels, planner.world.version) == counts
    assert np.array_equal(planner.collision.environment_points, before)
    # In map, the box is where the corrected pose of odom puts it (re-anchored); the sim's
    # odom is its world frame here.
    top = np.array([[3.7, 2.7, 0.68]])
    moved = np.column_stack([correction.apply(top[:, :2]), top[:, 2]])
    assert planner.world.labels(moved).tolist() == [1]
    assert planner.world.labels(top).tolist() != [1]
    # A plan just above the box clears it in the true world.
    bx, by = box_in_base(STATION_A)
    result = planner.plan(goal_pose=down_at(bx, by, 0.86), start=planner.arm.home)
    sim.safety.reset()
    replay(sim, planner, result.trajectory)
    status = sim.safety_status()
    assert not status.protective_stop and status.arm_contacts == 0
    assert status.min_arm_clearance_m >= 0.02


def facing_wall(x: float, z: float) -> np.ndarray:
    """Detector pose at (x, 0, z) in base_link with its axis along +x (into the wall)."""
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose[:3, 3] = (x, 0.0, z)
    return pose


def test_the_wall_next_to_the_detector_stays_in_the_collision_world() -> None:
    """Standing 2.5 cm from a seen wall, a plan that pushes the probe 1 cm into it is refused
    (the voxels next to the arm are not the arm's: dropping them let each plan from near a
    wall move the detector into the hole the last one left)."""
    sim = room([])
    planner = ArmPlanner(seed=6)
    station = SE2(6.0 - 0.82, 2.5, 0.0)  # base centre 0.82 m from the east wall's face
    look(sim, planner, station)
    tip = 0.035  # the probe reaches this far beyond the detector frame
    near = planner.plan(goal_pose=facing_wall(0.82 - tip - 0.025, 1.0), start=planner.arm.home)
    sim.safety.reset()
    replay(sim, planner, near.trajectory)
    assert not sim.protective_stop and sim.safety_status().min_arm_clearance_m >= 0.02
    planner.refresh_world(station, near.goal_q)
    with pytest.raises(ArmPlannerError):
        planner.plan(goal_pose=facing_wall(0.82 - tip + 0.01, 1.0), start=near.goal_q)


def test_two_cameras_taking_turns_keep_their_keyframes_and_the_memory() -> None:
    """Clouds of the two cameras alternate: each replaces its own camera's keyframe, so a
    long stay at one station evicts nothing seen from the earlier one; once a view has
    settled, its repeats are skipped (no relabelling while the arm plans)."""
    sim = room([BOX])
    planner = ArmPlanner(seed=7)
    look(sim, planner, STATION_A)
    for _ in range(40):  # 20 s of clouds at 2 Hz per camera, more than max_keyframes
        sim.advance(0.5)
        look(sim, planner, STATION_B)
    stats = planner.world.stats
    assert stats.keyframes == 4 and stats.dropped_keyframes == 0
    # Skipped: every repeat after the view settled, but one per same_view_period_s.
    refreshes = int(40 * 0.5 // planner.world.config.same_view_period_s)
    assert stats.unchanged_clouds >= 2 * (40 - planner.world.settle_clouds - refreshes)
    top = np.array([[3.7, 2.7, 0.68], [3.65, 2.65, 0.68]])
    assert np.all(planner.world.labels(top) == 1)


def test_an_object_that_arrives_in_a_settled_view_is_integrated() -> None:
    empty, boxed = room([]), room([BOX])
    planner = ArmPlanner(seed=8)
    for _ in range(planner.world.settle_clouds + 2):
        look(empty, planner, STATION_A, (FRONT,))
    top = np.array([[3.7, 2.7, 0.68]])
    assert planner.world.labels(top)[0] == 0  # seen free through where the box will be
    skipped = planner.world.stats.unchanged_clouds
    assert skipped >= 1
    for _ in range(planner.world.settle_clouds):
        look(boxed, planner, STATION_A, (FRONT,))
    assert planner.world.labels(top)[0] == 1


def test_the_stow_is_never_blocked_by_the_unseen_space_it_hides() -> None:
    """Nothing seen yet (every cell unknown, as after a rebuild forgot the arm's body marks)
    and the arm out: the stow is still a valid goal, the rest of the unseen space is not."""
    reach = down_at(0.75, 0.0, 0.8)
    for stowed_arm_is_robot in (True, False):
        planner = ArmPlanner(ArmPlannerConfig(stowed_arm_is_robot=stowed_arm_is_robot), seed=5)
        out = planner.solve_ik(reach, seed=planner.arm.home)[0].q if stowed_arm_is_robot else None
        planner.refresh_world(STATION_A, planner.arm.home, clear_body=False)
        assert planner.world.stats.last_cells_unknown > 10_000
        assert planner.collision.is_valid(planner.arm.home) == stowed_arm_is_robot
        if out is not None:
            assert not planner.collision.is_valid(out)  # the unseen space ahead is refused


def test_a_station_revisited_after_the_odometry_drifted_keeps_its_wall() -> None:
    """The soak's third mission: back at a station after two tours, the odometry 10 cm
    behind the truth (two tours of wall 1 drift 4-10 cm in the sim's odometry model). The
    first visit's keyframes, left at their old ``odom`` poses, put the wall 10 cm behind its
    face, their rays had cleared the face, and the one cloud of the arrival did not
    re-occupy it: a goal 1 cm into the wall was accepted (and in CI a transit drove the
    probe into it). Placed at their ``map`` poses (the localisation's ``map → odom``
    measures the drift), the face is a wall again."""
    sim = room([])
    planner = ArmPlanner(seed=6)
    station = SE2(6.0 - 0.82, 2.5, 0.0)  # true pose; odom = map at the first visit
    home = planner.arm.home

    def look_from(odom_pose: SE2, times: int) -> None:
        sim.teleport_base(station.x, station.y, station.yaw)
        sim.set_arm_configuration(home)
        for _ in range(times):
            sim.advance(0.5)
            for mount in DEPTH_SENSORS:
                cloud = sim.points(mount)
                xyz = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
                planner.add_cloud(xyz, mount.transform(), odom_pose, sim.time, home)

    planner.set_map_from_odom(SE2(0.0, 0.0, 0.0))
    look_from(station, planner.world.settle_clouds)
    drifted = station * SE2(-0.10, 0.0, 0.0)  # the base's odom pose on its return
    planner.set_map_from_odom(station * drifted.inverse())  # what the localisation says
    look_from(drifted, 1)
    planner.refresh_world(drifted, home)
    tip = 0.035  # the probe reaches this far beyond the detector frame
    with pytest.raises(ArmPlannerError):  # the probe 1 cm into the true wall
        planner.plan(goal_pose=facing_wall(0.82 - tip + 0.01, 1.0), start=home)
    result = planner.plan(goal_pose=facing_wall(0.82 - 0.12, 1.0), start=home)  # standoff
    sim.safety.reset()
    replay(sim, planner, result.trajectory)
    assert not sim.protective_stop and sim.safety_status().min_arm_clearance_m >= 0.02
