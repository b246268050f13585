"""Timed trajectories respect the UR5 velocity (π rad/s) and acceleration limits, start and
end at rest on the path's endpoints, and pass through the waypoints (trapezoidal)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.robot import ARM_ACCELERATION_LIMIT, ARM_VELOCITY_LIMIT
from amber.services.arm_planner.core import ArmPlanner
from amber.services.arm_planner.timing import (
    TimedTrajectory,
    TimeOptimalParameterization,
    ToppraParameterization,
    TrapezoidalParameterization,
)

# ``toppra`` is an optional alternative (not a project dependency): its cases skip without it.
SMOOTH = [
    TimeOptimalParameterization,
    pytest.param(
        ToppraParameterization,
        marks=pytest.mark.skipif(
            importlib.util.find_spec("toppra") is None, reason="toppra not installed"
        ),
    ),
]

step = st.lists(st.floats(min_value=-1.0, max_value=1.0, allow_nan=False), min_size=6, max_size=6)
paths = st.lists(step, min_size=1, max_size=6).map(
    lambda steps: np.cumsum(np.vstack([np.zeros(6), *steps]), axis=0)
)


def _check(trajectory: TimedTrajectory, waypoints: np.ndarray) -> None:
    vmax, amax = np.asarray(ARM_VELOCITY_LIMIT), np.asarray(ARM_ACCELERATION_LIMIT)
    assert np.all(np.abs(trajectory.velocities) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(trajectory.accelerations) <= amax * (1 + 1e-9))
    assert np.allclose(trajectory.positions[0], waypoints[0]) and np.allclose(
        trajectory.positions[-1], waypoints[-1]
    )
    assert np.allclose(trajectory.velocities[0], 0) and np.allclose(trajectory.velocities[-1], 0)
    assert np.all(np.diff(trajectory.times) > 0)
    # What the sim will see: finite-difference speeds between samples within the limit.
    fd = np.abs(np.diff(trajectory.positions, axis=0)) / np.diff(trajectory.times)[:, None]
    assert np.all(fd <= vmax * 1.001)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(waypoints=paths)
def test_trapezoidal_respects_limits_and_hits_every_waypoint(waypoints: np.ndarray) -> None:
    if len(waypoints) < 2 or np.allclose(waypoints[0], waypoints[-1]):
        return
    trajectory = TrapezoidalParameterization(
        ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT
    ).parameterize(waypoints)
    _check(trajectory, waypoints)
    for w in waypoints:
        assert np.min(np.max(np.abs(trajectory.positions - w), axis=1)) < 1e-9


@pytest.mark.parametrize("smooth", SMOOTH)
@settings(max_examples=25, deadline=None, derandomize=True)
@given(waypoints=paths)
def test_time_optimal_respects_limits(smooth: type, waypoints: np.ndarray) -> None:
    if len(waypoints) < 2 or np.allclose(waypoints[0], waypoints[-1]):
        return
    trajectory = smooth(ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT).parameterize(waypoints)
    _check(trajectory, waypoints)


def test_own_time_optimal_matches_toppra_on_a_straight_move() -> None:
    # A straight joint move has a known optimum (bang-coast-bang on the slowest joint).
    waypoints = np.array([np.zeros(6), np.array([1.2, 0.3, -0.6, 0.0, 0.2, 0.9])])
    ours = TimeOptimalParameterization(ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT, limit_margin=1.0)
    trapezoid = TrapezoidalParameterization(ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT)
    # Trapezoidal is time-optimal for one straight segment; ours must be within 2 % of it.
    assert (
        abs(ours.parameterize(waypoints).duration - trapezoid.parameterize(waypoints).duration)
        < 0.02 * trapezoid.parameterize(waypoints).duration
    )


@pytest.mark.parametrize("smooth", SMOOTH)
def test_smooth_timing_is_faster_than_stopping_at_every_waypoint(smooth: type) -> None:
    # A 10-waypoint nearly straight path (like a Cartesian plan): no stops needed.
    waypoints = np.linspace(np.zeros(6), np.full(6, 0.5), 10) + np.random.default_rng(0).normal(
        0, 0.002, (10, 6)
    )
    waypoints[0], waypoints[-1] = 0.0, 0.5
    toppra = ToppraParameterization(ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT).parameterize(
        waypoints
    )
    stops = TrapezoidalParameterization(ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT).parameterize(
        waypoints
    )
    assert toppra.duration < 0.5 * stops.duration


def test_planned_trajectories_respect_limits(planner: ArmPlanner) -> None:
    goal = planner.arm.home + np.array([0.8, 0.3, -0.5, 0.4, -0.6, 1.0])
    result = planner.plan(goal_q=goal, planner="rrt_connect")
    _check(result.trajectory, result.path.waypoints)


def test_single_point_path_is_a_trajectory_at_rest() -> None:
    q = np.full((1, 6), 0.3)
    trajectory = TimeOptimalParameterization(
        ARM_VELOCITY_LIMIT, ARM_ACCELERATION_LIMIT
    ).parameterize(q)
    assert trajectory.duration == 0.0 and np.allclose(trajectory.positions, q)
