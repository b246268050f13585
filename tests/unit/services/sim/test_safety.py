"""The sim's safety controller: true-geometry clearance and the UR-style protective stop."""

from __future__ import annotations

import numpy as np
import pytest

from amber.common.robot import ARM_HOME, BASE, DEPTH_SENSORS
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.errors import TrajectoryError

from .conftest import room_world
from .test_actuation import minimum_jerk

REACH_FORWARD = np.array([0.0, -0.5, 0.5, -1.57, -1.57, 0.0])
"""Arm stretched forward: the detector ~1.06 m ahead of ``base_link`` at ~0.96 m height."""


def facing_east_wall(x: float) -> Simulation:
    """The robot in the 6 × 5 m test room at ``x``, facing the east wall (inner face x ≈ 6)."""
    world = room_world(robot={"start": [x, 2.5, 0.0]})
    sim = Simulation(world, SimConfig().noiseless())
    sim.advance(0.2)
    return sim


def run_until(sim: Simulation, end: float, stop_on_fault: bool = True) -> None:
    while sim.time < end:
        sim.advance(0.02)
        if stop_on_fault and sim.protective_stop:
            return


def test_arm_commanded_into_a_wall_is_halted_by_a_protective_stop() -> None:
    sim = facing_east_wall(5.0)
    before = sim.safety_status()
    assert not before.protective_stop and before.arm_clearance_m > 0.2
    end = sim.execute_trajectory(minimum_jerk(sim.arm_positions(), REACH_FORWARD, 0.5))
    run_until(sim, end + 0.5)
    status = sim.safety_status()
    assert status.protective_stop
    assert status.protective_stops == 1 and status.arm_contacts >= 1
    assert "wall" in status.fault
    # Halted at the face: at most a few mm in, far from the commanded 10 cm+ overreach.
    assert -0.01 < status.min_arm_clearance_m <= 0.0
    assert sim.time < end  # the trajectory was cut short
    held = sim.arm_positions()
    sim.advance(1.0)
    assert np.max(np.abs(sim.arm_positions() - held)) < 0.02
    assert sim.safety_status().min_arm_clearance_m > -0.01
    # Latched: nothing moves until the stop is unlocked.
    with pytest.raises(TrajectoryError) as info:
        sim.execute_trajectory(minimum_jerk(sim.arm_positions(), ARM_HOME, 0.5))
    assert info.value.code == "protective_stop"


def test_after_an_unlock_the_arm_backs_out_but_cannot_push_deeper() -> None:
    sim = facing_east_wall(5.0)
    sim.execute_trajectory(minimum_jerk(sim.arm_positions(), REACH_FORWARD, 0.5))
    run_until(sim, 10.0)
    assert sim.protective_stop
    stopped_at = sim.arm_positions()
    sim.unlock_protective_stop()
    # Pushing on into the wall fires again at once.
    deeper = stopped_at + (REACH_FORWARD - stopped_at) * 3.0
    deeper = np.clip(deeper, sim.index.arm_range[:, 0], sim.index.arm_range[:, 1])
    sim.execute_trajectory(minimum_jerk(sim.arm_positions(), deeper, 0.3))
    run_until(sim, sim.time + 5.0)
    assert sim.protective_stop and sim.safety_status().protective_stops == 2
    # Backing out after an unlock runs to the end without another stop.
    sim.unlock_protective_stop()
    end = sim.execute_trajectory(minimum_jerk(sim.arm_positions(), ARM_HOME, 0.5))
    run_until(sim, end + 0.3, stop_on_fault=False)
    status = sim.safety_status()
    assert not status.protective_stop and status.protective_stops == 2
    assert np.max(np.abs(sim.arm_positions() - ARM_HOME)) < 0.01
    assert status.arm_clearance_m > 0.2


def test_free_motion_reports_clearance_without_contacts() -> None:
    sim = facing_east_wall(3.0)
    end = sim.execute_trajectory(minimum_jerk(sim.arm_positions(), REACH_FORWARD, 0.5))
    run_until(sim, end + 0.3)
    status = sim.safety_status()
    assert not status.protective_stop and status.arm_contacts == 0
    # Detector ~1.06 m ahead of base_link at x = 3: ~1.9 m from the east wall; the nearest
    # world geom is the floor under the low wrist or the query range.
    assert 0.05 < status.min_arm_clearance_m <= sim.safety.config.query_range_m
    sim.reset()
    assert sim.safety_status().protective_stops == 0


def test_an_obstacle_no_sensor_sees_still_stops_the_arm() -> None:
    """A glass pane (``sensed = false``) 0.5 m in front of the robot: no lidar or depth ray
    stops at it, but the arm driven into it is halted there."""
    pane = {"shape": "box", "center": [4.45, 2.5], "size": [0.02, 0.6, 1.5], "sensed": False}
    world = room_world([pane], robot={"start": [3.4, 2.5, 0.0]})
    sim = Simulation(world, SimConfig().noiseless())
    sim.advance(0.2)
    for mount in DEPTH_SENSORS:
        cloud = np.frombuffer(sim.points(mount).data, dtype="<f4").reshape(-1, 3)
        in_base = cloud @ mount.transform()[:3, :3].T + mount.transform()[:3, 3]
        ahead = in_base[(np.abs(in_base[:, 1]) < 0.25) & (in_base[:, 2] > 0.1)]  # not floor
        assert len(ahead) and ahead[:, 0].min() > 1.1  # nothing at the pane (1.04 m ahead)
    scan = sim.scan()
    assert min(r for r in scan.ranges if np.isfinite(r)) > 1.0
    end = sim.execute_trajectory(minimum_jerk(sim.arm_positions(), REACH_FORWARD, 0.5))
    run_until(sim, end + 0.5)
    status = sim.safety_status()
    assert status.protective_stop and "obstacle_0" in status.fault
    assert -0.01 < status.min_arm_clearance_m <= 0.0


def test_a_base_turning_in_place_beside_a_wall_keeps_the_stowed_arm_clear() -> None:
    """The base planner keeps the chassis outline clear of walls and lets the base turn in
    place wherever its circumscribed circle clears them: a stowed arm inside that outline
    then clears the wall too. (The first stow held the probe 0.2 m beyond the chassis
    front, and a base turning in a corner touched the wall with it.)"""
    gap = 0.03  # the circumscribed circle 3 cm from the east wall's inner face (x = 6)
    sim = facing_east_wall(6.0 - BASE.circumscribed_radius - gap)
    sim.set_arm_configuration(ARM_HOME)
    turn_s = 2 * np.pi / 1.0 + 1.0
    while sim.time < turn_s:
        sim.set_base_velocity(0.0, 1.0)  # a full turn at 1 rad/s (the watchdog wants commands)
        sim.advance(0.05)
    status = sim.safety_status()
    assert abs(sim.base_pose()[0] - (6.0 - BASE.circumscribed_radius - gap)) < 0.02
    assert status.arm_contacts == 0 and not status.protective_stop
    # The stowed arm lies 8 cm inside the outline: its clearance is the chassis' and more.
    assert status.min_arm_clearance_m > gap + 0.05


def test_a_near_miss_is_logged_with_its_time_and_bodies(caplog: pytest.LogCaptureFixture) -> None:
    """A clearance under ``near_miss_m`` is placed in the log before any contact (the
    evaluation's smallest clearance alone cannot say where a run came close)."""
    sim = facing_east_wall(5.0)
    with caplog.at_level("INFO", logger="amber.sim.safety"):
        sim.execute_trajectory(minimum_jerk(sim.arm_positions(), REACH_FORWARD, 0.5))
        run_until(sim, 10.0)
    near = [r.getMessage() for r in caplog.records if "closest arm approach" in r.getMessage()]
    assert near, "no near miss logged"
    assert all("wall" in line for line in near)
    millimetres = [float(line.rsplit(", ", 1)[1].removesuffix(" mm")) for line in near]
    assert millimetres == sorted(millimetres, reverse=True) and max(millimetres) < 20.0
