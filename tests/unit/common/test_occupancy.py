"""Map IO: map_server semantics, round trips and real ROS maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from amber.common.geometry import SE2
from amber.common.occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    OccupancyMap,
    load_map,
    save_map,
)
from amber.services.localization.errors import MapError

ROS_MAPS = Path(__file__).resolve().parents[2] / "fixtures" / "ros_maps"


def _random_grid(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    return rng.choice(np.array([FREE, OCCUPIED, UNKNOWN], dtype=np.int8), size=shape)


@pytest.mark.parametrize("fmt", ["pgm", "png"])
def test_round_trip_keeps_grid_origin_and_yaw(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(3)
    grid = OccupancyMap(_random_grid(rng, (37, 53)), 0.05, SE2(-1.25, 2.5, 0.3))
    image = save_map(grid, tmp_path / "m.yaml", image_format=fmt)
    assert image.suffix == f".{fmt}"
    loaded = load_map(tmp_path / "m.yaml")
    np.testing.assert_array_equal(loaded.data, grid.data)
    assert loaded.resolution == grid.resolution
    assert loaded.origin == grid.origin
    # The origin's yaw is honoured: cell (0, 0)'s far corner lies along the rotated axes.
    corner = loaded.grid_to_world(np.array([[1.0, 0.0]]))[0]
    assert corner == pytest.approx([-1.25 + 0.05 * math.cos(0.3), 2.5 + 0.05 * math.sin(0.3)])


def test_saved_pixels_follow_map_saver_convention(tmp_path: Path) -> None:
    data = np.array([[FREE, OCCUPIED], [UNKNOWN, FREE]], dtype=np.int8)
    save_map(OccupancyMap(data, 0.1), tmp_path / "m.yaml")
    pixels = np.asarray(Image.open(tmp_path / "m.pgm"))
    # Image row 0 is the top (grid row 1): flipped vertically.
    np.testing.assert_array_equal(pixels, [[205, 254], [254, 0]])
    doc = yaml.safe_load((tmp_path / "m.yaml").read_text())
    assert doc["image"] == "m.pgm" and doc["mode"] == "trinary" and doc["negate"] == 0


def _write(tmp_path: Path, pixels: np.ndarray, **meta: object) -> Path:
    mode = "RGBA" if pixels.ndim == 3 else "L"
    Image.fromarray(pixels.astype(np.uint8), mode=mode).save(tmp_path / "img.png")
    doc = {
        "image": "img.png",
        "resolution": 0.1,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        **meta,
    }
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "m.yaml"


def test_trinary_negate_flips_meaning(tmp_path: Path) -> None:
    path = _write(tmp_path, np.array([[0, 255, 128]]), negate=1)
    np.testing.assert_array_equal(load_map(path).data, [[FREE, OCCUPIED, UNKNOWN]])


def test_scale_mode_interpolates_and_alpha_is_unknown(tmp_path: Path) -> None:
    grey = np.array([255, 0, 153, 153])
    alpha = np.array([255, 255, 255, 0])
    rgba = np.stack([grey, grey, grey, alpha], axis=-1)[None, :, :]
    path = _write(tmp_path, rgba, mode="scale", free_thresh=0.2, occupied_thresh=0.8)
    occ = 1 - 153 / 255
    expected_mid = round((occ - 0.2) / 0.6 * 100)
    np.testing.assert_array_equal(load_map(path).data, [[FREE, OCCUPIED, expected_mid, UNKNOWN]])


def test_raw_mode_passes_values_through(tmp_path: Path) -> None:
    path = _write(tmp_path, np.array([[0, 42, 100, 101, 255]]), mode="raw")
    np.testing.assert_array_equal(load_map(path).data, [[0, 42, 100, UNKNOWN, UNKNOWN]])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"resolution": -1}, "resolution"),
        ({"origin": [0, 0]}, "origin"),
        ({"mode": "fancy"}, "mode"),
        ({"image": "missing.png"}, "not found"),
        ({"free_thresh": 0.9}, "free_thresh"),
    ],
)
def test_bad_yaml_is_a_clear_error(tmp_path: Path, change: dict[str, object], message: str) -> None:
    path = _write(tmp_path, np.zeros((2, 2)), **change)
    with pytest.raises(MapError, match=message):
        load_map(path)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-50, 50),
    y=st.floats(-50, 50),
    yaw=st.floats(-math.pi, math.pi),
    col=st.floats(0, 100),
    row=st.floats(0, 100),
)
def test_grid_world_transforms_invert(
    x: float, y: float, yaw: float, col: float, row: float
) -> None:
    grid = OccupancyMap(np.zeros((2, 2), dtype=np.int8), 0.05, SE2(x, y, yaw))
    world = grid.grid_to_world(np.array([[col, row]]))
    np.testing.assert_allclose(grid.world_to_grid(world), [[col, row]], atol=1e-6)


def _expected_counts(yaml_path: Path) -> tuple[int, int, int, int, int, float]:
    """Counts computed straight from the raw image and the YAML thresholds (trinary)."""
    doc = yaml.safe_load(yaml_path.read_text())
    pixels = np.asarray(Image.open(yaml_path.parent / doc["image"]).convert("L"), dtype=np.float64)
    occ = (255.0 - pixels) / 255.0 if not doc.get("negate", 0) else pixels / 255.0
    occupied = int((occ > doc["occupied_thresh"]).sum())
    free = int((occ < doc["free_thresh"]).sum())
    unknown = pixels.size - occupied - free
    return pixels.shape[1], pixels.shape[0], free, occupied, unknown, float(doc["resolution"])


@pytest.mark.parametrize(
    ("name", "size"),
    [("depot", (604, 307)), ("warehouse", (1006, 1674)), ("tb3_sandbox", (384, 384))],
)
def test_shared_ros_maps_load_exactly(name: str, size: tuple[int, int]) -> None:
    yaml_path = ROS_MAPS / f"{name}.yaml"
    assert yaml_path.is_file(), (
        f"{yaml_path} missing: the vendored ROS maps are missing from tests/fixtures/ros_maps"
    )
    width, height, free, occupied, unknown, resolution = _expected_counts(yaml_path)
    grid = load_map(yaml_path)
    assert (grid.width, grid.height) == size == (width, height)
    assert grid.resolution == resolution
    assert grid.counts() == (free, occupied, unknown)
    assert free > 0 and occupied > 0
    # The bottom image row is grid row 0.
    pixels = np.asarray(
        Image.open(yaml_path.parent / yaml.safe_load(yaml_path.read_text())["image"])
    )
    np.testing.assert_array_equal(grid.data[0] == OCCUPIED, pixels[-1] == 0)


def test_warehouse_negative_origin() -> None:
    grid = load_map(ROS_MAPS / "warehouse.yaml")
    assert grid.origin == SE2(-15.1, -25.0, 0.0)
    center = grid.cell_centers(
        np.eye(1, grid.width * grid.height, dtype=bool).reshape(grid.height, grid.width)
    )
    assert center[0] == pytest.approx([-15.1 + 0.015, -25.0 + 0.015])


def test_message_round_trip() -> None:
    rng = np.random.default_rng(5)
    grid = OccupancyMap(_random_grid(rng, (10, 12)), 0.05, SE2(1.0, -2.0, -0.7))
    back = OccupancyMap.from_message(grid.to_message())
    np.testing.assert_array_equal(back.data, grid.data)
    assert back.origin.x == pytest.approx(1.0) and back.origin.yaw == pytest.approx(-0.7)
