"""Scan points: offset lines at the standoff, equidistant columns, corners, zig-zag.

A *wall* is a straight segment of inner wall face in ``map`` with the room on its left
(``normal`` points into the room). The detector scans a wall from the line offset by
the standoff into the room. Where two walls meet in a convex corner (the room's inside
angle < 180°) their offset lines intersect before the corner: each wall's columns stop
at that intersection, so the detector keeps its standoff from both walls and the points
continue around the corner, turning to face the next wall. At a reflex corner (an inner
corner such as an L-room's) the offset lines would meet beyond the wall ends, in open
space, so the columns stop at the wall ends instead.

Columns are equidistant with both ends included, so the actual spacing is ≤ the
configured one; the detector visits the heights of consecutive columns in a zig-zag
(up, then down) so the arm never jumps back to the bottom.

Tool poses are of the ``detector`` frame in ``map``: +z horizontal and into the wall
(normal to it), +y up, +x = y × z (along the wall, against its direction).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from amber.services.scan_mission.lines import LineSegment

FloatArray = NDArray[np.float64]

#: Two walls whose end and start are closer than this share a corner, m.
CORNER_TOLERANCE = 0.30


@dataclass(frozen=True)
class Wall:
    """A wall face segment in ``map``, room on the left.

    Attributes:
        wall_id: Stable id (position in the room's CCW order).
        start, end: End points of the face, m.
    """

    wall_id: int
    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        """Face length, m."""
        return math.dist(self.start, self.end)

    @property
    def direction(self) -> FloatArray:
        """Unit vector start → end."""
        d = np.subtract(self.end, self.start)
        return np.asarray(d / np.linalg.norm(d), dtype=np.float64)

    @property
    def normal(self) -> FloatArray:
        """Unit normal into the room (left of the direction)."""
        d = self.direction
        return np.array([-d[1], d[0]])

    def point(self, u: float) -> FloatArray:
        """Face point at along-wall coordinate ``u`` (m from ``start``)."""
        return np.asarray(np.asarray(self.start) + u * self.direction, dtype=np.float64)

    def along(self, point: FloatArray) -> float:
        """Along-wall coordinate of ``point``'s projection, m."""
        return float(np.dot(np.asarray(point[:2]) - np.asarray(self.start), self.direction))

    def distance(self, point: FloatArray) -> float:
        """Signed distance of ``point`` from the face, + into the room, m."""
        return float(np.dot(np.asarray(point[:2]) - np.asarray(self.start), self.normal))

    def as_segment(self) -> LineSegment:
        """The wall as a :class:`LineSegment`."""
        return LineSegment(
            np.asarray(self.start, dtype=np.float64),
            np.asarray(self.end, dtype=np.float64),
            self.normal,
            0.0,
            0,
        )


@dataclass(frozen=True)
class ScanPoint:
    """One planned detector placement.

    Attributes:
        wall_id: Wall it measures.
        u: Along-wall coordinate of the wall point it faces, m from the wall start.
        v: Height above the floor, m.
        column: Index of its column in the chain (for zig-zag and station assignment).
        position: Detector position in ``map`` (x, y, z), m.
        into_wall: Unit horizontal vector from the detector into the wall (tool +z).
        point_id: Stable id within the mission (order of visit), set by the planner.
    """

    wall_id: int
    u: float
    v: float
    column: int
    position: tuple[float, float, float]
    into_wall: tuple[float, float]
    point_id: int = -1

    def tool_pose(self) -> FloatArray:
        """4×4 pose of the ``detector`` frame in ``map`` (+z into the wall, +y up)."""
        return detector_pose(np.asarray(self.position), np.asarray(self.into_wall))


def detector_pose(position: FloatArray, into_wall: FloatArray) -> FloatArray:
    """4×4 detector pose at ``position`` (m, ``map``) looking along horizontal ``into_wall``."""
    z = np.array([into_wall[0], into_wall[1], 0.0], dtype=np.float64)
    z /= np.linalg.norm(z)
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2] = x, y, z
    out[:3, 3] = np.asarray(position, dtype=np.float64).reshape(3)
    return out


def equidistant(u0: float, u1: float, spacing: float) -> list[float]:
    """Positions from ``u0`` to ``u1`` inclusive, equally spaced at ≤ ``spacing`` m."""
    if spacing <= 0:
        raise ValueError("spacing must be > 0")
    span = u1 - u0
    if span < 0:
        return []
    if span < 1e-9:
        return [u0]
    n = math.ceil(span / spacing - 1e-9) + 1
    return [u0 + span * k / (n - 1) for k in range(n)]


def corner_trim(a: Wall, b: Wall, standoff: float) -> tuple[float, float] | None:
    """Where the offset lines of consecutive walls ``a`` → ``b`` meet.

    Returns ``(u_end_on_a, u_start_on_b)``: the along-wall coordinates of the offset-line
    intersection on each wall for a convex corner, or ``(a.length, 0.0)`` for a reflex
    corner (columns stop at the wall ends). ``None`` if the walls share no corner (gap
    larger than :data:`CORNER_TOLERANCE`) or are nearly parallel.
    """
    if math.dist(a.end, b.start) > CORNER_TOLERANCE:
        return None
    da, db = a.direction, b.direction
    cross = float(da[0] * db[1] - da[1] * db[0])
    if abs(cross) < math.sin(math.radians(10.0)):
        return None
    # Offset lines: p = a.start + s*na + t*da ; q = b.start + s*nb + r*db.
    pa = np.asarray(a.start) + standoff * a.normal
    pb = np.asarray(b.start) + standoff * b.normal
    delta = pb - pa
    t = float(delta[0] * db[1] - delta[1] * db[0]) / cross
    hit = pa + t * da
    if cross > 0:
        # Left turn going CCW with the room on the left: convex corner.
        return (t, b.along(hit))
    return (a.length, 0.0)


def wall_ranges(
    walls: Sequence[Wall], standoff: float, *, closed: bool
) -> list[tuple[float, float]]:
    """Scannable along-wall range ``(u0, u1)`` of each wall after corner trimming, m."""
    ranges = [[0.0, w.length] for w in walls]
    n = len(walls)
    pairs = range(n) if closed and n > 1 else range(n - 1)
    for i in pairs:
        j = (i + 1) % n
        trim = corner_trim(walls[i], walls[j], standoff)
        if trim is None:
            continue
        ranges[i][1] = min(ranges[i][1], trim[0])
        ranges[j][0] = max(ranges[j][0], trim[1])
    return [(r[0], r[1]) for r in ranges]


@dataclass
class ChainLayout:
    """Scan points of a chain of walls, in visiting (zig-zag) order.

    Attributes:
        points: All points, zig-zag ordered column after column.
        ranges: Scannable ``(u0, u1)`` per wall (same order as the walls).
    """

    points: list[ScanPoint] = field(default_factory=list)
    ranges: list[tuple[float, float]] = field(default_factory=list)


def layout_chain(
    walls: Sequence[Wall],
    *,
    spacing: float,
    heights: Sequence[float],
    standoff: float,
    closed: bool,
    first_column: int = 0,
    ranges: Sequence[tuple[float, float]] | None = None,
) -> ChainLayout:
    """Equidistant, zig-zag scan points along consecutive walls (corners handled).

    Args:
        walls: Walls in travel order, each starting where the previous ends (for corners).
        spacing: Along-wall column spacing, m (actual ≤ it).
        heights: Detector heights, m, increasing.
        standoff: Detector to wall, m.
        closed: The last wall connects to the first (a room loop).
        first_column: Column index of the first column (to continue a numbering).
        ranges: Scannable ``(u0, u1)`` per wall, if already trimmed against the whole room
            (a subset of walls still keeps its standoff from unselected neighbours).
    """
    trimmed = list(ranges) if ranges is not None else wall_ranges(walls, standoff, closed=closed)
    out = ChainLayout(ranges=trimmed)
    column = first_column
    for wall, (u0, u1) in zip(walls, trimmed, strict=True):
        into = -wall.normal
        for u in equidistant(u0, u1, spacing):
            face = wall.point(u)
            xy = face + standoff * wall.normal
            order = heights if (column - first_column) % 2 == 0 else list(reversed(heights))
            for v in order:
                out.points.append(
                    ScanPoint(
                        wall_id=wall.wall_id,
                        u=u,
                        v=float(v),
                        column=column,
                        position=(float(xy[0]), float(xy[1]), float(v)),
                        into_wall=(float(into[0]), float(into[1])),
                    )
                )
            column += 1
    return out


def wall_from_segment(segment: LineSegment, wall_id: int, robot_xy: FloatArray) -> Wall:
    """A :class:`Wall` from a fitted segment, oriented so ``robot_xy`` is on its room side."""
    seg = segment if segment.signed_distance(robot_xy) >= 0 else segment.reversed()
    return Wall(
        wall_id, (float(seg.start[0]), float(seg.start[1])), (float(seg.end[0]), float(seg.end[1]))
    )


@dataclass(frozen=True)
class Refinement:
    """Result of matching a planned point to the lidar lines at a station."""

    point: ScanPoint
    matched: bool
    offset_error: float
    angle_error: float


def refine_with_lines(
    point: ScanPoint,
    wall: Wall,
    fitted: Sequence[Wall],
    standoff: float,
    *,
    max_angle: float = math.radians(12.0),
    max_offset: float = 0.20,
) -> Refinement:
    """Re-place a map-planned point against the wall as the lidar sees it now.

    The map wall and the localised pose carry errors (AMCL yaw especially); the lidar
    line fitted at the station gives the wall's true direction and distance relative to
    the robot. The point keeps its along-wall position (projection of its planned wall
    point onto the fitted line) and gets the standoff and normal of the fitted line.

    Args:
        point: The planned point on ``wall``.
        wall: The map wall it belongs to.
        fitted: Walls fitted to the station's scan, in ``map`` (via the localised pose),
            oriented with the robot on their room side.
        standoff: Detector to wall, m.
        max_angle, max_offset: A fitted line matches the map wall if its direction is
            within ``max_angle`` rad and the planned face point within ``max_offset`` m.

    Returns:
        The refined point (unchanged with ``matched=False`` if no line matches).
    """
    face = wall.point(point.u)
    best: tuple[float, Wall] | None = None
    for candidate in fitted:
        cos = float(candidate.direction @ wall.direction)
        angle = math.acos(max(-1.0, min(1.0, cos)))
        if angle > max_angle:
            continue
        offset = abs(candidate.distance(face))
        s = candidate.along(face)
        # Allow the point slightly beyond the seen extent (occlusion near the reach edge).
        if offset > max_offset or s < -0.3 or s > candidate.length + 0.3:
            continue
        if best is None or offset < best[0]:
            best = (offset, candidate)
    if best is None:
        return Refinement(point, False, math.nan, math.nan)
    offset, line = best
    s = line.along(face)
    xy = line.point(s) + standoff * line.normal
    into = -line.normal
    refined = ScanPoint(
        wall_id=point.wall_id,
        u=point.u,
        v=point.v,
        column=point.column,
        position=(float(xy[0]), float(xy[1]), point.v),
        into_wall=(float(into[0]), float(into[1])),
        point_id=point.point_id,
    )
    angle = math.acos(max(-1.0, min(1.0, float(line.direction @ wall.direction))))
    return Refinement(refined, True, float(line.distance(face)), angle)


def match_lines(
    walls: Sequence[Wall],
    fitted: Sequence[Wall],
    *,
    max_angle: float = math.radians(12.0),
    max_offset: float = 0.25,
) -> list[tuple[Wall, Wall]]:
    """Pairs (map wall, fitted line) that are the same wall: directions within
    ``max_angle``, the fitted line's midpoint within ``max_offset`` of the map wall's line
    and within its extent (plus the offset)."""
    pairs: list[tuple[Wall, Wall]] = []
    for line in fitted:
        mid = (np.asarray(line.start) + np.asarray(line.end)) / 2
        best: tuple[float, Wall] | None = None
        for wall in walls:
            cos = float(line.direction @ wall.direction)
            if math.acos(max(-1.0, min(1.0, cos))) > max_angle:
                continue
            offset = abs(wall.distance(mid))
            u = wall.along(mid)
            if offset > max_offset or u < -max_offset or u > wall.length + max_offset:
                continue
            if best is None or offset < best[0]:
                best = (offset, wall)
        if best is not None:
            pairs.append((best[1], line))
    return pairs


def wall_correction(
    walls: Sequence[Wall],
    fitted: Sequence[Wall],
    robot_xy: FloatArray,
    *,
    max_rotation: float = math.radians(5.0),
    max_shift: float = 0.15,
    min_wall_length: float = 0.30,
    min_line_length: float = 0.50,
) -> tuple[float, FloatArray, int] | None:
    """Rigid correction that moves the lidar lines (placed in ``map`` by the localised
    pose) onto the map's walls: rotation ``dθ`` about ``robot_xy`` then translation ``t``.

    Map walls shorter than ``min_wall_length`` (m) take no part: they are the steps the
    wall extraction could not fit (a door jamb, :func:`.stations.walls_from_boundary`),
    whose direction comes from their neighbours' ends, not from a face (two_rooms' 0.15 m
    jambs were 10° off and rotated the stations beside the door by 0.4°). Lidar lines
    shorter than ``min_line_length`` (m) take no part either: a wall at the edge of the
    lidar radius gives a short, grazing fit (20 points, 0.48 m, tilted 0.8°) that alone
    set the along-corridor correction 11.5 mm off, where the localisation itself holds a
    few mm. Each line enters the translation by its midpoint (the least-squares line's
    best-determined point), not by its start.

    One matched wall fixes the rotation and the offset along its normal; two non-parallel
    walls (a corner) fix the translation fully; the along-wall component stays as
    localised otherwise (least-norm solution). Returns ``(dθ, t, matched)`` or ``None``
    if nothing matches or the correction is implausibly large: the localisation holds
    a few mm and ~0.1° at stations, so a correction beyond 5° or 0.15 m can only come
    from a scan paired with a pose of another instant (the base still turning) and
    would corrupt every measurement of the station.
    """
    pairs = match_lines(
        [w for w in walls if w.length >= min_wall_length],
        [line for line in fitted if line.length >= min_line_length],
    )
    if not pairs:
        return None
    weights = np.array([line.length for _, line in pairs])
    angles = np.array(
        [
            math.remainder(
                math.atan2(float(w.direction[1]), float(w.direction[0]))
                - math.atan2(float(line.direction[1]), float(line.direction[0])),
                2 * math.pi,
            )
            for w, line in pairs
        ]
    )
    d_theta = float(np.sum(weights * angles) / np.sum(weights))
    c, s = math.cos(d_theta), math.sin(d_theta)
    rot = np.array([[c, -s], [s, c]])
    rows, rhs = [], []
    for (wall, line), weight in zip(pairs, weights, strict=True):
        mid = (np.asarray(line.start) + np.asarray(line.end)) / 2
        q = rot @ (mid - robot_xy) + robot_xy
        rows.append(np.sqrt(weight) * wall.normal)
        rhs.append(np.sqrt(weight) * float(wall.normal @ (np.asarray(wall.start) - q)))
    shift = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    if abs(d_theta) > max_rotation or float(np.linalg.norm(shift)) > max_shift:
        return None
    return d_theta, np.asarray(shift, dtype=np.float64), len(pairs)
