"""Validation and interpolation of arm ``JointTrajectory`` commands (pure, no MuJoCo).

A trajectory is checked against the UR5 joint names, the joint ranges and
``ARM_VELOCITY_LIMIT`` before anything moves, then sampled every physics step:
cubic Hermite between points when every point carries velocities (C¹, matches the
planner's timing law), piecewise linear otherwise. The segment from the arm's
configuration at receipt to the first point is part of the trajectory and is checked
like every other segment.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from amber.common.messages.core import JointTrajectory
from amber.services.sim.errors import TrajectoryError

FloatArray = NDArray[np.float64]

VELOCITY_TOLERANCE = 1e-3
"""Relative slack on the velocity limit (rounding in the sender's time stamps)."""

START_TOLERANCE_RAD = 0.05
"""Largest allowed jump from the current configuration to a first point at time 0, rad."""


class ArmTrajectory:
    """A validated trajectory in absolute sim time.

    Attributes:
        end_time: Time of the last knot, sim s.
        times: (K,) knot times, sim s (the first knot is the start state).
        positions: (K, 6) joint positions at the knots, rad, in ``ARM_JOINTS`` order.
        velocities: (K, 6) knot velocities, rad/s, or None for linear interpolation.
    """

    def __init__(
        self, times: FloatArray, positions: FloatArray, velocities: FloatArray | None
    ) -> None:
        self.times = times
        self.positions = positions
        self.velocities = velocities
        self.end_time = float(times[-1])
        self._knots = times.tolist()  # bisect on a list beats numpy for one lookup
        # Per-segment polynomial in τ = t − t_k (s): q = c0 + c1 τ + c2 τ² + c3 τ³.
        h = np.diff(times)[:, None]
        p0, p1 = positions[:-1], positions[1:]
        if velocities is None:
            v0 = v1 = (p1 - p0) / h
            self._c0, self._c1 = p0, v0
            self._c2 = np.zeros_like(p0)
            self._c3 = np.zeros_like(p0)
        else:
            v0, v1 = velocities[:-1], velocities[1:]
            # Cubic Hermite: matches positions and velocities at both knots.
            self._c0, self._c1 = p0, v0
            self._c2 = (3.0 * (p1 - p0) / h - 2.0 * v0 - v1) / h
            self._c3 = (2.0 * (p0 - p1) / h + v0 + v1) / (h * h)
        self._hold_velocity = np.zeros(positions.shape[1])
        self._servo: FloatArray | None = None

    def set_feedforward_gain(self, gain: FloatArray) -> None:
        """Precompute :meth:`servo_setpoint` for a servo with velocity feed-forward ``gain``.

        ``q(τ) + gain ⊙ q̇(τ)`` is again a cubic in τ; its coefficients are stacked as a
        (segments, 4, joints) array so a set-point is one small dot product.
        """
        g = np.asarray(gain, dtype=np.float64)[None, :]
        c0, c1, c2, c3 = self._c0, self._c1, self._c2, self._c3
        self._servo = np.stack([c0 + g * c1, c1 + 2.0 * g * c2, c2 + 3.0 * g * c3, c3], axis=1)

    def servo_setpoint(self, t: float) -> FloatArray:
        """``q_ref(t) + gain ⊙ q̇_ref(t)`` (see :meth:`set_feedforward_gain`), rad."""
        if self._servo is None:
            raise RuntimeError("set_feedforward_gain first")
        knots = self._knots
        if t >= knots[-1]:
            return self.positions[-1].copy()
        if t <= knots[0]:
            return self.positions[0].copy()
        k = bisect.bisect_right(knots, t) - 1
        tau = t - knots[k]
        return np.asarray(np.dot((1.0, tau, tau * tau, tau * tau * tau), self._servo[k]))

    def servo_setpoints(self, times: FloatArray) -> FloatArray:
        """:meth:`servo_setpoint` at many times at once ((n,) s → (n, joints) rad)."""
        if self._servo is None:
            raise RuntimeError("set_feedforward_gain first")
        times = np.asarray(times, dtype=np.float64)
        k = np.clip(np.searchsorted(self.times, times, side="right") - 1, 0, len(self.times) - 2)
        tau = (times - self.times[k])[:, None]
        coefficients = self._servo[k]  # (n, 4, joints)
        out = coefficients[:, 0] + tau * (
            coefficients[:, 1] + tau * (coefficients[:, 2] + tau * coefficients[:, 3])
        )
        out[times <= self.times[0]] = self.positions[0]
        out[times >= self.times[-1]] = self.positions[-1]
        return np.asarray(out)

    @property
    def final_positions(self) -> FloatArray:
        """Last knot, rad."""
        return self.positions[-1]

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Reference (position rad, velocity rad/s) at sim time ``t`` (held after the end)."""
        knots = self._knots
        if t >= knots[-1]:
            return self.positions[-1].copy(), self._hold_velocity.copy()
        if t <= knots[0]:
            return self.positions[0].copy(), self._hold_velocity.copy()
        k = bisect.bisect_right(knots, t) - 1
        tau = t - knots[k]
        c1, c2, c3 = self._c1[k], self._c2[k], self._c3[k]
        q = self._c0[k] + tau * (c1 + tau * (c2 + tau * c3))
        qd = c1 + tau * (2.0 * c2 + 3.0 * tau * c3)
        return q, qd


class SetpointTable:
    """Servo set-points of a trajectory on the physics step grid, tabulated in chunks.

    The sim asks for one set-point per step; evaluating a chunk of ``chunk`` steps in one
    vectorised call and then reading rows costs a fraction of one evaluation per step.
    """

    def __init__(
        self, trajectory: ArmTrajectory, first_time: float, timestep: float, chunk: int = 100
    ) -> None:
        self.trajectory = trajectory
        self.first_time = first_time
        self.timestep = timestep
        self.chunk = chunk
        self._start = 0
        self._rows: list[FloatArray] = []

    def at(self, t: float) -> FloatArray:
        """The set-point at step time ``t`` (s; on the grid ``first_time + k·timestep``)."""
        k = round((t - self.first_time) / self.timestep)
        offset = k - self._start
        if not 0 <= offset < len(self._rows):
            self._start = k
            times = self.first_time + self.timestep * np.arange(k, k + self.chunk, dtype=np.float64)
            self._rows = list(self.trajectory.servo_setpoints(times))
            offset = 0
        return self._rows[offset]


def validate_trajectory(
    message: JointTrajectory,
    *,
    joint_names: Sequence[str],
    current_positions: FloatArray,
    position_range: FloatArray,
    velocity_limit: FloatArray,
    start_time: float,
    current_velocities: FloatArray | None = None,
) -> ArmTrajectory:
    """Check ``message`` and turn it into an :class:`ArmTrajectory` starting at ``start_time``.

    Args:
        joint_names: Expected joint names (the UR5 joints, ``ARM_JOINTS``).
        current_positions: Arm configuration now, rad, in ``joint_names`` order.
        position_range: (6, 2) lower/upper joint limits, rad.
        velocity_limit: (6,) joint speed limits, rad/s.
        start_time: Sim time at which ``time_from_start`` = 0, s.
        current_velocities: Arm joint velocities now, rad/s: the start knot's velocity
            when the first point lies in the future and the points carry velocities (a
            streamed command, e.g. a servo's, then continues the motion smoothly instead
            of starting from rest); default rest.

    Raises:
        TrajectoryError: naming the point and joint of the first violation.
    """
    names = list(message.joint_names)
    if sorted(names) != sorted(joint_names) or len(set(names)) != len(names):
        raise TrajectoryError(
            f"joint_names must be exactly {list(joint_names)} (any order), got {names}",
            code="unknown_joint",
        )
    column = [names.index(n) for n in joint_names]
    positions = np.array(
        [[p.positions[c] for c in column] for p in message.points], dtype=np.float64
    )
    have_velocities = all(len(p.velocities) == len(names) for p in message.points)
    velocities = (
        np.array([[p.velocities[c] for c in column] for p in message.points], dtype=np.float64)
        if have_velocities
        else None
    )
    offsets = np.array([p.time_from_start for p in message.points], dtype=np.float64)

    low, high = position_range[:, 0], position_range[:, 1]
    bad = np.argwhere((positions < low - 1e-9) | (positions > high + 1e-9))
    if len(bad):
        i, j = bad[0]
        raise TrajectoryError(
            f"points[{i}]: {joint_names[j]} = {positions[i, j]:.4f} rad outside "
            f"[{low[j]:.4f}, {high[j]:.4f}]",
            code="joint_limit",
        )
    limit = velocity_limit * (1.0 + VELOCITY_TOLERANCE)
    for i, point in enumerate(message.points):
        if not point.velocities:
            continue
        given = np.abs(np.array([point.velocities[c] for c in column]))
        if np.any(given > limit):
            j = int(np.argmax(given / limit))
            raise TrajectoryError(
                f"points[{i}]: {joint_names[j]} velocity {given[j]:.3f} rad/s exceeds "
                f"{velocity_limit[j]:.3f}",
                code="velocity_limit",
            )

    current = np.asarray(current_positions, dtype=np.float64)
    if offsets[0] <= 0.0:
        jump = np.abs(positions[0] - current)
        if np.any(jump > START_TOLERANCE_RAD):
            j = int(np.argmax(jump))
            raise TrajectoryError(
                f"points[0] is at time 0 but {joint_names[j]} is {jump[j]:.3f} rad from the current "
                f"configuration (tolerance {START_TOLERANCE_RAD} rad)",
                code="start_mismatch",
            )
        knots_t = offsets
        knots_q = positions.copy()
        knots_q[0] = current  # start exactly where the arm is
        knots_v = velocities
    else:
        knots_t = np.concatenate([[0.0], offsets])
        knots_q = np.vstack([current, positions])
        start_v = (
            np.zeros(len(current))
            if current_velocities is None
            else np.asarray(current_velocities, dtype=np.float64)
        )
        knots_v = None if velocities is None else np.vstack([start_v, velocities])

    durations = np.diff(knots_t)
    if len(durations):
        speeds = np.abs(np.diff(knots_q, axis=0)) / durations[:, None]
        bad = np.argwhere(speeds > limit)
        if len(bad):
            k, j = bad[0]
            if offsets[0] <= 0.0:
                segment = f"points[{k}]→points[{k + 1}]"
            else:
                segment = "start→points[0]" if k == 0 else f"points[{k - 1}]→points[{k}]"
            raise TrajectoryError(
                f"{segment}: {joint_names[j]} needs {speeds[k, j]:.3f} rad/s, limit "
                f"{velocity_limit[j]:.3f} rad/s",
                code="velocity_limit",
            )
    return ArmTrajectory(start_time + knots_t, knots_q, knots_v)
