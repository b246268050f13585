"""``amber map build`` end to end with the MuJoCo sim (coarse sweep to stay fast)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from amber.common.occupancy import load_map
from amber.mapbuild.cli import main

ROOT = Path(__file__).resolve().parents[3]


def test_build_default_room(tmp_path: Path) -> None:
    out = tmp_path / "room.yaml"
    world = ROOT / "worlds" / "default_room.toml"
    assert (
        main(
            [
                "build",
                "--world",
                str(world),
                "--out",
                str(out),
                "--spacing",
                "1.5",
                "--format",
                "png",
            ]
        )
        == 0
    )
    assert (tmp_path / "room.png").is_file()
    grid = load_map(out)
    assert grid.resolution == 0.05
    # The east wall face (x = 6 m) is mapped on the cells centred at x = 6.0 along most
    # of its length, and the room's middle is free.
    rows = np.arange(int((0.5 - grid.origin.y) / 0.05), int((4.5 - grid.origin.y) / 0.05))
    east = round((6.0 - grid.origin.x) / 0.05 - 0.5)
    assert grid.occupied()[rows, east].mean() > 0.9
    assert not grid.occupied()[rows, east - 1].any()
    middle = grid.world_to_grid(np.array([[3.0, 2.5]]))[0].astype(int)
    assert grid.free()[middle[1], middle[0]]


def test_bad_world_is_a_clear_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert (
        main(["build", "--world", str(tmp_path / "none.toml"), "--out", str(tmp_path / "m.yaml")])
        == 2
    )
    assert "world file not found" in capsys.readouterr().err
