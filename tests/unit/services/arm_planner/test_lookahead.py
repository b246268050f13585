"""Planning ahead: which goal follows a move, the cache that answers it only in the world
it was checked in, and the start moved onto the measured joints within the limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2, matrix_to_pose
from amber.common.messages.arm_planner import MoveGoal, PlanRequest
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.lookahead import (
    LookaheadConfig,
    PlanCache,
    Prepared,
    bridge_start,
    goal_key,
    lead_s,
    successors,
)
from amber.services.arm_planner.occupancy_world import OccupancyWorld
from amber.services.arm_planner.timing import limit_ratio


def facing_wall(x: float, y: float, z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose[:3, 3] = (x, y, z)
    return pose


ROW = [matrix_to_pose(facing_wall(0.75, y, 1.0)) for y in np.linspace(0.15, -0.15, 7)]
SWEEP = {
    "goal_pose": ROW[-1],
    "via_poses": ROW[:-1],
    "planner": "cartesian",
    "mode": "5dof",
    "tool_speed": 0.2,
    "allow_partial": True,
}


def test_a_goal_and_its_announcement_have_one_key_and_hints_do_not_change_it() -> None:
    announced = PlanRequest(**SWEEP)  # type: ignore[arg-type]
    sent = MoveGoal(**SWEEP, position_tolerance=0.02, then=[announced], resumable=[True] * 7)  # type: ignore[arg-type]
    assert goal_key(sent) == goal_key(announced)
    other = dict(SWEEP, via_poses=ROW[1:-1])
    assert goal_key(MoveGoal(**other)) != goal_key(sent)  # type: ignore[arg-type]
    assert goal_key(MoveGoal(**dict(SWEEP, tool_speed=0.25))) != goal_key(sent)  # type: ignore[arg-type]


def test_a_completed_move_is_followed_by_its_then_and_a_cut_sweep_by_the_transit_on() -> None:
    stow = PlanRequest(goal_joints=[0.0, -2.0, 2.0, -0.5, 1.57, 0.0], planner="rrt_connect")
    sweep = MoveGoal(**SWEEP, then=[stow], resumable=[True, False, False, True, True, True, True])  # type: ignore[arg-type]
    assert successors(sweep, cut=False, reached=7, resumable=sweep.resumable) == [stow]
    # Cut after 1 of 7 poses: poses 1 and 2 are not resumable (inside a U-turn), so the
    # caller goes on at pose 3 by RRT-Connect: the goal it will send for that.
    (transit,) = successors(sweep, cut=True, reached=1, resumable=sweep.resumable)
    expected = MoveGoal(frame_id="base_link", goal_pose=ROW[3], planner="rrt_connect", mode="5dof")
    assert goal_key(transit) == goal_key(expected)
    # No flags: every pose resumes; none left resumable: nothing to plan.
    (first,) = successors(sweep, cut=True, reached=1, resumable=[])
    assert first.goal_pose == ROW[1]  # type: ignore[attr-defined]
    assert successors(sweep, cut=True, reached=1, resumable=[True, False] + [False] * 5) == []


def _world() -> tuple[int, tuple[float, ...]]:
    return 3, (1.0, 2.0, 0.5)


def _prepared(key_goal: MoveGoal, start: np.ndarray) -> Prepared:
    return Prepared(goal_key(key_goal), start, _world(), object())


def test_the_cache_answers_only_the_same_goal_from_the_same_start() -> None:
    cache = PlanCache(LookaheadConfig())
    goal = MoveGoal(**SWEEP)  # type: ignore[arg-type]
    start = np.full(6, 0.3)
    near = start + 0.008  # within the 0.01 rad arrival tolerance
    cache.add(_prepared(goal, start))
    assert cache.take(MoveGoal(**dict(SWEEP, tool_speed=0.3)), near) is None  # type: ignore[arg-type]
    assert "none of 1" in cache.last_miss
    assert cache.take(goal, start + 0.02) is None
    assert "from the planned start" in cache.last_miss
    hit = cache.take(goal, near)
    assert hit is not None and cache.last_miss == ""
    assert cache.take(goal, near) is None  # taken: a plan answers one request


def test_a_plan_is_used_unchecked_only_in_the_world_it_was_checked_in() -> None:
    cache = PlanCache(LookaheadConfig(base_shift_m=0.001, base_turn_rad=0.001))
    planned = _world()
    assert cache.same_world(planned, (3, (1.0004, 2.0, 0.5002)))  # odometry settling
    assert not cache.same_world(planned, (4, (1.0, 2.0, 0.5)))  # a cloud added obstacles
    assert not cache.same_world(planned, (3, (1.002, 2.0, 0.5)))  # the base moved 2 mm
    assert not cache.same_world(planned, (3, (1.0, 2.0, 0.503)))  # ... or turned 3 mrad
    assert cache.same_world((3, (0.0, 0.0, np.pi - 1e-4)), (3, (0.0, 0.0, -np.pi + 1e-4)))


def test_freeing_unknown_voxels_keeps_the_obstacle_version_a_cloud_bumps_it() -> None:
    world = OccupancyWorld()
    before = world.obstacle_version
    freed = world.mark_unknown_free(np.array([[0.5, 0.0, 1.0], [0.5, 0.1, 1.0]]))
    assert freed > 0 and world.obstacle_version == before
    wall = np.array([[1.0, y, z] for y in np.linspace(-0.5, 0.5, 20) for z in (0.5, 1.0)])
    world.add_cloud(wall, np.array([0.0, 0.0, 1.0]), SE2(0.0, 0.0, 0.0), 1.0)
    assert world.obstacle_version == before + 1


@settings(max_examples=40, deadline=None)
@given(offset=st.lists(st.floats(-0.01, 0.01), min_size=6, max_size=6))
def test_a_bridge_takes_the_arm_from_where_it_stands_onto_the_plan_within_the_limits(
    offset: list[float],
) -> None:
    from amber.services.arm_planner.timing import TimeOptimalParameterization

    velocity, acceleration = np.full(6, np.pi), np.full(6, 4.0)
    timing = TimeOptimalParameterization(velocity, acceleration, dt=0.02)
    planned = timing.parameterize(np.array([np.zeros(6), np.full(6, 0.5), np.full(6, 0.9)]))
    start = planned.positions[0] + np.array(offset)
    bridged, n = bridge_start(planned, start, 0.02, velocity, acceleration)
    assert np.allclose(bridged.positions[0], start)
    assert np.allclose(bridged.velocities[0], 0.0)  # from rest
    assert bridged.duration - planned.duration <= 0.14 + 1e-9  # ≤ 0.01 rad at 4 rad/s²
    assert np.allclose(bridged.positions[n:], planned.positions)  # then the plan, unchanged
    assert np.allclose(bridged.times[n:] - bridged.times[n], planned.times)
    assert np.all(np.diff(bridged.times) > 0)
    assert limit_ratio(bridged, velocity, acceleration) <= 1.0 + 1e-9
    # The bridge stays on the straight joint line between the two starts.
    along = (bridged.positions[: n + 1] - start) @ (planned.positions[0] - start)
    assert np.all(np.diff(along) >= -1e-12)


def test_the_lead_covers_the_work_at_the_sims_speed_within_bounds() -> None:
    cfg = LookaheadConfig(min_lead_s=0.3, max_lead_s=4.0, lead_margin=1.5)
    assert lead_s(cfg, 0.2, 5.0) == pytest.approx(1.5)  # 0.2 wall s at 5x = 1 sim s, x1.5
    assert lead_s(cfg, 0.0, 5.0) == pytest.approx(0.3)
    assert lead_s(cfg, 2.0, 10.0) == pytest.approx(4.0)
    assert lead_s(cfg, 0.2, float("nan")) == pytest.approx(0.3)


def test_a_sweep_planned_from_the_transits_end_serves_the_arm_where_it_arrived(
    planner: ArmPlanner,
) -> None:
    # The transit's planned end, then the arm arrives 6 mrad off it (within tolerance).
    transit = planner.plan(goal_pose=facing_wall(0.75, 0.15, 1.0), planner="rrt_connect")
    end = transit.trajectory.positions[-1]
    poses = [facing_wall(0.75, y, 1.0) for y in np.linspace(0.1, -0.15, 6)]
    ahead = planner.plan(
        start=end, goal_pose=poses[-1], via_poses=poses[:-1], planner="cartesian", tool_speed=0.2
    )
    arrived = end + np.array([0.006, -0.004, 0.003, 0.0, -0.006, 0.002])
    blended, _ = bridge_start(
        ahead.trajectory, arrived, 0.02, planner.arm.velocity_limit, planner.arm.acceleration_limit
    )
    assert np.allclose(blended.positions[0], arrived)
    assert (
        limit_ratio(blended, planner.arm.velocity_limit, planner.arm.acceleration_limit)
        <= 1.0 + 1e-9
    )
    assert planner.collision.first_invalid(blended.positions, 0.01) is None
    # The detector runs along the same row as a sweep planned from where the arm arrived.
    fresh = planner.plan(
        start=arrived,
        goal_pose=poses[-1],
        via_poses=poses[:-1],
        planner="cartesian",
        tool_speed=0.2,
    )
    a = planner.arm.frame_pose(blended.positions[-1])[:3, 3]
    b = planner.arm.frame_pose(fresh.trajectory.positions[-1])[:3, 3]
    assert np.linalg.norm(a - b) < 0.002
    assert blended.duration == pytest.approx(fresh.trajectory.duration, rel=0.05, abs=0.15)
