"""Drive mode's layout: drivable wall sections from the map, corners and obstacles left to
the sweep stations; the plan round-trips through the store."""

from __future__ import annotations

from functools import partial

import numpy as np

from amber.common.geometry import SE2
from amber.common.messages.mission import MissionSpec
from amber.common.robot import BASE
from amber.services.scan_mission.drive import DriveConfig, plan_passes
from amber.services.scan_mission.stations import footprint_free, plan_room
from amber.services.scan_mission.store import plan_from_json, plan_to_json

from .synthetic import rasterise

RECT = [(0.0, 0.0), (5.0, 0.0), (5.0, 4.0), (0.0, 4.0)]


def _plan(circles: list[tuple[tuple[float, float], float]] | None = None):  # type: ignore[no-untyped-def]
    grid = rasterise(RECT, circles=circles or [])
    spec = MissionSpec(mode="drive", heights=[0.5, 0.9, 1.3])
    plan = plan_room(grid, spec, SE2(2.5, 2.0, 0.0))
    radius = BASE.circumscribed_radius + 0.10
    passes = plan_passes(
        partial(footprint_free, grid),
        lambda pose: bool(grid.clearance_at(np.array([[pose.x, pose.y]]))[0] >= radius),
        plan.walls,
        plan.points,
        spec,
    )
    return grid, spec, plan, passes


def test_every_wall_has_one_section_clear_of_the_corners() -> None:
    grid, spec, plan, passes = _plan()
    assert sorted(p.wall_id for p in passes) == sorted(w.wall_id for w in plan.walls)
    walls = {w.wall_id: w for w in plan.walls}
    for section in passes:
        wall = walls[section.wall_id]
        assert section.u_end - section.u_start >= DriveConfig().min_length
        # the base fits all along and can turn in place at both ends (navigation goals);
        # the corners are left to the stations
        for u in np.arange(section.u_start, section.u_end, 0.05):
            assert footprint_free(grid, section.base_pose(wall, u), DriveConfig().clearance)
        for u in (section.u_start, section.u_end):
            pose = section.base_pose(wall, u)
            assert grid.clearance_at(np.array([[pose.x, pose.y]]))[0] >= BASE.circumscribed_radius
        # the arm ahead of the detector keeps clear of the next wall
        assert section.u_start > 0.5 and section.u_end <= wall.length - 0.3
        # the detector stays at the standoff on the wall's face, facing it
        tool = section.tool_pose(wall, section.u_start, 0.9, spec.standoff)
        assert abs(wall.distance(tool[:3, 3]) - spec.standoff) < 1e-9
        np.testing.assert_allclose(tool[:2, 2], -wall.normal, atol=1e-12)
        # its base heads along the wall with the wall on its right
        base = section.base_pose(wall, section.u_start)
        assert abs(wall.distance(np.array([base.x, base.y])) - section.offset) < 1e-9
        # covered points: every row of the range, nothing outside it
        covered = [p for p in plan.points if p.point_id in section.point_ids]
        assert covered and all(
            section.u_start - 1e-9 <= p.u <= section.u_end + 1e-9 for p in covered
        )
        assert {p.v for p in covered} == {0.5, 0.9, 1.3}


def test_an_obstacle_by_the_wall_splits_or_shortens_its_section() -> None:
    _, _, _, free = _plan()
    _, _, plan, passes = _plan(circles=[((2.5, 0.9), 0.25)])
    south = min(plan.walls, key=lambda w: abs(w.start[1]) + abs(w.end[1]))
    free_south = [p for p in free if p.wall_id == south.wall_id]
    blocked_south = [p for p in passes if p.wall_id == south.wall_id]
    assert len(free_south) == 1
    # the cylinder's span along the wall is driven by nobody
    for section in blocked_south:
        assert not (section.u_start < 2.5 < section.u_end)
    covered = sum(len(p.point_ids) for p in blocked_south)
    assert covered < len(free_south[0].point_ids)


def test_passes_round_trip_through_the_stored_plan() -> None:
    _, _, plan, passes = _plan()
    plan.passes = passes
    back = plan_from_json(plan_to_json(plan))
    assert [p.to_json() for p in back.passes] == [p.to_json() for p in passes]
