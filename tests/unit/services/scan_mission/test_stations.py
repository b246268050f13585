"""Whole-room planning from occupancy maps: walls, stations, overlap, blocked parts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.messages.core import MapMetaData, OccupancyGrid, Pose, Vector3
from amber.common.messages.mission import MissionSpec
from amber.services.scan_mission.errors import PlanningError
from amber.services.scan_mission.scan_points import Wall
from amber.services.scan_mission.stations import (
    GridMap,
    ReachModel,
    extract_walls,
    footprint_free,
    plan_room,
)

from .synthetic import rasterise

RECT = [(0.0, 0.0), (5.0, 0.0), (5.0, 4.0), (0.0, 4.0)]
L_SHAPE = [(0.0, 0.0), (6.0, 0.0), (6.0, 2.5), (3.0, 2.5), (3.0, 5.0), (0.0, 5.0)]


def _rotate(
    points: list[tuple[float, float]], yaw: float, shift: tuple[float, float]
) -> list[tuple[float, float]]:
    pose = SE2(shift[0], shift[1], yaw)
    return [tuple(p) for p in pose.apply(np.array(points))]  # type: ignore[misc]


def _match(walls: list[Wall], outline: list[tuple[float, float]], tol: float) -> None:
    """Every true wall has an extracted wall with both ends within ``tol``, CCW and in order."""
    assert len(walls) == len(outline)
    true = [
        (np.array(outline[i]), np.array(outline[(i + 1) % len(outline)]))
        for i in range(len(outline))
    ]
    first = min(
        range(len(true)), key=lambda i: np.linalg.norm(true[i][0] - np.array(walls[0].start))
    )
    for k, wall in enumerate(walls):
        a, b = true[(first + k) % len(true)]
        assert np.linalg.norm(np.array(wall.start) - a) < tol, (k, wall, a)
        assert np.linalg.norm(np.array(wall.end) - b) < tol, (k, wall, b)


@pytest.mark.parametrize("outline", [RECT, L_SHAPE], ids=["rectangle", "l_shape"])
def test_walls_from_a_rasterised_map(outline: list[tuple[float, float]]) -> None:
    grid = rasterise(
        outline, resolution=0.05, circles=[((1.2, 1.2), 0.25)], boxes=[((1.8, 3.2), (2.3, 3.6))]
    )
    walls = extract_walls(grid, (1.0, 2.0))
    _match(walls, outline, tol=0.03)


#: Two 4 x 3 m rooms joined by a 1.2 m door in a 0.15 m partition (x = 4.0-4.15 m).
TWO_ROOMS = [
    (0.0, 0.0), (4.0, 0.0), (4.0, 0.9), (4.15, 0.9), (4.15, 0.0), (8.15, 0.0),
    (8.15, 3.0), (4.15, 3.0), (4.15, 2.1), (4.0, 2.1), (4.0, 3.0), (0.0, 3.0),
]  # fmt: skip


def test_a_partition_s_faces_stay_straight_beside_a_door_jamb_too_short_to_extract() -> None:
    """The 0.15 m jamb faces are below the extractor's minimum length; joining the
    partition's two faces at a midpoint instead tilted both by 3.3° (two_rooms)."""
    grid = rasterise(TWO_ROOMS, resolution=0.05)
    walls = extract_walls(grid, (1.0, 1.5))
    partition = [w for w in walls if 3.9 < (w.start[0] + w.end[0]) / 2 < 4.25 and w.length > 0.5]
    assert len(partition) == 4
    for wall in partition:
        direction = np.subtract(wall.end, wall.start) / wall.length
        assert math.degrees(math.asin(min(1.0, abs(float(direction[0]))))) < 1.0, wall
        # On the true face (x = 4.0 west of the partition, 4.15 east of it).
        face = 4.0 if min(wall.start[0], wall.end[0]) < 4.075 else 4.15
        assert abs(wall.start[0] - face) < 0.03 and abs(wall.end[0] - face) < 0.03, wall
    # Each jamb became a short wall of its own between the faces.
    jambs = [w for w in walls if 3.9 < (w.start[0] + w.end[0]) / 2 < 4.25 and w.length < 0.3]
    assert len(jambs) == 2


def test_walls_of_a_rotated_room_off_the_grid_axes() -> None:
    outline = _rotate(L_SHAPE, 0.4, (2.0, -1.0))
    grid = rasterise(outline, resolution=0.05)
    walls = extract_walls(grid, tuple(SE2(2.0, -1.0, 0.4).apply(np.array([[1.0, 1.0]]))[0]))  # type: ignore[arg-type]
    # Staircase edges: a cell's half-diagonal is the limit of what a grid can say.
    _match(walls, outline, tol=0.06)


def test_walls_from_an_occupancy_grid_message_built_by_hand() -> None:
    # 3 m × 2 m room at 10 cm, origin (−1, −1): cells inside free, a 2-cell wall ring, unknown beyond.
    res, w, h = 0.1, 36, 26
    cells = np.full((h, w), -1, dtype=np.int8)
    cells[1:25, 1:35] = 100
    cells[3:23, 3:33] = 0
    msg = OccupancyGrid(
        info=MapMetaData(
            resolution=res, width=w, height=h, origin=Pose(position=Vector3(-1.0, -1.0, 0.0))
        ),
        data=cells.tobytes(),
    )
    walls = extract_walls(GridMap.from_message(msg), (0.5, 0.5))
    # Free cells span x −0.7…2.3, y −0.7…1.3; the faces are taken half a cell beyond (the
    # cell holding a lidar hit is the occupied one).
    _match(walls, [(-0.75, -0.75), (2.35, -0.75), (2.35, 1.35), (-0.75, 1.35)], tol=0.02)


def test_no_room_around_the_robot_is_an_error() -> None:
    grid = GridMap(np.full((20, 20), 100, dtype=np.int8), 0.05)
    with pytest.raises(PlanningError):
        extract_walls(grid, (0.5, 0.5))


def _columns(plan, station):  # type: ignore[no-untyped-def]
    return [plan.points[i] for i in station.point_ids]


def test_stations_cover_every_wall_without_gaps() -> None:
    grid = rasterise(RECT)
    spec = MissionSpec(spacing=0.1, heights=[0.5, 0.9, 1.3], standoff=0.08, overlap=0.1)
    plan = plan_room(grid, spec, SE2(2.5, 2.0, 0.0))
    assert not plan.blocked
    assigned = [pid for s in plan.stations for pid in s.point_ids]
    # Every point planned exactly once, in visiting order.
    assert assigned == list(range(len(plan.points)))
    for wall in plan.walls:
        us = sorted({p.u for p in plan.points if p.wall_id == wall.wall_id})
        assert max(np.diff(us)) <= spec.spacing + 1e-9  # section gap ≤ spacing
        u0, u1 = plan.ranges[wall.wall_id]
        assert math.isclose(us[0], u0) and math.isclose(us[-1], u1)
    reach = ReachModel()
    for station in plan.stations:
        assert footprint_free(grid, station.pose, 0.05)
        pts = _columns(plan, station)
        assert all(
            reach.reachable(
                station.pose,
                np.array([p.position for p in pts]),
                np.array([p.into_wall for p in pts]),
            )
        )


def test_next_station_keeps_the_overlap_margin() -> None:
    grid = rasterise(RECT)
    spec = MissionSpec(spacing=0.1, heights=[0.5, 0.9, 1.3], standoff=0.08, overlap=0.15)
    plan = plan_room(grid, spec, SE2(2.5, 2.0, 0.0))
    reach = ReachModel()
    checked = 0
    for prev, station in zip(plan.stations, plan.stations[1:], strict=False):
        first = plan.points[station.point_ids[0]]
        last_prev = plan.points[prev.point_ids[-1]]
        if first.wall_id != last_prev.wall_id or station.pose.distance(prev.pose) < 0.5:
            continue
        # The section continues right after the previous one…
        assert first.u - last_prev.u <= spec.spacing + 1e-9
        # …and the station also reaches `overlap` back along the wall at every height.
        wall = plan.walls[first.wall_id]
        back = first.u - spec.overlap
        xy = wall.point(back) + spec.standoff * wall.normal
        pos = np.array([[xy[0], xy[1], h] for h in spec.heights])
        into = np.tile(-wall.normal, (len(spec.heights), 1))
        assert np.all(reach.reachable(station.pose, pos, into))
        checked += 1
    assert checked >= 5


def test_obstacle_against_a_wall_is_reported_and_skipped() -> None:
    # A 0.8 m wide cabinet 0.2 m from the south wall: the base cannot stand in front of it.
    grid = rasterise(RECT, boxes=[((2.1, 0.2), (2.9, 0.7))])
    spec = MissionSpec(spacing=0.1, heights=[0.6, 1.2], standoff=0.08)
    plan = plan_room(grid, spec, SE2(2.5, 2.0, 0.0))
    assert plan.blocked
    south = [b for b in plan.blocked_parts if b.wall_id == plan.walls[0].wall_id]
    assert len(south) == 1
    part = south[0]
    # The blocked part lies behind the cabinet (x ≈ 2.1–2.9) and is narrower than it plus the reach.
    assert 1.9 <= part.u_start <= 2.6 and 2.4 <= part.u_end <= 3.0
    assert "obstacle" in part.reason or "blocked" in part.reason
    for station in plan.stations:
        assert footprint_free(grid, station.pose, 0.05)
        for alternative in station.alternatives:
            assert footprint_free(grid, alternative, 0.05)
        assert not set(station.point_ids) & set(plan.blocked)


def test_selected_walls_and_goal_start() -> None:
    grid = rasterise(RECT)
    walls = extract_walls(grid, (2.5, 2.0))
    spec = MissionSpec(walls=[1], spacing=0.2, heights=[1.0])
    plan = plan_room(grid, spec, SE2(2.5, 2.0, 0.0), walls=walls)
    assert {p.wall_id for p in plan.points} == {1}
    # Goal: start facing the east wall (x = 5) at y = 2; the first point is there.
    goal_spec = MissionSpec(goal=[4.3, 2.0, 0.0], spacing=0.2, heights=[1.0])
    plan = plan_room(grid, goal_spec, SE2(2.5, 2.0, 0.0), walls=walls)
    first = plan.points[0]
    assert (
        abs(first.position[0] - (5.0 - goal_spec.standoff)) < 0.02
        and 1.9 <= first.position[1] <= 2.25
    )
    assert len(plan.points) == len({(p.wall_id, round(p.u, 6), p.v) for p in plan.points})
    with pytest.raises(PlanningError):
        plan_room(grid, MissionSpec(walls=[9]), SE2(2.5, 2.0, 0.0), walls=walls)
