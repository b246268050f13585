"""World loader: shipped worlds load; bad files are rejected with the key named."""

from __future__ import annotations

from pathlib import Path

import pytest

from amber.common.errors import WorldError
from amber.common.world import load_world

ROOT = Path(__file__).resolve().parents[3]
GOOD = """
name = "t"
[room]
outline = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]
[[obstacles]]
shape = "cylinder"
center = [1.0, 1.0]
radius = 0.2
height = 1.0
[[sources]]
position = [4.0, 1.0, 1.0]
dose_rate_1m = 2.0
[robot]
start = [2.0, 1.5, 0.0]
"""


@pytest.mark.parametrize("name", ["default_room", "long_wall", "l_room"])
def test_shipped_worlds_load(name: str) -> None:
    world = load_world(ROOT / "worlds" / f"{name}.toml")
    assert world.name == name and world.sources


def test_l_room_has_six_walls_and_long_wall_is_long() -> None:
    assert len(load_world(ROOT / "worlds/l_room.toml").room.walls()) == 6
    walls = load_world(ROOT / "worlds/long_wall.toml").room.walls()
    assert max(abs(b[0] - a[0]) + abs(b[1] - a[1]) for a, b in walls) >= 10.0


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "w.toml"
    path.write_text(text)
    return path


def test_good_world(tmp_path: Path) -> None:
    world = load_world(write(tmp_path, GOOD))
    assert world.room.perimeter() == pytest.approx(14.0)
    assert world.background == 0.1


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("radius = 0.2", "radius = -0.2", "obstacles[0].radius"),
        ("radius = 0.2", 'radius = "big"', "obstacles[0].radius"),
        ('shape = "cylinder"', 'shape = "cone"', "obstacles[0].shape"),
        ("dose_rate_1m = 2.0", "dose_rate_1m = 2.0\ncolour = 1", "sources[0].colour"),
        ("position = [4.0, 1.0, 1.0]", "position = [3.0, 1.0, 1.0]", "sources[0].position"),
        ("start = [2.0, 1.5, 0.0]", "start = [9.0, 1.5, 0.0]", "robot.start"),
        (
            "[[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]",
            "[[0.0, 0.0], [0.0, 3.0], [4.0, 3.0], [4.0, 0.0]]",
            "room.outline",
        ),
        (
            "[[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]",
            "[[0.0, 0.0], [4.0, 3.0], [4.0, 0.0], [0.0, 3.0]]",
            "room.outline",
        ),
        ('name = "t"', 'name = "t"\nwind = 3', "wind"),
    ],
)
def test_bad_values_name_the_key_and_file(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(WorldError) as info:
        load_world(path)
    assert key in str(info.value) and str(path) in str(info.value)


def test_missing_room_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match="room"):
        load_world(write(tmp_path, 'name = "x"'))
    with pytest.raises(WorldError, match="invalid TOML"):
        load_world(write(tmp_path, "name = "))
    with pytest.raises(WorldError, match="not found"):
        load_world(tmp_path / "missing.toml")
