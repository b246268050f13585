"""World files: load and validate ``worlds/*.toml``.

Every error is a :class:`~amber.common.errors.WorldError` whose message names the
file and the key (``worlds/x.toml: obstacles[1].radius: Expected `float` > 0.0``).
Unknown keys are errors. The file's layout is a set of msgspec Structs (types, ranges,
required and unknown keys); the geometric checks are written by hand. Only the sim and evaluation code read sources and obstacles; the pipeline
sees sensors and the map.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from amber.common.errors import WorldError
from amber.common.messages._base import FINITE_LIMIT

Point2 = tuple[float, float]


@dataclass(frozen=True)
class Room:
    """The room: inner wall faces as a CCW simple polygon in ``map`` (m)."""

    outline: tuple[Point2, ...]
    wall_height: float = 2.0
    wall_thickness: float = 0.15
    attenuation_per_m: float = 0.0

    def walls(self) -> list[tuple[Point2, Point2]]:
        """Wall faces as (start, end) segments, CCW; the room interior is on the left."""
        pts = self.outline
        return [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]

    def perimeter(self) -> float:
        """Total length of the wall faces, m."""
        return sum(math.dist(a, b) for a, b in self.walls())


@dataclass(frozen=True)
class Obstacle:
    """A box (``size`` x, y, z extents) or a cylinder (``radius``, ``height``) on the floor.

    ``sensed`` false: an obstacle no lidar or depth camera sees (glass, a thin mesh); the
    robot's safety controller still measures it, so it stands for the space the planners
    cannot know about.
    """

    shape: Literal["box", "cylinder"]
    center: Point2
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    height: float = 0.0
    yaw: float = 0.0
    sensed: bool = True

    @property
    def top(self) -> float:
        """Height of the top face, m."""
        return self.size[2] if self.shape == "box" else self.height

    def footprint(self, segments: int = 24) -> list[Point2]:
        """Outline on the floor as a CCW polygon (a cylinder as a ``segments``-gon)."""
        cx, cy = self.center
        if self.shape == "cylinder":
            return [
                (
                    cx + self.radius * math.cos(2 * math.pi * k / segments),
                    cy + self.radius * math.sin(2 * math.pi * k / segments),
                )
                for k in range(segments)
            ]
        hx, hy = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in corners]


@dataclass(frozen=True)
class Source:
    """A source ``depth`` m behind the wall face point ``position`` (m, ``map``).

    ``dose_rate_1m``: ambient dose rate at 1 m, unshielded, µSv/h. ``radius``: 0 for a
    point source, else the radius (m) of a uniform disc parallel to the wall face (the
    realistic radiation model only; the simple one puts it all at the centre).
    """

    position: tuple[float, float, float]
    dose_rate_1m: float
    depth: float = 0.0
    radius: float = 0.0


@dataclass(frozen=True)
class World:
    """A loaded world file."""

    name: str
    room: Room
    obstacles: tuple[Obstacle, ...] = ()
    sources: tuple[Source, ...] = ()
    background: float = 0.1
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path: Path | None = field(default=None, compare=False)
    radiation_model: Literal["simple", "realistic"] = "realistic"
    """The sim's radiation physics (``[radiation] model``): ``realistic`` (build-up,
    detector response, dead time, disc sources) or ``simple`` (narrow-beam point kernel)."""

    def source_points(self) -> list[tuple[float, float, float]]:
        """True source positions including depth behind the face, m, ``map``."""
        out = []
        for source in self.sources:
            nx, ny = wall_normal_at(self.room, source.position[:2])
            out.append(
                (
                    source.position[0] - nx * source.depth,
                    source.position[1] - ny * source.depth,
                    source.position[2],
                )
            )
        return out


def wall_normal_at(room: Room, point: Point2) -> Point2:
    """Inward unit normal of the wall face nearest to ``point``."""
    best = (math.inf, (0.0, 0.0))
    for (ax, ay), (bx, by) in room.walls():
        d = _point_segment_distance(point, (ax, ay), (bx, by))
        if d < best[0]:
            length = math.hypot(bx - ax, by - ay)
            best = (d, (-(by - ay) / length, (bx - ax) / length))
    return best[1]


def _point_segment_distance(p: Point2, a: Point2, b: Point2) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    t = max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / (dx * dx + dy * dy)))
    return math.hypot(p[0] - (ax + t * dx), p[1] - (ay + t * dy))


def point_in_polygon(point: Point2, polygon: tuple[Point2, ...] | list[Point2]) -> bool:
    """Even-odd rule point-in-polygon test."""
    x, y = point
    inside = False
    n = len(polygon)
    for i in range(n):
        x1, y1 = polygon[i]
        x2, y2 = polygon[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def signed_area(polygon: tuple[Point2, ...] | list[Point2]) -> float:
    """Shoelace signed area, m² (> 0 for CCW)."""
    n = len(polygon)
    return 0.5 * sum(
        polygon[i][0] * polygon[(i + 1) % n][1] - polygon[(i + 1) % n][0] * polygon[i][1]
        for i in range(n)
    )


def _segments_cross(a: Point2, b: Point2, c: Point2, d: Point2) -> bool:
    def orient(p: Point2, q: Point2, r: Point2) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return (o1 * o2 < 0) and (o3 * o4 < 0)


# ----------------------------------------------------------------- file schema
# The TOML layout as msgspec Structs: types, finiteness, ranges, required and unknown
# keys are checked by msgspec; only the geometric checks (simple CCW outline, things
# inside the room, sources on a wall face) are written by hand below.

_Number = Annotated[float, Meta(ge=-FINITE_LIMIT, le=FINITE_LIMIT)]
_PositiveNumber = Annotated[float, Meta(gt=0.0, le=FINITE_LIMIT)]
_NonNegative = Annotated[float, Meta(ge=0.0, le=FINITE_LIMIT)]
_XY = tuple[_Number, _Number]
_XYZ = tuple[_Number, _Number, _Number]


class _RoomFile(msgspec.Struct, forbid_unknown_fields=True):
    outline: Annotated[list[_XY], Meta(min_length=3)]
    wall_height: _PositiveNumber = 2.0
    wall_thickness: _PositiveNumber = 0.15
    attenuation_per_m: _NonNegative = 0.0


class _BoxFile(msgspec.Struct, tag_field="shape", tag="box", forbid_unknown_fields=True):
    center: _XY
    size: tuple[_PositiveNumber, _PositiveNumber, _PositiveNumber]
    yaw: _Number = 0.0
    sensed: bool = True


class _CylinderFile(msgspec.Struct, tag_field="shape", tag="cylinder", forbid_unknown_fields=True):
    center: _XY
    radius: _PositiveNumber
    height: _PositiveNumber
    sensed: bool = True


class _SourceFile(msgspec.Struct, forbid_unknown_fields=True):
    position: _XYZ
    dose_rate_1m: _PositiveNumber
    depth: _NonNegative = 0.0
    radius: _NonNegative = 0.0


class _RadiationFile(msgspec.Struct, forbid_unknown_fields=True):
    background: _NonNegative = 0.1
    model: Literal["simple", "realistic"] = "realistic"


class _RobotFile(msgspec.Struct, forbid_unknown_fields=True):
    start: _XYZ


class _WorldFile(msgspec.Struct, forbid_unknown_fields=True):
    room: _RoomFile
    name: Annotated[str, Meta(min_length=1)] | None = None
    obstacles: list[_BoxFile | _CylinderFile] = msgspec.field(default_factory=list)
    sources: list[_SourceFile] = msgspec.field(default_factory=list)
    radiation: _RadiationFile = msgspec.field(default_factory=_RadiationFile)
    robot: _RobotFile | None = None


_ERROR_RE = re.compile(r"^(?P<message>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.DOTALL)


def _schema_error(file: str, error: msgspec.ValidationError) -> WorldError:
    """``file: key: problem`` of a msgspec error (``$.obstacles[0].radius`` → ``obstacles[0].radius``)."""
    match = _ERROR_RE.match(str(error))
    assert match is not None
    message, key = match.group("message"), (match.group("path") or "").lstrip(".")
    named = re.match(r"^Object (contains unknown|missing required) field `([^`]+)`$", message)
    if named is not None:
        key = f"{key}.{named.group(2)}" if key else named.group(2)
        message = "unknown key" if named.group(1).startswith("contains") else "missing required key"
    elif key.endswith(".shape"):
        message = f"{message}: must be 'box' or 'cylinder'"
    return WorldError(f"{file}: {key or '(top level)'}: {message}", code="invalid_world")


def _fail(file: str, key: str, problem: str) -> WorldError:
    return WorldError(f"{file}: {key}: {problem}", code="invalid_world")


def load_world(path: str | Path) -> World:
    """Load and validate a world file.

    Raises:
        WorldError: naming the file and key of the first problem found.
    """
    path = Path(path)
    file = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WorldError(f"{file}: world file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(f"{file}: invalid TOML: {exc}") from exc
    return parse_world(data, file=file, path=path)


def parse_world(data: dict[str, Any], *, file: str = "<world>", path: Path | None = None) -> World:
    """Validate an already-parsed world table (see :func:`load_world`)."""
    try:
        raw = msgspec.convert(data, _WorldFile)
    except msgspec.ValidationError as exc:
        raise _schema_error(file, exc) from None
    name = raw.name if raw.name is not None else (path.stem if path else "world")

    outline = [(float(x), float(y)) for x, y in raw.room.outline]
    n = len(outline)
    for i in range(n):
        if math.dist(outline[i], outline[(i + 1) % n]) < 0.05:
            raise _fail(file, f"room.outline[{i}]", "wall shorter than 5 cm (repeated point?)")
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _segments_cross(outline[i], outline[(i + 1) % n], outline[j], outline[(j + 1) % n]):
                raise _fail(
                    file, "room.outline", f"is not a simple polygon: edge {i} crosses edge {j}"
                )
    if signed_area(outline) <= 0:
        raise _fail(file, "room.outline", "must be counter-clockwise (inner wall faces, CCW)")
    room = Room(
        outline=tuple(outline),
        wall_height=raw.room.wall_height,
        wall_thickness=raw.room.wall_thickness,
        attenuation_per_m=raw.room.attenuation_per_m,
    )

    obstacles: list[Obstacle] = []
    for i, shape in enumerate(raw.obstacles):
        center = (float(shape.center[0]), float(shape.center[1]))
        if isinstance(shape, _BoxFile):
            sx, sy, sz = shape.size
            obstacle = Obstacle(
                "box", center, size=(sx, sy, sz), yaw=shape.yaw, sensed=shape.sensed
            )
        else:
            obstacle = Obstacle(
                "cylinder",
                center,
                radius=shape.radius,
                height=shape.height,
                sensed=shape.sensed,
            )
        if not point_in_polygon(obstacle.center, room.outline):
            raise _fail(file, f"obstacles[{i}].center", "is outside the room")
        obstacles.append(obstacle)

    sources: list[Source] = []
    for i, item in enumerate(raw.sources):
        position = (float(item.position[0]), float(item.position[1]), float(item.position[2]))
        distance = min(
            _point_segment_distance((position[0], position[1]), a, b) for a, b in room.walls()
        )
        if distance > 0.02:
            raise _fail(
                file,
                f"sources[{i}].position",
                f"must lie on a wall's inner face (it is {distance:.3f} m away)",
            )
        if not 0.0 <= position[2] <= room.wall_height:
            raise _fail(file, f"sources[{i}].position", "height must be between 0 and wall_height")
        if item.depth > room.wall_thickness:
            raise _fail(file, f"sources[{i}].depth", "must not exceed room.wall_thickness")
        sources.append(
            Source(
                position=position,
                dose_rate_1m=item.dose_rate_1m,
                depth=item.depth,
                radius=item.radius,
            )
        )

    start = (0.0, 0.0, 0.0)
    if raw.robot is not None:
        start = (float(raw.robot.start[0]), float(raw.robot.start[1]), float(raw.robot.start[2]))
        if not point_in_polygon(start[:2], room.outline):
            raise _fail(file, "robot.start", "is outside the room")
    return World(
        name=name,
        room=room,
        obstacles=tuple(obstacles),
        sources=tuple(sources),
        background=raw.radiation.background,
        start=start,
        path=path,
        radiation_model=raw.radiation.model,
    )
