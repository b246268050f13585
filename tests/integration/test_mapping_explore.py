"""Sim + mapping (SLAM, exploring) + base planner on the live SLAM map, as separate
processes over Zenoh: the robot explores a small room it has never seen, the map is
saved in map_server format, and it matches the room (evaluated here against the world
file, which only the sim and this test read)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, Stack

from amber.common.bus import Latest, call, subscribe
from amber.common.messages.core import OccupancyGrid, PoseWithCovariance
from amber.common.messages.mapping import MappingState, SaveMapReply, SaveMapRequest
from amber.common.occupancy import OccupancyMap, load_map

pytestmark = pytest.mark.integration

WORLD = ROOT / "tests" / "integration" / "data" / "small_room.toml"
START = ("1.6", "1.4", "0.0")


def test_explores_a_small_room_and_saves_its_map(stack: Stack, tmp_path: Path) -> None:
    poses: Latest[PoseWithCovariance] = Latest()
    maps: Latest[OccupancyGrid] = Latest()
    subs = [
        subscribe(stack.session, stack.keys.mapping_pose, PoseWithCovariance, poses),
        subscribe(stack.session, stack.keys.mapping_map, OccupancyGrid, maps),
    ]
    stack.start("sim", "--world", str(WORLD), "--rtf", "3")
    stack.start("mapping", "--initial-pose", *START, "--explore")
    stack.start("base_planner", "--live-map")
    for name in ("sim", "mapping", "base_planner"):
        stack.wait_alive(name)
    deadline = time.monotonic() + 120.0
    state = MappingState()
    while time.monotonic() < deadline:
        state = call(stack.session, stack.keys.mapping_srv_state, None, MappingState)
        if state.exploration in ("done", "failed"):
            break
        time.sleep(0.5)  # polling period of the state query
    assert state.exploration == "done", state
    assert state.goals_reached >= 1  # it drove: the start view alone leaves frontiers
    assert state.keyframes > 5
    assert state.stamp < 300.0

    # the pose is in map with a covariance
    pose = poses.get()
    assert pose is not None and pose.frame_id == "map"
    cov = np.array(pose.pose.covariance).reshape(6, 6)
    assert cov[0, 0] > 0 and cov[1, 1] > 0 and cov[5, 5] > 0
    assert maps.count > 0

    # served map and saved map
    served = OccupancyMap.from_message(
        call(stack.session, stack.keys.mapping_srv_map, None, OccupancyGrid)
    )
    out = tmp_path / "small_room.yaml"
    reply = call(
        stack.session, stack.keys.mapping_srv_save, SaveMapRequest(path=str(out)), SaveMapReply
    )
    assert Path(reply.image_path).is_file() and reply.image_path.endswith(".pgm")
    saved = load_map(out)
    assert saved.resolution == 0.05
    assert abs(saved.width - served.width) <= 1 and abs(saved.height - served.height) <= 1

    # evaluation against the true room: the walls are where they are, the floor is known
    occ = saved.cell_centers(saved.occupied())
    to_wall = np.min(
        np.abs(np.column_stack([occ[:, 0], occ[:, 0] - 4.0, occ[:, 1], occ[:, 1] - 3.0])), axis=1
    )
    box = (np.abs(occ[:, 0] - 3.0) <= 0.3) & (np.abs(occ[:, 1] - 2.2) <= 0.3)
    wall_cells = to_wall[~box]
    assert len(wall_cells) > 200
    assert np.percentile(wall_cells, 95) <= 0.05
    free_area = float(saved.free().sum()) * saved.resolution**2
    true_area = 4.0 * 3.0 - 0.4 * 0.4
    assert 0.9 * true_area <= free_area <= 1.02 * true_area
    # nothing outside the room is free
    free_xy = saved.cell_centers(saved.free())
    outside = (
        (free_xy[:, 0] < -0.05)
        | (free_xy[:, 0] > 4.05)
        | (free_xy[:, 1] < -0.05)
        | (free_xy[:, 1] > 3.05)
    )
    assert not outside.any()
    assert math.isfinite(state.explored_area_m2) and state.explored_area_m2 > 0.9 * true_area
    for sub in subs:
        sub.undeclare()
