"""Node helpers without a bus: trajectory messages and the joint-state history."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amber.common.codec import decode, encode
from amber.common.geometry import SE2
from amber.common.history import StampedHistory
from amber.common.messages.core import JointTrajectory
from amber.common.robot import ARM_JOINTS
from amber.services.arm_planner.errors import ArmPlannerError
from amber.services.arm_planner.node import _joints, _pose_goal, trajectory_message
from amber.services.arm_planner.timing import TrapezoidalParameterization


def test_trajectory_message_carries_every_sample_and_decodes() -> None:
    timed = TrapezoidalParameterization(np.full(6, np.pi), np.full(6, 4.0)).parameterize(
        np.array([np.zeros(6), np.full(6, 0.4)])
    )
    message = decode(encode(trajectory_message(timed)), JointTrajectory)
    assert message.joint_names == list(ARM_JOINTS)
    assert len(message.points) == len(timed.times)
    assert message.points[-1].positions == pytest.approx([0.4] * 6)
    assert message.points[-1].time_from_start == pytest.approx(timed.duration)
    assert all(len(p.velocities) == 6 and len(p.accelerations) == 6 for p in message.points)


def test_requests_in_other_frames_or_with_wrong_joint_counts_are_invalid() -> None:
    from amber.common.messages.core import Pose

    with pytest.raises(ArmPlannerError) as error:
        _pose_goal("map", Pose())
    assert error.value.code == "invalid_request"
    with pytest.raises(ArmPlannerError):
        _joints([0.0] * 5, "goal_joints")
    assert _joints([], "start") is None


def test_a_retreat_goes_back_along_the_last_path_from_where_the_arm_stopped() -> None:
    from types import SimpleNamespace

    from amber.services.arm_planner.node import ArmPlannerNode, ExecutionFailed

    timing = TrapezoidalParameterization(np.full(6, np.pi), np.full(6, 4.0))
    a, b, c = np.zeros(6), np.full(6, 0.3), np.array([0.6, 0.3, 0.3, 0.3, 0.3, 0.0])
    sent = timing.parameterize(np.array([a, b, c]))
    odom: StampedHistory[SE2] = StampedHistory(capacity=10)
    odom.add(0.0, SE2(1.0, 2.0, 0.5))
    node = SimpleNamespace(
        _last_sent=sent,
        _last_sent_base=SE2(1.0, 2.0, 0.5),
        odom=odom,
        planner=SimpleNamespace(trapezoidal=timing, smooth=None),
    )
    stopped = sent.positions[int(0.7 * len(sent.positions))]  # halted 70 % along
    back = ArmPlannerNode._retreat(node, stopped)  # type: ignore[arg-type]
    assert np.allclose(back.positions[0], stopped) and np.allclose(back.positions[-1], a)
    # Every state of the retreat lies on the path the arm took (no shortcut across).
    on_path = [np.min(np.max(np.abs(sent.positions - q), axis=1)) for q in back.positions]
    assert max(on_path) < 0.03
    # Once used it is gone; and an arm moved off its path by someone else cannot retreat.
    with pytest.raises(ExecutionFailed):
        ArmPlannerNode._retreat(node, stopped)  # type: ignore[arg-type]
    node._last_sent = sent
    with pytest.raises(ExecutionFailed):
        ArmPlannerNode._retreat(node, stopped + 0.2)  # type: ignore[arg-type]


def test_a_retreat_never_goes_further_along_the_path_than_where_the_arm_halted() -> None:
    """The arm halts between two samples of its trajectory. Going first to the nearest one
    when it lies ahead, then back, reverses the path at a knot of the spline the time
    parameterisation fits, which overshoots further ahead: into what stopped the arm."""
    from types import SimpleNamespace

    from amber.services.arm_planner.node import ArmPlannerNode
    from amber.services.arm_planner.timing import TimeOptimalParameterization

    limits = (np.full(6, np.pi), np.full(6, 4.0))
    timing = TrapezoidalParameterization(*limits)
    a, b = np.zeros(6), np.array([1.2, -0.6, 0.9, 0.3, -0.3, 0.6])
    sent = timing.parameterize(np.array([a, b]))
    node = SimpleNamespace(
        _last_sent=sent,
        _last_sent_base=None,
        odom=StampedHistory(capacity=1),
        planner=SimpleNamespace(
            trapezoidal=timing,
            smooth=TimeOptimalParameterization(*limits),
            arm=SimpleNamespace(velocity_limit=limits[0], acceleration_limit=limits[1]),
        ),
    )
    direction = (b - a) / float(np.dot(b - a, b - a))
    k = len(sent.positions) // 2
    for fraction in (0.1, 0.5, 0.9):  # how far from sample k to k + 1 the arm halted
        halted = sent.positions[k] + fraction * (sent.positions[k + 1] - sent.positions[k])
        node._last_sent = sent
        back = ArmPlannerNode._retreat(node, halted)  # type: ignore[arg-type]
        progress = (back.positions - a) @ direction
        assert float(np.max(progress)) <= float((halted - a) @ direction) + 1e-6, fraction
        assert np.allclose(back.positions[-1], a)


def test_no_retreat_along_a_path_the_arm_took_before_the_base_drove() -> None:
    """A stop that fires while the base drives (the arm at rest) leaves the last path where
    the base stood before the drive: backing along it from the new pose pushes the arm
    into space nobody checked (the wall the base now stands beside)."""
    from types import SimpleNamespace

    from amber.services.arm_planner.node import ArmPlannerNode, ExecutionFailed

    timing = TrapezoidalParameterization(np.full(6, np.pi), np.full(6, 4.0))
    sent = timing.parameterize(np.array([np.zeros(6), np.full(6, 0.3)]))
    odom: StampedHistory[SE2] = StampedHistory(capacity=10)
    odom.add(0.0, SE2(1.0, 2.0, 0.5))
    node = SimpleNamespace(
        _last_sent=sent,
        _last_sent_base=SE2(1.0, 2.0, 0.5),
        odom=odom,
        planner=SimpleNamespace(trapezoidal=timing, smooth=None),
    )
    odom.add(1.0, SE2(1.4, 2.2, 1.7))  # the base drove and turned since
    with pytest.raises(ExecutionFailed, match="base moved"):
        ArmPlannerNode._retreat(node, sent.positions[-1])  # type: ignore[arg-type]
    assert node._last_sent is None  # and that path is forgotten
    # Standing still (odometry noise far below the bound) the retreat runs.
    odom.add(2.0, SE2(1.4, 2.2, 1.7))
    node._last_sent, node._last_sent_base = sent, SE2(1.4, 2.2, 1.7)
    back = ArmPlannerNode._retreat(node, sent.positions[-1])  # type: ignore[arg-type]
    assert np.allclose(back.positions[-1], np.zeros(6))


def test_a_new_odometry_epoch_starts_the_collision_world_over() -> None:
    """The driver restarted: its odom frame restarts, so the octree kept in the old one,
    the old odometry and the clouds and localised poses placed in it are dropped."""
    import logging
    import threading
    from types import SimpleNamespace

    from amber.common.geometry import SE2
    from amber.common.history import StampedHistory
    from amber.common.messages.core import Odometry, PoseWithCovariance
    from amber.services.arm_planner.node import ArmPlannerNode
    from amber.services.arm_planner.occupancy_world import OccupancyWorld

    world = OccupancyWorld()
    wall = np.array([[1.5, y, z] for y in np.arange(-0.3, 0.3, 0.02) for z in (0.9, 1.0)])
    world.add_cloud(wall, np.array([0.0, 0.0, 1.0]), SE2(0.0, 0.0, 0.0), 1.0)
    assert world.labels_odom(np.array([[1.5, 0.0, 1.0]])).tolist() == [1]
    node = SimpleNamespace(
        ctx=SimpleNamespace(log=logging.getLogger("test")),
        odom=StampedHistory(capacity=10),
        _map_lock=threading.Lock(),
        _map_from_odom=SE2(0.1, 0.0, 0.0),
        _odom_epoch=None,
        _odom_epoch_start=-math.inf,
        _odom_frame_changed=False,
        clouds={},
        planner=SimpleNamespace(
            lock=threading.RLock(), world=world, set_map_from_odom=world.set_map_from_odom
        ),
    )
    node.planner.refresh_world = lambda pose, clear_body=True: None
    ArmPlannerNode._on_odom(node, Odometry(stamp=2.0, epoch=7))  # type: ignore[arg-type]
    ArmPlannerNode._on_odom(node, Odometry(stamp=3.0, epoch=7))  # type: ignore[arg-type]
    assert not node._odom_frame_changed and len(node.odom) == 2
    ArmPlannerNode._on_odom(node, Odometry(stamp=4.0, epoch=8))  # type: ignore[arg-type]
    assert node._odom_frame_changed and len(node.odom) == 1 and node._map_from_odom is None
    # A localised pose of the old frame is not combined with the new frame's odometry.
    ArmPlannerNode._on_localised(node, PoseWithCovariance(stamp=3.5))  # type: ignore[arg-type]
    assert node._map_from_odom is None
    ArmPlannerNode.refresh_environment(node)  # type: ignore[arg-type]
    assert not node._odom_frame_changed
    assert world.keyframes == [] and world.labels_odom(np.array([[1.5, 0.0, 1.0]])).tolist() == [-1]
