"""Task-space servoing of the detector (the arm planner's answer to MoveIt Servo).

Every control period :meth:`ArmServo.step` turns a detector target (pose and velocity in
``base_link``, i.e. already compensated for the base's motion) into one joint velocity:

1. task twist = feed-forward velocity of the target + ``gain`` × pose error, in the
   detector's local frame; in ``5dof`` mode the rotation about the detector axis is free
   (the detector reads the same whatever its roll), so that row is dropped;
2. damped least squares with Pinocchio's frame Jacobian, q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ ẋ, the
   damping raised near singularities (Nakamura & Hanafusa 1986: λ² = λ₀² (1 − (w/w₀)²)
   below the manipulability w₀, Yoshikawa's w = √det(J Jᵀ));
3. scalings, all uniform so the detector keeps its direction of travel (MoveIt Servo
   scales the whole command, never single joints): slowdown to a halt between two
   manipulability thresholds and within a margin of a joint limit when moving towards
   it; the joint velocity limits; the joint acceleration limits from the last command;
4. a collision check of the state the command would reach a look-ahead later against the
   arm planner's collision world (robot, floor, the octree cells): a collision halts.

Stale inputs halt at once: when the base pose (the target's frame) or the joint states
are older than ``stale_timeout_s`` the command is zero velocity at the measured joints, as
MoveIt Servo halts on a stale command or joint state.

Units: m, rad, s; poses are 4×4 homogeneous matrices in ``base_link``; twists
(vx, vy, vz, ωx, ωy, ωz), m/s and rad/s, in ``base_link`` unless named otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import msgspec
import numpy as np
import pinocchio as pin

from amber.common.geometry import SE2
from amber.common.messages.core import JointTrajectory, JointTrajectoryPoint
from amber.common.params import require
from amber.common.robot import ARM_JOINTS
from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.ik import IkMode, _align_axis
from amber.services.arm_planner.model import ArmModel, FloatArray

ServoStatus = Literal[
    "ok", "slowed", "singularity", "joint_limit", "collision", "stale", "unreachable"
]
"""Why the command is what it is: ``ok`` (full speed), ``slowed`` (a slowdown scaling
applies), ``singularity`` / ``joint_limit`` / ``collision`` (halted for that reason),
``stale`` (an input is older than the timeout: halted)."""


class ServoConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tunables of the detector servo (m, rad, s).

    Attributes:
        rate_hz: Control rate, Hz of sim time (one joint command per period).
        horizon_s: Each command is a short trajectory this long, s: if commands stop
            coming the arm stops at its end (the sim holds the last point).
        position_gain: Proportional gain on the detector's position error, 1/s.
        orientation_gain: Proportional gain on the detector axis' direction error, 1/s.
        max_tool_speed: Largest detector speed the servo commands, m/s.
        max_tool_angular_speed: Largest detector turn rate the servo commands, rad/s.
        damping: λ₀ of the damped least squares, away from singularities (m or rad).
        singular_damping: λ at a singularity (the damping rises to it below
            ``singularity_slowdown``).
        singularity_slowdown: Manipulability √det(J Jᵀ) below which the servo slows
            down (linearly to a halt at ``singularity_stop``) and damps more.
        singularity_stop: Manipulability at which the servo halts.
        joint_limit_margin: Within this of a position limit, a joint moving towards it
            slows the whole command (linearly to a halt at the limit), rad.
        velocity_scale: Fraction of the joint velocity limits the servo may use.
        acceleration_scale: Fraction of the joint acceleration limits the servo may use.
        collision_lookahead_s: The state the command reaches this far ahead must be
            collision-free, else the servo halts, s.
        stale_timeout_s: Base pose or joint states older than this halt the arm, s.
        correction_timeout_s: The localisation's ``map → odom`` correction may be this
            old: odometry carries the 50 Hz base pose between localisation updates, s.
        world_refresh_s: The collision world around the moving base is rebuilt this often
            while servoing, sim s.
        anchor_end_tolerance: An anchored target has reached its path's end when the
            anchor's foot point is this close to it, m (the base stops within its own
            end tolerance).
        mode: ``5dof`` (position + detector axis, roll free) or ``6dof``.
    """

    rate_hz: float = 50.0
    horizon_s: float = 0.1
    position_gain: float = 8.0
    orientation_gain: float = 4.0
    max_tool_speed: float = 0.5
    max_tool_angular_speed: float = 1.0
    damping: float = 0.01
    singular_damping: float = 0.08
    singularity_slowdown: float = 0.008
    singularity_stop: float = 0.002
    joint_limit_margin: float = 0.15
    velocity_scale: float = 0.9
    acceleration_scale: float = 0.9
    collision_lookahead_s: float = 0.1
    stale_timeout_s: float = 0.1
    correction_timeout_s: float = 1.0
    world_refresh_s: float = 0.5
    anchor_end_tolerance: float = 0.03
    mode: str = "5dof"

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "horizon_s",
            "max_tool_speed",
            "max_tool_angular_speed",
            "stale_timeout_s",
            "correction_timeout_s",
            "world_refresh_s",
            "joint_limit_margin",
        ):
            require(getattr(self, name) > 0, name, "must be > 0")
        for name in ("position_gain", "orientation_gain", "damping", "collision_lookahead_s"):
            require(getattr(self, name) >= 0, name, "must be >= 0")
        require(
            0 <= self.singularity_stop < self.singularity_slowdown,
            "singularity_stop",
            "must be >= 0 and below singularity_slowdown",
        )
        require(self.singular_damping >= self.damping, "singular_damping", "must be >= damping")
        for name in ("velocity_scale", "acceleration_scale"):
            require(0 < getattr(self, name) <= 1, name, "must be in (0, 1]")
        require(self.mode in ("5dof", "6dof"), "mode", "must be '5dof' or '6dof'")

    @property
    def period(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class ServoCommand:
    """One servo output.

    Attributes:
        velocity: Joint velocities to command, rad/s (zero when halted).
        positions: Joint positions one period ahead, rad (the measured ones when halted).
        status: Why (:data:`ServoStatus`).
        scale: The slowdown applied, 0 (halt) … 1 (none).
        manipulability: √det(J Jᵀ) of the task Jacobian at the measured joints.
        position_error: Detector position error, m.
        angle_error: Detector axis (5dof) or full orientation (6dof) error, rad.
    """

    velocity: FloatArray
    positions: FloatArray
    status: ServoStatus
    scale: float
    manipulability: float
    position_error: float
    angle_error: float

    @property
    def halted(self) -> bool:
        """True if the command is a stop."""
        return self.status in ("singularity", "joint_limit", "collision", "stale")


def relative_target(
    target_map: FloatArray,
    target_velocity_map: FloatArray,
    base: SE2,
    base_linear: float,
    base_angular: float,
) -> tuple[FloatArray, FloatArray]:
    """A ``map``-frame detector target as seen from the moving base: (pose, twist) in
    ``base_link``.

    ``target_velocity_map`` is the target's (linear, angular) velocity in ``map``;
    ``base_linear`` (m/s, along the base's heading) and ``base_angular`` (rad/s) are the
    base's own velocity. The relative velocity is the target's minus that of the
    ``base_link`` point coinciding with it, rotated into ``base_link``; this feed-forward
    is what keeps the detector on a map-frame row while the base drives.
    """
    world = np.eye(4)
    c, s = math.cos(base.yaw), math.sin(base.yaw)
    world[:2, :2] = [[c, -s], [s, c]]
    world[:2, 3] = (base.x, base.y)
    pose = np.asarray(np.linalg.inv(world) @ np.asarray(target_map, dtype=np.float64), np.float64)
    r_map = np.asarray(target_map[:3, 3]) - np.array([base.x, base.y, 0.0])
    omega = np.array([0.0, 0.0, base_angular])
    base_point_velocity = np.array([c * base_linear, s * base_linear, 0.0]) + np.cross(omega, r_map)
    v = np.asarray(target_velocity_map, dtype=np.float64)
    rotation = world[:3, :3].T
    twist = np.concatenate([rotation @ (v[:3] - base_point_velocity), rotation @ (v[3:] - omega)])
    return pose, np.asarray(twist, dtype=np.float64)


class ArmServo:
    """The servo law (module docstring); one instance per servo session (it remembers the
    last command for the acceleration limit).

    Args:
        arm: The mounted arm model.
        collision: The arm planner's collision model (its environment as it is now).
        config: Tunables.
    """

    def __init__(
        self, arm: ArmModel, collision: CollisionModel | None, config: ServoConfig | None = None
    ) -> None:
        self.arm = arm
        self.collision = collision
        self.config = config or ServoConfig()
        self.data = arm.create_data()
        self.last_velocity = np.zeros(arm.model.nv)

    def reset(self, velocity: FloatArray | None = None) -> None:
        """Forget the last command (the arm's velocity is ``velocity``, default rest)."""
        self.last_velocity = (
            np.zeros(self.arm.model.nv) if velocity is None else np.asarray(velocity, float)
        )

    def manipulability(self, q: FloatArray) -> float:
        """√det(J Jᵀ) of the task Jacobian at ``q`` (Yoshikawa 1985)."""
        jacobian = self._jacobian(np.asarray(q, dtype=np.float64))[0]
        return _manipulability(jacobian)

    def _rows(self) -> slice:
        return slice(0, 5) if self.config.mode == "5dof" else slice(0, 6)

    def _jacobian(self, q: FloatArray) -> tuple[FloatArray, pin.SE3]:
        model, data, fid = self.arm.model, self.data, self.arm.detector_frame_id
        pin.computeJointJacobians(model, data, q)
        current = pin.SE3(pin.updateFramePlacement(model, data, fid))  # a copy: data is reused
        jacobian = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        return np.asarray(jacobian[self._rows()]), current

    def halt(
        self, q: FloatArray, status: ServoStatus, manipulability: float = math.nan
    ) -> ServoCommand:
        """A stop at the measured joints ``q``."""
        self.last_velocity = np.zeros(self.arm.model.nv)
        return ServoCommand(
            velocity=np.zeros(self.arm.model.nv),
            positions=np.asarray(q, dtype=np.float64).copy(),
            status=status,
            scale=0.0,
            manipulability=manipulability,
            position_error=math.nan,
            angle_error=math.nan,
        )

    def step(
        self,
        q: FloatArray,
        target: FloatArray,
        target_velocity: FloatArray | None = None,
        *,
        now: float,
        pose_stamp: float,
        joint_stamp: float,
    ) -> ServoCommand:
        """One servo period.

        Args:
            q: Measured joints, rad.
            target: Detector target, 4×4 in ``base_link``.
            target_velocity: The target's twist relative to ``base_link`` (see
                :func:`relative_target`), default at rest.
            now: Sim time now, s.
            pose_stamp: Stamp of the base pose the target was expressed with, s (a
                target fixed in ``base_link`` passes ``now``).
            joint_stamp: Stamp of ``q``, s.
        """
        c = self.config
        q = np.asarray(q, dtype=np.float64)
        timeout = c.stale_timeout_s
        if now - pose_stamp > timeout or now - joint_stamp > timeout:
            return self.halt(q, "stale")
        jacobian, current = self._jacobian(q)
        w = _manipulability(jacobian)
        target = np.asarray(target, dtype=np.float64)
        goal_rotation = (
            _align_axis(current.rotation, target[:3, 2])
            if c.mode == "5dof"
            else np.asarray(target[:3, :3])
        )
        goal = pin.SE3(goal_rotation, np.asarray(target[:3, 3]))
        error = pin.log6(current.actInv(goal)).vector  # local: (linear, angular)
        position_error = float(np.linalg.norm(goal.translation - current.translation))
        angle_error = float(np.linalg.norm(error[3:6]))
        # Feed-forward in the detector's local frame, plus the proportional correction.
        rotation_t = current.rotation.T
        feed = np.zeros(6)
        if target_velocity is not None:
            tv = np.asarray(target_velocity, dtype=np.float64)
            feed = np.concatenate([rotation_t @ tv[:3], rotation_t @ tv[3:]])
        twist = feed + np.concatenate([c.position_gain * error[:3], c.orientation_gain * error[3:]])
        speed = float(np.linalg.norm(twist[:3]))
        if speed > c.max_tool_speed:
            twist[:3] *= c.max_tool_speed / speed
        turn = float(np.linalg.norm(twist[3:]))
        if turn > c.max_tool_angular_speed:
            twist[3:] *= c.max_tool_angular_speed / turn
        task = twist[self._rows()]
        # Damping rises as the manipulability falls below the slowdown threshold.
        ratio = min(1.0, w / c.singularity_slowdown)
        damping2 = c.damping**2 + (c.singular_damping**2 - c.damping**2) * (1.0 - ratio**2)
        rows = jacobian.shape[0]
        qdot = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping2 * np.eye(rows), task)

        status: ServoStatus = "ok"
        scale = 1.0
        # As MoveIt Servo does: slow down only when the command moves towards the
        # singularity (judged a look-ahead ahead), so the arm can always back out of one.
        velocity_limit = c.velocity_scale * self.arm.velocity_limit
        over = float(np.max(np.abs(qdot) / velocity_limit))
        probe = q + qdot / max(over, 1.0) * max(c.collision_lookahead_s, c.period)
        w_ahead = self.manipulability(probe)
        if w_ahead < w:
            singular = (w_ahead - c.singularity_stop) / (
                c.singularity_slowdown - c.singularity_stop
            )
            if singular < 1.0:
                scale, status = max(0.0, singular), "singularity" if singular <= 0.0 else "slowed"
        limit_scale = self._joint_limit_scale(q, qdot)
        if limit_scale < scale:
            scale, status = limit_scale, "joint_limit" if limit_scale <= 0.0 else "slowed"
        if scale <= 0.0:
            return self.halt(q, status, w)
        qdot = qdot * scale
        over = float(np.max(np.abs(qdot) / velocity_limit))
        if over > 1.0:
            qdot /= over
        dt = c.period
        change = qdot - self.last_velocity
        allowed = c.acceleration_scale * self.arm.acceleration_limit * dt
        over = float(np.max(np.abs(change) / allowed))
        if over > 1.0:
            qdot = self.last_velocity + change / over
        ahead = q + qdot * max(c.collision_lookahead_s, dt)
        if self.collision is not None and not self.collision.is_valid(ahead):
            return self.halt(q, "collision" if self.arm.within_limits(ahead) else "joint_limit", w)
        self.last_velocity = qdot
        return ServoCommand(
            velocity=qdot,
            positions=q + qdot * dt,
            status=status,
            scale=scale,
            manipulability=w,
            position_error=position_error,
            angle_error=angle_error,
        )

    def _joint_limit_scale(self, q: FloatArray, qdot: FloatArray) -> float:
        """1 away from the limits; falls linearly to 0 at a limit a joint moves towards."""
        margin = self.config.joint_limit_margin
        upper = (self.arm.upper - q) / margin
        lower = (q - self.arm.lower) / margin
        toward = np.where(qdot > 0.0, upper, np.where(qdot < 0.0, lower, np.inf))
        return float(np.clip(np.min(toward), 0.0, 1.0))


def servo_trajectory(
    q: FloatArray,
    command: ServoCommand,
    config: ServoConfig,
    arm: ArmModel,
) -> JointTrajectory:
    """The joint command of one servo period as a short ``JointTrajectory`` (start on receipt).

    One period at the new velocity from the measured joints ``q``, then a stop within the
    rest of ``horizon_s``: a new command replaces it before the stop begins, and if none
    comes (the servo died, the link dropped) the arm comes to rest by itself. There is no
    point at time 0: the command reaches the sim some milliseconds after ``q`` was
    measured, and the sim starts it from the arm's state on receipt (its position and
    velocity), as a UR controller's servo interface takes the next set-point.
    """
    dt = config.period
    rest = max(config.horizon_s - dt, dt)
    v = command.velocity
    q0 = np.asarray(q, dtype=np.float64)
    q1 = np.clip(q0 + v * dt, arm.lower, arm.upper)
    q2 = np.clip(q1 + v * (0.5 * rest), arm.lower, arm.upper)  # linear slow-down to rest
    points = [
        JointTrajectoryPoint(
            positions=[float(x) for x in q1], velocities=[float(x) for x in v], time_from_start=dt
        ),
        JointTrajectoryPoint(
            positions=[float(x) for x in q2],
            velocities=[0.0] * len(v),
            time_from_start=dt + rest,
        ),
    ]
    return JointTrajectory(frame_id="base_link", joint_names=list(ARM_JOINTS), points=points)


def _manipulability(jacobian: FloatArray) -> float:
    det = float(np.linalg.det(jacobian @ jacobian.T))
    return math.sqrt(max(det, 0.0))


__all__ = [
    "ArmServo",
    "IkMode",
    "ServoCommand",
    "ServoConfig",
    "ServoStatus",
    "relative_target",
    "servo_trajectory",
]
