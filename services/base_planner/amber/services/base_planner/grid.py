"""Occupancy grids for the base planner: layout, cell/world conversion, map files.

A :class:`GridMap` mirrors ``nav_msgs/OccupancyGrid``: ``data[row, col]`` with row 0 at
the map origin (lowest y), values 0–100 occupancy percent and −1 unknown. Cell (c, r)
covers ``[ox + c·res, ox + (c+1)·res) × [oy + r·res, oy + (r+1)·res)`` in ``map`` (m);
its centre is at ``+ res/2``. Only axis-aligned origins (yaw 0) are supported, as in
costmap_2d.

:func:`load_map_yaml` reads ROS ``map_server`` YAML + PGM/PNG through the
localisation service's map loader.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from amber.common.errors import ConfigError
from amber.common.geometry import yaw_to_quaternion
from amber.common.messages.core import MapMetaData, OccupancyGrid, Pose, Vector3

OCCUPIED = 100
FREE = 0
UNKNOWN = -1


class CellFrame:
    """Cell ↔ ``map`` conversions of a row-major grid whose cell (0, 0) has its corner at
    (``origin_x``, ``origin_y``) m, cells ``resolution`` m wide; shared by every grid here."""

    resolution: float
    origin_x: float
    origin_y: float

    def _shape(self) -> tuple[int, ...]:
        raise NotImplementedError

    @property
    def height(self) -> int:
        """Rows (y)."""
        return int(self._shape()[0])

    @property
    def width(self) -> int:
        """Columns (x)."""
        return int(self._shape()[1])

    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(col, row) of the cell containing ``map`` point (x, y); may lie off the grid."""
        return (
            math.floor((x - self.origin_x) / self.resolution),
            math.floor((y - self.origin_y) / self.resolution),
        )

    def cell_to_world(self, col: float, row: float) -> tuple[float, float]:
        """``map`` position (m) of the centre of cell (col, row)."""
        return (
            self.origin_x + (col + 0.5) * self.resolution,
            self.origin_y + (row + 0.5) * self.resolution,
        )

    def contains(self, col: int, row: int) -> bool:
        """True if (col, row) is on the grid."""
        return 0 <= col < self.width and 0 <= row < self.height


@dataclass
class GridMap(CellFrame):
    """An occupancy grid in ``map``.

    Attributes:
        data: (height, width) int8, 0–100 occupancy percent, −1 unknown; row 0 at ``origin_y``.
        resolution: Cell size, m.
        origin_x, origin_y: ``map`` position of the outer corner of cell (0, 0), m.
    """

    data: NDArray[np.int8]
    resolution: float
    origin_x: float = 0.0
    origin_y: float = 0.0

    def _shape(self) -> tuple[int, ...]:
        return self.data.shape

    @classmethod
    def from_message(cls, grid: OccupancyGrid) -> GridMap:
        """From a ``nav_msgs/OccupancyGrid``-layout message (origin yaw must be 0).

        Raises:
            ConfigError: if the origin is rotated.
        """
        q = grid.info.origin.orientation
        if abs(q.z) > 1e-6 or abs(q.x) > 1e-6 or abs(q.y) > 1e-6:
            raise ConfigError("rotated map origins are not supported by the base planner")
        data = np.frombuffer(grid.data, dtype=np.int8).reshape(grid.info.height, grid.info.width)
        return cls(
            data=data.copy(),
            resolution=grid.info.resolution,
            origin_x=grid.info.origin.position.x,
            origin_y=grid.info.origin.position.y,
        )

    def to_message(self, stamp: float = 0.0) -> OccupancyGrid:
        """As a ``nav_msgs/OccupancyGrid`` message in ``map``."""
        return OccupancyGrid(
            stamp=stamp,
            frame_id="map",
            info=MapMetaData(
                resolution=self.resolution,
                width=self.width,
                height=self.height,
                origin=Pose(
                    position=Vector3(self.origin_x, self.origin_y, 0.0),
                    orientation=yaw_to_quaternion(0.0),
                ),
            ),
            data=self.data.astype(np.int8).tobytes(),
        )


def from_occupancy_map(grid: object) -> GridMap:
    """From the localisation service's ``OccupancyMap`` (origin yaw must be 0).

    Raises:
        ConfigError: if the origin is rotated.
    """
    origin = grid.origin  # type: ignore[attr-defined]
    if abs(origin.yaw) > 1e-9:
        raise ConfigError("rotated map origins are not supported by the base planner")
    return GridMap(
        data=np.ascontiguousarray(grid.data, dtype=np.int8),  # type: ignore[attr-defined]
        resolution=float(grid.resolution),  # type: ignore[attr-defined]
        origin_x=float(origin.x),
        origin_y=float(origin.y),
    )


def load_map_yaml(path: str | Path) -> GridMap:
    """Load a ROS ``map_server`` map (YAML + PGM/PNG) with the localisation service's
    map server loader, so planner and localisation read maps identically.

    Raises:
        ConfigError: if the map is missing, invalid or rotated (``MapError`` is re-raised
            as ``ConfigError`` with its message).
    """
    from amber.common.occupancy import load_map

    try:
        return from_occupancy_map(load_map(path))
    except ConfigError:
        raise
    except Exception as exc:  # MapError or OSError: one clear config error
        raise ConfigError(f"{path}: {exc}") from exc
