"""Whole-room planning from the occupancy map: walls, scan points, base stations.

Nothing here reads a world file: the walls come from the map the localisation serves.

1. **Walls.** The free cells connected to the robot form the room; its holes (obstacles,
   unknown shadows) are filled and the outer boundary is traced as a sub-cell contour at
   the free/occupied cell faces (marching squares). Split-and-merge with TLS fits turns
   the boundary into segments; consecutive lines are intersected to recover the
   corners the contour chamfers. Walls are numbered CCW (room on the left) from the wall
   nearest the map's lower-left corner, so ids do not depend on where the robot is.
2. **Scan points.** :func:`~amber.services.scan_mission.scan_points.layout_chain` on the
   room loop (or the selected walls), starting at the wall the mission starts on.
3. **Stations.** Greedy along the columns in visiting order: for the first column not
   yet covered, candidate base poses facing its wall are placed so the section starts
   ``overlap`` before that column; a candidate is valid if the footprint (plus a
   clearance) is free in the map; the valid candidate covering the most consecutive
   columns (all heights within the arm's reach model) is the station, the others are its
   alternatives. A column no valid candidate reaches is blocked by an obstacle: its
   points are reported unreachable with that reason, and the next column is tried.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import contourpy
import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from amber.common.geometry import SE2, quaternion_to_yaw
from amber.common.messages.core import OccupancyGrid
from amber.common.messages.mission import MissionSpec
from amber.common.robot import BASE, MOUNTS, arm_base_transform
from amber.services.scan_mission.drive import DriveConfig, DrivePass
from amber.services.scan_mission.errors import PlanningError
from amber.services.scan_mission.lines import LineSegment, SplitAndMerge, intersect_lines
from amber.services.scan_mission.scan_points import ScanPoint, Wall, layout_chain, wall_ranges

FloatArray = NDArray[np.float64]

#: UR5 shoulder height above its base frame (DH d1), m.
UR5_SHOULDER_HEIGHT = 0.089159


# --------------------------------------------------------------------------- map


@dataclass(frozen=True)
class GridMap:
    """An occupancy grid as numpy: ``cells[row, col]`` 0–100 %, −1 unknown.

    Row 0 is the bottom (lowest y) row as in ``nav_msgs/OccupancyGrid``; ``origin`` is
    the pose of cell (0, 0)'s outer corner in ``map``.
    """

    cells: NDArray[np.int8]
    resolution: float
    origin: SE2 = SE2(0.0, 0.0, 0.0)  # noqa: RUF009 - frozen, immutable
    occupied_threshold: int = 50

    @classmethod
    def from_message(cls, grid: OccupancyGrid) -> GridMap:
        """From an ``OccupancyGrid`` message."""
        cells = np.frombuffer(grid.data, dtype=np.int8).reshape(grid.info.height, grid.info.width)
        o = grid.info.origin
        return cls(
            cells.copy(),
            grid.info.resolution,
            SE2(o.position.x, o.position.y, quaternion_to_yaw(o.orientation)),
        )

    @property
    def free(self) -> NDArray[np.bool_]:
        """Known free cells."""
        return (self.cells >= 0) & (self.cells < self.occupied_threshold)

    @property
    def blocked(self) -> NDArray[np.bool_]:
        """Occupied or unknown cells (the base may not stand there)."""
        return ~self.free

    def to_world(self, cols: FloatArray, rows: FloatArray) -> FloatArray:
        """Map coordinates (N, 2) of fractional cell indices; integer = cell centre."""
        local = np.column_stack(
            [(np.asarray(cols) + 0.5) * self.resolution, (np.asarray(rows) + 0.5) * self.resolution]
        )
        return self.origin.apply(local)

    def to_cells(self, points: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(cols, rows) of the cells holding the points (N, 2) in ``map`` (may be out of range)."""
        local = self.origin.inverse().apply(np.asarray(points, dtype=np.float64).reshape(-1, 2))
        cols = np.floor(local[:, 0] / self.resolution).astype(np.int64)
        rows = np.floor(local[:, 1] / self.resolution).astype(np.int64)
        return cols, rows

    @cached_property
    def _clearance(self) -> NDArray[np.float64]:
        # distance between cell centres, less half a cell: a lower bound on the distance
        # from a cell centre to the nearest blocked cell's edge
        dist = ndimage.distance_transform_edt(self.free) * self.resolution
        return np.asarray(np.maximum(dist - self.resolution / 2, 0.0), dtype=np.float64)

    def clearance_at(self, points: FloatArray) -> FloatArray:
        """Per point (N, 2) in ``map``: distance to the nearest blocked cell, m (0 outside)."""
        cols, rows = self.to_cells(points)
        h, w = self.cells.shape
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        out = np.zeros(len(cols), dtype=np.float64)
        out[inside] = self._clearance[rows[inside], cols[inside]]
        return out

    def blocked_at(self, points: FloatArray) -> NDArray[np.bool_]:
        """Per point: blocked or outside the map."""
        cols, rows = self.to_cells(points)
        h, w = self.cells.shape
        inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
        out = np.ones(len(cols), dtype=bool)
        out[inside] = self.blocked[rows[inside], cols[inside]]
        return out


# ------------------------------------------------------------------------- walls


def room_boundary(grid: GridMap, seed_xy: tuple[float, float]) -> FloatArray:
    """Outer boundary of the free region around ``seed_xy``: a CCW loop (N, 2) in ``map``, m.

    Raises:
        PlanningError: if the seed is not in free space next to any free region.
    """
    labels, _ = ndimage.label(grid.free)  # 4-connectivity: diagonal leaks do not join
    cols, rows = grid.to_cells(np.array([seed_xy]))
    h, w = grid.cells.shape
    c, r = int(cols[0]), int(rows[0])
    label = 0
    if 0 <= c < w and 0 <= r < h:
        # The robot's own cell can read occupied (its body in a fresh map): look nearby.
        window = labels[max(0, r - 10) : r + 11, max(0, c - 10) : c + 11]
        values, counts = np.unique(window[window > 0], return_counts=True)
        if len(values):
            label = int(values[np.argmax(counts)])
    if label == 0:
        raise PlanningError(f"no free space around ({seed_xy[0]:.2f}, {seed_xy[1]:.2f}) in the map")
    room = ndimage.binary_fill_holes(labels == label)
    padded = np.pad(room.astype(np.float64), 1)
    lines = contourpy.contour_generator(z=padded, line_type=contourpy.LineType.Separate).lines(0.5)
    if not lines:
        raise PlanningError("the room has no boundary in the map")
    loop = lines[int(np.argmax([len(line) for line in lines]))]
    loop = np.asarray(loop, dtype=np.float64)
    if np.allclose(loop[0], loop[-1]):
        loop = loop[:-1]
    # contour x = column, y = row in the padded array; undo the padding.
    points = grid.to_world(loop[:, 0] - 1.0, loop[:, 1] - 1.0)
    x, y = points[:, 0], points[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return points if area > 0 else points[::-1].copy()


def walls_from_boundary(
    boundary: FloatArray,
    *,
    extractor: SplitAndMerge | None = None,
    face_offset: float = 0.0,
    step_wall_min: float = 0.06,
) -> list[Wall]:
    """Walls (CCW, room on the left) from a closed CCW boundary loop, m.

    Segments come from split-and-merge; each line is moved ``face_offset`` m out of the
    room (see :func:`extract_walls`); each corner is the intersection of consecutive lines.
    Nearly parallel neighbours whose ends are less than ``step_wall_min`` m apart (a face
    a cell off) meet at their midpoint. Farther apart, the step between them is a wall of
    its own, from one's end to the other's start: it is a face too short for the
    extractor (a 0.15 m door jamb, a pier), and joining the neighbours at a midpoint
    would tilt both (two_rooms' partition faces came out 3.3° off, and the station pose
    correction, fitting the real faces onto them, put the stations 4–9 cm off).
    """
    sam = extractor or SplitAndMerge(
        split_threshold=0.06, merge_threshold=0.08, min_points=6, min_length=0.30, max_gap=0.5
    )
    segments = [
        LineSegment(
            seg.start - face_offset * seg.normal,
            seg.end - face_offset * seg.normal,
            seg.normal,
            seg.rms,
            seg.count,
        )
        for seg in sam.extract(boundary, closed=True)
    ]
    if len(segments) < 3:
        raise PlanningError(f"the map's room boundary gave {len(segments)} wall segments; need ≥ 3")
    corners: list[FloatArray] = []
    for i in range(len(segments)):
        a, b = segments[i - 1], segments[i]
        hit = intersect_lines(a, b)
        if hit is not None and np.linalg.norm(hit - b.start) <= 1.0:
            corners.append(hit)
        elif np.linalg.norm(b.start - a.end) < step_wall_min:
            corners.append(0.5 * (a.end + b.start))
        else:
            corners.extend([a.end, b.start])
    n = len(corners)
    walls: list[Wall] = []
    for i in range(n):
        p, q = corners[i], corners[(i + 1) % n]
        if float(np.linalg.norm(q - p)) < 1e-6:
            continue
        walls.append(Wall(len(walls), (float(p[0]), float(p[1])), (float(q[0]), float(q[1]))))
    return canonical_order(walls)


def canonical_order(walls: Sequence[Wall]) -> list[Wall]:
    """Renumber a CCW loop from the wall whose start is nearest the lower-left bounding corner."""
    starts = np.array([w.start for w in walls])
    corner = starts.min(axis=0)
    first = int(np.argmin(np.linalg.norm(starts - corner, axis=1)))
    ordered = list(walls[first:]) + list(walls[:first])
    return [Wall(i, w.start, w.end) for i, w in enumerate(ordered)]


def extract_walls(
    grid: GridMap, seed_xy: tuple[float, float], *, extractor: SplitAndMerge | None = None
) -> list[Wall]:
    """The room's walls from the map, seen from the robot at ``seed_xy`` (m, ``map``).

    A map built from lidar marks the cell holding each wall hit occupied, so the wall face
    lies inside the first occupied cell — on average half a cell beyond the free/occupied
    boundary. The walls are moved out by that half cell (a 5 cm map would otherwise put
    every wall, and through the station's wall-line pose correction every measurement,
    2.5 cm into the room).
    """
    return walls_from_boundary(
        room_boundary(grid, seed_xy), extractor=extractor, face_offset=grid.resolution / 2
    )


# ---------------------------------------------------------------------- reach


class ReachModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Conservative reachability of a detector pose for the UR5 on the base.

    The detector is reachable if the tool flange (``tool_offset`` behind the detector,
    along its axis) lies in a spherical shell around the shoulder, in front of the arm
    (the detector must look away from the base) and outside the chassis grown by
    ``chassis_margin`` (the wrist and tool would hit it: a low point straight ahead of a
    base parked close to the wall is out of reach although within the shell), and not
    below ``min_height``.

    The numbers are measured with the arm planner itself (IK, self-collision, joint limits
    and constant-speed Cartesian rows; ``tests/unit/services/arm_planner/test_wall_reach.py``
    keeps them honest): with the flange 0.20 m in front of the chassis, horizontal
    detector rows ±0.3 m long or longer sweep from 0.40 m up to 1.65 m, i.e. the flange
    reaches 0.82–0.92 m from this shoulder point across the band (the UR5's nominal
    reach is 0.85 m from its base axis); 0.88 is the shell that matches the band's ends.

    Attributes:
        max_reach, min_reach: Shell radii around the shoulder, m.
        tool_offset: Flange to detector along the tool axis, m.
        chassis_margin: Clearance of the flange from the chassis box, m. The UR5's
            wrist_2 housing reaches 0.139 m behind the flange along the tool axis (from
            the collision hulls: ``CollisionModel.wrist_depth_behind_flange()``), so a
            horizontal detector below the chassis top needs the flange ≥ 0.144 m
            (with the self-collision padding) in front of the chassis; with 0.10 the low
            row in front of the chassis ended unreachable in whole-room runs. At 0.15 the
            forearm still met the chassis on every row below 0.50 m; 0.20 (the base 5 cm
            farther back) frees the rows down to 0.40 m.
        min_height: Lowest detector height, m: below it the forearm or wrist meets the
            chassis front whatever the branch (measured: 0.35 m fails, 0.40 m sweeps).
    """

    max_reach: float = 0.88
    min_reach: float = 0.25
    tool_offset: float = MOUNTS.detector_offset
    chassis_margin: float = 0.20
    min_height: float = 0.40

    @staticmethod
    def shoulder_in_base() -> FloatArray:
        """Shoulder position in ``base_link``, m."""
        mount = arm_base_transform()
        return np.asarray(mount[:3, 3] + mount[:3, 2] * UR5_SHOULDER_HEIGHT, dtype=np.float64)

    def reachable(
        self, base: SE2, position: FloatArray, into_wall: FloatArray
    ) -> NDArray[np.bool_]:
        """Per detector pose (positions (N, 3), into_wall (N, 2), ``map``): reachable from ``base``."""
        pos = np.asarray(position, dtype=np.float64).reshape(-1, 3)
        into = np.asarray(into_wall, dtype=np.float64).reshape(-1, 2)
        shoulder = self.shoulder_in_base()
        inv = base.inverse()
        xy = inv.apply(pos[:, :2])
        c, s = math.cos(-base.yaw), math.sin(-base.yaw)
        into_b = into @ np.array([[c, -s], [s, c]]).T
        flange = np.column_stack([xy - self.tool_offset * into_b, pos[:, 2]])
        rel = flange - shoulder
        dist = np.linalg.norm(rel, axis=1)
        ahead = rel[:, 0] > 0.05  # in front of the shoulder, where the base is not
        facing = into_b[:, 0] > -0.2  # the detector does not look back at the robot
        m = self.chassis_margin
        in_chassis = (
            (np.abs(flange[:, 0]) < BASE.length / 2 + m)
            & (np.abs(flange[:, 1]) < BASE.width / 2 + m)
            & (flange[:, 2] < BASE.chassis_top + m)
        )
        return np.asarray(
            (dist <= self.max_reach)
            & (dist >= self.min_reach)
            & ahead
            & facing
            & ~in_chassis
            & (pos[:, 2] >= self.min_height - 1e-9)
        )


# -------------------------------------------------------------------- stations


class StationConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Station layout parameters.

    Attributes:
        front_clearance: Gap between the base's front and the wall face, m; ``None``: the
            least that lets the flange of a low point straight ahead clear the chassis
            front by the reach model's margin (standoff + tool offset + margin + 2 cm).
        footprint_clearance: Margin around the footprint that must be free in the map, m.
        turn_clearance: Free distance beyond the base's circumscribed radius that lets it
            turn in place at a station, m. Poses with it are preferred: a diff-drive base
            with a rectangular footprint parked in a corner without it can neither turn
            to leave nor reach the pose except straight along its heading (the base
            planner's escape recovery covers the rest; 0.10 covers its footprint
            threshold 0.045 and escape margin 0.05).
        shifts: Along-wall shifts of alternative poses, m.
        setbacks: Extra distances from the wall of alternative poses (negative: closer, for
            when an obstacle behind the base leaves no room; the reach model then rules out
            the low points straight ahead), m.
        yaw_offsets: Yaw offsets of alternative poses, rad.
        max_alternatives: Alternatives kept per station.
        min_half_width: The default survey band is the heights a station reaches over at
            least this far either side of its centre, m (:func:`reach_band`). Smaller
            widens the band but narrows every section (a section is as wide as its
            narrowest row), so the base moves more often: at 0.30 the reach model gives
            0.40–1.62 m (13 rows at 0.10 m) and sections about 0.68 m apart.
        reach: The reach model stations are laid out with.
        drive: Drive mode's wall sections (:mod:`.drive`).
    """

    front_clearance: float | None = None
    footprint_clearance: float = 0.05
    turn_clearance: float = 0.10
    shifts: tuple[float, ...] = (0.0, -0.1, 0.1, -0.2, 0.2, -0.35, 0.35, -0.5, -0.65)
    setbacks: tuple[float, ...] = (0.0, 0.1, -0.08, 0.2, -0.16)
    yaw_offsets: tuple[float, ...] = (0.0, -0.35, 0.35)
    max_alternatives: int = 4
    min_half_width: float = 0.40
    reach: ReachModel = msgspec.field(default_factory=ReachModel)
    drive: DriveConfig = msgspec.field(default_factory=DriveConfig)


@dataclass
class Station:
    """A base pose and the scan points measured from it.

    Attributes:
        index: Position in the visiting order.
        wall_id: Wall of the first point.
        pose: Planned base pose in ``map``.
        alternatives: Fallback poses (collision-free, reaching at least the first point).
        point_ids: Points to measure here, in zig-zag order.
    """

    index: int
    wall_id: int
    pose: SE2
    alternatives: list[SE2]
    point_ids: list[int]


@dataclass(frozen=True)
class BlockedPart:
    """A wall interval no collision-free base pose reaches (u in m from the wall start)."""

    wall_id: int
    u_start: float
    u_end: float
    reason: str


@dataclass
class RoomPlan:
    """Everything the mission needs before it moves.

    Attributes:
        walls: All walls of the room (ids as in the map extraction).
        points: Scan points by ``point_id`` (= index = visiting order).
        stations: Stations in visiting order.
        blocked: Point id → reason for points no station can reach.
        blocked_parts: Those points as wall intervals, for the report.
        ranges: Scannable (u0, u1) per wall id after corner trimming.
        heights: Row heights of the layout, m.
        band: Survey band ``(low, high)``, m (area coverage is scored on it).
        passes: Drive mode's wall sections (:mod:`.drive`), driven before the stations.
    """

    walls: list[Wall]
    points: list[ScanPoint]
    stations: list[Station]
    blocked: dict[int, str]
    blocked_parts: list[BlockedPart]
    ranges: dict[int, tuple[float, float]]
    heights: list[float] = field(default_factory=list)
    band: tuple[float, float] | None = None
    passes: list[DrivePass] = field(default_factory=list)


def footprint_free(grid: GridMap, pose: SE2, clearance: float) -> bool:
    """True if the base footprint grown by ``clearance`` is free in the map at ``pose``."""
    hx = BASE.length / 2 + clearance
    hy = BASE.width / 2 + clearance
    step = grid.resolution / 2
    xs = np.arange(-hx, hx + 1e-9, step)
    ys = np.arange(-hy, hy + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    samples = pose.apply(np.column_stack([gx.ravel(), gy.ravel()]))
    return not bool(np.any(grid.blocked_at(samples)))


def arm_clear(
    grid: GridMap, pose: SE2, positions: FloatArray, samples: int = 12
) -> NDArray[np.bool_]:
    """Per detector position: the floor under the arm's way from the shoulder is free.

    The map is 2D and says nothing about heights, so an obstacle between the base and
    the wall (a cabinet, a pipe rack) is taken to block the arm whatever its height:
    those wall parts are reported as blocked at planning instead of failing in the arm
    planner one point after another.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    shoulder = pose.apply(ReachModel.shoulder_in_base()[:2].reshape(1, 2))[0]
    t = np.linspace(0.0, 1.0, samples)[1:]  # the shoulder itself stands over the base
    lines = shoulder[None, None, :] + t[None, :, None] * (
        pos[:, None, :2] - shoulder[None, None, :]
    )
    blocked = grid.blocked_at(lines.reshape(-1, 2)).reshape(len(pos), len(t))
    return np.asarray(~blocked.any(axis=1))


def facing_pose(wall: Wall, u: float, distance: float, yaw_offset: float = 0.0) -> SE2:
    """Base pose at along-wall ``u`` and ``distance`` m from the face, looking at the wall."""
    face = wall.point(u)
    at = face + distance * wall.normal
    into = -wall.normal
    return SE2(float(at[0]), float(at[1]), math.atan2(float(into[1]), float(into[0])) + yaw_offset)


def front_gap(standoff: float, config: StationConfig) -> float:
    """Gap between the base's front and the wall at a station, m (see ``front_clearance``)."""
    if config.front_clearance is not None:
        return config.front_clearance
    return standoff + config.reach.tool_offset + config.reach.chassis_margin + 0.02


def section_half_width(
    spec_heights: Sequence[float], standoff: float, config: StationConfig
) -> float:
    """Along-wall half-width a facing station reaches at every height, m (reach model)."""
    shoulder = ReachModel.shoulder_in_base()
    depth = _flange_depth(standoff, config)
    worst = max(abs(h - shoulder[2]) for h in spec_heights)
    rest = config.reach.max_reach**2 - depth**2 - worst**2
    if rest <= 0:
        raise PlanningError(
            f"heights {list(spec_heights)} at standoff {standoff} m are out of the arm's reach from a station"
        )
    return math.sqrt(rest)


def reach_band(standoff: float, config: StationConfig) -> tuple[float, float]:
    """Heights a facing station reaches over at least ``config.min_half_width`` either side
    of its centre, at the standoff (reach model), m: the default survey band.

    At height ``h`` the section half-width is ``sqrt(R² − d² − (h − h_s)²)`` (``R`` the
    reach shell, ``d`` the flange's depth in front of the shoulder, ``h_s`` the shoulder
    height), so the band is ``h_s ± sqrt(R² − d² − w_min²)``, clipped at the reach
    model's ``min_height``.

    Raises:
        PlanningError: if no height reaches ``min_half_width`` at this standoff.
    """
    shoulder = ReachModel.shoulder_in_base()
    depth = _flange_depth(standoff, config)
    rest = config.reach.max_reach**2 - depth**2 - config.min_half_width**2
    if rest <= 0:
        raise PlanningError(
            f"no height is reached over ±{config.min_half_width} m at standoff {standoff} m"
        )
    half = math.sqrt(rest)
    return max(config.reach.min_height, float(shoulder[2] - half)), float(shoulder[2] + half)


def row_heights(band: tuple[float, float], pitch: float) -> list[float]:
    """Rows across ``band``: the fewest with a pitch ≤ ``pitch``, each at the centre of its
    strip (so the strips tile the band), m."""
    low, high = band
    n = max(1, math.ceil((high - low) / pitch - 1e-9))
    step = (high - low) / n
    return [low + (k + 0.5) * step for k in range(n)]


def scan_heights(
    spec: MissionSpec, config: StationConfig
) -> tuple[list[float], tuple[float, float]]:
    """The rows and the survey band of a mission: ``spec.heights`` if given, else rows
    ``spec.row_pitch`` apart across the band; the band is ``spec.band`` or the reach
    model's (:func:`reach_band`)."""
    band = (
        (float(spec.band[0]), float(spec.band[1]))
        if spec.band is not None
        else reach_band(spec.standoff, config)
    )
    heights = list(spec.heights) if spec.heights else row_heights(band, spec.row_pitch)
    return heights, band


def _flange_depth(standoff: float, config: StationConfig) -> float:
    """Horizontal distance from the shoulder to the flange of a point straight ahead, m."""
    shoulder = ReachModel.shoulder_in_base()
    arm_to_face = BASE.length / 2 + front_gap(standoff, config) - shoulder[0]
    return float(arm_to_face - standoff - config.reach.tool_offset)


def _visit_order(
    walls: list[Wall], spec: MissionSpec, robot: SE2
) -> tuple[list[Wall], float, bool]:
    """Walls in visiting order, the along-wall start on the first one, and whether closed."""
    n = len(walls)
    if spec.goal is not None:
        first, start_u = faced_wall(walls, SE2(spec.goal[0], spec.goal[1], spec.goal[2]))
    else:
        here = np.array([robot.x, robot.y])
        first, start_u = min(range(n), key=lambda i: _segment_distance(walls[i], here)), 0.0
    order = [walls[(first + k) % n] for k in range(n)]
    if spec.walls == "all":
        return order, start_u, True
    unknown = sorted(w for w in spec.walls if w >= n)
    if unknown:
        raise PlanningError(f"walls {unknown} do not exist: the map has walls 0-{n - 1}")
    selected = set(spec.walls)
    chosen = [w for w in order if w.wall_id in selected]
    if chosen[0].wall_id != walls[first].wall_id:
        start_u = 0.0
    return chosen, start_u, len(chosen) == n


def _segment_distance(wall: Wall, p: FloatArray) -> float:
    u = min(max(wall.along(p), 0.0), wall.length)
    return float(np.linalg.norm(wall.point(u) - p))


def faced_wall(walls: Sequence[Wall], pose: SE2) -> tuple[int, float]:
    """Index of the wall a base pose looks at (ray along its yaw) and the hit's ``u``, m."""
    origin = np.array([pose.x, pose.y])
    ray = np.array([math.cos(pose.yaw), math.sin(pose.yaw)])
    best: tuple[float, int, float] | None = None
    for i, w in enumerate(walls):
        # origin + t * ray = start + s * direction
        system = np.column_stack([ray, -w.direction])
        if abs(float(np.linalg.det(system))) < 1e-9:
            continue
        t, s = np.linalg.solve(system, np.asarray(w.start) - origin)
        if t > 0 and -1e-6 <= s <= w.length + 1e-6 and (best is None or t < best[0]):
            best = (float(t), i, float(s))
    if best is None:
        raise PlanningError(
            f"goal ({pose.x:.2f}, {pose.y:.2f}, {pose.yaw:.2f}) does not face any wall"
        )
    return best[1], best[2]


def plan_room(
    grid: GridMap,
    spec: MissionSpec,
    robot: SE2,
    *,
    config: StationConfig | None = None,
    walls: list[Wall] | None = None,
) -> RoomPlan:
    """Plan the whole mission: walls from the map, scan points, stations, blocked parts.

    Args:
        grid: The occupancy map.
        spec: The mission spec (walls / goal, spacing, heights, standoff, overlap).
        robot: Current localised base pose (picks the room and the starting wall).
        config: Station layout parameters.
        walls: Walls to use instead of extracting them (tests, or a cached extraction).
    """
    cfg = config or StationConfig()
    heights, band = scan_heights(spec, cfg)
    all_walls = walls if walls is not None else extract_walls(grid, (robot.x, robot.y))
    order, start_u, closed = _visit_order(all_walls, spec, robot)
    room_ranges = wall_ranges(all_walls, spec.standoff, closed=True)
    ranges = {w.wall_id: r for w, r in zip(all_walls, room_ranges, strict=True)}
    layout = layout_chain(
        order,
        spacing=spec.spacing,
        heights=heights,
        standoff=spec.standoff,
        closed=closed,
        ranges=[ranges[w.wall_id] for w in order],
    )
    points = layout.points
    if start_u > 0.0 and points:
        # A goal start: rotate the loop so the first column is the one at the goal.
        first_wall = order[0].wall_id
        k = next(
            (i for i, p in enumerate(points) if p.wall_id == first_wall and p.u >= start_u - 1e-9),
            0,
        )
        points = points[k:] + points[:k]
    points = [_with_id(p, i) for i, p in enumerate(points)]
    columns: list[list[ScanPoint]] = []
    for p in points:
        if columns and columns[-1][0].column == p.column:
            columns[-1].append(p)
        else:
            columns.append([p])
    walls_by_id = {w.wall_id: w for w in all_walls}
    half = section_half_width(heights, spec.standoff, cfg)
    base_distance = BASE.length / 2 + front_gap(spec.standoff, cfg)
    turn_radius = BASE.circumscribed_radius + cfg.turn_clearance
    # No station reaches farther along than two reach radii: bound the columns checked.
    window = math.ceil(2 * (cfg.reach.max_reach + 0.5) / spec.spacing) + len(all_walls) + 2
    grouped = _Columns(columns, window)
    stations: list[Station] = []
    blocked: dict[int, str] = {}
    k = 0
    while k < len(columns):
        col = columns[k]
        wall = walls_by_id[col[0].wall_id]
        # Centre the arm so the section starts ``overlap`` before this column (the margin
        # absorbs localisation error), but never past the wall's scannable end.
        u1 = ranges[wall.wall_id][1]
        centre = col[0].u - spec.overlap + half
        centre = min(centre, max(u1 - half + spec.overlap, col[0].u))
        # Wall point ``overlap`` back from this column (kept on the wall's scannable part):
        # a station should reach it too, so localisation errors cannot open a gap.
        back_u = max(col[0].u - spec.overlap, ranges[wall.wall_id][0])
        back_xy = wall.point(back_u) + spec.standoff * wall.normal
        back = np.array([[back_xy[0], back_xy[1], h] for h in heights])
        back_into = np.tile(-wall.normal, (len(heights), 1))
        candidates: list[tuple[bool, bool, int, float, SE2]] = []
        for shift in cfg.shifts:
            for setback in cfg.setbacks:
                for yaw_offset in cfg.yaw_offsets:
                    pose = facing_pose(wall, centre + shift, base_distance + setback, yaw_offset)
                    if not footprint_free(grid, pose, cfg.footprint_clearance):
                        continue
                    covered = grouped.covered(k, pose, cfg.reach, grid)
                    if covered == 0:
                        continue
                    margin = bool(
                        np.all(
                            cfg.reach.reachable(pose, back, back_into) & arm_clear(grid, pose, back)
                        )
                    )
                    deviation = abs(shift) + abs(setback) + abs(yaw_offset) * 0.5
                    turnable = bool(
                        grid.clearance_at(np.array([[pose.x, pose.y]]))[0] >= turn_radius
                    )
                    candidates.append((turnable, margin, covered, deviation, pose))
        if not candidates:
            for p in col:
                blocked[p.point_id] = (
                    "blocked: no collision-free base pose in the map reaches this wall part"
                )
            k += 1
            continue
        # Prefer poses the base can turn in (leaving a corner otherwise costs recoveries
        # or the rest of the mission), then the overlap margin; then cover nearly the most
        # columns with the least deviation from the ideal pose.
        pool = (
            [c for c in candidates if c[0] and c[1]]
            or [c for c in candidates if c[0]]
            or [c for c in candidates if c[1]]
            or candidates
        )
        best_cover = max(c[2] for c in pool)
        chosen = min((c for c in pool if c[2] >= best_cover - 1), key=lambda c: (c[3], -c[2]))
        others = sorted(
            (c for c in candidates if c[4] is not chosen[4]),
            key=lambda c: (not c[0], -c[2], c[3]),
        )
        ids = [p.point_id for column in columns[k : k + chosen[2]] for p in column]
        stations.append(
            Station(
                index=len(stations),
                wall_id=wall.wall_id,
                pose=chosen[4],
                alternatives=[c[4] for c in others[: cfg.max_alternatives]],
                point_ids=ids,
            )
        )
        k += chosen[2]
    return RoomPlan(
        walls=list(all_walls),
        points=points,
        stations=stations,
        blocked=blocked,
        blocked_parts=_blocked_parts(points, blocked, spec.spacing),
        ranges=ranges,
        heights=heights,
        band=band,
    )


def _with_id(point: ScanPoint, point_id: int) -> ScanPoint:
    return ScanPoint(
        point.wall_id, point.u, point.v, point.column, point.position, point.into_wall, point_id
    )


class _Columns:
    """Points grouped by column with flat arrays for vectorised reach checks."""

    def __init__(self, columns: list[list[ScanPoint]], window: int) -> None:
        self.columns = columns
        self.window = window
        flat = [p for column in columns for p in column]
        self.positions = np.array([p.position for p in flat], dtype=np.float64).reshape(-1, 3)
        self.into = np.array([p.into_wall for p in flat], dtype=np.float64).reshape(-1, 2)
        sizes = [len(column) for column in columns]
        self.starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def covered(self, start: int, pose: SE2, reach: ReachModel, grid: GridMap | None = None) -> int:
        """Number of consecutive columns from ``start`` whose every point ``pose`` reaches
        (and, with ``grid``, sees over free floor: see :func:`arm_clear`)."""
        stop = min(len(self.columns), start + self.window)
        lo, hi = int(self.starts[start]), int(self.starts[stop])
        ok = reach.reachable(pose, self.positions[lo:hi], self.into[lo:hi])
        if grid is not None and hi > lo:
            ok &= arm_clear(grid, pose, self.positions[lo:hi])
        per_column = (
            np.logical_and.reduceat(ok, self.starts[start:stop] - lo)
            if hi > lo
            else np.array([], dtype=bool)
        )
        failing = np.nonzero(~per_column)[0]
        return int(failing[0]) if len(failing) else stop - start


def _blocked_parts(
    points: list[ScanPoint], blocked: dict[int, str], spacing: float
) -> list[BlockedPart]:
    parts: list[BlockedPart] = []
    for p in points:
        if p.point_id not in blocked:
            continue
        last = parts[-1] if parts else None
        if last is not None and last.wall_id == p.wall_id and p.u - last.u_end <= spacing * 1.5:
            parts[-1] = BlockedPart(last.wall_id, last.u_start, max(last.u_end, p.u), last.reason)
        elif last is not None and last.wall_id == p.wall_id and abs(p.u - last.u_end) < 1e-9:
            continue
        else:
            parts.append(BlockedPart(p.wall_id, p.u, p.u, blocked[p.point_id]))
    return parts


def next_station_start(last_u: float, overlap: float) -> float:
    """Along-wall coordinate where the next section starts: the last scan point minus the overlap."""
    return last_u - overlap
