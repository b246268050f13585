"""AMCL on synthetic scans from an analytic ray caster (no simulator)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from amber.common.geometry import SE2, wrap_angle
from amber.services.localization.amcl import Amcl, AmclConfig, ScanData, kld_sample_count
from amber.services.localization.errors import InvalidPoseError, NotLocalizedError
from amber.services.localization.likelihood import LikelihoodParams

from .synthetic import TWO_ROOMS, polygon_segments, rasterize, raycast, scene_segments

SENSOR = (0.4, 0.0, 0.0)
RANGE_MAX = 10.0
ANGLES = np.linspace(-math.pi, math.pi, 360, endpoint=False)


@pytest.fixture(scope="module")
def grid():  # type: ignore[no-untyped-def]
    return rasterize()


def _scan(pose: SE2, rng: np.random.Generator) -> ScanData:
    ranges = raycast(pose, ANGLES, scene_segments(), RANGE_MAX, SENSOR, noise=0.01, rng=rng)
    return ScanData(ranges, ANGLES, 0.05, RANGE_MAX)


def _drive(
    filter_: Amcl, start: SE2, steps: int, rng: np.random.Generator, *, odom_bias: float = 0.003
):
    """Drive a loop around the room's lower part with biased, noisy odometry.

    Yields (truth, estimate) after each update."""
    truth, odom = start, SE2(0.0, 0.0, 0.0)
    dt = 0.05
    for k in range(steps):
        t = k * dt
        increment = SE2(0.3 * dt, 0.0, 0.35 * math.sin(0.4 * t) * dt)
        truth = truth * increment
        # Odometry: scale error, yaw bias per metre and white noise.
        noisy = SE2(
            increment.x * (1.02 + rng.normal(0, 0.01)),
            0.0,
            increment.yaw + odom_bias * increment.x / dt * dt + rng.normal(0, 0.002),
        )
        odom = odom * noisy
        yield truth, filter_.update(odom, _scan(truth, rng))


def test_converges_from_an_offset_initial_pose(grid) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(11)
    start = SE2(1.0, 1.5, 0.0)
    amcl = Amcl(grid, AmclConfig(refine=None), sensor_pose=SENSOR, range_max=RANGE_MAX, seed=1)
    amcl.set_pose(start * SE2(0.25, -0.2, math.radians(8)), np.diag([0.3**2, 0.3**2, 0.15**2]))
    errors = [
        (est.pose.distance(t), abs(wrap_angle(est.pose.yaw - t.yaw)))
        for t, est in _drive(amcl, start, 200, rng)
    ]
    late = np.array(errors[50:])
    # The plain filter (no refinement) must track within a few centimetres.
    assert late[:, 0].max() < 0.05
    assert math.degrees(late[:, 1].max()) < 1.5


def test_refinement_reaches_millimetres(grid) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(12)
    start = SE2(1.0, 1.5, 0.0)
    amcl = Amcl(grid, AmclConfig(), sensor_pose=SENSOR, range_max=RANGE_MAX, seed=2)
    amcl.set_pose(start * SE2(0.1, 0.1, 0.05), np.diag([0.15**2, 0.15**2, 0.1**2]))
    errors = [
        (est.pose.distance(t), abs(wrap_angle(est.pose.yaw - t.yaw)), est.refined)
        for t, est in _drive(amcl, start, 200, rng)
    ]
    late = np.array(errors[20:], dtype=float)
    assert late[:, 2].all()
    assert np.sqrt(np.mean(late[:, 0] ** 2)) < 0.01
    assert math.degrees(np.sqrt(np.mean(late[:, 1] ** 2))) < 0.3


def test_keeps_correcting_while_standing_still(grid) -> None:  # type: ignore[no-untyped-def]
    """The seed's failure: a filter that updates only on motion keeps its initial error."""
    rng = np.random.default_rng(13)
    truth = SE2(2.0, 1.2, 0.4)
    amcl = Amcl(grid, AmclConfig(refine=None), sensor_pose=SENSOR, range_max=RANGE_MAX, seed=3)
    amcl.set_pose(truth * SE2(0.15, 0.1, math.radians(6)), np.diag([0.2**2, 0.2**2, 0.12**2]))
    odom = SE2(5.0, -3.0, 1.0)  # standing still: odometry never changes
    for _ in range(100):
        estimate = amcl.update(odom, _scan(truth, rng))
    assert estimate.pose.distance(truth) < 0.02
    assert math.degrees(abs(wrap_angle(estimate.pose.yaw - truth.yaw))) < 0.5
    assert amcl.particles.std(axis=0)[0] > 1e-4  # the cloud did not collapse to one point


def test_global_localisation_converges(grid) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(14)
    start = SE2(1.0, 1.5, 0.0)
    amcl = Amcl(grid, AmclConfig(), sensor_pose=SENSOR, range_max=RANGE_MAX, seed=4)
    amcl.set_global()
    errors = [est.pose.distance(t) for t, est in _drive(amcl, start, 120, rng)]
    assert max(errors[-40:]) < 0.05
    assert len(amcl.particles) < AmclConfig().global_particles  # KLD shrank the cloud


#: Augmented MCL's recovery switched on with Probabilistic Robotics' rates (off by default).
RECOVERY = AmclConfig(alpha_slow=0.001, alpha_fast=0.1)


def test_kidnapped_robot_recovers_with_recovery_enabled(grid) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(15)
    start = SE2(1.0, 1.5, 0.0)
    amcl = Amcl(grid, RECOVERY, sensor_pose=SENSOR, range_max=RANGE_MAX, seed=5)
    amcl.set_pose(start, np.diag([0.05**2, 0.05**2, 0.03**2]))
    for _ in _drive(amcl, start, 40, rng):
        pass
    # Kidnap: carry the robot elsewhere without telling the filter (odometry unchanged).
    kidnapped = SE2(2.0, 4.2, -1.2)
    odom = amcl._last_odom
    assert odom is not None
    errors = []
    for k in range(200):
        truth = kidnapped * SE2(0.0, 0.0, 0.3 * 0.05 * k)  # turn in place, scanning
        odom = odom * SE2(0.0, 0.0, 0.3 * 0.05)
        errors.append(amcl.update(odom, _scan(truth, rng)).pose.distance(truth))
    assert min(errors[:3]) > 0.5  # it was really lost
    # Recovered within 150 scans (7.5 s at 20 Hz) and stays recovered.
    assert max(errors[-50:]) < 0.05


def _occluded_station(config: AmclConfig, seed: int) -> float:
    """Stand at a station for 20 s of 20 Hz scans while the arm passes through the scan
    plane every other 5 s (a moving sector of ``0.3`` of the beams returns at 0.25-0.6 m).

    Returns the worst position error, m."""
    rng = np.random.default_rng(seed)
    truth = SE2(2.0, 1.2, 0.4)
    amcl = Amcl(rasterize(), config, sensor_pose=SENSOR, range_max=RANGE_MAX, seed=seed)
    amcl.set_pose(truth, np.diag([0.02**2, 0.02**2, 0.01**2]))
    odom = SE2(0.0, 0.0, 0.0)
    width = int(0.3 * len(ANGLES))
    worst = 0.0
    for k in range(400):
        ranges = raycast(truth, ANGLES, scene_segments(), RANGE_MAX, SENSOR, noise=0.01, rng=rng)
        if (k // 100) % 2 == 1:
            sector = (np.arange(width) + 7 * k) % len(ANGLES)
            ranges[sector] = rng.uniform(0.25, 0.6, width)
        estimate = amcl.update(odom, ScanData(ranges, ANGLES, 0.05, RANGE_MAX))
        worst = max(worst, estimate.pose.distance(truth))
    return worst


def test_the_arm_in_the_scan_plane_does_not_make_the_pose_jump() -> None:
    """l_room's station 19 was localised 4.95 m off: the arm occluding part of the scan
    lowered every particle's likelihood, which augmented MCL takes for a lost filter.
    With the defaults (no injection) the pose stays within millimetres; with recovery on,
    the same scans throw it metres away (the check that this scenario is a real one)."""
    assert _occluded_station(AmclConfig(), seed=0) < 0.02
    assert _occluded_station(RECOVERY, seed=0) > 1.0


def _settle_beside_the_partition(direction_bins: int) -> float:
    """x error (m) after 3 s of scans standing 1 m from two_rooms-like partition's face,
    the filter started confident (1 cm) one wall thickness too near it: the hits on the
    near face then land on the far one. The 270° lidar faces the partition, so the wall
    behind the robot is out of view and only the partition fixes x."""
    truth = SE2(4.35, 0.5, math.pi)
    segments = polygon_segments(TWO_ROOMS)
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 271)
    config = msgspec.structs.replace(
        AmclConfig(), likelihood=LikelihoodParams(direction_bins=direction_bins)
    )
    grid = rasterize(room=TWO_ROOMS, boxes=())
    amcl = Amcl(grid, config, sensor_pose=SENSOR, range_max=RANGE_MAX, seed=3)
    amcl.set_pose(SE2(truth.x - 0.15, truth.y, truth.yaw), np.diag([0.01**2, 0.01**2, 0.005**2]))
    rng = np.random.default_rng(21)
    odom = SE2(0.0, 0.0, 0.0)
    for _ in range(60):
        ranges = raycast(truth, angles, segments, RANGE_MAX, SENSOR, noise=0.01, rng=rng)
        estimate = amcl.update(odom, ScanData(ranges, angles, 0.05, RANGE_MAX))
    return estimate.pose.x - truth.x


def test_the_far_face_of_a_thin_wall_does_not_hold_the_pose() -> None:
    """two_rooms' station facing the partition was 148 mm off in two runs of two: the
    end-point model scored hits on the near face placed on the far one as well as the
    truth (the plain model here stays there; the direction-aware one does not)."""
    assert abs(_settle_beside_the_partition(direction_bins=1)) > 0.10
    assert abs(_settle_beside_the_partition(direction_bins=16)) < 0.01


def test_set_pose_rejects_bad_input(grid) -> None:  # type: ignore[no-untyped-def]
    amcl = Amcl(grid, sensor_pose=SENSOR, range_max=RANGE_MAX)
    with pytest.raises(NotLocalizedError):
        amcl.correct(_scan(SE2(1, 1, 0), np.random.default_rng(0)))
    with pytest.raises(InvalidPoseError, match="positive semi-definite"):
        amcl.set_pose(SE2(1, 1, 0), np.diag([0.1, -0.1, 0.1]))
    with pytest.raises(InvalidPoseError, match="symmetric"):
        amcl.set_pose(SE2(1, 1, 0), np.array([[0.1, 0.05, 0], [0, 0.1, 0], [0, 0, 0.1]]))
    with pytest.raises(InvalidPoseError, match="outside the map"):
        amcl.set_pose(SE2(100.0, 1, 0), np.eye(3) * 0.01)
    with pytest.raises(InvalidPoseError, match="3x3"):
        amcl.set_pose(SE2(1, 1, 0), np.eye(2))


def test_kld_bound_grows_with_occupied_bins() -> None:
    counts = kld_sample_count(np.array([2, 10, 100, 1000]), 0.02, 2.326)
    assert np.all(np.diff(counts) > 0)
    # k - 1 = 99: roughly chi-square quantile / (2 eps) = 134.6 / 0.04 ≈ 3370.
    assert counts[2] == pytest.approx(3370, rel=0.02)
