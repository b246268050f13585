"""AMBER's robot description for viewers: one URDF (chassis + UR5) and its link transforms.

The UR5 part is example-robot-data's ``ur5_robot.urdf`` (meshes referenced as
``package://example-robot-data/...``, resolved by :meth:`RobotModel.asset`); the chassis,
wheels, pedestal and sensors are simple shapes from :mod:`amber.common.robot`, so the
viewer shows exactly the geometry the sim and the planners use. The UR5's root link
``base_link`` is renamed ``arm_base`` (the robot's own ``base_link`` is the chassis,
REP-105), which is also the frame ``amber record`` uses for the arm mount.

Per-link transforms come from Pinocchio's forward kinematics of that URDF for the
measured joint positions: each URDF joint becomes one ``parent → child`` transform, so a
Foxglove 3D panel (or any tf consumer) places every link without knowing the kinematics.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import matrix_to_quat
from amber.common.robot import (
    ARM_HOME,
    ARM_JOINTS,
    BASE,
    MOUNTS,
    arm_base_transform,
    depth_sensor_transform,
    detector_in_tool0,
    lidar_transform,
    ur5_package_root,
    ur5_urdf_path,
)

URDF_URI = "package://amber/urdf/amber.urdf"
"""Where a viewer fetches the combined URDF (served by :meth:`RobotModel.asset`)."""

UR5_ROOT = "arm_base"
"""Name of the UR5's root link in the combined URDF (``base_link`` in the UR5 URDF)."""

_DROPPED_LINKS = ("world",)
_MESH_PACKAGE = "package://example-robot-data/"


@dataclass(frozen=True)
class LinkTransform:
    """The pose of ``child`` in ``parent`` (4×4, m), one URDF joint."""

    parent: str
    child: str
    matrix: NDArray[np.float64]


def _origin(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> ET.Element:
    return ET.Element(
        "origin",
        xyz=" ".join(f"{v:.6g}" for v in xyz),
        rpy=" ".join(f"{v:.6g}" for v in rpy),
    )


def _rpy_of(matrix: NDArray[np.float64]) -> tuple[float, float, float]:
    """URDF roll/pitch/yaw (fixed-axis XYZ) of a rotation matrix."""
    r = matrix[:3, :3]
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def _visual_link(
    name: str,
    shapes: Sequence[tuple[ET.Element, Sequence[float], Sequence[float]]],
    rgba: str,
) -> ET.Element:
    """A link with one visual per (geometry, xyz, rpy) shape, all in one colour."""
    link = ET.Element("link", name=name)
    for index, (geometry, xyz, rpy) in enumerate(shapes):
        visual = ET.SubElement(link, "visual", name=f"{name}_{index}")
        visual.append(_origin(xyz, rpy))
        holder = ET.SubElement(visual, "geometry")
        holder.append(geometry)
        material = ET.SubElement(visual, "material", name=f"{name}_colour")
        ET.SubElement(material, "color", rgba=rgba)
    return link


def _box(x: float, y: float, z: float) -> ET.Element:
    return ET.Element("box", size=f"{x:.6g} {y:.6g} {z:.6g}")


def _cylinder(radius: float, length: float) -> ET.Element:
    return ET.Element("cylinder", radius=f"{radius:.6g}", length=f"{length:.6g}")


def _sphere(radius: float) -> ET.Element:
    return ET.Element("sphere", radius=f"{radius:.6g}")


def _fixed_joint(name: str, parent: str, child: str, matrix: NDArray[np.float64]) -> ET.Element:
    joint = ET.Element("joint", name=name, type="fixed")
    joint.append(_origin([float(v) for v in matrix[:3, 3]], _rpy_of(matrix)))
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    return joint


def build_urdf(ur5_urdf: Path | None = None) -> str:
    """The combined URDF of AMBER: chassis links under ``base_link``, the UR5 under
    ``arm_base`` at its mount, ``lidar``, ``depth_sensor`` and ``detector`` frames."""
    source = ET.parse(ur5_urdf or ur5_urdf_path()).getroot()
    robot = ET.Element("robot", name="amber")
    height = BASE.chassis_top - BASE.chassis_bottom
    chassis = [
        (
            _box(BASE.length, BASE.width, height),
            (0.0, 0.0, BASE.chassis_bottom + height / 2),
            (0.0, 0.0, 0.0),
        ),
    ]
    wheels = [
        (
            _cylinder(BASE.wheel_radius, BASE.wheel_width),
            (0.0, side * BASE.wheel_separation / 2, BASE.wheel_radius),
            (math.pi / 2, 0.0, 0.0),
        )
        for side in (1.0, -1.0)
    ] + [
        (_sphere(BASE.caster_radius), (x, y, BASE.caster_radius), (0.0, 0.0, 0.0))
        for x, y in BASE.caster_positions
    ]
    px, py, pz = MOUNTS.pedestal_size
    pedestal_top = MOUNTS.arm_base_xyz[2]
    pedestal = [
        (
            _box(px, py, pz),
            (MOUNTS.pedestal_xy[0], MOUNTS.pedestal_xy[1], pedestal_top - pz / 2),
            (0.0, 0.0, 0.0),
        )
    ]
    robot.append(_visual_link("base_link", chassis, "0.35 0.40 0.48 1"))
    robot.append(_visual_link("wheels", wheels, "0.10 0.10 0.10 1"))
    robot.append(_visual_link("pedestal", pedestal, "0.55 0.55 0.58 1"))
    identity = np.eye(4)
    robot.append(_fixed_joint("wheels_joint", "base_link", "wheels", identity))
    robot.append(_fixed_joint("pedestal_joint", "base_link", "pedestal", identity))
    robot.append(
        _visual_link(
            "lidar", [(_cylinder(0.05, 0.07), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))], "0.9 0.5 0.1 1"
        )
    )
    robot.append(_fixed_joint("lidar_joint", "base_link", "lidar", lidar_transform()))
    robot.append(
        _visual_link(
            "depth_sensor",
            [(_box(0.03, 0.12, 0.03), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))],
            "0.2 0.2 0.2 1",
        )
    )
    robot.append(
        _fixed_joint("depth_sensor_joint", "base_link", "depth_sensor", depth_sensor_transform())
    )
    robot.append(_fixed_joint("arm_mount", "base_link", UR5_ROOT, arm_base_transform()))

    def rename(link: str) -> str:
        return UR5_ROOT if link == "base_link" else link

    for element in source:
        if element.tag == "link" and element.get("name") not in _DROPPED_LINKS:
            element.set("name", rename(element.get("name", "")))
            robot.append(element)
        elif element.tag == "joint":
            parent, child = element.find("parent"), element.find("child")
            if parent is None or child is None:
                continue
            if parent.get("link") in _DROPPED_LINKS or child.get("link") in _DROPPED_LINKS:
                continue
            parent.set("link", rename(parent.get("link", "")))
            child.set("link", rename(child.get("link", "")))
            robot.append(element)
    detector_length = 0.08
    robot.append(
        _visual_link(
            "detector",
            [
                (
                    _cylinder(MOUNTS.detector_radius, detector_length),
                    (0.0, 0.0, 0.0),
                    (0.0, 0.0, 0.0),
                )
            ],
            "0.95 0.85 0.1 1",
        )
    )
    robot.append(_fixed_joint("detector_joint", "tool0", "detector", detector_in_tool0()))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


class RobotModel:
    """The combined URDF, its kinematics (Pinocchio) and the mesh files it names."""

    def __init__(self, urdf: str | None = None) -> None:
        import pinocchio as pin

        self.urdf = urdf if urdf is not None else build_urdf()
        self._pin = pin
        self.model = pin.buildModelFromXML(self.urdf)
        self.data = self.model.createData()
        root = ET.fromstring(self.urdf)
        self.joints: list[tuple[str, str, str, str]] = []
        """URDF joints as (name, type, parent link, child link), in file order."""
        for joint in root.iter("joint"):
            parent, child = joint.find("parent"), joint.find("child")
            if parent is None or child is None:
                continue
            self.joints.append(
                (
                    joint.get("name", ""),
                    joint.get("type", ""),
                    parent.get("link", ""),
                    child.get("link", ""),
                )
            )
        self.links = [link.get("name", "") for link in root.iter("link")]
        self._frame = {name: self.model.getFrameId(name) for name in self.links}
        self._q_index = {
            self.model.names[j]: self.model.joints[j].idx_q for j in range(1, self.model.njoints)
        }
        self._moving = [j for j in self.joints if j[1] != "fixed"]
        self._fixed = [j for j in self.joints if j[1] == "fixed"]
        self.mesh_uris = sorted(
            {m.get("filename", "") for m in root.iter("mesh") if m.get("filename")}
        )

    def configuration(self, positions: Mapping[str, float]) -> NDArray[np.float64]:
        """Pinocchio ``q`` from joint positions by name (rad); missing joints at home."""
        q = self._pin.neutral(self.model)
        for name, home in zip(ARM_JOINTS, ARM_HOME, strict=True):
            q[self._q_index[name]] = float(positions.get(name, home))
        for name, value in positions.items():
            if name in self._q_index:
                q[self._q_index[name]] = float(value)
        return q

    def _poses(self, positions: Mapping[str, float]) -> dict[str, NDArray[np.float64]]:
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, self.configuration(positions))
        return {
            name: np.asarray(self.data.oMf[frame].homogeneous)
            for name, frame in self._frame.items()
        }

    def link_transforms(
        self, positions: Mapping[str, float], *, moving_only: bool = True
    ) -> list[LinkTransform]:
        """``parent → child`` transforms of the URDF's joints for the given joint positions.

        ``moving_only`` keeps only the joints that move (revolute); the fixed ones are
        :meth:`fixed_transforms`.
        """
        poses = self._poses(positions)
        joints = self._moving if moving_only else self.joints
        return [
            LinkTransform(parent, child, np.linalg.inv(poses[parent]) @ poses[child])
            for _name, _kind, parent, child in joints
        ]

    def fixed_transforms(self) -> list[LinkTransform]:
        """``parent → child`` transforms of the fixed joints (mounts, UR5 tool frames)."""
        poses = self._poses({})
        return [
            LinkTransform(parent, child, np.linalg.inv(poses[parent]) @ poses[child])
            for _name, _kind, parent, child in self._fixed
        ]

    def asset(self, uri: str) -> bytes | None:
        """The bytes behind a ``package://`` URI the URDF names, or None (unknown URI).

        Only the URDF itself and the meshes it references are served: a viewer cannot
        read arbitrary files through this.
        """
        if uri == URDF_URI:
            return self.urdf.encode()
        if uri not in self.mesh_uris or not uri.startswith(_MESH_PACKAGE):
            return None
        path = ur5_package_root() / uri.removeprefix("package://")
        return path.read_bytes() if path.is_file() else None


def transform_parts(
    matrix: NDArray[np.float64],
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A 4×4 pose → translation (m) and quaternion (x, y, z, w)."""
    t = matrix[:3, 3]
    return (float(t[0]), float(t[1]), float(t[2])), matrix_to_quat(matrix[:3, :3])
