"""SE2 and rotation helpers (property tests)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.geometry import (
    SE2,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_to_matrix,
    rpy_to_matrix,
    wrap_angle,
)

coord = st.floats(min_value=-100, max_value=100, allow_nan=False)
angle = st.floats(min_value=-10, max_value=10, allow_nan=False)
poses = st.builds(SE2, coord, coord, angle)


@settings(max_examples=200, deadline=None)
@given(a=poses, b=poses)
def test_compose_matches_matrices(a: SE2, b: SE2) -> None:
    assert np.allclose((a * b).matrix(), a.matrix() @ b.matrix(), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(a=poses)
def test_inverse(a: SE2) -> None:
    identity = a * a.inverse()
    assert abs(identity.x) < 1e-9 and abs(identity.y) < 1e-9 and abs(identity.yaw) < 1e-9


@settings(max_examples=200, deadline=None)
@given(a=angle)
def test_wrap_angle_range(a: float) -> None:
    wrapped = wrap_angle(a)
    assert -math.pi <= wrapped < math.pi
    assert math.isclose(math.cos(wrapped), math.cos(a), abs_tol=1e-9)


@settings(max_examples=200, deadline=None)
@given(r=angle, p=st.floats(min_value=-1.5, max_value=1.5), y=angle)
def test_quaternion_round_trip(r: float, p: float, y: float) -> None:
    rotation = rpy_to_matrix(r, p, y)
    assert np.allclose(quat_to_matrix(*matrix_to_quat(rotation)), rotation, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(a=poses, z=coord)
def test_pose_message_round_trip(a: SE2, z: float) -> None:
    pose = a.to_pose(z)
    back = SE2.from_pose(matrix_to_pose(pose_to_matrix(pose)))
    assert math.isclose(back.x, a.x, abs_tol=1e-9) and math.isclose(back.y, a.y, abs_tol=1e-9)
    assert abs(wrap_angle(back.yaw - a.yaw)) < 1e-9
