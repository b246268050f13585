"""Split-and-merge and TLS line fits on synthetic lidar scans."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2
from amber.services.scan_mission.lines import (
    SplitAndMerge,
    fit_line,
    intersect_lines,
    scan_to_points,
    within_reach,
)

from .synthetic import ray_scan

ROOM = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)]


def _scan_points(pose: SE2, **kwargs: object) -> np.ndarray:
    ranges, angle_min, inc = ray_scan(ROOM, pose, **kwargs)  # type: ignore[arg-type]
    return pose.apply(scan_to_points(ranges, angle_min, inc, 0.05, 8.0))


def _angle_between(d1: np.ndarray, d2: np.ndarray) -> float:
    return math.acos(min(1.0, abs(float(d1 @ d2))))


@settings(max_examples=50, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    offset=st.floats(-5.0, 5.0),
    noise=st.floats(0.0, 0.02),
)
def test_tls_fit_recovers_a_noisy_line(angle: float, offset: float, noise: float) -> None:
    rng = np.random.default_rng(3)
    direction = np.array([math.cos(angle), math.sin(angle)])
    normal = np.array([-direction[1], direction[0]])
    t = np.linspace(-1.0, 1.0, 200)
    points = offset * normal + t[:, None] * direction + rng.normal(0, noise, (200, 1)) * normal
    fit = fit_line(points)
    assert _angle_between(fit.direction, direction) < math.radians(1.0) + 5 * noise
    assert abs(abs(fit.offset) - abs(offset)) < 0.01 + 3 * noise
    assert fit.rms <= 2 * noise + 1e-9


def test_straight_wall_gives_one_segment() -> None:
    pose = SE2(2.0, 0.8, -math.pi / 2)  # facing the south wall (y = 0) from 0.8 m
    near = within_reach(_scan_points(pose), np.array([2.0, 0.8]), 1.2)
    segments = SplitAndMerge().extract(near)
    assert len(segments) == 1
    seg = segments[0]
    assert abs(seg.start[1]) < 1e-6 and abs(seg.end[1]) < 1e-6
    # The segment spans the visible chord of the reach circle: 2·sqrt(1.2² − 0.8²) ≈ 1.79 m.
    assert abs(seg.length - 2 * math.sqrt(1.2**2 - 0.8**2)) < 0.05


def test_corner_is_split_and_lines_intersect_at_the_corner() -> None:
    pose = SE2(3.3, 0.7, -math.pi / 4)  # looking at the south-east corner (4, 0)
    near = within_reach(_scan_points(pose, noise=0.005, seed=1), np.array([3.3, 0.7]), 1.5)
    segments = SplitAndMerge().extract(near)
    assert len(segments) == 2
    directions = sorted(abs(float(s.direction[0])) for s in segments)
    assert directions[0] < math.sin(math.radians(2)) and directions[1] > math.cos(math.radians(2))
    corner = intersect_lines(segments[0], segments[1])
    assert corner is not None
    assert np.linalg.norm(corner - np.array([4.0, 0.0])) < 0.02


def test_noise_does_not_fragment_a_wall() -> None:
    pose = SE2(2.0, 0.8, -math.pi / 2)
    near = within_reach(_scan_points(pose, noise=0.01, seed=7), np.array([2.0, 0.8]), 1.2)
    segments = SplitAndMerge().extract(near)
    assert len(segments) == 1
    assert abs(segments[0].signed_distance(np.array([2.0, 0.0]))) < 0.005
    assert _angle_between(segments[0].direction, np.array([1.0, 0.0])) < math.radians(1.0)


def test_gap_in_a_wall_is_bridged_by_the_merge() -> None:
    pose = SE2(2.0, 0.8, -math.pi / 2)
    # A dropout of beams straight ahead (sensor angles −0.25..0.25 rad): ≈ 0.4 m of wall unseen.
    points = _scan_points(pose, blank=(-0.25, 0.25), noise=0.003, seed=2)
    near = within_reach(points, np.array([2.0, 0.8]), 1.2)
    steps = np.linalg.norm(np.diff(near, axis=0), axis=1)
    assert steps.max() > 0.3  # the gap is really there
    segments = SplitAndMerge().extract(near)
    assert len(segments) == 1
    assert segments[0].length > 1.6


def test_without_merge_gap_the_gap_splits_the_wall() -> None:
    pose = SE2(2.0, 0.8, -math.pi / 2)
    points = _scan_points(pose, blank=(-0.25, 0.25))
    near = within_reach(points, np.array([2.0, 0.8]), 1.2)
    assert len(SplitAndMerge(merge_gap=0.1).extract(near)) == 2


def test_outliers_and_clutter_are_dropped() -> None:
    pose = SE2(2.0, 0.8, -math.pi / 2)
    near = within_reach(_scan_points(pose), np.array([2.0, 0.8]), 1.2)
    # Three isolated returns 0.3 m in front of the wall (a cable, a leg).
    clutter = np.array([[1.8, 0.3], [1.81, 0.3], [1.82, 0.3]])
    k = len(near) // 2
    points = np.vstack([near[:k], clutter, near[k:]])
    segments = SplitAndMerge().extract(points)
    assert len(segments) == 1
    assert abs(segments[0].signed_distance(np.array([0.0, 0.0]))) < 0.01


def test_closed_loop_extraction_finds_the_four_walls() -> None:
    t = np.linspace(0, 1, 80, endpoint=False)
    loop = np.vstack(
        [
            np.column_stack([4 * t, 0 * t]),
            np.column_stack([4 + 0 * t, 3 * t]),
            np.column_stack([4 - 4 * t, 3 + 0 * t]),
            np.column_stack([0 * t, 3 - 3 * t]),
        ]
    )
    loop = np.roll(loop, 37, axis=0)  # the seam in the middle of a wall
    segments = SplitAndMerge().extract(loop, closed=True)
    assert len(segments) == 4
    lengths = sorted(s.length for s in segments)
    assert np.allclose(lengths, [3.0, 3.0, 4.0, 4.0], atol=0.06)


def test_scan_to_points_drops_invalid_returns() -> None:
    ranges = [1.0, math.inf, 0.01, 2.0, 30.0]
    pts = scan_to_points(ranges, 0.0, math.pi / 2, 0.05, 10.0)
    assert pts.shape == (2, 2)
    assert np.allclose(pts[0], [1.0, 0.0]) and np.allclose(pts[1], [0.0, -2.0], atol=1e-9)
