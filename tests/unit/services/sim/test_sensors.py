"""Sim sensors: lidar against analytic wall distances, depth points, radiation readings."""

from __future__ import annotations

import dataclasses
import math

import msgspec
import numpy as np
import pytest

from amber.common.geometry import quaternion_to_yaw
from amber.common.robot import MOUNTS, depth_sensor_transform
from amber.common.world import World
from amber.services.sim.core import SimConfig, Simulation
from amber.services.sim.errors import SimConfigError
from amber.services.sim.radiation import dose_rate, sources_of, wall_slabs

from .conftest import room_world

CYLINDER = {"shape": "cylinder", "center": [4.5, 1.0], "radius": 0.3, "height": 1.0}


def analytic_ranges(world: World, x: float, y: float, yaw: float, angles: np.ndarray) -> np.ndarray:
    """Distance from the lidar (at MOUNTS.lidar_xyz on a base at x, y, yaw) along each beam to
    the nearest inner wall face or cylinder obstacle, by 2D geometry."""
    lx, ly = MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1]
    ox = x + math.cos(yaw) * lx - math.sin(yaw) * ly
    oy = y + math.sin(yaw) * lx + math.cos(yaw) * ly
    out = np.full(len(angles), np.inf)
    for k, angle in enumerate(angles):
        dx, dy = math.cos(yaw + angle), math.sin(yaw + angle)
        best = math.inf
        for (ax, ay), (bx, by) in world.room.walls():
            ex, ey = bx - ax, by - ay
            det = dx * (-ey) - dy * (-ex)
            if abs(det) < 1e-12:
                continue
            # o + t d = a + s e
            rx, ry = ax - ox, ay - oy
            t = (rx * (-ey) - ry * (-ex)) / det
            s = (dx * ry - dy * rx) / det
            if t > 0 and 0.0 <= s <= 1.0:
                best = min(best, t)
        for obstacle in world.obstacles:
            if obstacle.shape != "cylinder" or obstacle.height < MOUNTS.lidar_xyz[2]:
                continue
            cx, cy = obstacle.center[0] - ox, obstacle.center[1] - oy
            b = cx * dx + cy * dy
            disc = b * b - (cx * cx + cy * cy - obstacle.radius**2)
            if disc >= 0 and b - math.sqrt(disc) > 0:
                best = min(best, b - math.sqrt(disc))
        out[k] = best
    return out


POSES = [(3.0, 2.5, 0.0), (1.2, 0.9, 2.3), (5.1, 4.0, -2.0), (2.0, 3.5, math.pi / 2)]


@pytest.mark.parametrize("pose", POSES)
def test_lidar_ranges_equal_analytic_distance_without_noise(
    pose: tuple[float, float, float],
) -> None:
    world = room_world([CYLINDER])
    sim = Simulation(world, SimConfig().noiseless())
    sim.teleport_base(*pose)
    scan = sim.scan()
    assert scan.frame_id == "lidar" and len(scan.ranges) == 1081
    assert scan.angle_min == pytest.approx(-0.75 * math.pi)
    assert scan.angle_increment == pytest.approx(math.radians(0.25))
    angles = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
    expected = analytic_ranges(world, *pose, angles)
    np.testing.assert_allclose(np.array(scan.ranges), expected, atol=1e-6)


def test_lidar_noise_is_gaussian_with_configured_sigma() -> None:
    world = room_world([CYLINDER])
    sim = Simulation(world, SimConfig(lidar_noise_std_m=0.01, seed=4))
    errors = []
    for pose in POSES:
        sim.teleport_base(*pose)
        scan = sim.scan()
        angles = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
        errors.append(np.array(scan.ranges) - analytic_ranges(world, *pose, angles))
    err = np.concatenate(errors)
    assert np.all(np.abs(err) < 6 * 0.01)  # within noise
    assert abs(err.mean()) < 0.001
    assert err.std() == pytest.approx(0.01, rel=0.1)


def test_lidar_no_return_is_inf_beyond_range() -> None:
    world = room_world()
    sim = Simulation(world, msgspec.structs.replace(SimConfig().noiseless(), lidar_range_max=2.0))
    sim.teleport_base(3.0, 2.5, 0.0)
    ranges = np.array(sim.scan().ranges)
    assert np.isinf(ranges).any() and np.all(ranges[np.isfinite(ranges)] <= 2.0)


def test_lidar_rate_is_capped_at_40_hz() -> None:
    with pytest.raises(SimConfigError, match="lidar_hz"):
        SimConfig(lidar_hz=50.0).validate()
    SimConfig(lidar_hz=40.0).validate()


def test_depth_points_lie_on_the_wall_and_floor() -> None:
    world = room_world()
    sim = Simulation(world, SimConfig().noiseless())
    sim.teleport_base(3.8, 2.5, 0.0)  # facing the x = 6 wall, 1.9 m away
    cloud = sim.points()
    assert cloud.frame_id == "depth_sensor" and cloud.width > 1000
    local = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 3).astype(np.float64)
    base = np.eye(4)
    base[:3, 3] = [3.8, 2.5, 0.0]
    in_map = (base @ depth_sensor_transform() @ np.column_stack([local, np.ones(len(local))]).T).T[
        :, :3
    ]
    on_wall = np.abs(in_map[:, 0] - 6.0) < 1e-3
    on_floor = np.abs(in_map[:, 2]) < 1e-3
    assert np.all(on_wall | on_floor)
    assert on_wall.sum() > 100 and on_floor.sum() > 100
    assert np.all(local[:, 0] <= sim.config.depth_range_max + 1e-6)


def test_radiation_reading_matches_the_model_on_average(default_room: World) -> None:
    simple = dataclasses.replace(default_room, radiation_model="simple")
    sim = Simulation(simple, SimConfig(seed=5))
    detector = sim.detector_pose()[:3, 3]
    by_hand = dose_rate(
        detector,
        sources_of(simple),
        slabs=wall_slabs(simple.room),
        attenuation_per_m=simple.room.attenuation_per_m,
        background=simple.background,
        detector_radius=MOUNTS.detector_radius,
    )[0]
    sensitivity = sim.config.detector_sensitivity_cps_per_usv_h
    assert sim.detector_count_rate() == pytest.approx(sensitivity * by_hand, rel=1e-9)
    readings = [sim.radiation(0.1) for _ in range(2000)]
    counts = np.array([r.counts for r in readings])
    assert counts.mean() == pytest.approx(sensitivity * by_hand * 0.1, rel=0.05)
    assert readings[0].frame_id == "detector" and readings[0].dwell_s == 0.1
    assert np.mean([r.dose_rate_usv_h for r in readings]) == pytest.approx(by_hand, rel=0.05)


def test_realistic_readings_follow_the_detector_response(default_room: World) -> None:
    assert default_room.radiation_model == "realistic"
    sim = Simulation(default_room, SimConfig(seed=6))
    rate = sim.detector_count_rate()
    readings = [sim.radiation(0.1) for _ in range(2000)]
    assert np.mean([r.counts for r in readings]) == pytest.approx(rate * 0.1, rel=0.05)
    # The recorded rate is below sensitivity x dose rate: the probe faces away from most
    # of the field (angular efficiency) and loses counts to dead time.
    sensitivity = sim.config.detector_sensitivity_cps_per_usv_h
    assert rate < sensitivity * sim.true_dose_rate()


def test_ground_truth_is_in_map_and_matches_teleport() -> None:
    sim = Simulation(room_world(), SimConfig())
    sim.teleport_base(1.5, 2.0, 0.7)
    truth = sim.ground_truth()
    assert truth.frame_id == "map" and truth.child_frame_id == "base_link"
    assert truth.pose.pose.position.x == pytest.approx(1.5)
    assert quaternion_to_yaw(truth.pose.pose.orientation) == pytest.approx(0.7)
    odom = sim.odometry()
    assert odom.frame_id == "odom"
    assert odom.pose.pose.position.y == pytest.approx(2.0)


def test_back_to_back_readings_integrate_the_rate_over_the_dwell(
    default_room: World, monkeypatch: pytest.MonkeyPatch
) -> None:
    means: list[float] = []

    def capture(rate: float, dwell: float, rng: np.random.Generator) -> int:
        means.append(rate)
        return 0

    sim = Simulation(default_room, SimConfig())
    monkeypatch.setattr(sim.radiation_field, "sample", capture)
    sim.teleport_base(4.3, 2.2, 0.0)  # facing the source wall
    sim.set_base_velocity(0.5, 0.0)
    sim.advance(1.0)  # up to speed
    sim.radiation(0.1)
    rate_before = sim.detector_count_rate()
    sim.set_base_velocity(0.5, 0.0)
    sim.advance(0.1)
    rate_after = sim.detector_count_rate()
    # The detector moved towards the sources: the mean over the dwell differs from both ends
    # by far more than the tolerance below.
    assert rate_after > rate_before * (1.0 + 1e-6)
    sim.radiation(0.1)
    assert means[-1] == pytest.approx(0.5 * (rate_before + rate_after), rel=1e-12)
    sim.advance(0.05)
    sim.radiation(0.1)  # not back to back: the rate now
    assert means[-1] == pytest.approx(sim.detector_count_rate(), rel=1e-12)
