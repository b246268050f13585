"""Trajectory validation and interpolation (pure)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from amber.common.messages.core import JointTrajectory, JointTrajectoryPoint
from amber.common.robot import ARM_JOINTS, ARM_VELOCITY_LIMIT
from amber.services.sim.errors import TrajectoryError
from amber.services.sim.trajectory import SetpointTable, validate_trajectory

RANGE = np.array([[-2 * np.pi, 2 * np.pi]] * 6)
RANGE[2] = [-np.pi, np.pi]


def check(message: JointTrajectory, current: np.ndarray, start: float = 10.0):  # type: ignore[no-untyped-def]
    return validate_trajectory(
        message,
        joint_names=ARM_JOINTS,
        current_positions=current,
        position_range=RANGE,
        velocity_limit=ARM_VELOCITY_LIMIT,
        start_time=start,
    )


knot = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(knot, knot), min_size=1, max_size=6), st.booleans())
def test_interpolation_passes_through_every_knot(points: list, with_velocities: bool) -> None:  # type: ignore[type-arg]
    current = np.zeros(6)
    times = np.cumsum([2.0] * len(points))  # slow enough for any ±1 rad step
    message = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(
                positions=list(q),
                velocities=[0.5 * v for v in qd] if with_velocities else [],
                time_from_start=float(t),
            )
            for (q, qd), t in zip(points, times)
        ],
    )
    plan = check(message, current, start=10.0)
    assert plan.end_time == pytest.approx(10.0 + times[-1])
    for (q, qd), t in zip(points, times):
        sampled_q, sampled_qd = plan.sample(10.0 + t - 1e-12)
        np.testing.assert_allclose(sampled_q, q, atol=1e-9)
        if with_velocities and t != times[-1]:
            np.testing.assert_allclose(sampled_qd, 0.5 * np.array(qd), atol=1e-6)
    # Held at the end, at rest.
    q_end, qd_end = plan.sample(1e6)
    np.testing.assert_allclose(q_end, points[-1][0])
    assert not np.any(qd_end)
    # The servo set-point is q + g q̇ for any gain.
    gain = np.linspace(0.01, 0.06, 6)
    plan.set_feedforward_gain(gain)
    for t in np.linspace(10.0, 10.0 + times[-1], 17)[:-1]:
        q, qd = plan.sample(float(t))
        np.testing.assert_allclose(plan.servo_setpoint(float(t)), q + gain * qd, atol=1e-9)


def test_hermite_segment_is_smooth_between_knots() -> None:
    message = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6, time_from_start=0.0),
            JointTrajectoryPoint(positions=[1.0] * 6, velocities=[0.0] * 6, time_from_start=1.0),
        ],
    )
    plan = check(message, np.zeros(6), start=0.0)
    q_mid, qd_mid = plan.sample(0.5)
    np.testing.assert_allclose(q_mid, 0.5)  # symmetric cubic
    np.testing.assert_allclose(qd_mid, 1.5)  # peak of 3 s² − 2 s³ derivative: 1.5 / T


def test_first_segment_from_the_current_configuration_is_checked() -> None:
    current = np.zeros(6)
    # 2 rad in 0.5 s from where the arm is: 4 rad/s > π.
    message = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[JointTrajectoryPoint(positions=[2.0, 0, 0, 0, 0, 0], time_from_start=0.5)],
    )
    with pytest.raises(TrajectoryError, match=r"start→points\[0\]") as info:
        check(message, current)
    assert info.value.code == "velocity_limit"
    ok = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[JointTrajectoryPoint(positions=[2.0, 0, 0, 0, 0, 0], time_from_start=0.7)],
    )
    plan = check(ok, current, start=3.0)
    np.testing.assert_allclose(plan.sample(3.35)[0][0], 1.0)  # linear from the current q


def test_duplicate_names_are_rejected() -> None:
    names = list(ARM_JOINTS)
    names[1] = names[0]
    message = JointTrajectory(
        joint_names=names, points=[JointTrajectoryPoint(positions=[0.0] * 6, time_from_start=1.0)]
    )
    with pytest.raises(TrajectoryError) as info:
        check(message, np.zeros(6))
    assert info.value.code == "unknown_joint"


def test_setpoint_table_equals_direct_evaluation() -> None:
    message = JointTrajectory(
        joint_names=list(ARM_JOINTS),
        points=[
            JointTrajectoryPoint(
                positions=[0.3 * i for i in range(6)], velocities=[0.1] * 6, time_from_start=0.8
            ),
            JointTrajectoryPoint(positions=[-0.2] * 6, velocities=[0.0] * 6, time_from_start=1.9),
        ],
    )
    plan = check(message, np.zeros(6), start=2.0)
    gain = np.full(6, 0.05)
    plan.set_feedforward_gain(gain)
    table = SetpointTable(plan, 2.0, 0.005, chunk=37)
    for k in range(0, 500, 3):
        t = 2.0 + 0.005 * k
        np.testing.assert_allclose(table.at(t), plan.servo_setpoint(t), atol=1e-12)
