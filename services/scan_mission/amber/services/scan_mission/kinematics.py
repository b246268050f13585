"""Forward kinematics of the detector from measured joint states (Pinocchio).

A measurement's position is where the detector really was: the measured joint angles
through the UR5 kinematics, the arm's mount on the base and the detector's offset on
``tool0`` (all from :mod:`amber.common.robot`), then the localised base pose.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from amber.common.messages.core import JointState
from amber.common.robot import ARM_JOINTS, arm_base_transform, detector_in_tool0, ur5_urdf_path
from amber.services.scan_mission.errors import MissionError

FloatArray = NDArray[np.float64]


class DetectorKinematics:
    """``detector`` pose in ``base_link`` for UR5 joint angles (rad)."""

    def __init__(self) -> None:
        self._model = pin.buildModelFromUrdf(str(ur5_urdf_path()))
        self._data = self._model.createData()
        self._tool0 = self._model.getFrameId("tool0")
        self._mount = arm_base_transform()
        self._detector = detector_in_tool0()
        self._index = {
            name: self._model.joints[self._model.getJointId(name)].idx_q for name in ARM_JOINTS
        }

    def detector_in_base(self, joint_state: JointState) -> FloatArray:
        """4×4 detector pose in ``base_link``.

        Raises:
            MissionError: if a UR5 joint is missing from ``joint_state``.
        """
        q = pin.neutral(self._model)
        positions = dict(zip(joint_state.name, joint_state.position, strict=True))
        missing = [name for name in ARM_JOINTS if name not in positions]
        if missing:
            raise MissionError(f"joint states lack {missing}", code="bad_joint_states")
        for name, index in self._index.items():
            q[index] = positions[name]
        pin.framesForwardKinematics(self._model, self._data, q)
        tool0 = self._data.oMf[self._tool0].homogeneous
        return np.asarray(self._mount @ tool0 @ self._detector, dtype=np.float64)
