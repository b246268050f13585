"""The bus-independent service core: stamp pairing, set_pose validation, messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.codec import decode, encode
from amber.common.geometry import SE2, quaternion_to_yaw
from amber.common.messages.core import (
    LaserScan,
    Odometry,
    Pose,
    PoseWithCovarianceBody,
    Quaternion,
    TransformStamped,
)
from amber.common.messages.localization import SetPoseRequest
from amber.services.localization.errors import InvalidPoseError
from amber.services.localization.service import (
    LocalizationCore,
    map_to_odom_message,
    odometry_buffer,
)

from .synthetic import rasterize, raycast, scene_segments

SENSOR = (0.4, 0.0, 0.0)


@pytest.fixture(scope="module")
def grid():  # type: ignore[no-untyped-def]
    return rasterize()


def _odom(stamp: float, pose: SE2) -> Odometry:
    return Odometry(stamp=stamp, frame_id="odom", pose=PoseWithCovarianceBody(pose=pose.to_pose()))


def _scan(stamp: float, pose: SE2) -> LaserScan:
    angles = np.linspace(-0.75 * math.pi, 0.75 * math.pi, 541)
    ranges = raycast(pose, angles, scene_segments(), 30.0, SENSOR)
    return LaserScan(
        stamp=stamp,
        frame_id="lidar",
        angle_min=float(angles[0]),
        angle_max=float(angles[-1]),
        angle_increment=float(angles[1] - angles[0]),
        range_min=0.1,
        range_max=30.0,
        ranges=ranges.tolist(),
    )


def test_odometry_buffer_interpolates_by_stamp() -> None:
    buffer = odometry_buffer()
    buffer.add(1.0, SE2(0.0, 0.0, 3.0))
    buffer.add(1.1, SE2(1.0, 2.0, -3.0))  # yaw crosses ±π
    mid = buffer.at(1.05)
    assert mid is not None
    assert (mid.x, mid.y) == pytest.approx((0.5, 1.0))
    assert abs(mid.yaw) == pytest.approx(math.pi, abs=1e-9)
    assert buffer.at(0.5) is None  # older than the buffer
    assert buffer.at(1.2) is None  # not arrived yet
    assert buffer.at(1.12, after=0.05) == SE2(1.0, 2.0, -3.0)
    buffer.add(0.2, SE2())  # the sim was reset: the buffer starts over
    assert buffer.resets == 1 and buffer.at(1.05) is None


def test_pose_carries_the_scan_stamp_and_tracks(grid) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    truth = SE2(1.0, 1.5, 0.2)
    core.set_pose(SetPoseRequest(pose=(truth * SE2(0.1, 0.05, 0.03)).to_pose()))
    # odom frame offset from map by an arbitrary transform: only increments matter.
    odom_origin = SE2(-3.0, 7.0, 1.0)
    message = None
    for k in range(60):
        stamp = 0.05 * k
        step = SE2(0.01 * k, 0.0, 0.004 * k)
        for j in range(3):  # odometry at 60 Hz around the scan
            t = stamp - 0.02 + 0.02 * j
            core.on_odometry(
                _odom(max(t, 0.0), odom_origin * SE2(0.01 * (t / 0.05), 0.0, 0.004 * (t / 0.05)))
            )
        message = core.process_scan(_scan(stamp, truth * step))
        assert message is not None and message.stamp == stamp and message.frame_id == "map"
    assert message is not None
    final = truth * SE2(0.59, 0.0, 0.236)
    pose = message.pose.pose
    assert math.hypot(pose.position.x - final.x, pose.position.y - final.y) < 0.01
    assert quaternion_to_yaw(pose.orientation) == pytest.approx(final.yaw, abs=math.radians(0.3))
    cov = np.array(message.pose.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(cov[np.ix_([0, 1, 5], [0, 1, 5])]) > 0)
    # map → odom (REP-105): the odom frame's true pose in map, and it maps the odometry
    # pose at the scan's stamp onto the published pose exactly
    assert core.map_to_odom is not None
    true_map_to_odom = truth * odom_origin.inverse()
    assert (
        math.hypot(core.map_to_odom.x - true_map_to_odom.x, core.map_to_odom.y - true_map_to_odom.y)
        < 0.02
    )
    odom_at_scan = core.odometry.at(message.stamp)
    assert odom_at_scan is not None
    chained = core.map_to_odom * odom_at_scan
    assert (chained.x, chained.y) == pytest.approx((pose.position.x, pose.position.y), abs=1e-9)
    tf = decode(encode(map_to_odom_message(core.map_to_odom, message.stamp)), TransformStamped)
    assert (tf.frame_id, tf.child_frame_id, tf.stamp) == ("map", "odom", message.stamp)
    assert tf.transform.translation.x == pytest.approx(core.map_to_odom.x)
    assert quaternion_to_yaw(tf.transform.rotation) == pytest.approx(core.map_to_odom.yaw)


def test_scan_without_odometry_is_dropped(grid) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    core.set_pose(SetPoseRequest(pose=SE2(1.0, 1.5, 0.0).to_pose()))
    assert core.process_scan(_scan(1.0, SE2(1.0, 1.5, 0.0))) is None
    assert core.scans_dropped == 1


def test_not_initialised_publishes_nothing(grid) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    core.on_odometry(_odom(1.0, SE2()))
    assert core.process_scan(_scan(1.0, SE2(1.0, 1.5, 0.0))) is None


def _covariance(
    xx: float, yy: float, tt: float, xy: float = 0.0, yx: float | None = None
) -> list[float]:
    cov = [0.0] * 36
    cov[0], cov[7], cov[35] = xx, yy, tt
    cov[1], cov[6] = xy, xy if yx is None else yx
    return cov


@pytest.mark.parametrize(
    ("request_", "message"),
    [
        (SetPoseRequest(frame_id="odom"), "frame 'map'"),
        (SetPoseRequest(pose=Pose(orientation=Quaternion(0, 0, 0, 0))), "quaternion is zero"),
        (SetPoseRequest(pose=Pose(orientation=Quaternion(0.3, 0, 0, 0.95))), "rotation about z"),
        (
            SetPoseRequest(pose=SE2(1, 1, 0).to_pose(), covariance=_covariance(0.1, -0.1, 0.1)),
            "semi-definite",
        ),
        (
            SetPoseRequest(
                pose=SE2(1, 1, 0).to_pose(), covariance=_covariance(0.1, 0.1, 0.1, 0.05, 0.0)
            ),
            "symmetric",
        ),
        (SetPoseRequest(pose=SE2(-20, 1, 0).to_pose()), "outside the map"),
    ],
)
def test_bad_set_pose_is_a_clear_error(grid, request_: SetPoseRequest, message: str) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    with pytest.raises(InvalidPoseError, match=message) as info:
        core.set_pose(request_)
    assert info.value.code == "invalid_pose"
    assert not core.filter.initialized


def test_set_pose_uses_the_covariance_and_global_mode(grid) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    reply = core.set_pose(
        SetPoseRequest(
            pose=SE2(1.0, 1.5, 0.5).to_pose(), covariance=_covariance(0.04, 0.01, 0.0025)
        )
    )
    assert reply.mode == "pose"
    spread = core.filter.particles.std(axis=0)
    assert spread == pytest.approx([0.2, 0.1, 0.05], rel=0.15)
    reply = core.set_pose(SetPoseRequest(global_=True))
    assert reply.mode == "global" and reply.particles == len(core.filter.particles)
    message = core.particles_message(2.0)
    assert message.frame_id == "map" and 0 < len(message.poses) <= 1000


def test_a_new_odometry_epoch_reinitialises_from_the_last_pose_not_the_old_frame(grid) -> None:  # type: ignore[no-untyped-def]
    core = LocalizationCore(grid, sensor_pose=SENSOR)
    truth = SE2(1.0, 1.5, 0.2)  # the robot stands still throughout
    core.set_pose(SetPoseRequest(pose=truth.to_pose()))
    old_frame, new_frame = SE2(-3.0, 7.0, 1.0), SE2(2.0, -1.0, -0.5)
    stamp = 0.0
    for epoch, frame in ((7, old_frame), (8, new_frame)):  # 8: the driver restarted
        for _ in range(20):
            stamp += 0.05
            odom = _odom(stamp, frame)
            odom.epoch = epoch
            core.on_odometry(odom)
            message = core.process_scan(_scan(stamp, truth))
            assert message is not None
            p = message.pose.pose.position
            # never the old frame's pose differenced against the new one (a 5 m jump)
            assert math.hypot(p.x - truth.x, p.y - truth.y) < 0.05, (epoch, p)
    assert core.reinitialisations == 1
