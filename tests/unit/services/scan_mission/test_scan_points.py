"""Scan-point layout: spacing, corners (convex and reflex), zig-zag, detector orientation."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.services.scan_mission.scan_points import (
    ScanPoint,
    Wall,
    equidistant,
    layout_chain,
    refine_with_lines,
    wall_ranges,
)

SQUARE = [
    Wall(0, (0.0, 0.0), (3.0, 0.0)),
    Wall(1, (3.0, 0.0), (3.0, 2.0)),
    Wall(2, (3.0, 2.0), (0.0, 2.0)),
    Wall(3, (0.0, 2.0), (0.0, 0.0)),
]
# An L: the corner at (2, 1) between walls 2 and 3 is reflex (an inner corner).
L_ROOM = [
    Wall(0, (0.0, 0.0), (4.0, 0.0)),
    Wall(1, (4.0, 0.0), (4.0, 1.0)),
    Wall(2, (4.0, 1.0), (2.0, 1.0)),
    Wall(3, (2.0, 1.0), (2.0, 3.0)),
    Wall(4, (2.0, 3.0), (0.0, 3.0)),
    Wall(5, (0.0, 3.0), (0.0, 0.0)),
]


@settings(max_examples=100, deadline=None)
@given(u0=st.floats(-5, 5), span=st.floats(0.0, 10.0), spacing=st.floats(0.01, 1.0))
def test_equidistant_spacing_never_exceeds_the_configured_one(
    u0: float, span: float, spacing: float
) -> None:
    values = equidistant(u0, u0 + span, spacing)
    assert values[0] == u0 and math.isclose(values[-1], u0 + span, abs_tol=1e-9)
    steps = np.diff(values)
    if len(steps):
        assert steps.max() <= spacing + 1e-9
        assert np.allclose(steps, steps[0])
    if len(values) > 2:
        # No more columns than needed: one fewer would exceed the spacing.
        assert span / (len(values) - 2) > spacing - 1e-9


def test_points_keep_the_standoff_and_face_their_wall() -> None:
    layout = layout_chain(SQUARE, spacing=0.1, heights=[0.5, 1.0], standoff=0.08, closed=True)
    for point in layout.points:
        wall = SQUARE[point.wall_id]
        assert math.isclose(wall.distance(np.array(point.position)), 0.08, abs_tol=1e-9)
        pose = point.tool_pose()
        # Tool +z is horizontal, into the wall, i.e. along the wall's inward normal reversed.
        assert np.allclose(pose[:3, 2], [*(-wall.normal), 0.0])
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3)) and np.isclose(
            np.linalg.det(pose[:3, :3]), 1.0
        )
        # Standing at the detector and moving along +z by the standoff hits the wall face.
        hit = pose[:3, 3] + 0.08 * pose[:3, 2]
        assert abs(wall.distance(hit)) < 1e-9


def test_convex_corner_points_continue_around_and_turn() -> None:
    standoff = 0.08
    layout = layout_chain(SQUARE, spacing=0.1, heights=[0.5], standoff=standoff, closed=True)
    ranges = layout.ranges
    # Each wall is trimmed by the standoff at both (convex) corners.
    for (u0, u1), wall in zip(ranges, SQUARE, strict=True):
        assert math.isclose(u0, standoff) and math.isclose(u1, wall.length - standoff)
    last_on_0 = [p for p in layout.points if p.wall_id == 0][-1]
    first_on_1 = next(p for p in layout.points if p.wall_id == 1)
    # The corner column is the intersection of the two offset lines: standoff from both walls…
    assert np.allclose(last_on_0.position[:2], (3.0 - standoff, standoff))
    assert np.allclose(first_on_1.position[:2], (3.0 - standoff, standoff))
    # …and the detector turns from facing wall 0 (−y) to facing wall 1 (+x).
    assert np.allclose(last_on_0.into_wall, (0.0, -1.0)) and np.allclose(
        first_on_1.into_wall, (1.0, 0.0)
    )


def test_reflex_corner_stops_at_the_wall_ends() -> None:
    ranges = wall_ranges(L_ROOM, 0.08, closed=True)
    # Walls 2 and 3 meet at the reflex corner (2, 1): no trim there.
    assert math.isclose(ranges[2][1], L_ROOM[2].length) and math.isclose(ranges[3][0], 0.0)
    # Their other ends are convex corners: trimmed.
    assert math.isclose(ranges[2][0], 0.08) and math.isclose(ranges[3][1], L_ROOM[3].length - 0.08)
    layout = layout_chain(L_ROOM, spacing=0.2, heights=[1.0], standoff=0.08, closed=True)
    for p in layout.points:
        # Every detector keeps at least the standoff from every wall face (segment distance).
        xy = np.array(p.position[:2])
        for w in L_ROOM:
            u = min(max(w.along(xy), 0.0), w.length)
            assert np.linalg.norm(xy - w.point(u)) >= 0.08 - 1e-9


def test_zigzag_alternates_the_height_order_per_column() -> None:
    layout = layout_chain(
        SQUARE[:1], spacing=0.5, heights=[0.4, 0.8, 1.2], standoff=0.1, closed=False
    )
    columns: dict[int, list[ScanPoint]] = {}
    for p in layout.points:
        columns.setdefault(p.column, []).append(p)
    orders = [[p.v for p in col] for _, col in sorted(columns.items())]
    assert (
        orders[0] == [0.4, 0.8, 1.2]
        and orders[1] == [1.2, 0.8, 0.4]
        and orders[2] == [0.4, 0.8, 1.2]
    )
    # Consecutive points are always neighbours (one spacing or one height step apart).
    pos = np.array([p.position for p in layout.points])
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert steps.max() <= 0.5 + 1e-9


def test_lidar_refinement_corrects_a_yaw_error_in_the_map_wall() -> None:
    wall = SQUARE[0]
    point = layout_chain([wall], spacing=0.1, heights=[1.0], standoff=0.08, closed=False).points[15]
    # The lidar (via a localisation with a 3° yaw error) sees the wall rotated about (1.5, 0).
    yaw = math.radians(3.0)
    c, s = math.cos(yaw), math.sin(yaw)
    seen = Wall(-1, (1.5 - 1.5 * c, -1.5 * s), (1.5 + 1.5 * c, 1.5 * s))
    refined = refine_with_lines(point, wall, [seen], 0.08)
    assert refined.matched
    assert math.isclose(seen.distance(np.array(refined.point.position)), 0.08, abs_tol=1e-9)
    assert np.allclose(refined.point.into_wall, -seen.normal)
    # A line across the room does not match.
    other = Wall(-1, (3.0, 0.0), (3.0, 2.0))
    assert not refine_with_lines(point, wall, [other], 0.08).matched


def test_wall_correction_recovers_a_pose_error_at_a_corner() -> None:
    from amber.common.geometry import SE2
    from amber.services.scan_mission.scan_points import wall_correction

    # The lidar sees the two walls of the corner (3, 0) through a localised pose that is
    # off by `error`: the seen lines are the true walls moved by error⁻¹ about the robot.
    robot = SE2(2.3, 0.7, -0.8)
    error = SE2(0.03, -0.02, np.radians(2.5))
    wrong = robot * error  # what the localisation believes
    seen_in_base = [robot.inverse().apply(np.array([w.start, w.end])) for w in SQUARE[:2]]
    fitted = []
    for pts in seen_in_base:
        a, b = wrong.apply(pts)
        fitted.append(Wall(-1, (a[0], a[1]), (b[0], b[1])))
    found = wall_correction(SQUARE, fitted, np.array([wrong.x, wrong.y]))
    assert found is not None
    d_theta, shift, matched = found
    assert matched == 2
    r = np.array([wrong.x, wrong.y])
    c, s = math.cos(d_theta), math.sin(d_theta)
    corrected = np.array([[c, -s], [s, c]]) @ (r - r) + r + shift
    assert np.allclose(corrected, [robot.x, robot.y], atol=1e-6)
    assert math.isclose(
        math.remainder(wrong.yaw + d_theta - robot.yaw, 2 * math.pi), 0.0, abs_tol=1e-9
    )


def test_wall_correction_ignores_a_short_step_wall_of_the_map() -> None:
    """A 0.15 m step wall in the map (a door jamb the extractor could not fit, its
    direction only as good as its neighbours' ends: here 10° off) must not rotate the
    correction of a pose that is right."""
    from amber.services.scan_mission.scan_points import wall_correction

    face = Wall(0, (0.0, 0.0), (0.0, 1.4))
    jamb = Wall(1, (0.0, 1.4), (-0.148, 1.426))  # 0.15 m, 10° off the true jamb (y = 1.4)
    seen = [Wall(-1, (0.0, 0.1), (0.0, 1.3)), Wall(-1, (-0.01, 1.4), (-0.14, 1.4))]
    robot = np.array([-1.0, 1.0])
    # Short lidar lines admitted, so that only the map wall's length decides.
    found = wall_correction([face, jamb], seen, robot, min_line_length=0.1)
    assert found is not None
    d_theta, shift, matched = found
    assert matched == 1
    assert abs(d_theta) < 1e-9 and float(np.linalg.norm(shift)) < 1e-9
    with_jamb = wall_correction([face, jamb], seen, robot, min_wall_length=0.0, min_line_length=0.1)
    assert with_jamb is not None and abs(with_jamb[0]) > math.radians(0.5)


def test_wall_correction_ignores_a_short_lidar_line() -> None:
    """A 0.48 m fit of a wall at the edge of the lidar radius, 11 mm off, must not set the
    along-wall correction on its own (the localisation holds a few mm there)."""
    from amber.services.scan_mission.scan_points import wall_correction

    side = Wall(0, (0.0, 2.6), (12.0, 2.6))
    end = Wall(1, (12.0, 0.0), (12.0, 2.6))
    seen = [Wall(-1, (7.1, 2.6), (11.9, 2.6)), Wall(-1, (11.989, 1.75), (11.989, 2.23))]
    found = wall_correction([side, end], seen, np.array([9.5, 1.74]))
    assert found is not None
    _, shift, matched = found
    assert matched == 1 and float(np.linalg.norm(shift)) < 1e-9
    longer = wall_correction([side, end], seen, np.array([9.5, 1.74]), min_line_length=0.3)
    assert longer is not None and abs(float(longer[1][0]) - 0.011) < 1e-6
