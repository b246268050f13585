"""Log-odds mapping with known poses, on the analytic ray caster (no simulator)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.messages.core import LaserScan
from amber.common.occupancy import load_map, save_map
from amber.common.world import parse_world
from amber.mapbuild.oracle import LogOddsGrid, MappingParams, build_map
from unit.services.localization.synthetic import BOX, ROOM, raycast, scene_segments

LIDAR = SE2(0.4, 0.0, 0.0)
ANGLES = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 541)


def _world():  # type: ignore[no-untyped-def]
    return parse_world(
        {
            "name": "synthetic",
            "room": {"outline": [list(p) for p in ROOM]},
            "obstacles": [{"shape": "box", "center": [1.5, 3.85], "size": [0.6, 0.5, 1.0]}],
            "robot": {"start": [1.0, 1.5, 0.0]},
        }
    )


def _scanner(rng: np.random.Generator):  # type: ignore[no-untyped-def]
    def scan_at(pose: SE2) -> tuple[LaserScan, SE2]:
        ranges = raycast(
            pose, ANGLES, scene_segments(), 30.0, LIDAR.as_tuple(), noise=0.01, rng=rng
        )
        scan = LaserScan(
            angle_min=float(ANGLES[0]),
            angle_max=float(ANGLES[-1]),
            angle_increment=float(ANGLES[1] - ANGLES[0]),
            range_min=0.1,
            range_max=30.0,
            ranges=ranges.tolist(),
        )
        return scan, pose * LIDAR

    return scan_at


def _distance_to_surfaces(points: np.ndarray) -> np.ndarray:
    out = np.full(len(points), np.inf)
    for x1, y1, x2, y2 in scene_segments():
        d = np.array([x2 - x1, y2 - y1])
        t = np.clip(((points - [x1, y1]) @ d) / (d @ d), 0.0, 1.0)
        nearest = np.array([x1, y1]) + t[:, None] * d
        out = np.minimum(out, np.hypot(*(points - nearest).T))
    return out


@pytest.fixture(scope="module")
def built():  # type: ignore[no-untyped-def]
    return build_map(_world(), _scanner(np.random.default_rng(4)), MappingParams(spacing=1.0))


def test_map_covers_the_room_and_walls_are_where_they_are(built) -> None:  # type: ignore[no-untyped-def]
    grid, poses = built
    assert poses > 10
    occupied = grid.cell_centers(grid.occupied())
    distance = _distance_to_surfaces(occupied)
    # Every occupied cell is on a surface or the cell just behind it (returns with
    # positive noise land there and no ray ever clears it).
    assert np.quantile(distance, 0.99) <= grid.resolution + 1e-9
    # Faces that lie on the lattice are mapped at the face itself (cell centres on faces).
    on_face = np.isclose(distance, 0.0, atol=1e-6).sum()
    perimeter = sum(math.hypot(x2 - x1, y2 - y1) for x1, y1, x2, y2 in scene_segments())
    assert on_face > 0.9 * perimeter / grid.resolution
    # The interior is mapped free: sample the room away from walls and the box.
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(0, 6, 2000), rng.uniform(0, 5, 2000)])
    from amber.common.world import point_in_polygon

    inside = np.array(
        [point_in_polygon(tuple(p), ROOM) and not point_in_polygon(tuple(p), BOX) for p in xy]
    )
    interior = xy[inside & (_distance_to_surfaces(xy) > 0.1)]
    cells = np.floor(grid.world_to_grid(interior)).astype(int)
    free = grid.free()[cells[:, 1], cells[:, 0]]
    assert free.mean() > 0.98


def test_saved_map_reloads_identically(built, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    grid, _ = built
    save_map(grid, tmp_path / "synthetic.yaml")
    again = load_map(tmp_path / "synthetic.yaml")
    np.testing.assert_array_equal(again.data, grid.data)
    assert again.origin == grid.origin


def test_log_odds_single_ray() -> None:
    params = MappingParams(resolution=0.1, margin=0.0)
    log_odds = LogOddsGrid(SE2(0.0, 0.0, 0.0), 20, 3, params)
    log_odds.integrate(SE2(0.05, 0.15, 0.0), np.array([1.0]), np.array([0.0]), 0.1, 30.0)
    row = log_odds.logodds[1]
    # Cells 0..9 passed through once (free), cell 10 holds the end point, beyond unknown.
    np.testing.assert_allclose(row[:10], params.l_free)
    assert row[10] == pytest.approx(params.l_occ)
    assert not log_odds.observed[1, 11:].any()
