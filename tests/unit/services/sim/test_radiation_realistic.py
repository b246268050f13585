"""The sim's realistic radiation model against the simple one and its own limits."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.errors import WorldError
from amber.common.world import parse_world
from amber.services.sim.radiation import (
    RadiationField,
    RealisticPhysics,
    angular_efficiency,
    berger_buildup,
    crystal_nodes,
    disc_points,
    dose_rate,
    non_paralysable,
    sources_of,
    wall_slabs,
)

WORLD = {
    "name": "t",
    "room": {
        "outline": [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]],
        "attenuation_per_m": 15.0,
        "wall_thickness": 0.15,
    },
    "sources": [{"position": [4.0, 1.5, 1.0], "depth": 0.03, "dose_rate_1m": 5.0}],
    "radiation": {"background": 0.1},
}
# Detectors 0.12 m in front of the east wall, facing it.
POINTS = np.array([[3.88, y, 1.0] for y in np.linspace(0.8, 2.2, 15)])
AXES = np.tile([1.0, 0.0, 0.0], (len(POINTS), 1))


def test_world_selects_the_model() -> None:
    assert parse_world(WORLD).radiation_model == "realistic"
    simple = parse_world({**WORLD, "radiation": {"background": 0.1, "model": "simple"}})
    assert simple.radiation_model == "simple"
    with pytest.raises(WorldError, match=r"radiation\.model"):
        parse_world({**WORLD, "radiation": {"model": "monte_carlo"}})


def test_simple_field_is_the_narrow_beam_model() -> None:
    world = parse_world({**WORLD, "radiation": {"background": 0.1, "model": "simple"}})
    field = RadiationField(world)
    by_hand = dose_rate(
        POINTS,
        sources_of(world),
        slabs=wall_slabs(world.room),
        attenuation_per_m=15.0,
        background=0.1,
        detector_radius=field.detector_radius,
    )
    assert np.allclose(field.count_rate(POINTS, AXES), 100.0 * by_hand, rtol=1e-12)


def test_realistic_field_reduces_to_the_point_kernel_without_its_effects() -> None:
    world = parse_world(WORLD)
    bare = RealisticPhysics(
        buildup_c=0.0,
        angular_contrast=0.0,
        dead_time_s=0.0,
        crystal_radius=1e-4,
        crystal_half_length=1e-4,
    )
    field = RadiationField(world, physics=bare)
    point = dose_rate(
        POINTS, sources_of(world), slabs=wall_slabs(world.room), attenuation_per_m=15.0
    )
    assert np.allclose(field.count_rate(POINTS, AXES), 100.0 * (point + 0.1), rtol=1e-6)
    # Each effect alone moves the reading the way the physics says.
    richer = RadiationField(world, physics=msgspec.structs.replace(bare, buildup_c=1.0))
    assert np.all(richer.count_rate(POINTS, AXES) > field.count_rate(POINTS, AXES))
    dead = RadiationField(world, physics=msgspec.structs.replace(bare, dead_time_s=5e-6))
    assert np.all(dead.count_rate(POINTS, AXES) < field.count_rate(POINTS, AXES))
    shaded = RadiationField(world, physics=msgspec.structs.replace(bare, angular_contrast=0.3))
    # On axis (the reading facing the source) nothing is lost; off axis some is.
    ratio = shaded.count_rate(POINTS, AXES) / field.count_rate(POINTS, AXES)
    assert ratio[7] == pytest.approx(1.0, abs=0.02)
    assert ratio[0] < ratio[7] - 0.03


def test_berger_and_dead_time_forms() -> None:
    assert berger_buildup(0.0, 1.0, 0.08) == pytest.approx(1.0)
    assert berger_buildup(1.0, 1.0, 0.08) == pytest.approx(1.0 + math.exp(0.08))
    n = np.array([0.0, 1e3, 1e5])
    m = non_paralysable(n, 5e-6)
    # The recorded rate never exceeds 1/τ and the live-time correction inverts it.
    assert np.all(m < 1.0 / 5e-6)
    assert np.allclose(m / (1.0 - m * 5e-6), n)
    assert angular_efficiency(1.0, 0.3) == pytest.approx(1.0)
    assert angular_efficiency(-1.0, 0.3) == pytest.approx(0.7)


def test_crystal_quadrature_is_the_far_field_inverse_square() -> None:
    nodes, weights = crystal_nodes(0.0254, 0.0254)
    assert weights.sum() == pytest.approx(1.0)
    assert np.allclose(nodes.T @ weights, 0.0, atol=1e-12)
    for d in (0.5, 2.0):
        source = np.array([d, 0.0, 0.0])
        mean = float(weights @ (1.0 / np.sum((nodes - source) ** 2, axis=1)))
        assert mean == pytest.approx(1.0 / d**2, rel=3e-3)


@given(st.floats(0.001, 0.3), st.integers(1, 5), st.floats(0.0, 2 * math.pi))
@settings(max_examples=40, deadline=None)
def test_disc_quadrature_has_the_disc_moments(radius: float, rings: int, yaw: float) -> None:
    normal = (math.cos(yaw), math.sin(yaw))
    points, weights = disc_points((1.0, 2.0, 1.0), normal, radius, rings)
    assert weights.sum() == pytest.approx(1.0)
    offsets = points - np.array([1.0, 2.0, 1.0])
    # In the disc's plane (no component along the normal), centred, within the radius,
    # with the second moment of a uniform disc, R²/2 (to the quadrature's order).
    assert np.allclose(offsets[:, :2] @ np.array(normal), 0.0, atol=1e-12)
    assert np.allclose(offsets.T @ weights, 0.0, atol=1e-12)
    assert np.all(np.linalg.norm(offsets, axis=1) <= radius + 1e-12)
    second = float(weights @ np.sum(offsets**2, axis=1))
    assert second == pytest.approx(radius**2 / 2.0, rel=0.1 / rings)
