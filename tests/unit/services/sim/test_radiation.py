"""Radiation physics: inverse square with a finite detector, wall attenuation, counts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.slabs import path_length_in_slabs_scalar
from amber.common.world import load_world, point_in_polygon
from amber.services.sim.radiation import (
    PointSource,
    WallSlab,
    counts_to_dose_rate,
    dose_rate,
    dose_rate_at,
    mean_inverse_square,
    path_lengths_in_slabs,
    sample_counts,
    sources_of,
    wall_slabs,
)

ROOT = Path(__file__).resolve().parents[4]

# A wall whose inner face is the plane x = 6 (room on the x < 6 side), 0.15 m thick, 2 m high.
WALL = WallSlab(center=(6.075, 2.5), yaw=math.pi / 2, length=5.3, thickness=0.15, height=2.0)
MU = 15.0  # 1/m


def test_dose_rate_matches_hand_computation_perpendicular() -> None:
    # Source 3 cm behind the face, detector 0.5 m in front: r = 0.53 m, path in concrete 0.03 m.
    source = PointSource(position=(6.03, 2.0, 0.9), dose_rate_1m=5.0)
    rate = dose_rate([5.5, 2.0, 0.9], [source], slabs=[WALL], attenuation_per_m=MU, background=0.1)[
        0
    ]
    hand = 5.0 / 0.53**2 * math.exp(-15.0 * 0.03) + 0.1
    assert rate == pytest.approx(hand, rel=1e-12)


def test_dose_rate_matches_hand_computation_oblique() -> None:
    # 45° in the horizontal plane: the chord in the wall is depth / cos 45°.
    source = PointSource(position=(6.03, 2.0, 0.9), dose_rate_1m=4.0)
    detector = [5.53 - 0.5, 2.0 - 1.0, 0.9]  # dx = 1.0, dy = 1.0 from the source
    r = math.hypot(1.0, 1.0)
    chord = 0.03 * math.sqrt(2.0)
    hand = 4.0 / r**2 * math.exp(-MU * chord)
    rate = dose_rate(detector, [source], slabs=[WALL], attenuation_per_m=MU)[0]
    assert rate == pytest.approx(hand, rel=1e-9)


def test_finite_detector_limits_and_monte_carlo() -> None:
    a = 0.035
    # Far away it is the point law; at contact 3/(2a²); at the centre 3/a².
    assert mean_inverse_square([10.0], a)[0] == pytest.approx(1e-2, rel=1e-5)
    assert mean_inverse_square([a], a)[0] == pytest.approx(1.5 / a**2, rel=1e-9)
    assert mean_inverse_square([0.0], a)[0] == pytest.approx(3.0 / a**2, rel=1e-9)
    # The closed form is the volume average of 1/r² over the ball: check by sampling.
    rng = np.random.default_rng(3)
    directions = rng.standard_normal((400_000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = a * rng.random(400_000) ** (1.0 / 3.0)
    ball = directions * radii[:, None]
    for d in (0.5 * a, 2.0 * a, 5.0 * a, 30.0 * a):
        r2 = np.sum((ball - np.array([d, 0.0, 0.0])) ** 2, axis=1)
        assert mean_inverse_square([d], a)[0] == pytest.approx(np.mean(1.0 / r2), rel=0.02)


@given(st.floats(0.0, 2.0), st.floats(0.001, 0.1))
def test_finite_detector_is_finite_and_bounded(distance: float, radius: float) -> None:
    value = mean_inverse_square([distance], radius)[0]
    assert math.isfinite(value)
    assert value <= 3.0 / radius**2 * (1 + 1e-9)
    assert value == pytest.approx(
        float(np.asarray(mean_inverse_square([distance], radius))[0]), rel=1e-12
    )


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.2, 5.8),
    st.floats(0.2, 4.8),
    st.floats(0.05, 1.95),
    st.floats(5.0, 6.5),
    st.floats(0.0, 5.0),
    st.floats(0.0, 2.0),
)
def test_path_length_properties(
    px: float, py: float, pz: float, qx: float, qy: float, qz: float
) -> None:
    slabs = wall_slabs(load_world(ROOT / "worlds/default_room.toml").room)
    p, q = np.array([px, py, pz]), np.array([qx, qy, qz])
    forward = path_lengths_in_slabs(p, q, slabs)[0]
    backward = path_lengths_in_slabs(q, p, slabs)[0]
    assert forward == pytest.approx(backward, abs=1e-9)
    assert 0.0 <= forward <= np.linalg.norm(q - p) + 1e-12


def test_corner_overlap_is_not_counted_twice() -> None:
    # The outer corner square of the default room belongs to two slabs; a segment through
    # it must count its length once.
    slabs = wall_slabs(load_world(ROOT / "worlds/default_room.toml").room)
    length = path_lengths_in_slabs([6.01, -0.01, 1.0], [6.14, -0.14, 1.0], slabs)[0]
    assert length == pytest.approx(math.hypot(0.13, 0.13), rel=1e-9)


@pytest.mark.parametrize("name", ["default_room", "l_room", "long_wall"])
def test_wall_slabs_stay_outside_the_room_and_close_it(name: str) -> None:
    room = load_world(ROOT / f"worlds/{name}.toml").room
    slabs = wall_slabs(room)
    rng = np.random.default_rng(1)
    xs = np.array([p[0] for p in room.outline])
    ys = np.array([p[1] for p in room.outline])
    pts = np.column_stack(
        [
            rng.uniform(xs.min() - 0.3, xs.max() + 0.3, 4000),
            rng.uniform(ys.min() - 0.3, ys.max() + 0.3, 4000),
        ]
    )
    # A tiny vertical segment at (x, y) measures whether (x, y) is inside wall material.
    in_wall = (
        path_lengths_in_slabs(
            np.column_stack([pts, np.full(len(pts), 0.5)]),
            np.column_stack([pts, np.full(len(pts), 0.6)]),
            slabs,
        )
        > 0.0
    )
    inside_room = np.array([point_in_polygon((x, y), room.outline) for x, y in pts])
    assert not np.any(in_wall & inside_room)
    assert np.any(in_wall)
    # Around every corner, whatever is outside the room is wall material (no gaps).
    for vx, vy in room.outline:
        for dx, dy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):  # diagonal: off the faces
            probe = (vx + 0.05 * dx, vy + 0.05 * dy)
            if not point_in_polygon(probe, room.outline):
                assert path_lengths_in_slabs([*probe, 0.5], [*probe, 0.6], slabs)[0] > 0.0, (
                    vx,
                    vy,
                    dx,
                    dy,
                )


def test_scalar_path_equals_vectorised() -> None:
    world = load_world(ROOT / "worlds/l_room.toml")
    sources = sources_of(world)
    slabs = wall_slabs(world.room)
    rng = np.random.default_rng(2)
    points = np.column_stack(
        [rng.uniform(-1, 9, 300), rng.uniform(-1, 8, 300), rng.uniform(0, 2.2, 300)]
    )
    vectorised = dose_rate(
        points, sources, slabs=slabs, attenuation_per_m=12.0, background=0.1, detector_radius=0.035
    )
    scalar = [
        dose_rate_at(
            p, sources, slabs=slabs, attenuation_per_m=12.0, background=0.1, detector_radius=0.035
        )
        for p in points
    ]
    np.testing.assert_allclose(vectorised, scalar, rtol=1e-10)


def test_counts_are_poisson_and_seedable() -> None:
    rate, dwell, sensitivity = 2.0, 0.5, 100.0
    counts = np.array(
        [
            sample_counts(
                rate, dwell, np.random.default_rng(seed), sensitivity_cps_per_usv_h=sensitivity
            )
            for seed in range(4000)
        ]
    )
    mean = sensitivity * rate * dwell
    assert counts.mean() == pytest.approx(mean, rel=0.02)
    assert counts.var() == pytest.approx(mean, rel=0.1)  # Poisson: variance = mean
    again = sample_counts(
        rate, dwell, np.random.default_rng(7), sensitivity_cps_per_usv_h=sensitivity
    )
    assert again == sample_counts(
        rate, dwell, np.random.default_rng(7), sensitivity_cps_per_usv_h=sensitivity
    )
    assert counts_to_dose_rate(100, dwell, sensitivity_cps_per_usv_h=sensitivity) == pytest.approx(
        2.0
    )


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["l_room", "tilted_room"]), st.integers(0, 2**32 - 1))
def test_chords_equal_the_per_box_clip(name: str, seed: int) -> None:
    # The vectorised chords skip (segment, box) pairs whose bounding boxes miss and sort
    # only segments with several intervals; they must equal clipping every box one by one
    # (rotated boxes in tilted_room, overlapping corner boxes, segments starting in walls).
    room = load_world(ROOT / f"worlds/{name}.toml").room
    slabs = wall_slabs(room)
    xs = [p[0] for p in room.outline]
    ys = [p[1] for p in room.outline]
    rng = np.random.default_rng(seed)

    def anywhere(n: int) -> np.ndarray:
        return np.column_stack(
            [
                rng.uniform(min(xs) - 0.4, max(xs) + 0.4, n),
                rng.uniform(min(ys) - 0.4, max(ys) + 0.4, n),
                rng.uniform(-0.2, 2.4, n),
            ]
        )

    starts = anywhere(200)
    ends = np.concatenate([anywhere(100), starts[100:] + rng.normal(0.0, 0.2, (100, 3))])
    chords = path_lengths_in_slabs(starts, ends, slabs)
    one_by_one = [path_length_in_slabs_scalar(p, q, slabs) for p, q in zip(starts, ends)]
    np.testing.assert_allclose(chords, one_by_one, rtol=1e-9, atol=1e-12)
