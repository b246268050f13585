"""The occupancy octree: rays clear, hits stay, re-anchoring and the keyframe bound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2
from amber.services.arm_planner.occupancy_world import OccupancyConfig, OccupancyWorld

ORIGIN = np.array([0.0, 0.0, 1.0])


def wall(x: float, y0: float = -0.5, y1: float = 0.5) -> np.ndarray:
    """A patch of wall points at ``x`` (base_link), 2 cm grid, 0.6–1.4 m high."""
    ys, zs = np.meshgrid(np.arange(y0, y1, 0.02), np.arange(0.6, 1.4, 0.02))
    return np.stack([np.full(ys.size, x), ys.ravel(), zs.ravel()], axis=1)


def test_hits_are_occupied_the_rays_free_and_the_rest_unknown() -> None:
    world = OccupancyWorld()
    world.add_cloud(wall(1.5), ORIGIN, SE2(0.0, 0.0, 0.0), 0.0)
    labels = world.labels(
        np.array([[1.5, 0.0, 1.0], [0.8, 0.0, 1.0], [1.5, 2.0, 1.0], [2.5, 0, 1]])
    )
    assert labels.tolist() == [1, 0, -1, -1]  # behind the wall is unseen


def test_an_object_that_left_is_cleared_by_later_rays() -> None:
    world = OccupancyWorld()
    box = wall(1.0, -0.1, 0.1)
    world.add_cloud(box, ORIGIN, SE2(0.0, 0.0, 0.0), 0.0)
    assert world.labels(np.array([[1.0, 0.0, 1.0]]))[0] == 1
    for k in range(4):  # the wall behind it, seen through where the box was
        world.add_cloud(wall(2.0), ORIGIN, SE2(0.0, 0.0, 0.0), 1.0 + k)
    assert world.labels(np.array([[1.0, 0.0, 1.0]]))[0] == 0


def test_a_localisation_correction_re_anchors_what_was_seen_without_a_rebuild() -> None:
    world = OccupancyWorld()
    world.add_cloud(wall(1.5), ORIGIN, SE2(0.0, 0.0, 0.0), 0.0)
    version = world.version
    # The localisation now says odom is 0.2 m further along map x: the wall moves with it.
    world.set_map_from_odom(SE2(0.2, 0.0, 0.0))
    labels = world.labels(np.array([[1.7, 0.0, 1.0], [1.5, 0.0, 1.0]]))
    assert labels.tolist() == [1, 0]
    # Nothing was re-inserted: the octree (in odom) and its version, which keys the
    # planning region's cached labels, are unchanged.
    assert world.stats.rebuilds == 0
    assert world.version == version
    assert world.labels_odom(np.array([[1.5, 0.0, 1.0]])).tolist() == [1]


@settings(max_examples=20, deadline=None)
@given(
    pose=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.1, 3.1)),
    correction=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-0.5, 0.5)),
)
def test_map_queries_see_the_odom_octree_where_map_from_odom_puts_it(
    pose: tuple[float, float, float], correction: tuple[float, float, float]
) -> None:
    world = OccupancyWorld()
    world.add_cloud(wall(1.5), ORIGIN, SE2(*pose), 0.0)
    res = world.config.resolution
    # Voxel centres in odom around the wall's middle (not on voxel faces), and the same
    # points in map for this correction. Whole-voxel steps from the hit's voxel: adding
    # metric offsets before flooring skips a voxel when the hit lies on a face (x = 1.4
    # at 0.04 m voxels rounds to 35.0, 1.36 to 33.99…).
    hit = SE2(*pose).apply(np.array([[1.5, 0.0]]))[0]
    steps = np.stack(np.meshgrid(*(np.arange(-6, 7),) * 2, [0], indexing="ij"), axis=-1).reshape(
        -1, 3
    )
    odom = (np.floor(np.array([hit[0], hit[1], 1.0]) / res) + steps + 0.5) * res
    map_from_odom = SE2(*correction)
    world.set_map_from_odom(map_from_odom)
    in_map = np.column_stack([map_from_odom.apply(odom[:, :2]), odom[:, 2]])
    labels = world.labels_odom(odom)
    assert np.array_equal(world.labels(in_map), labels)
    assert {0, 1} <= set(labels.tolist())  # the wall and the free space before it


def test_keyframes_are_bounded_and_a_still_view_replaces_its_keyframe() -> None:
    world = OccupancyWorld(OccupancyConfig(max_keyframes=3, drop_batch=2))
    for k in range(3):
        world.add_cloud(wall(1.5), ORIGIN, SE2(0.0, 0.0, 0.0), float(k))
    assert len(world.keyframes) == 1
    for k in range(6):
        world.add_cloud(wall(1.5), ORIGIN, SE2(0.5 * (k + 1), 0.0, 0.0), 10.0 + k)
    assert len(world.keyframes) == 3
    assert world.stats.dropped_keyframes == 4
    # What only the dropped keyframes saw is forgotten (bounded memory).
    assert world.labels(np.array([[1.5, 0.0, 1.0]]))[0] == -1


def test_dropped_keyframes_are_forgotten_in_batches_not_one_rebuild_each() -> None:
    world = OccupancyWorld(OccupancyConfig(max_keyframes=2, drop_batch=3))
    # Each view 2 m further along y: its own patch of wall, no ray through another's.
    for k in range(7):  # 5 drops: one rebuild (at the third), two dropped since
        world.add_cloud(wall(1.5), ORIGIN, SE2(0.0, 2.0 * k, 0.0), float(k))
    assert (world.stats.dropped_keyframes, world.stats.rebuilds) == (5, 1)
    # The rebuild forgot the first views' walls; views 3 and 4, dropped since, are still in
    # the octree until the next rebuild.
    assert world.labels(np.array([[1.5, 0.0, 1.0], [1.5, 6.0, 1.0]])).tolist() == [-1, 1]
    world.add_cloud(wall(1.5), ORIGIN, SE2(0.0, 14.0, 0.0), 7.0)
    assert world.stats.rebuilds == 2
    assert world.labels(np.array([[1.5, 6.0, 1.0], [1.5, 14.0, 1.0]])).tolist() == [-1, 1]


def test_a_rebuild_labels_every_voxel_as_the_incremental_insertion_did() -> None:
    world = OccupancyWorld()
    for k in range(4):
        world.add_cloud(wall(1.2 + 0.3 * k), ORIGIN, SE2(0.2 * k, 0.1 * k, 0.2 * k), float(k))
    grid = np.stack(
        np.meshgrid(np.arange(-0.5, 3.0, 0.04), np.arange(-1.0, 1.5, 0.04), [0.62, 1.0, 1.38]),
        axis=-1,
    ).reshape(-1, 3)
    before = world.labels(grid)
    world._rebuild()
    assert np.array_equal(world.labels(grid), before)
    assert {-1, 0, 1} <= set(before.tolist())


@settings(max_examples=15, deadline=None)
@given(
    x=st.floats(-3.0, 3.0),
    y=st.floats(-3.0, 3.0),
    yaw=st.floats(-3.1, 3.1),
)
def test_a_wall_lands_where_the_base_pose_puts_it(x: float, y: float, yaw: float) -> None:
    world = OccupancyWorld()
    pose = SE2(x, y, yaw)
    world.add_cloud(wall(1.5), ORIGIN, pose, 0.0)
    hit = pose.apply(np.array([[1.5, 0.0]]))[0]
    near = pose.apply(np.array([[0.8, 0.0]]))[0]
    labels = world.labels(np.array([[hit[0], hit[1], 1.0], [near[0], near[1], 1.0]]))
    assert labels.tolist() == [1, 0]


@pytest.mark.parametrize("drift", [-0.062, 0.062])
def test_a_wall_seen_before_the_odometry_drifted_stays_where_the_localisation_puts_it(
    drift: float,
) -> None:
    """A station revisited after a drive whose odometry drifted by ``drift`` along the wall
    normal (the soak's third mission): the first visit's keyframes move to where their
    ``map`` poses now lie in ``odom``. Left at their old ``odom`` poses, their wall lay
    behind the true face (its rays had cleared the face to the free clamp, and the one cloud
    of the arrival does not re-occupy it: the probe was planned into the wall) or in front
    of it (a phantom that refused every goal at the standoff)."""
    world = OccupancyWorld()
    world.set_map_from_odom(SE2(0.0, 0.0, 0.0))  # odom = map at the first visit
    for k in range(world.settle_clouds):  # the view settles while the arm works there
        world.add_cloud(wall(1.51), ORIGIN, SE2(0.0, 0.0, 0.0), float(k))
    # Within the tolerance (localisation noise at a standstill): nothing is re-inserted.
    world.set_map_from_odom(SE2(0.004, -0.003, 0.002))
    assert world.stats.rebuilds == 0
    # Back at the same place in map; odometry says the base is `drift` further along x
    # than it is, and the localisation's map → odom says so.
    world.set_map_from_odom(SE2(-drift, 0.0, 0.0))
    odom_pose = SE2(drift, 0.0, 0.0)
    world.add_cloud(wall(1.51), ORIGIN, odom_pose, 100.0)  # the first cloud on arrival
    res = world.config.resolution
    face = int(np.floor((drift + 1.51) / res))  # the true face's voxel (odom x)
    xs = (np.arange(int(np.floor((drift + 0.5) / res)), face + 1) + 0.5) * res
    cells = np.column_stack([xs, np.full(len(xs), 0.5 * res), np.full(len(xs), 1.0 + 0.5 * res)])
    labels = world.labels_odom(cells)
    assert labels[-1] == 1  # the true face is a wall
    assert np.all(labels[:-1] == 0)  # and the space in front of it is free
    assert world.stats.reanchored_keyframes == 1
    # In map the wall stayed where it was seen.
    assert world.labels(np.array([[1.51, 0.5 * res, 1.0 + 0.5 * res]])).tolist() == [1]


def test_a_localisation_yaw_jitter_about_the_robot_rebuilds_nothing() -> None:
    """At a standstill the localisation's yaw jitters by a few mrad about the robot: a
    keyframe taken 7 m away moves by a centimetre at its own pose but not at all where the
    arm plans, so measured at the base nothing is re-inserted (every plan of a station's
    follow-ups rebuilt the octree when it was measured at the keyframes)."""
    world = OccupancyWorld()
    world.set_map_from_odom(SE2(0.0, 0.0, 0.0))
    world.add_cloud(wall(1.5), ORIGIN, SE2(7.0, 0.0, 0.0), 0.0)  # seen from 7 m away
    base = SE2(0.0, 0.0, 0.0)  # the robot, where the correction turns
    world.set_map_from_odom(SE2(0.0, 0.0, 0.002), base)
    assert world.stats.rebuilds == 0 and world.stats.reanchored_keyframes == 0
    # The same jitter measured at the keyframe's own pose (7 m × 2 mrad = 14 mm) moves it.
    world.set_map_from_odom(SE2(0.0, 0.0, 0.002))
    assert world.stats.reanchored_keyframes == 1
