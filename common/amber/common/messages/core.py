"""Core wire messages: geometry, sensors, commands, health and error replies.

Field names and order mirror the ROS messages of the same name (``sensor_msgs``,
``nav_msgs``, ``geometry_msgs``, ``trajectory_msgs``), with the ROS ``header`` flattened
into ``stamp`` (simulation seconds) and ``frame_id``. Units are SI.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from amber.common.messages._base import (
    MAX_BEAMS,
    MAX_GRID_CELLS,
    MAX_ITEMS,
    MAX_JOINTS,
    MAX_PATH_POSES,
    MAX_POINTS,
    MAX_TRAJECTORY_POINTS,
    Finite,
    FrameId,
    Message,
    Name,
    NonNegative,
    Positive,
    Stamp,
    Stamped,
    Text,
)

Covariance6 = Annotated[list[Finite], Meta(min_length=36, max_length=36)]
"""6×6 covariance, row-major, over (x, y, z, roll, pitch, yaw)."""

RangeValue = Annotated[float, Meta(ge=0.0)]
"""A lidar range in m; ``+inf`` means no return (REP-117), NaN is rejected."""


def zero_covariance() -> list[float]:
    """36 zeros."""
    return [0.0] * 36


class Vector3(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/Vector3`` (also used for ``Point``), m or m/s or rad/s."""

    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0


class Quaternion(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/Quaternion`` (x, y, z, w); not required to be normalised on the wire."""

    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0
    w: Finite = 1.0


class Pose(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/Pose``: position (m) and orientation."""

    position: Vector3 = msgspec.field(default_factory=Vector3)
    orientation: Quaternion = msgspec.field(default_factory=Quaternion)


class TwistVector(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/Twist`` body: linear (m/s) and angular (rad/s) velocity."""

    linear: Vector3 = msgspec.field(default_factory=Vector3)
    angular: Vector3 = msgspec.field(default_factory=Vector3)


class PoseWithCovarianceBody(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/PoseWithCovariance`` body."""

    pose: Pose = msgspec.field(default_factory=Pose)
    covariance: Covariance6 = msgspec.field(default_factory=zero_covariance)


class TwistWithCovarianceBody(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/TwistWithCovariance`` body."""

    twist: TwistVector = msgspec.field(default_factory=TwistVector)
    covariance: Covariance6 = msgspec.field(default_factory=zero_covariance)


class Clock(Message, kw_only=True):
    """``<robot>/sim/clock``: current simulation time.

    Attributes:
        stamp: Simulation time, s.
        real_time_factor: Target factor (sim s per wall s); 0 means as fast as possible.
        paused: True while the simulation is paused.
    """

    stamp: Stamp = 0.0
    real_time_factor: NonNegative = 1.0
    paused: bool = False


class LaserScan(Stamped, kw_only=True):
    """``sensor_msgs/LaserScan``: a planar scan, angles CCW from the sensor's +x, rad."""

    angle_min: Finite
    angle_max: Finite
    angle_increment: Positive
    time_increment: NonNegative = 0.0
    scan_time: NonNegative = 0.0
    range_min: NonNegative
    range_max: Positive
    ranges: Annotated[list[RangeValue], Meta(max_length=MAX_BEAMS)]
    intensities: Annotated[list[Finite], Meta(max_length=MAX_BEAMS)] = msgspec.field(
        default_factory=list
    )

    def __post_init__(self) -> None:
        expected = round((self.angle_max - self.angle_min) / self.angle_increment) + 1
        if self.ranges and abs(len(self.ranges) - expected) > 1:
            raise ValueError(f"ranges has {len(self.ranges)} values, angles imply {expected}")
        if self.intensities and len(self.intensities) != len(self.ranges):
            raise ValueError("intensities and ranges differ in length")


class Odometry(Stamped, kw_only=True):
    """``nav_msgs/Odometry``: pose in ``frame_id`` (e.g. ``odom``), twist in ``child_frame_id``.

    ``epoch`` names the odometry's run: the driver picks a new one whenever its ``odom``
    frame restarts (the driver itself restarted), so poses of different epochs are not
    comparable and a consumer must not take their difference as motion.
    """

    child_frame_id: FrameId = "base_link"
    pose: PoseWithCovarianceBody = msgspec.field(default_factory=PoseWithCovarianceBody)
    twist: TwistWithCovarianceBody = msgspec.field(default_factory=TwistWithCovarianceBody)
    epoch: Annotated[int, Meta(ge=0, le=2**32 - 1)] = 0


class PoseWithCovariance(Stamped, kw_only=True):
    """``geometry_msgs/PoseWithCovarianceStamped``: e.g. the localised pose in ``map``."""

    pose: PoseWithCovarianceBody = msgspec.field(default_factory=PoseWithCovarianceBody)


class PoseArray(Stamped, kw_only=True):
    """``geometry_msgs/PoseArray``: e.g. AMCL particles, for viewing."""

    poses: Annotated[list[Pose], Meta(max_length=MAX_ITEMS)] = msgspec.field(default_factory=list)


class JointState(Stamped, kw_only=True):
    """``sensor_msgs/JointState``: rad, rad/s, N·m; ``velocity``/``effort`` may be empty."""

    name: Annotated[list[Name], Meta(max_length=MAX_JOINTS)]
    position: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)]
    velocity: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)] = msgspec.field(
        default_factory=list
    )
    effort: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)] = msgspec.field(
        default_factory=list
    )

    def __post_init__(self) -> None:
        n = len(self.name)
        if len(self.position) != n:
            raise ValueError("position and name differ in length")
        if self.velocity and len(self.velocity) != n:
            raise ValueError("velocity and name differ in length")
        if self.effort and len(self.effort) != n:
            raise ValueError("effort and name differ in length")


class JointTrajectoryPoint(msgspec.Struct, forbid_unknown_fields=True):
    """``trajectory_msgs/JointTrajectoryPoint``; ``time_from_start`` in s."""

    positions: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)]
    velocities: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)] = msgspec.field(
        default_factory=list
    )
    accelerations: Annotated[list[Finite], Meta(max_length=MAX_JOINTS)] = msgspec.field(
        default_factory=list
    )
    time_from_start: NonNegative = 0.0


class JointTrajectory(Stamped, kw_only=True):
    """``trajectory_msgs/JointTrajectory``: timed joint waypoints.

    ``stamp`` 0 means "start on receipt". Times must strictly increase.
    """

    joint_names: Annotated[list[Name], Meta(min_length=1, max_length=MAX_JOINTS)]
    points: Annotated[
        list[JointTrajectoryPoint], Meta(min_length=1, max_length=MAX_TRAJECTORY_POINTS)
    ]

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        last = -1.0
        for i, point in enumerate(self.points):
            if len(point.positions) != n:
                raise ValueError(
                    f"points[{i}].positions has {len(point.positions)} values, expected {n}"
                )
            if point.velocities and len(point.velocities) != n:
                raise ValueError(f"points[{i}].velocities has the wrong length")
            if point.accelerations and len(point.accelerations) != n:
                raise ValueError(f"points[{i}].accelerations has the wrong length")
            if point.time_from_start <= last and i > 0:
                raise ValueError(f"points[{i}].time_from_start does not increase")
            last = point.time_from_start


class Twist(Stamped, kw_only=True):
    """Base velocity command in ``base_link``: forward speed (m/s) and yaw rate (rad/s)."""

    linear_x: Finite = 0.0
    angular_z: Finite = 0.0


class PaceHold(Stamped, kw_only=True):
    """``<robot>/sim/cmd/pace``: a service computes what the robot stands waiting for.

    While a hold is in force the sim paces at no more than its hold factor (real time by
    default): a planner's or estimator's wall seconds then cost the sim seconds they would
    cost a real robot on the same computer, not ``rtf`` times as many. ``stamp`` is the
    holder's sim time.

    Attributes:
        source: Who holds (one hold per source; a newer message replaces the older).
        holding: True to hold or renew, False to release.
        lease_s: The hold lapses this many wall seconds after the message unless renewed
            or released, so a holder that dies cannot keep the sim slow, wall s.
    """

    source: Name
    holding: bool = True
    lease_s: Positive = 2.0


class RadiationReading(Stamped, kw_only=True):
    """One detector integration.

    Attributes:
        dose_rate_usv_h: Estimated ambient dose rate, µSv/h (counts / dwell / sensitivity).
        counts: Detector counts during the dwell (Poisson).
        dwell_s: Integration time, s.
    """

    dose_rate_usv_h: NonNegative
    counts: Annotated[int, Meta(ge=0, le=2**53)]
    dwell_s: Positive


class SafetyStatus(Stamped, kw_only=True):
    """``<robot>/sim/safety``: the sim's safety controller, like a UR controller's safety mode.

    Distances are between the robot's collision geoms and the TRUE world (walls,
    obstacles, floor), measured by the sim: evaluation and the protective stop only, never
    an input of a planner.

    Attributes:
        protective_stop: True while a protective stop is latched: the arm halted and every
            new trajectory is rejected until ``unlock_protective_stop`` (``sim/srv/control``).
        fault: What fired the latest protective stop (bodies and distance), "" if none.
        protective_stops: Protective stops since the sim's reset.
        arm_contacts: Contact events of the arm or detector with the world since reset
            (a pair entering contact counts once).
        chassis_contacts: Contact events of the chassis or pedestal with walls/obstacles.
        arm_clearance_m: Smallest arm/detector–world distance now, m (capped at the
            monitor's query range; negative: penetration).
        min_arm_clearance_m: Smallest arm/detector–world distance since reset, m.
        window_min_arm_clearance_m: Smallest one since the previous ``SafetyStatus``, m
            (so a consumer that joins late or misses none sees every dip).
        closest: The arm body and world body of ``arm_clearance_m``.
    """

    protective_stop: bool = False
    fault: Text = ""
    protective_stops: Annotated[int, Meta(ge=0)] = 0
    arm_contacts: Annotated[int, Meta(ge=0)] = 0
    chassis_contacts: Annotated[int, Meta(ge=0)] = 0
    arm_clearance_m: Finite = 0.0
    min_arm_clearance_m: Finite = 0.0
    window_min_arm_clearance_m: Finite = 0.0
    closest: Text = ""


class PointField(msgspec.Struct, forbid_unknown_fields=True):
    """``sensor_msgs/PointField``; datatype 7 is FLOAT32."""

    name: Name
    offset: Annotated[int, Meta(ge=0, le=1024)]
    datatype: Annotated[int, Meta(ge=1, le=8)] = 7
    count: Annotated[int, Meta(ge=1, le=1024)] = 1


def xyz_fields() -> list[PointField]:
    """The x, y, z FLOAT32 fields of a packed 12-byte point."""
    return [PointField("x", 0), PointField("y", 4), PointField("z", 8)]


class PointCloud(Stamped, kw_only=True):
    """``sensor_msgs/PointCloud2`` restricted to packed little-endian float32 x, y, z.

    ``data`` holds ``height * width`` points of ``point_step`` (12) bytes, m, in ``frame_id``.
    """

    height: Annotated[int, Meta(ge=0, le=MAX_POINTS)] = 1
    width: Annotated[int, Meta(ge=0, le=MAX_POINTS)]
    fields: Annotated[list[PointField], Meta(max_length=16)] = msgspec.field(
        default_factory=xyz_fields
    )
    is_bigendian: bool = False
    point_step: Annotated[int, Meta(ge=12, le=12)] = 12
    row_step: Annotated[int, Meta(ge=0, le=12 * MAX_POINTS)] = 0
    data: Annotated[bytes, Meta(max_length=12 * MAX_POINTS)]
    is_dense: bool = True

    def __post_init__(self) -> None:
        if self.height * self.width > MAX_POINTS:
            raise ValueError("too many points")
        if len(self.data) != self.height * self.width * self.point_step:
            raise ValueError("data length does not match height * width * point_step")
        if self.is_bigendian:
            raise ValueError("only little-endian clouds are supported")


class MapMetaData(msgspec.Struct, forbid_unknown_fields=True):
    """``nav_msgs/MapMetaData``: resolution m/cell, size in cells, origin of cell (0, 0)."""

    resolution: Positive
    width: Annotated[int, Meta(ge=1, le=100_000)]
    height: Annotated[int, Meta(ge=1, le=100_000)]
    origin: Pose = msgspec.field(default_factory=Pose)
    map_load_time: NonNegative = 0.0


class OccupancyGrid(Stamped, kw_only=True):
    """``nav_msgs/OccupancyGrid``; ``data`` is int8 per cell as raw bytes, row-major from (0, 0).

    Values: 0–100 occupancy probability in percent, −1 (0xFF) unknown. Bytes rather than a
    list of ints keeps a 1.7 M-cell map a single 1.7 MB field.
    """

    info: MapMetaData
    data: Annotated[bytes, Meta(max_length=MAX_GRID_CELLS)]

    def __post_init__(self) -> None:
        if len(self.data) != self.info.width * self.info.height:
            raise ValueError("data length does not match info.width * info.height")


class PoseStamped(Stamped, kw_only=True):
    """``geometry_msgs/PoseStamped``."""

    pose: Pose = msgspec.field(default_factory=Pose)


class Transform(msgspec.Struct, forbid_unknown_fields=True):
    """``geometry_msgs/Transform``: translation (m) and rotation of a child frame in its parent."""

    translation: Vector3 = msgspec.field(default_factory=Vector3)
    rotation: Quaternion = msgspec.field(default_factory=Quaternion)


class TransformStamped(Stamped, kw_only=True):
    """``geometry_msgs/TransformStamped``: the pose of ``child_frame_id`` in ``frame_id``.

    E.g. localisation's ``map`` → ``odom`` (REP-105): a point ``p`` in ``odom`` is
    ``translation + rotation · p`` in ``map``.
    """

    child_frame_id: FrameId = ""
    transform: Transform = msgspec.field(default_factory=Transform)


class Path(Stamped, kw_only=True):
    """``nav_msgs/Path``: poses in ``frame_id``."""

    poses: Annotated[list[Pose], Meta(max_length=MAX_PATH_POSES)] = msgspec.field(
        default_factory=list
    )


class ControlRequest(Message, kw_only=True):
    """``<robot>/sim/srv/control`` request.

    ``real_time_factor`` (for ``set_rtf``): 0 runs as fast as possible.
    """

    command: Literal["pause", "resume", "reset", "set_rtf", "status", "unlock_protective_stop"]
    real_time_factor: NonNegative | None = None


class ControlReply(Message, kw_only=True):
    """Sim state after a control request."""

    stamp: Stamp
    paused: bool
    real_time_factor: NonNegative
    protective_stop: bool = False


class Ack(Message, kw_only=True):
    """A positive reply that carries no data beyond an optional note."""

    ok: bool = True
    detail: Text = ""


class ErrorReply(Message, kw_only=True):
    """Reply to a failed query: machine-readable ``code`` and human ``message``."""

    code: Name
    message: Text


class Status(Stamped, kw_only=True):
    """``<robot>/<service>/status`` at 1 Hz.

    Attributes:
        service: Service name.
        state: ``starting`` | ``ok`` | ``degraded`` | ``error`` | ``stopping``.
        last_error: Most recent error message, or empty.
        rates: Measured loop or publish rates by name, Hz.
        pid: Operating-system process id.
        wall_time: Wall-clock time of the status, Unix s.
    """

    service: Name
    state: Literal["starting", "ok", "degraded", "error", "stopping"]
    last_error: Text = ""
    rates: Annotated[dict[Name, Finite], Meta(max_length=64)] = msgspec.field(default_factory=dict)
    pid: Annotated[int, Meta(ge=0)] = 0
    wall_time: NonNegative = 0.0


__all__ = [
    "Ack",
    "Clock",
    "ControlReply",
    "ControlRequest",
    "ErrorReply",
    "FrameId",
    "JointState",
    "JointTrajectory",
    "JointTrajectoryPoint",
    "LaserScan",
    "MapMetaData",
    "OccupancyGrid",
    "Odometry",
    "PaceHold",
    "Path",
    "PointCloud",
    "PointField",
    "Pose",
    "PoseArray",
    "PoseStamped",
    "PoseWithCovariance",
    "PoseWithCovarianceBody",
    "Quaternion",
    "RadiationReading",
    "SafetyStatus",
    "Stamp",
    "Status",
    "Twist",
    "TwistVector",
    "TwistWithCovarianceBody",
    "Vector3",
    "xyz_fields",
]
