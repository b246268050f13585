"""Occupancy grids and the ROS ``map_server`` file format.

A map is a YAML file plus an image (PGM, PNG, ... anything Pillow reads)::

    image: default_room.pgm      # relative to the YAML file
    mode: trinary                # trinary | scale | raw   (optional, default trinary)
    resolution: 0.05             # m per cell
    origin: [x, y, yaw]          # pose of the lower-left cell's corner in ``map``, m / rad
    negate: 0                    # 1: white = occupied
    occupied_thresh: 0.65
    free_thresh: 0.196

Loading follows Nav2's ``map_io`` (the maintained ROS 2 map server), which agrees with
ROS 1 ``map_server`` except where noted:

* the image is flipped vertically (image row 0 is the *top*, grid row 0 the *bottom*);
* colour pixels are the mean of their colour channels (ROS 1 behaviour; an alpha channel
  is not part of the mean);
* ``shade = pixel / 255``, ``occ = shade if negate else 1 − shade``;
* trinary: ``occ > occupied_thresh`` → 100, ``occ < free_thresh`` → 0, else −1 (unknown);
* scale: as trinary at the ends, in between ``rint(100 (occ − free)/(occupied − free))``;
  a pixel that is not fully opaque is unknown;
* raw: the pixel value itself, 0–100, anything else unknown (Nav2: ``negate`` is ignored).

Note that the thresholds decide what 205 ("unknown" grey) means: with
``free_thresh: 0.25`` (Nav2's saver default, e.g. the depot map) 205 has
``occ = 50/255 ≈ 0.196 < 0.25`` and loads as *free*, exactly as both ROS map servers do.
Our saver therefore writes ``free_thresh: 0.196`` (ROS 1 ``map_saver``), which keeps 205
unknown on reload.

Saving (trinary) writes 254 free / 0 occupied / 205 unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray
from PIL import Image

from amber.common.errors import MapError
from amber.common.geometry import SE2, quaternion_to_yaw, yaw_to_quaternion
from amber.common.messages.core import MapMetaData, OccupancyGrid, Pose, Vector3

MapMode = Literal["trinary", "scale", "raw"]

FREE = 0
"""Grid value of a free cell."""
OCCUPIED = 100
"""Grid value of an occupied cell."""
UNKNOWN = -1
"""Grid value of an unknown cell."""

PIXEL_FREE = 254
PIXEL_OCCUPIED = 0
PIXEL_UNKNOWN = 205

SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196
"""Thresholds written by :func:`save_map` (ROS 1 ``map_saver``; 205 stays unknown)."""


@dataclass
class OccupancyMap:
    """A 2D occupancy grid in ``map``.

    Attributes:
        data: int8 array (height, width): 0–100 occupancy percent, −1 unknown. Row 0 is
            the bottom row (smallest y in the grid frame), as in ``nav_msgs/OccupancyGrid``.
        resolution: Cell size, m.
        origin: Pose of the outer corner of cell (0, 0) in ``map`` (x, y m, yaw rad).
        occupied_thresh, free_thresh: Thresholds (probability) this map was read with;
            :meth:`occupied` / :meth:`free` use them in percent.
    """

    data: NDArray[np.int8]
    resolution: float
    origin: SE2 = field(default_factory=SE2)
    occupied_thresh: float = SAVE_OCCUPIED_THRESH
    free_thresh: float = SAVE_FREE_THRESH

    def __post_init__(self) -> None:
        self.data = np.ascontiguousarray(self.data, dtype=np.int8)
        if self.data.ndim != 2 or self.data.size == 0:
            raise MapError(f"map data must be a non-empty 2D array, got shape {self.data.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"map resolution must be > 0, got {self.resolution}")

    @property
    def height(self) -> int:
        """Number of rows (cells along the grid's y)."""
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        """Number of columns (cells along the grid's x)."""
        return int(self.data.shape[1])

    def occupied(self) -> NDArray[np.bool_]:
        """Mask of cells whose occupancy is above ``occupied_thresh``."""
        return self.data > self.occupied_thresh * 100.0

    def free(self) -> NDArray[np.bool_]:
        """Mask of known cells whose occupancy is below ``free_thresh``."""
        return (self.data >= 0) & (self.data < self.free_thresh * 100.0)

    def unknown(self) -> NDArray[np.bool_]:
        """Mask of unknown cells."""
        return self.data < 0

    def counts(self) -> tuple[int, int, int]:
        """(free, occupied, unknown) cell counts by the map's own thresholds."""
        return int(self.free().sum()), int(self.occupied().sum()), int(self.unknown().sum())

    def world_to_grid(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 2) ``map`` points → continuous grid coordinates (col, row) in cells.

        Cell (c, r) covers [c, c+1) × [r, r+1); its centre is (c + 0.5, r + 0.5).
        """
        local = self.origin.inverse().apply(points)
        return local / self.resolution

    def grid_to_world(self, cells: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, 2) continuous grid coordinates (col, row) → ``map`` points, m."""
        return self.origin.apply(np.asarray(cells, dtype=np.float64) * self.resolution)

    def cell_centers(self, mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        """``map`` coordinates (N, 2) of the centres of the cells in ``mask``."""
        rows, cols = np.nonzero(mask)
        return self.grid_to_world(np.column_stack([cols + 0.5, rows + 0.5]))

    def to_message(self, stamp: float = 0.0, frame_id: str = "map") -> OccupancyGrid:
        """The map as a ``nav_msgs/OccupancyGrid`` message."""
        q = yaw_to_quaternion(self.origin.yaw)
        info = MapMetaData(
            resolution=self.resolution,
            width=self.width,
            height=self.height,
            origin=Pose(position=Vector3(self.origin.x, self.origin.y, 0.0), orientation=q),
            map_load_time=stamp,
        )
        return OccupancyGrid(stamp=stamp, frame_id=frame_id, info=info, data=self.data.tobytes())

    @classmethod
    def from_message(cls, message: OccupancyGrid) -> OccupancyMap:
        """Inverse of :meth:`to_message`."""
        info = message.info
        data = np.frombuffer(message.data, dtype=np.int8).reshape(info.height, info.width).copy()
        origin = SE2(
            info.origin.position.x,
            info.origin.position.y,
            quaternion_to_yaw(info.origin.orientation),
        )
        return cls(data=data, resolution=info.resolution, origin=origin)


@dataclass(frozen=True)
class MapMetadata:
    """The fields of a map_server YAML file (paths resolved)."""

    image: Path
    resolution: float
    origin: SE2
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: MapMode


def _number(doc: dict[str, Any], key: str, file: str) -> float:
    if key not in doc:
        raise MapError(f"{file}: missing required key {key!r}")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"{file}: {key} must be a finite number, got {value!r}")
    return float(value)


def read_metadata(yaml_path: str | Path) -> MapMetadata:
    """Parse and check a map_server YAML file.

    Raises:
        MapError: naming the file and key.
    """
    path = Path(yaml_path)
    file = str(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapError(f"{file}: map file not found") from None
    except yaml.YAMLError as exc:
        raise MapError(f"{file}: invalid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise MapError(f"{file}: must be a YAML mapping")
    image = doc.get("image")
    if not isinstance(image, str) or not image:
        raise MapError(f"{file}: image must be a file name")
    resolution = _number(doc, "resolution", file)
    if resolution <= 0:
        raise MapError(f"{file}: resolution must be > 0, got {resolution}")
    origin = doc.get("origin")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in origin
        )
    ):
        raise MapError(f"{file}: origin must be [x, y, yaw] with finite numbers, got {origin!r}")
    negate_raw = doc.get("negate", 0)
    if negate_raw not in (0, 1, True, False):
        raise MapError(f"{file}: negate must be 0 or 1, got {negate_raw!r}")
    occupied_thresh = _number(doc, "occupied_thresh", file)
    free_thresh = _number(doc, "free_thresh", file)
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise MapError(
            f"{file}: need 0 <= free_thresh <= occupied_thresh <= 1, got {free_thresh}, {occupied_thresh}"
        )
    mode = doc.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"{file}: mode must be trinary, scale or raw, got {mode!r}")
    image_path = Path(image) if Path(image).is_absolute() else path.parent / image
    return MapMetadata(
        image=image_path,
        resolution=resolution,
        origin=SE2(float(origin[0]), float(origin[1]), float(origin[2])),
        negate=bool(negate_raw),
        occupied_thresh=occupied_thresh,
        free_thresh=free_thresh,
        mode=mode,
    )


def _read_pixels(image_path: Path) -> tuple[NDArray[np.float64], NDArray[np.bool_] | None]:
    """Grey value 0–255 per pixel (mean of colour channels) and an opacity mask, top row first."""
    try:
        with Image.open(image_path) as opened:
            opened.load()
            image: Image.Image = opened
            if image.mode == "P":
                image = image.convert("RGBA")
            elif image.mode in ("1", "I", "I;16", "F"):
                image = image.convert("L")
            mode = image.mode
            array = np.asarray(image)
    except FileNotFoundError:
        raise MapError(f"{image_path}: map image not found") from None
    except OSError as exc:
        raise MapError(f"{image_path}: cannot read map image: {exc}") from exc
    if mode == "L":
        return array.astype(np.float64), None
    if mode == "LA":
        return array[..., 0].astype(np.float64), array[..., 1] == 255
    if mode in ("RGB", "YCbCr", "HSV", "LAB"):
        if mode != "RGB":
            raise MapError(f"{image_path}: unsupported image mode {mode}")
        return array[..., :3].astype(np.float64).mean(axis=2), None
    if mode == "RGBA":
        return array[..., :3].astype(np.float64).mean(axis=2), array[..., 3] == 255
    raise MapError(f"{image_path}: unsupported image mode {mode}")


def pixels_to_grid(
    grey: NDArray[np.float64],
    opaque: NDArray[np.bool_] | None,
    *,
    mode: MapMode,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> NDArray[np.int8]:
    """Apply the map_server rules to image pixels (top row first) → grid (bottom row first)."""
    shade = grey / 255.0
    out = np.full(grey.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":
        value = np.rint(grey)
        valid = (value >= 0) & (value <= 100)
        out[valid] = value[valid].astype(np.int8)
    else:
        occ = shade if negate else 1.0 - shade
        occupied = occ > occupied_thresh
        free = occ < free_thresh
        out[occupied] = OCCUPIED
        out[free] = FREE
        if mode == "scale":
            middle = ~(occupied | free)
            span = occupied_thresh - free_thresh
            if span > 0:
                out[middle] = np.rint((occ[middle] - free_thresh) / span * 100.0).astype(np.int8)
            if opaque is not None:
                out[~opaque] = UNKNOWN
    return np.ascontiguousarray(out[::-1])


def load_map(yaml_path: str | Path) -> OccupancyMap:
    """Load a map_server map (YAML + image).

    Raises:
        MapError: if the YAML or the image is missing or invalid.
    """
    meta = read_metadata(yaml_path)
    grey, opaque = _read_pixels(meta.image)
    data = pixels_to_grid(
        grey,
        opaque,
        mode=meta.mode,
        negate=meta.negate,
        occupied_thresh=meta.occupied_thresh,
        free_thresh=meta.free_thresh,
    )
    return OccupancyMap(
        data=data,
        resolution=meta.resolution,
        origin=meta.origin,
        occupied_thresh=meta.occupied_thresh,
        free_thresh=meta.free_thresh,
    )


def grid_to_pixels(grid: OccupancyMap, mode: MapMode = "trinary") -> NDArray[np.uint8]:
    """Image pixels (top row first) that :func:`load_map` reads back as ``grid``.

    trinary: 254 free (value ≤ rint(100·free)), 0 occupied (value ≥ rint(100·occupied)),
    205 otherwise; raw: the value, 255 unknown; scale: ``255 (1 − value/100)``, 205 unknown.
    """
    values = grid.data.astype(np.int16)
    pixels = np.full(values.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    known = values >= 0
    if mode == "trinary":
        pixels[known & (values <= round(SAVE_FREE_THRESH * 100))] = PIXEL_FREE
        pixels[known & (values >= round(SAVE_OCCUPIED_THRESH * 100))] = PIXEL_OCCUPIED
    elif mode == "raw":
        pixels[:] = 255
        pixels[known] = values[known].astype(np.uint8)
    else:
        pixels[known] = np.rint(255.0 * (1.0 - values[known] / 100.0)).astype(np.uint8)
    return np.ascontiguousarray(pixels[::-1])


def save_map(
    grid: OccupancyMap,
    yaml_path: str | Path,
    *,
    mode: MapMode = "trinary",
    image_format: str | None = None,
) -> Path:
    """Save ``grid`` as a map_server map: ``yaml_path`` plus an image beside it.

    Args:
        grid: The map.
        yaml_path: Output YAML path; the image gets the same stem.
        mode: Image encoding (see :func:`grid_to_pixels`); trinary is what ROS tools save.
        image_format: ``"pgm"`` (default) or ``"png"``.

    Returns:
        The image path.
    """
    yaml_path = Path(yaml_path)
    fmt = (image_format or "pgm").lower()
    if fmt not in ("pgm", "png"):
        raise MapError(f"image format must be pgm or png, got {image_format!r}")
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    image_path = yaml_path.with_suffix(f".{fmt}")
    pixels = grid_to_pixels(grid, mode)
    Image.fromarray(pixels, mode="L").save(image_path)
    doc = {
        "image": image_path.name,
        "mode": mode,
        "resolution": float(grid.resolution),
        "origin": [float(grid.origin.x), float(grid.origin.y), float(grid.origin.yaw)],
        "negate": 0,
        "occupied_thresh": SAVE_OCCUPIED_THRESH,
        "free_thresh": SAVE_FREE_THRESH,
    }
    yaml_path.write_text(
        yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8"
    )
    return image_path
