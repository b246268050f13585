"""``amber demo`` and ``amber bench mission``: the map a run uses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from amber import demo
from amber.bench.mission import _build_oracle_map
from amber.common.occupancy import load_map

SMALL_ROOM = """
name = "small_room"
[room]
outline = [[0.0, 0.0], [3.0, 0.0], [3.0, 2.4], [0.0, 2.4]]
wall_height = 2.0
attenuation_per_m = 15.0
[robot]
start = [1.5, 1.2, 0.0]
"""


def test_demo_refuses_a_map_file_that_does_not_exist(tmp_path: Path) -> None:
    code = demo.main(["--map", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "r")])
    assert code == 2
    assert not (tmp_path / "r").exists()  # nothing started, nothing written


def test_the_oracle_map_is_a_map_server_map_of_the_room(tmp_path: Path) -> None:
    world = tmp_path / "small_room.toml"
    world.write_text(SMALL_ROOM)
    path = _build_oracle_map(world, tmp_path / "oracle" / "map.yaml")
    grid = load_map(path)
    # The walls are mapped occupied at the outline and the inside is free.
    walls = grid.cell_centers(grid.occupied())
    inside = grid.cell_centers(grid.free())
    assert len(walls) > 100 and len(inside) > 1000
    assert np.all((inside[:, 0] > 0.0) & (inside[:, 0] < 3.0))
    assert np.all((inside[:, 1] > 0.0) & (inside[:, 1] < 2.4))
    to_wall = np.minimum.reduce(
        [
            np.abs(walls[:, 0]),
            np.abs(walls[:, 0] - 3.0),
            np.abs(walls[:, 1]),
            np.abs(walls[:, 1] - 2.4),
        ]
    )
    assert np.percentile(to_wall, 95) <= grid.resolution + 1e-9  # within a cell of the faces
