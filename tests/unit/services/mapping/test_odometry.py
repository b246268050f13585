"""Odometry history across driver restarts (a new ``Odometry.epoch``)."""

from __future__ import annotations

from amber.common.geometry import SE2
from amber.services.mapping.odometry import OdometryFrames


def test_a_new_epoch_drops_the_old_frame_and_counts_a_restart() -> None:
    odom = OdometryFrames(keep_s=5.0)
    assert not odom.add(1.0, 7, SE2(0.0, 0.0, 0.0))
    assert not odom.add(2.0, 7, SE2(1.0, 0.0, 0.0))
    pose, restarts = odom.at(1.5)
    assert pose is not None and abs(pose.x - 0.5) < 1e-9 and restarts == 0
    # the driver restarts: its new frame starts at an unrelated pose
    assert odom.add(2.5, 9, SE2(4.0, -3.0, 1.0))
    # a scan stamped in the old frame's time gets nothing (never a pose of the other frame)
    pose, restarts = odom.at(2.2)
    assert pose is None and restarts == 1
    # never interpolated across the two frames
    assert not odom.add(3.5, 9, SE2(5.0, -3.0, 1.0))
    pose, restarts = odom.at(3.0)
    assert pose is not None and abs(pose.x - 4.5) < 1e-9 and restarts == 1
    # the same epoch again is no restart
    assert not odom.add(4.0, 9, SE2(5.5, -3.0, 1.0))
    assert odom.restarts == 1 and odom.newest_stamp == 4.0
