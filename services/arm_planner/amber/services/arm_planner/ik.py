"""Inverse kinematics of the ``detector`` frame.

:class:`LevenbergMarquardtIK` is damped least squares with an error-dependent damping
(λ = λ₀ + ‖e‖², after Sugihara 2011, "Solvability-unconcerned inverse kinematics by the
Levenberg–Marquardt method"), joint limits enforced by clamping every step, and random
restarts. Converged solutions are made collision-free (if a collision model is given),
shifted by 2π per joint to the equivalent closest to the seed, de-duplicated and ranked by
joint-space distance from the seed (the current configuration).

Modes:

* ``6dof``: full pose of ``detector``.
* ``5dof``: position and the direction of the detector axis (+z); the rotation about that
  axis is free. The detector reads the same whatever its roll, so this is the natural task
  for scanning, and it widens the reachable area.

The target is a 4×4 pose of ``detector`` in ``base_link`` (m).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin

from amber.services.arm_planner.collision import CollisionModel
from amber.services.arm_planner.model import ArmModel, FloatArray

IkMode = Literal["6dof", "5dof"]


@dataclass(frozen=True)
class IkSolution:
    """One IK solution: joint positions (rad), its residual errors and distance from the seed."""

    q: FloatArray
    position_error: float
    angle_error: float
    distance: float


class InverseKinematics(Protocol):
    """An IK algorithm: all (ranked) solutions it finds for a detector pose."""

    def solve(
        self,
        target: FloatArray,
        seed: FloatArray,
        *,
        mode: IkMode = "6dof",
        max_solutions: int = 4,
        max_attempts: int = 16,
        check_collisions: bool = True,
    ) -> list[IkSolution]:
        """Solutions for ``target`` (4×4 in ``base_link``) ranked by distance from ``seed``."""
        ...


def pose_error(
    arm: ArmModel, q: FloatArray, target: FloatArray, mode: IkMode, data: pin.Data | None = None
) -> tuple[float, float]:
    """(position error m, orientation error rad) of ``detector`` at ``q`` against ``target``.

    In ``5dof`` mode the orientation error is the angle between the detector axes.
    """
    pose = arm.frame_pose(q, data=data)
    position_error = float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
    if mode == "5dof":
        cosine = float(np.clip(pose[:3, 2] @ target[:3, 2], -1.0, 1.0))
        return position_error, math.acos(cosine)
    relative = pose[:3, :3].T @ target[:3, :3]
    return position_error, float(np.linalg.norm(pin.log3(relative)))


def _align_axis(current: FloatArray, target_axis: FloatArray) -> FloatArray:
    """The rotation closest to ``current`` (3×3) whose z axis is ``target_axis``: ``current``
    turned by the smallest rotation that takes its z onto ``target_axis``."""
    zx, zy, zz = float(current[0, 2]), float(current[1, 2]), float(current[2, 2])
    tx, ty, tz = float(target_axis[0]), float(target_axis[1]), float(target_axis[2])
    # z × t written out: np.cross costs ~20 µs per call, this runs in every IK iteration.
    axis = np.array([zy * tz - zz * ty, zz * tx - zx * tz, zx * ty - zy * tx])
    s = math.sqrt(float(axis @ axis))
    c = max(-1.0, min(1.0, zx * tx + zy * ty + zz * tz))
    if s < 1e-12:
        if c > 0:
            return current
        # Opposite: turn π about the current x axis.
        return np.asarray(pin.exp3(math.pi * current[:, 0]) @ current)
    return np.asarray(pin.exp3(axis / s * math.atan2(s, c)) @ current)


class LevenbergMarquardtIK:
    """Damped least-squares IK with restarts.

    Args:
        arm: The mounted arm.
        collision: Optional collision model; solutions in collision are discarded.
        position_tolerance: Convergence threshold on position, m.
        angle_tolerance: Convergence threshold on orientation, rad.
        max_iterations: Iterations per attempt.
        base_damping: λ₀ of the damping λ = λ₀ + ‖e‖².
        max_step: Largest joint change per iteration, rad (keeps the linearisation honest).
        seed_rng: Seed of the restart sampler (fixed: results are reproducible).
    """

    def __init__(
        self,
        arm: ArmModel,
        collision: CollisionModel | None = None,
        *,
        position_tolerance: float = 1e-4,
        angle_tolerance: float = 1e-4,
        max_iterations: int = 60,
        base_damping: float = 1e-4,
        max_step: float = 0.4,
        seed_rng: int = 0,
    ) -> None:
        self.arm = arm
        self.collision = collision
        self.position_tolerance = position_tolerance
        self.angle_tolerance = angle_tolerance
        self.max_iterations = max_iterations
        self.base_damping = base_damping
        self.max_step = max_step
        self.rng = np.random.default_rng(seed_rng)
        self.data = arm.create_data()
        # What the last solve() discarded, for failure messages: solutions that converged
        # but were in collision, counted by the body pairs in contact.
        self.last_converged = 0
        self.last_rejected: Counter[tuple[str, str]] = Counter()
        self.last_rejected_count = 0
        # Restarts sample each joint in [−π, π] ∩ limits: every pose of the UR5 has its
        # solutions there, and the 2π-equivalent nearest the seed is taken afterwards.
        self._sample_low = np.maximum(arm.lower, -math.pi)
        self._sample_high = np.minimum(arm.upper, math.pi)

    def converge(
        self, target: FloatArray, q0: FloatArray, mode: IkMode = "6dof"
    ) -> FloatArray | None:
        """One local solve from ``q0``; the joint vector or None if it did not converge."""
        model, data, fid = self.arm.model, self.data, self.arm.detector_frame_id
        q = np.clip(np.array(q0, dtype=np.float64), self.arm.lower, self.arm.upper)
        target_se3 = pin.SE3(np.asarray(target[:3, :3]), np.asarray(target[:3, 3]))
        target_axis = np.asarray(target[:3, 2])
        rows = slice(0, 5) if mode == "5dof" else slice(0, 6)
        for _ in range(self.max_iterations):
            # computeJointJacobians also runs forward kinematics (fills data.oMi).
            pin.computeJointJacobians(model, data, q)
            current = pin.updateFramePlacement(model, data, fid)
            jacobian = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
            if mode == "5dof":
                goal = pin.SE3(_align_axis(current.rotation, target_axis), target_se3.translation)
            else:
                goal = target_se3
            error = pin.log6(current.actInv(goal)).vector  # local frame: (linear, angular)
            # Convergence in base_link terms: position is frame-independent in norm.
            position_error = float(np.linalg.norm(goal.translation - current.translation))
            angle_error = float(np.linalg.norm(error[3:6]))
            if position_error < self.position_tolerance and angle_error < self.angle_tolerance:
                return q
            e = error[rows]
            j = jacobian[rows]
            damping = self.base_damping + float(e @ e)
            step = j.T @ np.linalg.solve(j @ j.T + damping * np.eye(j.shape[0]), e)
            largest = float(np.max(np.abs(step)))
            if largest > self.max_step:
                step *= self.max_step / largest
            q = np.clip(q + step, self.arm.lower, self.arm.upper)
        return None

    def solve(
        self,
        target: FloatArray,
        seed: FloatArray,
        *,
        mode: IkMode = "6dof",
        max_solutions: int = 4,
        max_attempts: int = 16,
        check_collisions: bool = True,
    ) -> list[IkSolution]:
        """Solutions for ``target`` ranked by distance from ``seed`` (the first attempt starts
        at ``seed``, the second at home, the others at random configurations). Empty if none
        was found."""
        target = np.asarray(target, dtype=np.float64)
        seed = np.asarray(seed, dtype=np.float64)
        found: list[IkSolution] = []
        self.last_converged = 0
        self.last_rejected = Counter()
        self.last_rejected_count = 0
        # Attempt order: the seed (nearest branch), the home posture (a well-conditioned
        # forward-facing configuration), then uniform random restarts.
        fixed_starts = [seed, self.arm.home]
        for attempt in range(max_attempts):
            start = (
                fixed_starts[attempt]
                if attempt < len(fixed_starts)
                else self.rng.uniform(self._sample_low, self._sample_high)
            )
            q = self.converge(target, start, mode)
            if q is None:
                continue
            q = self.arm.nearest_equivalent(q, seed)
            if any(float(np.max(np.abs(q - other.q))) < 1e-3 for other in found):
                continue
            self.last_converged += 1
            if check_collisions and self.collision is not None and self.collision.in_collision(q):
                self.last_rejected_count += 1
                self.last_rejected.update(self.collision.contacts(q))
                continue
            position_error, angle_error = pose_error(self.arm, q, target, mode, self.data)
            found.append(
                IkSolution(q, position_error, angle_error, float(np.linalg.norm(q - seed)))
            )
            if len(found) >= max_solutions:
                break
        found.sort(key=lambda s: s.distance)
        return found

    def failure_summary(self) -> str:
        """Why the last :meth:`solve` found nothing: no convergence (out of reach or joint
        limits), or every converged solution in collision, naming the pairs most often hit."""
        if self.last_converged == 0:
            return "no attempt converged (pose out of reach or beyond the joint limits)"
        top = ", ".join(f"{a}–{b} ×{n}" for (a, b), n in self.last_rejected.most_common(3))
        return (
            f"{self.last_rejected_count} of {self.last_converged} converged solutions "
            f"in collision ({top})"
        )


IK_SOLVERS = {"levenberg_marquardt": LevenbergMarquardtIK}
"""IK implementations by config name."""
