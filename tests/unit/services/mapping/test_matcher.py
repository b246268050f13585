"""Scan matcher: known offsets are recovered to 1 cm / 0.2° on noisy synthetic scans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2
from amber.services.mapping.config import MatcherConfig
from amber.services.mapping.matcher import Reference, scan_points, subsample, voxel_filter

from .synthetic import ANGLE_INC, ANGLE_MIN, raycast, room_segments

SEGMENTS = room_segments(
    [(0.0, 0.0), (6.0, 0.0), (6.0, 5.0), (0.0, 5.0)],
    [(1.2, 3.2, 1.7, 3.7), (4.0, 1.0, 4.4, 1.5)],
)
CONFIG = MatcherConfig()
REF_POSE = SE2(3.0, 2.5, 0.0)


def _reference(seed: int = 0) -> Reference:
    rng = np.random.default_rng(seed)
    ranges = raycast(SEGMENTS, REF_POSE, 0.01, rng)
    pts = scan_points(ranges, ANGLE_MIN, ANGLE_INC, 0.1, 30.0, REF_POSE)
    return Reference(voxel_filter(pts, 0.02), CONFIG)


REFERENCE = _reference()


def _scan_at(pose: SE2, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ranges = raycast(SEGMENTS, pose, 0.01, rng)
    return subsample(scan_points(ranges, ANGLE_MIN, ANGLE_INC, 0.1, 30.0, SE2()), 360)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(
    dx=st.floats(-0.10, 0.10),
    dy=st.floats(-0.10, 0.10),
    dyaw=st.floats(-math.radians(3.0), math.radians(3.0)),
    seed=st.integers(0, 1000),
)
def test_recovers_a_known_offset(dx: float, dy: float, dyaw: float, seed: int) -> None:
    true = REF_POSE * SE2(dx, dy, dyaw)
    result = REFERENCE.match(_scan_at(true, seed), REF_POSE, 0.12, math.radians(4.0))
    assert result.ok
    assert result.pose.distance(true) < 0.01
    assert abs(result.pose.yaw - true.yaw) < math.radians(0.2)


def test_correlative_search_lands_within_one_lattice_step() -> None:
    true = REF_POSE * SE2(0.21, -0.17, math.radians(6.0))
    pose, score = REFERENCE.search(_scan_at(true, 3), REF_POSE, 0.3, math.radians(8.0))
    assert pose.distance(true) <= CONFIG.search_resolution_m * math.sqrt(2)
    assert abs(pose.yaw - true.yaw) <= CONFIG.angular_step_rad
    assert score > 0.8


def test_a_scan_of_another_room_does_not_match() -> None:
    other = room_segments([(0.0, 0.0), (3.0, 0.0), (3.0, 9.0), (0.0, 9.0)])
    rng = np.random.default_rng(5)
    ranges = raycast(other, SE2(1.5, 4.0, 0.7), 0.01, rng)
    scan = subsample(scan_points(ranges, ANGLE_MIN, ANGLE_INC, 0.1, 30.0, SE2()), 360)
    result = REFERENCE.match(scan, REF_POSE, 0.12, math.radians(4.0))
    assert not result.ok or result.score < 0.5


def test_corridor_axis_stays_at_the_prior() -> None:
    # two long parallel walls: the scan fixes y and yaw, not x
    corridor = room_segments([(-20.0, 0.0), (20.0, 0.0), (20.0, 2.6), (-20.0, 2.6)])
    rng = np.random.default_rng(1)
    ranges = raycast(corridor, SE2(0.0, 1.3, 0.0), 0.01, rng, range_max=6.0)
    ref = Reference(
        voxel_filter(scan_points(ranges, ANGLE_MIN, ANGLE_INC, 0.1, 6.0, SE2(0.0, 1.3)), 0.02),
        CONFIG,
    )
    true = SE2(0.30, 1.25, 0.02)
    ranges = raycast(corridor, true, 0.01, rng, range_max=6.0)
    scan = subsample(scan_points(ranges, ANGLE_MIN, ANGLE_INC, 0.1, 6.0, SE2()), 360)
    prior = SE2(0.28, 1.30, 0.0)
    info = np.diag([1 / 0.02**2, 1 / 0.05**2, 1 / 0.05**2])
    result = ref.refine(scan, prior, prior, info)
    assert abs(result.pose.y - true.y) < 0.005
    assert abs(result.pose.yaw - true.yaw) < math.radians(0.2)
    # unconstrained: held by the prior (σ 2 cm), not dragged to the scan ends
    assert abs(result.pose.x - prior.x) < 0.05
    # and the covariance says so: x is far less certain than y
    assert result.covariance[0, 0] > 20 * result.covariance[1, 1]


def test_reference_needs_points() -> None:
    with pytest.raises(ValueError):
        Reference(np.zeros((2, 2)), CONFIG)
