"""Path following: a kinematic unicycle, and the in-process MuJoCo sim along a wall."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.world import load_world
from amber.services.base_planner.follow import FollowConfig, PathFollower

ROOT = Path(__file__).resolve().parents[4]
DT = 1.0 / FollowConfig().rate_hz


def _unicycle(
    follower: PathFollower, pose: tuple[float, float, float], seconds: float
) -> tuple[list[float], list[float], tuple[float, float, float]]:
    x, y, yaw = pose
    laterals, speeds = [], []
    for _ in range(int(seconds / DT)):
        out = follower.step((x, y, yaw), DT)
        if out.done:
            break
        x += out.linear * math.cos(yaw) * DT
        y += out.linear * math.sin(yaw) * DT
        yaw += out.angular * DT
        laterals.append(out.lateral_error)
        speeds.append(out.linear)
    return laterals, speeds, (x, y, yaw)


@pytest.mark.parametrize("speed", [0.1, 0.3, -0.3])
def test_converges_onto_a_wall_parallel_line_and_holds_it(speed: float) -> None:
    # A 4 m line; the base starts 5 cm off it and 0.05 rad askew.
    points = np.array([[0.0, 1.0], [4.0, 1.0]])
    yaw0 = 0.05 if speed > 0 else math.pi + 0.05
    follower = PathFollower(points, speed)
    laterals, speeds, end = _unicycle(follower, (0.0, 1.05, yaw0), 60.0)
    # converged within the first metre, then ≤ 1 cm (here: ≤ 2 mm) along the rest
    travelled = np.cumsum(np.abs(speeds)) * DT
    after = np.array(laterals)[travelled > 1.0]
    assert np.max(np.abs(after)) < 2e-3
    assert abs(end[0] - 4.0) < 0.02 and abs(end[1] - 1.0) < 0.005
    assert max(abs(v) for v in speeds) == pytest.approx(abs(speed))


@settings(max_examples=25, deadline=None)
@given(
    heading=st.floats(-math.pi, math.pi),
    offset=st.floats(-0.1, 0.1),
    speed=st.sampled_from([0.15, -0.15, 0.35]),
)
def test_any_straight_line_any_start_error_within_bounds(
    heading: float, offset: float, speed: float
) -> None:
    c, s = math.cos(heading), math.sin(heading)
    points = np.array([[1.0, 2.0], [1.0 + 3.0 * c, 2.0 + 3.0 * s]])
    start = (1.0 - s * offset, 2.0 + c * offset, heading + (0.0 if speed > 0 else math.pi))
    laterals, speeds, _ = _unicycle(PathFollower(points, speed), start, 40.0)
    travelled = np.cumsum(np.abs(speeds)) * DT
    assert np.max(np.abs(np.array(laterals)[travelled > 1.2])) < 0.01


def test_stops_at_the_end_within_the_acceleration_limit() -> None:
    follower = PathFollower(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.3)
    _, speeds, end = _unicycle(follower, (0.0, 0.0, 0.0), 20.0)
    accel = np.abs(np.diff([0.0, *speeds])) / DT
    # the ramp is sampled at the control rate: the stop profile may exceed it slightly
    assert np.max(accel) <= 1.25 * follower.config.acceleration
    assert abs(end[0] - 1.0) <= 0.02


def test_in_process_sim_drives_along_the_south_wall_within_a_centimetre() -> None:
    from amber.services.sim.core import SimConfig, Simulation

    sim = Simulation(load_world(ROOT / "worlds/default_room.toml"), SimConfig(seed=7))
    y_line = 0.57  # base centre from the south wall's face (y = 0)
    sim.teleport_base(1.0, y_line + 0.02, 0.02)
    # (the cylinder at (4.2, 1.2) ends the free stretch)
    follower = PathFollower(np.array([[1.0, y_line], [3.5, y_line]]), 0.3)
    errors, travelled = [], []
    last_x = 1.0
    dist = 0.0
    while True:
        # The plant is the sim (wheel PI loops, acceleration ramps, slip); the pose is the
        # true one: wheel odometry alone drifts degrees over metres, and correcting it is
        # the localisation's job (the multi-process test follows the localised pose).
        out = follower.step(sim.base_pose(), DT)
        if out.done:
            break
        sim.set_base_velocity(out.linear, out.angular)
        sim.advance(DT)
        x, y, _ = sim.base_pose()
        dist += abs(x - last_x)
        last_x = x
        errors.append(abs(y - y_line))
        travelled.append(dist)
        assert sim.time < 30.0
    settled = np.array(errors)[np.array(travelled) > 0.8]
    assert len(settled) > 100
    assert np.max(settled) <= 0.01
