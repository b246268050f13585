"""Kinematic model of AMBER's UR5, mounted on the base exactly as the sim mounts it.

The Pinocchio model is built from example-robot-data's UR5 URDF; its ``universe`` is the
robot's ``base_link`` (floor, under the drive axle). The URDF root is moved to
:func:`amber.common.robot.arm_base_transform`, and two frames are added:

* ``arm_base``: the UR5 URDF ``base_link`` (arm mounting flange), in ``base_link``;
* ``detector``: :func:`amber.common.robot.detector_in_tool0` from ``tool0``; +z is the
  detector axis (the direction it must face the wall along).

All poses are 4×4 homogeneous matrices in ``base_link`` unless named otherwise, lengths in
m, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from amber.common.robot import (
    ARM_ACCELERATION_LIMIT,
    ARM_HOME,
    ARM_JOINTS,
    ARM_VELOCITY_LIMIT,
    arm_base_transform,
    detector_in_tool0,
    ur5_urdf_path,
)

FloatArray = NDArray[np.float64]

DETECTOR_FRAME = "detector"
ARM_BASE_FRAME = "arm_base"


def _se3(matrix: FloatArray) -> pin.SE3:
    return pin.SE3(
        np.asarray(matrix[:3, :3], dtype=np.float64), np.asarray(matrix[:3, 3], dtype=np.float64)
    )


@dataclass
class ArmModel:
    """The mounted UR5: Pinocchio model plus limits (rad, rad/s, rad/s²).

    ``lower``/``upper`` are the URDF position limits (±2π on every joint except the elbow,
    ±π). The model has exactly the six :data:`ARM_JOINTS`, in that order.
    """

    model: pin.Model
    lower: FloatArray
    upper: FloatArray
    velocity_limit: FloatArray
    acceleration_limit: FloatArray
    detector_frame_id: int
    tool0_frame_id: int
    home: FloatArray

    @classmethod
    def load(cls) -> ArmModel:
        """Build the mounted model from the installed URDF."""
        model = pin.buildModelFromUrdf(str(ur5_urdf_path()))
        names = tuple(model.names[i] for i in range(1, model.njoints))
        if names != ARM_JOINTS:
            raise RuntimeError(f"unexpected UR5 joints {names}")
        mount = _se3(arm_base_transform())
        # Everything attached to the universe moves with the mount: the first joint and the
        # fixed frames of the URDF root (world, base_link, base).
        model.jointPlacements[1] = mount * model.jointPlacements[1]
        for frame in model.frames:
            if frame.parentJoint == 0 and frame.name != "universe":
                frame.placement = mount * frame.placement
        ur5_base = model.getFrameId("base_link")
        model.addFrame(
            pin.Frame(
                ARM_BASE_FRAME,
                0,
                ur5_base,
                model.frames[ur5_base].placement,
                pin.FrameType.OP_FRAME,
            )
        )
        tool0 = model.getFrameId("tool0")
        tool_frame = model.frames[tool0]
        detector_placement = tool_frame.placement * _se3(detector_in_tool0())
        detector = model.addFrame(
            pin.Frame(
                DETECTOR_FRAME,
                tool_frame.parentJoint,
                tool0,
                detector_placement,
                pin.FrameType.OP_FRAME,
            )
        )
        return cls(
            model=model,
            lower=np.array(model.lowerPositionLimit, dtype=np.float64),
            upper=np.array(model.upperPositionLimit, dtype=np.float64),
            velocity_limit=np.array(ARM_VELOCITY_LIMIT, dtype=np.float64),
            acceleration_limit=np.array(ARM_ACCELERATION_LIMIT, dtype=np.float64),
            detector_frame_id=detector,
            tool0_frame_id=tool0,
            home=np.array(ARM_HOME, dtype=np.float64),
        )

    def create_data(self) -> pin.Data:
        """A fresh Pinocchio ``Data`` (one per thread)."""
        return self.model.createData()

    def frame_pose(
        self, q: FloatArray, frame_id: int | None = None, data: pin.Data | None = None
    ) -> FloatArray:
        """4×4 pose of ``frame_id`` (default ``detector``) in ``base_link`` at ``q``."""
        data = data if data is not None else self.model.createData()
        fid = self.detector_frame_id if frame_id is None else frame_id
        pin.forwardKinematics(self.model, data, np.asarray(q, dtype=np.float64))
        return np.array(pin.updateFramePlacement(self.model, data, fid).homogeneous)

    def within_limits(self, q: FloatArray, tolerance: float = 1e-9) -> bool:
        """True if ``q`` lies inside the position limits."""
        q = np.asarray(q)
        return bool(((q >= self.lower - tolerance) & (q <= self.upper + tolerance)).all())

    def nearest_equivalent(self, q: FloatArray, reference: FloatArray) -> FloatArray:
        """``q`` with each joint shifted by multiples of 2π to be closest to ``reference``
        while staying inside the limits (revolute joints with a ±2π range have two
        equivalent values for most angles)."""
        out = np.array(q, dtype=np.float64)
        ref = np.asarray(reference, dtype=np.float64)
        two_pi = 2.0 * np.pi
        for j in range(out.size):
            best = out[j]
            for k in (-2, -1, 0, 1, 2):
                candidate = q[j] + k * two_pi
                if self.lower[j] - 1e-9 <= candidate <= self.upper[j] + 1e-9 and abs(
                    candidate - ref[j]
                ) < abs(best - ref[j]):
                    best = candidate
            out[j] = best
        return out
