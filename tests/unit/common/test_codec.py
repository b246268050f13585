"""Codec: round trips, and rejection of NaN, wrong types, oversized arrays, unknown versions."""

from __future__ import annotations

import contextlib
import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.codec import decode, encode
from amber.common.errors import CodecError
from amber.common.messages import (
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    LaserScan,
    OccupancyGrid,
    PointCloud,
    Twist,
)
from amber.common.messages.core import MapMetaData

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    stamp=st.floats(min_value=0, max_value=1e6, allow_nan=False),
    ranges=st.lists(
        st.floats(min_value=0.0, max_value=40.0) | st.just(math.inf), min_size=2, max_size=300
    ),
)
def test_laser_scan_round_trip(stamp: float, ranges: list[float]) -> None:
    scan = LaserScan(
        stamp=stamp,
        frame_id="lidar",
        angle_min=-1.0,
        angle_max=-1.0 + 0.01 * (len(ranges) - 1),
        angle_increment=0.01,
        range_min=0.1,
        range_max=30.0,
        ranges=ranges,
    )
    assert decode(encode(scan), LaserScan) == scan


@settings(max_examples=200, deadline=None)
@given(names=st.lists(st.text(min_size=1, max_size=10), min_size=1, max_size=8), data=st.data())
def test_joint_state_round_trip(names: list[str], data: st.DataObject) -> None:
    positions = data.draw(st.lists(finite, min_size=len(names), max_size=len(names)))
    message = JointState(stamp=1.0, name=names, position=positions)
    assert decode(encode(message), JointState) == message


@settings(max_examples=100, deadline=None)
@given(linear=finite, angular=finite)
def test_plain_msgpack_client_reads_field_names(linear: float, angular: float) -> None:
    raw = msgpack.unpackb(encode(Twist(stamp=2.0, linear_x=linear, angular_z=angular)))
    assert raw["linear_x"] == linear and raw["angular_z"] == angular and raw["stamp"] == 2.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_twist_rejects_non_finite(bad: float) -> None:
    payload = msgpack.packb(
        {"stamp": 0.0, "frame_id": "base_link", "linear_x": bad, "angular_z": 0.0}
    )
    with pytest.raises(CodecError, match="linear_x"):
        decode(payload, Twist)


def test_scan_rejects_nan_range_but_accepts_inf() -> None:
    base = {
        "angle_min": 0.0,
        "angle_max": 0.02,
        "angle_increment": 0.01,
        "range_min": 0.1,
        "range_max": 30.0,
    }
    assert (
        decode(msgpack.packb({**base, "ranges": [1.0, math.inf, 2.0]}), LaserScan).ranges[1]
        == math.inf
    )
    with pytest.raises(CodecError, match="ranges"):
        decode(msgpack.packb({**base, "ranges": [1.0, math.nan, 2.0]}), LaserScan)


@settings(max_examples=100, deadline=None)
@given(
    value=st.one_of(
        st.text(),
        st.lists(st.integers(min_value=-(2**63), max_value=2**63 - 1)),
        st.dictionaries(st.text(), st.integers(min_value=0, max_value=99)),
        st.booleans(),
    )
)
def test_wrong_types_are_rejected(value: object) -> None:
    with pytest.raises(CodecError):
        decode(msgpack.packb({"linear_x": value, "angular_z": 0.0}), Twist)


@settings(max_examples=50, deadline=None)
@given(junk=st.binary(max_size=200))
def test_random_bytes_never_escape_as_other_errors(junk: bytes) -> None:
    with contextlib.suppress(CodecError):
        decode(junk, JointTrajectory)


def test_oversized_arrays_are_rejected() -> None:
    payload = msgpack.packb({"name": ["j"] * 33, "position": [0.0] * 33})
    with pytest.raises(CodecError, match="length"):
        decode(payload, JointState)
    scan = {
        "angle_min": 0.0,
        "angle_max": 1.0,
        "angle_increment": 1e-4,
        "range_min": 0.1,
        "range_max": 30.0,
    }
    with pytest.raises(CodecError, match="ranges"):
        decode(msgpack.packb({**scan, "ranges": [1.0] * 10_001}), LaserScan)


def test_inconsistent_lengths_are_rejected() -> None:
    with pytest.raises(CodecError, match="position"):
        decode(msgpack.packb({"name": ["a", "b"], "position": [0.0]}), JointState)
    points = [
        {"positions": [0.0], "time_from_start": 1.0},
        {"positions": [1.0], "time_from_start": 0.5},
    ]
    with pytest.raises(CodecError, match="increase"):
        decode(msgpack.packb({"joint_names": ["a"], "points": points}), JointTrajectory)
    with pytest.raises(CodecError, match="data length"):
        decode(msgpack.packb({"width": 3, "data": b"\x00" * 12}), PointCloud)


def test_unknown_version_and_unknown_fields_are_rejected() -> None:
    with pytest.raises(CodecError, match="version"):
        decode(msgpack.packb({"version": 2, "linear_x": 0.0}), Twist)
    with pytest.raises(CodecError, match="unknown field"):
        decode(msgpack.packb({"linear_x": 0.0, "turbo": True}), Twist)


def test_grid_and_trajectory_round_trip() -> None:
    grid = OccupancyGrid(
        info=MapMetaData(resolution=0.05, width=3, height=2), data=bytes([0, 100, 255, 0, 0, 0])
    )
    assert decode(encode(grid), OccupancyGrid) == grid
    trajectory = JointTrajectory(
        joint_names=["a", "b"],
        points=[
            JointTrajectoryPoint([0.0, 0.0], time_from_start=0.0),
            JointTrajectoryPoint([1.0, 2.0], time_from_start=1.0),
        ],
    )
    assert decode(encode(trajectory), JointTrajectory) == trajectory
