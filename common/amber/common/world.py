"""World files: load and validate ``worlds/*.toml``.

Every error is a :class:`~amber.common.errors.WorldError` whose message names the
file and the key (``worlds/x.toml: obstacles[1].radius: must be > 0``). Unknown keys
are errors. Only the sim and evaluation code read sources and obstacles; the pipeline
sees sensors and the map.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from amber.common.errors import WorldError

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
    """A box (``size`` x, y, z extents) or a cylinder (``radius``, ``height``) on the floor."""

    shape: Literal["box", "cylinder"]
    center: Point2
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    height: float = 0.0
    yaw: float = 0.0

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
    """A point source ``depth`` m behind the wall face point ``position`` (m, ``map``).

    ``dose_rate_1m``: ambient dose rate at 1 m, unshielded, µSv/h.
    """

    position: tuple[float, float, float]
    dose_rate_1m: float
    depth: float = 0.0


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


class _Reader:
    """Typed access to a TOML table that records which keys were read."""

    def __init__(self, file: str, table: dict[str, Any], prefix: str) -> None:
        self.file = file
        self.table = table
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def fail(self, name: str, problem: str) -> WorldError:
        return WorldError(f"{self.file}: {self.key(name)}: {problem}", code="invalid_world")

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str, default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.table:
            if default is ...:
                raise self.fail(name, "missing required key")
            return default
        return self.table[name]

    def number(
        self, name: str, default: Any = ..., *, minimum: float | None = None, positive: bool = False
    ) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(name, f"must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(name, "must be finite")
        if positive and value <= 0:
            raise self.fail(name, f"must be > 0, got {value}")
        if minimum is not None and value < minimum:
            raise self.fail(name, f"must be >= {minimum}, got {value}")
        return value

    def vector(self, name: str, length: int, default: Any = ...) -> tuple[float, ...]:
        value = self.raw(name, default)
        if not isinstance(value, list) or len(value) != length:
            raise self.fail(name, f"must be a list of {length} numbers")
        out = []
        for i, item in enumerate(value):
            if (
                isinstance(item, bool)
                or not isinstance(item, int | float)
                or not math.isfinite(item)
            ):
                raise self.fail(f"{name}[{i}]", "must be a finite number")
            out.append(float(item))
        return tuple(out)

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key")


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
    top = _Reader(file, data, "")
    name = top.raw("name", path.stem if path else "world")
    if not isinstance(name, str) or not name:
        raise top.fail("name", "must be a non-empty string")

    room_table = top.raw("room")
    if not isinstance(room_table, dict):
        raise top.fail("room", "must be a table")
    room_reader = _Reader(file, room_table, "room.")
    outline_raw = room_reader.raw("outline")
    if not isinstance(outline_raw, list) or len(outline_raw) < 3:
        raise room_reader.fail("outline", "must be a list of at least 3 [x, y] points")
    outline: list[Point2] = []
    for i, point in enumerate(outline_raw):
        if (
            not isinstance(point, list)
            or len(point) != 2
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in point
            )
        ):
            raise room_reader.fail(f"outline[{i}]", "must be [x, y] with finite numbers")
        outline.append((float(point[0]), float(point[1])))
    n = len(outline)
    for i in range(n):
        if math.dist(outline[i], outline[(i + 1) % n]) < 0.05:
            raise room_reader.fail(f"outline[{i}]", "wall shorter than 5 cm (repeated point?)")
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _segments_cross(outline[i], outline[(i + 1) % n], outline[j], outline[(j + 1) % n]):
                raise room_reader.fail(
                    "outline", f"is not a simple polygon: edge {i} crosses edge {j}"
                )
    if signed_area(outline) <= 0:
        raise room_reader.fail("outline", "must be counter-clockwise (inner wall faces, CCW)")
    room = Room(
        outline=tuple(outline),
        wall_height=room_reader.number("wall_height", 2.0, positive=True),
        wall_thickness=room_reader.number("wall_thickness", 0.15, positive=True),
        attenuation_per_m=room_reader.number("attenuation_per_m", 0.0, minimum=0.0),
    )
    room_reader.finish()

    obstacles: list[Obstacle] = []
    obstacle_list = top.raw("obstacles", [])
    if not isinstance(obstacle_list, list):
        raise top.fail("obstacles", "must be an array of tables ([[obstacles]])")
    for i, table in enumerate(obstacle_list):
        reader = _Reader(file, table if isinstance(table, dict) else {}, f"obstacles[{i}].")
        if not isinstance(table, dict):
            raise reader.fail("", "must be a table")
        shape = reader.raw("shape")
        center = reader.vector("center", 2)
        if shape == "box":
            size = reader.vector("size", 3)
            if min(size) <= 0:
                raise reader.fail("size", "extents must be > 0")
            obstacle = Obstacle(
                "box",
                (center[0], center[1]),
                size=(size[0], size[1], size[2]),
                yaw=reader.number("yaw", 0.0),
            )
        elif shape == "cylinder":
            obstacle = Obstacle(
                "cylinder",
                (center[0], center[1]),
                radius=reader.number("radius", positive=True),
                height=reader.number("height", positive=True),
            )
        else:
            raise reader.fail("shape", f"must be 'box' or 'cylinder', got {shape!r}")
        reader.finish()
        if not point_in_polygon(obstacle.center, room.outline):
            raise reader.fail("center", "is outside the room")
        obstacles.append(obstacle)

    sources: list[Source] = []
    source_list = top.raw("sources", [])
    if not isinstance(source_list, list):
        raise top.fail("sources", "must be an array of tables ([[sources]])")
    for i, table in enumerate(source_list):
        reader = _Reader(file, table if isinstance(table, dict) else {}, f"sources[{i}].")
        if not isinstance(table, dict):
            raise reader.fail("", "must be a table")
        position = reader.vector("position", 3)
        source = Source(
            position=(position[0], position[1], position[2]),
            dose_rate_1m=reader.number("dose_rate_1m", positive=True),
            depth=reader.number("depth", 0.0, minimum=0.0),
        )
        reader.finish()
        distance = min(
            _point_segment_distance((position[0], position[1]), a, b) for a, b in room.walls()
        )
        if distance > 0.02:
            raise reader.fail(
                "position", f"must lie on a wall's inner face (it is {distance:.3f} m away)"
            )
        if not 0.0 <= position[2] <= room.wall_height:
            raise reader.fail("position", "height must be between 0 and wall_height")
        if source.depth > room.wall_thickness:
            raise reader.fail("depth", "must not exceed room.wall_thickness")
        sources.append(source)

    background = 0.1
    if top.has("radiation"):
        table = top.raw("radiation")
        if not isinstance(table, dict):
            raise top.fail("radiation", "must be a table")
        reader = _Reader(file, table, "radiation.")
        background = reader.number("background", 0.1, minimum=0.0)
        reader.finish()

    start = (0.0, 0.0, 0.0)
    if top.has("robot"):
        table = top.raw("robot")
        if not isinstance(table, dict):
            raise top.fail("robot", "must be a table")
        reader = _Reader(file, table, "robot.")
        vec = reader.vector("start", 3)
        start = (vec[0], vec[1], vec[2])
        reader.finish()
        if not point_in_polygon(start[:2], room.outline):
            raise reader.fail("start", "is outside the room")
    else:
        top.used.add("robot")
    top.finish()
    return World(
        name=name,
        room=room,
        obstacles=tuple(obstacles),
        sources=tuple(sources),
        background=background,
        start=start,
        path=path,
    )
