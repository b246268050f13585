"""Distance field and likelihood field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.geometry import SE2
from amber.common.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from amber.services.localization.likelihood import (
    DistanceField,
    LikelihoodField,
    LikelihoodParams,
    surface_normals,
)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_distance_and_gradient_in_a_rotated_map(yaw: float) -> None:
    data = np.full((40, 60), FREE, dtype=np.int8)
    data[:, 50] = OCCUPIED  # a wall along the grid's y axis at column 50
    origin = SE2(1.0, -2.0, yaw)
    grid = OccupancyMap(data, 0.05, origin)
    field = DistanceField(grid, max_distance=2.0)
    # Points along the grid x axis at row 20, columns 30..45 (centres), in map.
    cols = np.linspace(30.5, 45.5, 7)
    pts = grid.grid_to_world(np.column_stack([cols, np.full(7, 20.5)]))
    dist, grad = field.interpolate(pts)
    np.testing.assert_allclose(dist, (50.5 - cols) * 0.05, atol=1e-9)
    # The gradient points away from the wall: along the grid's −x axis, in map.
    np.testing.assert_allclose(grad, np.tile([-math.cos(yaw), -math.sin(yaw)], (7, 1)), atol=1e-9)
    # Off the map: max distance, no gradient.
    far = origin.apply(np.array([[-5.0, -5.0]]))
    d, g = field.interpolate(far)
    assert d[0] == 2.0 and not g.any()


def test_likelihood_prefers_the_true_pose() -> None:
    data = np.full((100, 100), FREE, dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    data[30:40, 60:70] = OCCUPIED
    grid = OccupancyMap(data, 0.05, SE2(-0.025, -0.025, 0.0))
    model = LikelihoodField(grid, LikelihoodParams(), range_max=10.0)
    # Beams from (2.5, 2.5) along ±x and ±y end on the wall cells' centres, 2.45 m away.
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])
    ranges = np.full(4, 2.45)
    poses = np.array([[2.5, 2.5, 0.0], [2.6, 2.5, 0.0], [2.5, 2.42, 0.0]])
    ll = model.log_likelihood(poses, (0.0, 0.0, 0.0), ranges, angles)
    assert ll[0] > ll[1] and ll[0] > ll[2]


def test_thick_walls_put_the_surface_on_the_face_layer() -> None:
    """Returns with positive noise land behind the face; they must cost as much as those
    in front, or alignment is pulled into the wall."""
    data = np.full((20, 40), FREE, dtype=np.int8)
    data[:, 30:33] = OCCUPIED  # a wall three cells thick, face at column 30
    data[:, 33:] = -1  # unknown behind it
    grid = OccupancyMap(data, 0.05, SE2(0.0, 0.0, 0.0))
    field = DistanceField(grid, max_distance=1.0)
    row = field.distance[10]
    np.testing.assert_allclose(
        row[27:37], [0.15, 0.10, 0.05, 0.0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30]
    )
    # Symmetric residuals about the face centre (x = 1.525 m).
    face = 30.5 * 0.05
    d, _ = field.interpolate(np.array([[face - 0.01, 0.5], [face + 0.01, 0.5]]))
    np.testing.assert_allclose(d, [0.01, 0.01], atol=1e-12)


def _partition_grid() -> OccupancyMap:
    """Free space on both sides of a 3-cell (0.15 m) partition whose faces the map saw
    (columns 40 and 42) and whose inside it did not (column 41 unknown); beyond column 70
    nothing is mapped (the room's far walls out of the lidar's reach)."""
    data = np.full((60, 80), FREE, dtype=np.int8)
    data[:, 40] = data[:, 42] = OCCUPIED
    data[:, 41] = UNKNOWN
    data[:, 70:] = UNKNOWN
    return OccupancyMap(data, 0.05, SE2(0.0, 0.0, 0.0))


def test_a_beam_cannot_end_on_a_face_it_would_have_passed_through() -> None:
    """Hits on the near face of a thin wall, scored from a pose one wall thickness too far
    from it, land on the far face: the plain end-point model scores that as well as the
    truth; the direction-aware one does not."""
    grid = _partition_grid()
    near_face = 42.5 * 0.05  # centre of the right face's cells, m
    truth = np.array([[near_face + 1.0, 1.5, math.pi]])  # facing the partition (−x)
    shifted = truth - np.array([[0.10, 0.0, 0.0]])  # hits land on the far face's cells
    angles = np.linspace(-0.5, 0.5, 21)
    ranges = 1.0 / np.cos(angles)
    plain = LikelihoodField(grid, LikelihoodParams(direction_bins=1), range_max=10.0)
    aware = LikelihoodField(grid, LikelihoodParams(), range_max=10.0)
    sensor = (0.0, 0.0, 0.0)
    both = np.vstack([truth, shifted])
    ll_plain = plain.log_likelihood(both, sensor, ranges, angles)
    ll_aware = aware.log_likelihood(both, sensor, ranges, angles)
    assert ll_plain[1] == pytest.approx(ll_plain[0], abs=1.0)  # the ambiguity
    assert ll_aware[0] == pytest.approx(ll_plain[0], abs=1e-9)  # the truth scores alike
    assert ll_aware[1] < ll_aware[0] - 10.0


def test_surface_normals_point_to_free_space() -> None:
    grid = _partition_grid()
    nx, ny, has_normal = surface_normals(grid, 2)
    rows = slice(5, 55)
    assert has_normal[rows, 40].all() and has_normal[rows, 42].all()
    np.testing.assert_allclose(nx[rows, 40], -1.0, atol=1e-9)  # left face looks to −x
    np.testing.assert_allclose(nx[rows, 42], 1.0, atol=1e-9)
    np.testing.assert_allclose(ny[rows, 40], 0.0, atol=1e-9)
    assert not has_normal[:, 41].any()  # unknown cells have none
    # A one-cell post in free space has no defined normal.
    data = np.full((11, 11), FREE, dtype=np.int8)
    data[5, 5] = OCCUPIED
    post = OccupancyMap(data, 0.05, SE2(0.0, 0.0, 0.0))
    assert not surface_normals(post, 2)[2].any()
