"""Errors of the simulation service (codes go on the wire in error replies)."""

from __future__ import annotations

from amber.common.errors import AmberError
from amber.common.params import ParamError


class SimError(AmberError):
    """Base of the sim's errors."""

    code = "sim_error"


class SimConfigError(ParamError):
    """An invalid :class:`~amber.services.sim.core.SimConfig` value (a ``ValueError`` too,
    so a params file's error names the file and the key)."""

    code = "invalid_sim_config"


class TrajectoryError(SimError):
    """A ``JointTrajectory`` was rejected; nothing was executed.

    Codes: ``unknown_joint`` (names are not exactly the UR5 joints), ``joint_limit``
    (a position outside the joint range), ``velocity_limit`` (a segment or a given
    velocity faster than ``ARM_VELOCITY_LIMIT``), ``start_mismatch`` (the first point is
    at time 0 but far from the current configuration).
    """

    code = "invalid_trajectory"
