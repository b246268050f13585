"""The navigator drives a kinematic base to goals in default_room, reports clear errors
and stops when the pose goes stale."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import wrap_angle
from amber.services.base_planner.errors import InObstacle, OffMap, Unreachable
from amber.services.base_planner.grid import OCCUPIED, load_map_yaml
from amber.services.base_planner.navigator import Navigator

ROOT = Path(__file__).resolve().parents[4]


@pytest.fixture(scope="module")
def navigator() -> Navigator:
    return Navigator(load_map_yaml(ROOT / "maps" / "default_room.yaml"))


def drive(nav: Navigator, pose: list[float], limit_s: float = 90.0) -> tuple[str, list[float]]:
    """Kinematic unicycle with the base's acceleration limits at 20 Hz of sim time."""
    v = w = 0.0
    now = 0.0
    dt = 0.05
    while now < limit_s:
        out = nav.step(now, (pose[0], pose[1], pose[2]), now)
        if out.state in ("succeeded", "aborted"):
            return out.state, pose
        for _ in range(10):
            h = dt / 10
            v += float(np.clip(out.linear - v, -0.8 * h, 0.8 * h))
            w += float(np.clip(out.angular - w, -2.0 * h, 2.0 * h))
            pose[0] += v * math.cos(pose[2]) * h
            pose[1] += v * math.sin(pose[2]) * h
            pose[2] = wrap_angle(pose[2] + w * h)
        now += dt
    return "timeout", pose


def test_navigates_around_an_obstacle_and_parks(navigator: Navigator) -> None:
    # from the west side of the box at (1.5, 3.5) to the east, facing north
    start = [0.9, 2.3, 0.0]
    goal = (2.6, 4.0, math.pi / 2)
    path = navigator.start(goal, 0.03, math.radians(1.0), tuple(start), 0.0)
    # the straight line passes the box at (1.5, 3.5); the plan keeps the robot's
    # inscribed radius off its faces (half-diagonal 0.35 m)
    assert np.min(np.hypot(path.poses[:, 0] - 1.5, path.poses[:, 1] - 3.5)) > 0.25 + 0.325
    state, pose = drive(navigator, start)
    assert state == "succeeded"
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.03
    assert abs(wrap_angle(pose[2] - goal[2])) < math.radians(1.0)
    assert navigator.approach is not None and navigator.approach.reversals <= 1


def test_planning_errors(navigator: Navigator) -> None:
    here = (3.0, 2.5, 0.0)
    with pytest.raises(OffMap):
        navigator.plan(here, (20.0, 2.0, 0.0))
    with pytest.raises(InObstacle):
        navigator.plan(here, (4.2, 1.2, 0.0))  # inside the cylinder
    with pytest.raises(InObstacle):
        navigator.plan(here, (0.2, 2.5, 0.0))  # footprint through the west wall


def test_unreachable_goal_is_refused() -> None:
    grid = load_map_yaml(ROOT / "maps" / "default_room.yaml")
    col, _ = (int((3.0 - grid.origin_x) / grid.resolution), 0)
    grid.data[:, col : col + 3] = OCCUPIED  # wall the room in two
    nav = Navigator(grid)
    with pytest.raises(Unreachable) as error:
        nav.plan((1.5, 1.5, 0.0), (4.8, 2.5, 0.0))
    assert error.value.code == "goal_unreachable"


def test_stale_pose_stops_then_aborts(navigator: Navigator) -> None:
    navigator.start((4.5, 3.0, 0.0), 0.03, 0.02, (2.0, 2.0, 0.0), 0.0)
    out = navigator.step(0.1, (2.0, 2.0, 0.0), 0.1)
    assert out.state == "follow"
    stale = 0.1 + navigator.config.pose_timeout + 0.05
    out = navigator.step(stale, (2.0, 2.0, 0.0), 0.1)  # pose just past the timeout
    assert out.state == "waiting_for_pose" and (out.linear, out.angular) == (0.0, 0.0)
    out = navigator.step(0.1 + navigator.config.pose_abort + 0.1, (2.0, 2.0, 0.0), 0.1)
    assert out.state == "aborted" and out.error is not None
    assert out.error.code == "localization_stale"
    assert (out.linear, out.angular) == (0.0, 0.0)


@pytest.mark.parametrize(
    ("start", "goal"),
    [
        # from a corner station where the base cannot turn in place, to the far wall
        ((0.548, 0.842, -1.56), (0.84, 4.34, -math.pi)),
        # into a corner station: entered along arcs from a staging pose
        ((3.0, 2.5, 0.0), (5.54, 4.16, math.pi / 2)),
        # out of a corner station to the next station 0.4 m along the wall: the base
        # leaves along arcs first (the first turn toward the path is blocked there)
        ((5.54, 4.16, math.pi / 2), (5.14, 4.16, math.pi / 2)),
        # a 14 cm hop along a wall (the final approach once dithered here forever)
        ((2.46, 4.16, math.pi / 2), (2.32, 4.16, math.pi / 2)),
        # a 0.7 m hop along a wall (a lead-in behind the goal once made a hairpin)
        ((4.75, 4.16, math.pi / 2), (4.05, 4.16, math.pi / 2)),
    ],
)
def test_tight_station_moves_succeed(
    navigator: Navigator, start: tuple[float, float, float], goal: tuple[float, float, float]
) -> None:
    navigator.start(goal, 0.03, math.radians(1.0), start, 0.0)
    state, pose = drive(navigator, list(start), limit_s=120.0)
    assert state == "succeeded"
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.03
    assert abs(wrap_angle(pose[2] - goal[2])) < math.radians(1.0)


def test_tours_every_station_of_a_whole_room_mission(navigator: Navigator) -> None:
    """The stations the scan mission plans for default_room (corners included), in order,
    each reached at its pose or one of its alternatives, as the mission would."""
    from amber.common.geometry import SE2
    from amber.common.messages.mission import MissionSpec
    from amber.common.world import load_world
    from amber.services.scan_mission.stations import GridMap as MissionGrid
    from amber.services.scan_mission.stations import plan_room

    world = load_world(ROOT / "worlds" / "default_room.toml")
    grid = navigator.grid
    plan = plan_room(
        MissionGrid(
            np.asarray(grid.data, dtype=np.int8),
            grid.resolution,
            SE2(grid.origin_x, grid.origin_y, 0.0),
        ),
        MissionSpec(walls="all"),
        SE2(*world.start),
    )
    pose = list(world.start)
    failed = []
    for station in plan.stations:
        for candidate in [station.pose, *station.alternatives]:
            goal = (candidate.x, candidate.y, candidate.yaw)
            navigator.start(goal, 0.03, math.radians(1.0), (pose[0], pose[1], pose[2]), 0.0)
            state, pose = drive(navigator, pose, limit_s=120.0)
            if state == "succeeded":
                break
        else:
            failed.append(station.index)
    # A whole room: the sweep band's wider sections need fewer stations than the old three rows.
    assert len(plan.stations) > 30
    assert failed == []


class _CountingPlanner:
    """A global planner plugin that wraps A* and records the navigator's calls."""

    def __init__(self) -> None:
        from amber.services.base_planner.astar import AStarPlanner

        self.inner = AStarPlanner()
        self.calls: list[str] = []

    def prepare(self, costmap):  # type: ignore[no-untyped-def]
        self.calls.append("prepare")
        self.inner.prepare(costmap)

    def check_endpoints(self, costmap, start, goal):  # type: ignore[no-untyped-def]
        self.calls.append("check_endpoints")
        self.inner.check_endpoints(costmap, start, goal)

    def plan(self, costmap, start, goal):  # type: ignore[no-untyped-def]
        self.calls.append("plan")
        return self.inner.plan(costmap, start, goal)


def test_any_global_planner_plugin_gets_the_same_calls_as_astar() -> None:
    from amber.services.base_planner.navigator import GLOBAL_PLANNERS, NavigatorConfig

    planner = _CountingPlanner()
    nav = Navigator(load_map_yaml(ROOT / "maps" / "default_room.yaml"), planner=planner)
    nav.plan((1.0, 1.0, 0.0), (4.5, 3.5, 0.0))
    assert planner.calls == ["prepare", "check_endpoints", "plan"]
    assert GLOBAL_PLANNERS.names()[0] == NavigatorConfig().global_planner
