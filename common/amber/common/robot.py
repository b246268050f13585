"""AMBER's robot description shared by the sim and the planners.

AMBER (KU Leuven ACRO, ARCHER project) is a UR5 on a powered wheelchair base. The
numbers here are this project's model of it; every service that needs the robot's
geometry reads it from this module so the sim and the planners agree exactly.

Frames (REP-105): ``base_link`` lies on the floor under the midpoint of the drive
axle, x forward, z up. The chassis is mid-wheel drive (drive wheels at x = 0, casters
front and rear) so the base turns in place about ``base_link``.

The UR5 kinematics and meshes come from the ``example-robot-data`` package; only its
mounting pose on the base is defined here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from amber.common.errors import ConfigError

ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
"""UR5 joint names, base to wrist, as in the URDF."""

ARM_VELOCITY_LIMIT = np.full(6, math.pi)
"""Joint velocity limits used for planning and execution, rad/s (UR5 datasheet: 180 °/s)."""

ARM_ACCELERATION_LIMIT = np.full(6, 4.0)
"""Joint acceleration limits used for time parameterisation, rad/s² (conservative)."""

ARM_HOME = np.array([0.0, -2.25, 1.55, -0.9, 1.5708, 0.0])
"""Stowed configuration, rad: upper arm leaning back, forearm folded over it, the detector
pointing up above the pedestal. Every part of the arm (the detector included) lies inside
the chassis footprint (``BaseGeometry.footprint``, 8 cm in from its outline) and above
the chassis, because the base planner plans the chassis outline only: an arm that sticks
out of it while the base drives is swept through whatever the planner kept the chassis
clear of. It also lies in space the depth cameras see from the stow: leaning the upper
arm further back (shoulder lift below about -2.3 rad) puts it in the mast camera's blind
spot below the mast, where unknown cells (``unknown_is_occupied``) next to the arm make
every plan from the stow start "in collision". (The earlier stow,
``[0, -1.9, 2.2, -0.3, 1.5708, 0]``, held the probe 0.66 m ahead of ``base_link``, 0.2 m
beyond the chassis front: a base turning near a wall pushed it into the wall.)"""


@dataclass(frozen=True)
class BaseGeometry:
    """Wheelchair chassis and drive, m / kg / m/s.

    Attributes:
        length, width: Chassis footprint (x, y), centred on ``base_link``.
        chassis_bottom, chassis_top: Chassis body heights above the floor.
        mass: Chassis mass including batteries and pedestal.
        wheel_radius: Drive wheel radius.
        wheel_separation: Distance between the drive wheels' contact points.
        wheel_width: Drive wheel width.
        caster_radius: Caster wheel radius (modelled as low-friction spheres).
        caster_positions: (x, y) of the four casters.
        max_linear_speed, max_angular_speed: Drive limits (m/s, rad/s).
        max_linear_accel, max_angular_accel: Drive acceleration limits (m/s², rad/s²).
    """

    length: float = 0.90
    width: float = 0.65
    chassis_bottom: float = 0.12
    chassis_top: float = 0.55
    mass: float = 140.0
    wheel_radius: float = 0.16
    wheel_separation: float = 0.56
    wheel_width: float = 0.06
    wheel_mass: float = 4.0
    caster_radius: float = 0.06
    caster_positions: tuple[tuple[float, float], ...] = (
        (0.36, 0.22),
        (0.36, -0.22),
        (-0.36, 0.22),
        (-0.36, -0.22),
    )
    max_linear_speed: float = 0.6
    max_angular_speed: float = 1.2
    max_linear_accel: float = 0.8
    max_angular_accel: float = 2.0

    def footprint(self) -> list[tuple[float, float]]:
        """Chassis outline in ``base_link`` (CCW rectangle), m."""
        hx, hy = self.length / 2, self.width / 2
        return [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]

    @property
    def inscribed_radius(self) -> float:
        """Radius of the largest circle inside the footprint, m."""
        return min(self.length, self.width) / 2

    @property
    def circumscribed_radius(self) -> float:
        """Radius of the smallest circle around the footprint, m."""
        return math.hypot(self.length / 2, self.width / 2)


@dataclass(frozen=True)
class Mounts:
    """Sensor and arm mounting poses in ``base_link``: (x, y, z) m and yaw/pitch rad."""

    pedestal_size: tuple[float, float, float] = (0.25, 0.25, 0.30)
    pedestal_xy: tuple[float, float] = (0.20, 0.0)
    arm_base_xyz: tuple[float, float, float] = (0.20, 0.0, 0.85)
    arm_base_yaw: float = 0.0
    lidar_xyz: tuple[float, float, float] = (0.40, 0.0, 0.30)
    lidar_yaw: float = 0.0
    depth_xyz: tuple[float, float, float] = (0.30, 0.0, 1.10)
    depth_pitch: float = 0.35
    detector_offset: float = 0.10
    detector_radius: float = 0.035


BASE = BaseGeometry()
MOUNTS = Mounts()


def arm_base_transform() -> NDArray[np.float64]:
    """4×4 pose of the UR5 ``base_link`` (URDF root) in the robot's ``base_link``."""
    c, s = math.cos(MOUNTS.arm_base_yaw), math.sin(MOUNTS.arm_base_yaw)
    out = np.eye(4)
    out[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out[:3, 3] = MOUNTS.arm_base_xyz
    return out


def detector_in_tool0() -> NDArray[np.float64]:
    """4×4 pose of the ``detector`` frame in UR5 ``tool0``: +z along the tool axis, offset m."""
    out = np.eye(4)
    out[2, 3] = MOUNTS.detector_offset
    return out


def ur5_urdf_path() -> Path:
    """Path of the UR5 URDF shipped by example-robot-data.

    Raises:
        ConfigError: if the package is not installed.
    """
    import sysconfig

    candidates = [
        Path(sysconfig.get_paths()["purelib"])
        / "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
        Path(sysconfig.get_paths()["platlib"])
        / "cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
    ]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ConfigError(
        "UR5 URDF not found: is example-robot-data installed? "
        "(looked for cmeel.prefix/share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf)"
    )


def ur5_package_root() -> Path:
    """Directory that holds the ``example-robot-data`` package, i.e. the root against which
    the URDF's ``package://example-robot-data/...`` mesh URIs resolve."""
    return ur5_urdf_path().parents[4]


def lidar_transform() -> NDArray[np.float64]:
    """4×4 pose of the ``lidar`` frame in ``base_link``: scan plane horizontal, x forward."""
    c, s = math.cos(MOUNTS.lidar_yaw), math.sin(MOUNTS.lidar_yaw)
    out = np.eye(4)
    out[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out[:3, 3] = MOUNTS.lidar_xyz
    return out


@dataclass(frozen=True)
class DepthMount:
    """One depth camera on the base: frame name, position (m) and pitch/yaw (rad) in
    ``base_link``; a positive pitch looks down (REP-103 rotation about y)."""

    frame: str
    xyz: tuple[float, float, float]
    pitch: float
    yaw: float = 0.0

    def transform(self) -> NDArray[np.float64]:
        """4×4 pose of the camera frame in ``base_link``: x optical axis, y left, z up."""
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        pitch = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        out = np.eye(4)
        out[:3, :3] = yaw @ pitch
        out[:3, 3] = self.xyz
        return out


DEPTH_SENSORS: tuple[DepthMount, ...] = (
    DepthMount("depth_sensor", MOUNTS.depth_xyz, MOUNTS.depth_pitch),
    DepthMount("depth_mast", (-0.30, 0.0, 2.20), 0.90),
)
"""The depth cameras, chosen by measurement (``amber bench depth_coverage``,
docs/BENCHMARKS.md): ``depth_sensor`` looks at the wall and floor ahead from 1.1 m;
``depth_mast``, on a 2.2 m mast behind the arm, looks down 52° over the arm's workspace.
With the front camera alone 77 % of the voxels the arm sweeps through at a station were
never observed before it moved; with both, 0.1 % (the seed robot also carried two
Kinects). A 2.2 m mast does not pass a 2.04 m door: a real robot needs it folding or
telescopic."""


def depth_mount(frame: str) -> DepthMount:
    """The depth camera whose frame is ``frame``.

    Raises:
        ConfigError: if there is none.
    """
    for mount in DEPTH_SENSORS:
        if mount.frame == frame:
            return mount
    raise ConfigError(f"no depth camera has frame {frame!r}")


def depth_sensor_transform(frame: str = "depth_sensor") -> NDArray[np.float64]:
    """4×4 pose of a depth camera's frame (default ``depth_sensor``) in ``base_link``.

    x along the optical axis (forward), y left, z up; see :class:`DepthMount`.
    """
    return depth_mount(frame).transform()
