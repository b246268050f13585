"""Short moves between stations the base cannot turn at, beside an obstacle whose face
the lidar sees nearer than the static map has it (l_room's box: its east face is missing
from the explored map and the range noise marks the cell in front of it)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from amber.common.robot import MOUNTS
from amber.services.base_planner.costmap import LocalCostmap, LocalCostmapConfig
from amber.services.base_planner.grid import load_map_yaml
from amber.services.base_planner.navigator import Navigator

from .test_navigator import drive

ROOT = Path(__file__).resolve().parents[4]


def _see(nav: Navigator, pose: tuple[float, float, float], points: np.ndarray) -> None:
    """Feed the local costmap one scan whose returns are ``points`` (N, 2), map."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    lx = pose[0] + c * MOUNTS.lidar_xyz[0] - s * MOUNTS.lidar_xyz[1]
    ly = pose[1] + s * MOUNTS.lidar_xyz[0] + c * MOUNTS.lidar_xyz[1]
    d = points - np.array([lx, ly])
    nav.local.move_to(pose[0], pose[1])
    nav.local.update((lx, ly), 0.0, np.arctan2(d[:, 1], d[:, 0]), np.hypot(d[:, 0], d[:, 1]), 30.0)
    nav._local_costmap = None


def test_a_short_back_up_beside_an_obstacle_is_driven_straight() -> None:
    nav = Navigator(load_map_yaml(ROOT / "maps" / "l_room.yaml"))
    start = (6.257, 0.726, -math.pi / 2)  # beside the box (x 5.2-5.8, y 0.35-0.85)
    goal = (6.25, 0.89, -math.pi / 2)  # the next station, 16 cm back along the wall
    # the box's east face (x = 5.80) as lidar returns 3 cm in front of it (3 σ of a
    # UTM-30LX's range noise); the static map has no such face
    face = np.column_stack([np.full(11, 5.83), np.linspace(0.36, 0.84, 11)])
    _see(nav, start, face)
    assert nav.local_costmap(start).distance_at(np.array([[5.85, 0.5]]))[0] == 0.0
    nav.start(goal, 0.03, math.radians(2.0), start, 0.0)
    # no arcs around the box: the final approach backs straight up to the goal
    assert nav.state == "approach" and nav.target == goal
    state, pose = drive(nav, list(start), limit_s=60.0)
    assert state == "succeeded"
    assert math.hypot(pose[0] - goal[0], pose[1] - goal[1]) < 0.03
    assert nav.recoveries == 0


def test_a_long_move_still_plans_a_path() -> None:
    nav = Navigator(load_map_yaml(ROOT / "maps" / "l_room.yaml"))
    nav.start((4.7, 0.89, -math.pi / 2), 0.03, 0.03, (6.25, 0.89, -math.pi / 2), 0.0)
    assert nav.state != "approach"


def test_returns_off_a_mapped_face_mark_nothing_but_new_obstacles_do() -> None:
    nav = Navigator(load_map_yaml(ROOT / "maps" / "l_room.yaml"))
    pose = (6.25, 1.5, 0.0)  # facing the east wall (inner face x = 7.0)
    before = nav.local_costmap(pose).distance_at(np.array([[6.95, 1.5]]))[0]
    # a return 3 cm in front of the wall (range noise) and an object 0.5 m in front
    _see(nav, pose, np.array([[6.97, 1.5], [6.5, 1.0]]))
    local = nav.local_costmap(pose)
    assert local.distance_at(np.array([[6.95, 1.5]]))[0] == before > 0.0
    assert local.distance_at(np.array([[6.5, 1.0]]))[0] == 0.0
    # with the snap off, the same noisy return marks the cell in front of the face
    plain = LocalCostmap(LocalCostmapConfig(static_snap_cells=0), nav.costmap)
    plain.move_to(pose[0], pose[1])
    plain.update((6.65, 1.5), 0.0, np.array([0.0]), np.array([0.32]), 30.0)
    marked = plain.costmap(nav.config.inflation)
    assert marked.distance_at(np.array([[6.95, 1.5]]))[0] == 0.0
