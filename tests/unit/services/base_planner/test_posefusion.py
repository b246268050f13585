"""A lagging localised pose is brought forward with odometry exactly (REP-105 chain)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import SE2
from amber.services.base_planner.posefusion import forward_pose, odometry_history


@settings(max_examples=50, deadline=None)
@given(
    ox=st.floats(-5, 5),
    oy=st.floats(-5, 5),
    oyaw=st.floats(-3, 3),
    v=st.floats(-0.6, 0.6),
    w=st.floats(-1.2, 1.2),
)
def test_forward_pose_matches_truth(ox: float, oy: float, oyaw: float, v: float, w: float) -> None:
    # odom drifted from map by a fixed transform; the base drives a constant arc
    map_from_odom = SE2(ox, oy, oyaw)
    history = odometry_history()
    truth_odom = SE2(1.0, 2.0, 0.5)
    poses = {}
    dt = 0.02
    for k in range(51):
        stamp = k * dt
        history.add(stamp, truth_odom)
        poses[k] = truth_odom
        truth_odom = truth_odom * SE2(v * dt, 0.0, w * dt)
    lagged_k = 20  # the localised pose is 0.6 s old
    lagged = map_from_odom * poses[lagged_k]
    forwarded, stamp = forward_pose(lagged, lagged_k * dt, history)
    expected = map_from_odom * poses[50]
    assert stamp == pytest.approx(50 * dt)
    assert forwarded.x == pytest.approx(expected.x, abs=1e-9)
    assert forwarded.y == pytest.approx(expected.y, abs=1e-9)
    assert math.cos(forwarded.yaw - expected.yaw) == pytest.approx(1.0, abs=1e-12)


def test_without_odometry_the_pose_is_used_as_is() -> None:
    pose = SE2(1.0, 2.0, 0.3)
    assert forward_pose(pose, 4.0, odometry_history()) == (pose, 4.0)
    history = odometry_history()
    history.add(1.0, SE2())
    assert forward_pose(pose, 4.0, history) == (pose, 4.0)  # odometry too old
