"""SE(2)/SE(3) helpers with numpy. Angles in rad, lengths in m.

Conventions: REP-103 (x forward, y left, z up, yaw CCW); quaternions as (x, y, z, w)
like ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from amber.common.messages.core import Pose, Quaternion, Vector3

FloatArray = NDArray[np.float64]


def wrap_angle(angle: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angles(angles: FloatArray) -> FloatArray:
    """Vectorised :func:`wrap_angle`."""
    return np.asarray((angles + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def angle_diff(a: float, b: float) -> float:
    """Smallest signed difference a − b, rad."""
    return wrap_angle(a - b)


@dataclass(frozen=True)
class SE2:
    """A planar rigid transform / pose: translation (x, y) in m, rotation ``yaw`` in rad.

    ``a * b`` composes (``a`` applied after ``b`` in the usual frame-chaining sense:
    ``T_map_base = T_map_odom * T_odom_base``).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __mul__(self, other: SE2) -> SE2:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.yaw + other.yaw),
        )

    def inverse(self) -> SE2:
        """The inverse transform."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return SE2(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.yaw))

    def apply(self, points: FloatArray) -> FloatArray:
        """Transform an (N, 2) array of points."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s], [s, c]])
        return pts @ rot.T + np.array([self.x, self.y])

    def matrix(self) -> FloatArray:
        """3×3 homogeneous matrix."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    def distance(self, other: SE2) -> float:
        """Euclidean distance between the translations, m."""
        return math.hypot(self.x - other.x, self.y - other.y)

    def as_tuple(self) -> tuple[float, float, float]:
        """(x, y, yaw)."""
        return (self.x, self.y, self.yaw)

    def to_pose(self, z: float = 0.0) -> Pose:
        """A ``Pose`` message with yaw-only orientation."""
        return Pose(position=Vector3(self.x, self.y, z), orientation=yaw_to_quaternion(self.yaw))

    @classmethod
    def from_pose(cls, pose: Pose) -> SE2:
        """The planar part of a ``Pose`` (yaw extracted from the quaternion)."""
        return cls(pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation))


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Quaternion of a rotation ``yaw`` about +z."""
    return Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw (rotation about +z) of a quaternion, rad."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quat_to_matrix(x: float, y: float, z: float, w: float) -> FloatArray:
    """3×3 rotation matrix of a (normalised on the fly) quaternion (x, y, z, w)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: FloatArray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) with w ≥ 0 of a 3×3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return (float(x), float(y), float(z), float(w))


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll) (URDF/ROS fixed-axis convention)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def homogeneous(rotation: FloatArray, translation: FloatArray) -> FloatArray:
    """4×4 homogeneous transform from a 3×3 rotation and a 3-vector."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


def pose_to_matrix(pose: Pose) -> FloatArray:
    """4×4 transform of a ``Pose`` message."""
    q = pose.orientation
    return homogeneous(
        quat_to_matrix(q.x, q.y, q.z, q.w),
        np.array([pose.position.x, pose.position.y, pose.position.z]),
    )


def matrix_to_pose(transform: FloatArray) -> Pose:
    """``Pose`` message of a 4×4 transform."""
    x, y, z, w = matrix_to_quat(transform[:3, :3])
    t = transform[:3, 3]
    return Pose(
        position=Vector3(float(t[0]), float(t[1]), float(t[2])), orientation=Quaternion(x, y, z, w)
    )


def se2_to_matrix3d(pose: SE2, z: float = 0.0) -> FloatArray:
    """4×4 transform of a planar pose lifted to 3D at height ``z``."""
    return homogeneous(rpy_to_matrix(0.0, 0.0, pose.yaw), np.array([pose.x, pose.y, z]))
