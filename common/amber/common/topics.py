"""The topic list, as data: every published stream of the system in one table.

In the manner of openpilot's services list, each :class:`Topic` says what flows on one
key: who publishes it, its message type, its nominal rate and how a viewer shows it.
The same table drives

* the nodes' publishers and subscribers (:func:`amber.common.bus.publisher_for`,
  :func:`amber.common.bus.subscribe_topic`),
* ``amber record`` and ``amber view`` (which topics become which Foxglove channel),
* ``amber status`` (measured against the nominal rate) and ``amber bench sim``.

Keys are ``<robot>/<name>``, e.g. ``amber/sim/scan``. Queries and actions are not
streams and stay in :mod:`amber.common.keys`; so do the per-service ``status`` keys,
whose rate is :data:`STATUS_RATE_HZ`.

Every payload is MessagePack; its Zenoh ``Encoding`` is
``application/msgpack;amber.<TypeName>`` (:func:`encoding_name`), so a foreign tool can
decode a sample without this table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import msgspec

from amber.common.errors import ConfigError
from amber.common.messages import core
from amber.common.messages.mission import MeasurementRecord, MissionProgress

Show = Literal[
    "laser_scan",
    "pose",
    "poses",
    "joint_states",
    "frame_transform",
    "point_cloud",
    "grid",
    "json",
]
"""How ``amber record`` and ``amber view`` show a topic (one Foxglove schema each):
``laser_scan`` → ``foxglove.LaserScan``; ``pose`` → ``foxglove.PoseInFrame``; ``poses`` →
``foxglove.PosesInFrame``; ``joint_states`` → per-link transforms of the robot model;
``frame_transform`` → ``foxglove.FrameTransform`` (odometry as ``odom → base_link``);
``point_cloud`` → ``foxglove.PointCloud``; ``grid`` → ``foxglove.Grid``; ``json`` → the
message as JSON with its JSON schema."""

ENCODING_MIME = "application/msgpack"
"""MIME type of every payload."""

STATUS_RATE_HZ = 1.0
"""Nominal rate of each service's ``<robot>/<service>/status``, Hz."""


@dataclass(frozen=True)
class Topic:
    """One published stream.

    Attributes:
        name: ``<service>/<suffix>``; the key is ``<robot>/<name>``. The first part is
            the service that owns the key: the publisher, or for a command (``.../cmd/...``)
            the consumer, so an ACL can say who may command what.
        type: The msgspec message type on the wire.
        rate_hz: Nominal rate, Hz of sim time, for the default configuration; ``None``
            for streams published on events (a new path, a stored measurement).
        show: How record and view show it; ``None``: not recorded or viewed.
        publishers: Services that publish it (more than one for a shared command topic).
        evaluation_only: Ground truth: for the sim's own consumers and evaluation only;
            nothing on a user's path subscribes to it.
        doc: One line for humans (``amber status``, the docs).
    """

    name: str
    type: type[msgspec.Struct]
    rate_hz: float | None
    show: Show | None
    publishers: tuple[str, ...]
    evaluation_only: bool = False
    doc: str = ""

    @property
    def service(self) -> str:
        """The service that owns the key (first part of :attr:`name`)."""
        return self.name.split("/", 1)[0]

    @property
    def short(self) -> str:
        """The key's last part (``scan``, ``pose``, ...), used to name meters and channels."""
        return self.name.rsplit("/", 1)[-1]

    def key(self, robot: str) -> str:
        """The Zenoh key of this topic for robot prefix ``robot``."""
        return f"{robot}/{self.name}"

    @property
    def encoding(self) -> str:
        """Zenoh encoding string: MessagePack plus the type's name."""
        return encoding_name(self.type)


def encoding_name(message_type: type[msgspec.Struct]) -> str:
    """``application/msgpack;amber.<TypeName>``: the encoding of ``message_type`` payloads."""
    return f"{ENCODING_MIME};amber.{message_type.__name__}"


TOPICS: tuple[Topic, ...] = (
    # sim: sensors at the sim's default rates (SimConfig; `amber bench sim` checks them)
    Topic("sim/clock", core.Clock, 100.0, None, ("sim",), doc="sim time; paused flag"),
    Topic("sim/scan", core.LaserScan, 20.0, "laser_scan", ("sim",), doc="2D lidar"),
    Topic("sim/odom", core.Odometry, 50.0, "frame_transform", ("sim",), doc="wheel odometry"),
    Topic("sim/joint_states", core.JointState, 50.0, "joint_states", ("sim",), doc="UR5 joints"),
    Topic(
        "sim/ground_truth",
        core.Odometry,
        50.0,
        "pose",
        ("sim",),
        evaluation_only=True,
        doc="true base pose (evaluation only)",
    ),
    Topic("sim/radiation", core.RadiationReading, 10.0, "json", ("sim",), doc="detector counts"),
    Topic("sim/points", core.PointCloud, 2.0, "point_cloud", ("sim",), doc="depth points"),
    Topic(
        "sim/points_mast",
        core.PointCloud,
        2.0,
        "point_cloud",
        ("sim",),
        doc="depth points of the mast camera (frame depth_mast)",
    ),
    Topic(
        "sim/safety",
        core.SafetyStatus,
        10.0,
        "json",
        ("sim",),
        doc="protective stop and true-geometry arm clearance (evaluation and stop recovery)",
    ),
    # commands, addressed to their consumer
    Topic(
        "sim/cmd/base_velocity",
        core.Twist,
        20.0,
        None,
        ("base_planner",),
        doc="base velocity command (base planner control rate)",
    ),
    Topic(
        "sim/cmd/arm_trajectory",
        core.JointTrajectory,
        None,
        None,
        ("arm_planner",),
        doc="arm trajectory to execute",
    ),
    Topic(
        "sim/cmd/pace",
        core.PaceHold,
        None,
        None,
        ("arm_planner", "scan_mission"),
        doc="hold the sim at real time while the robot waits on a computation",
    ),
    # localization: one pose per processed scan, particles at 1 Hz
    Topic(
        "localization/pose",
        core.PoseWithCovariance,
        20.0,
        "pose",
        ("localization",),
        doc="map pose of base_link with covariance",
    ),
    Topic(
        "localization/map_to_odom",
        core.TransformStamped,
        20.0,
        "frame_transform",
        ("localization",),
        doc="map → odom correction (REP-105), with each pose",
    ),
    Topic("localization/particles", core.PoseArray, 1.0, "poses", ("localization",), doc="AMCL"),
    # mapping: the SLAM pose per processed scan, the growing map about 1 Hz
    Topic(
        "mapping/pose",
        core.PoseWithCovariance,
        20.0,
        "pose",
        ("mapping",),
        doc="SLAM map pose of base_link with covariance",
    ),
    Topic("mapping/map", core.OccupancyGrid, 1.0, "grid", ("mapping",), doc="SLAM occupancy grid"),
    # base planner
    Topic("base_planner/path", core.Path, None, "poses", ("base_planner",), doc="global plan"),
    # scan mission: progress at 1 Hz and on every change, a record per stored point
    Topic("scan_mission/state", MissionProgress, 1.0, "json", ("scan_mission",), doc="progress"),
    Topic(
        "scan_mission/measurements",
        MeasurementRecord,
        None,
        "json",
        ("scan_mission",),
        doc="each stored measurement",
    ),
)
"""Every stream of the system."""

_BY_NAME = {topic.name: topic for topic in TOPICS}


def topic(name: str) -> Topic:
    """The topic called ``name`` (``"sim/scan"``); :class:`ConfigError` if there is none."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ConfigError(
            f"unknown topic {name!r}; topics: {', '.join(sorted(_BY_NAME))}"
        ) from None


def topic_at(key: str) -> Topic | None:
    """The table topic whose key is ``key`` (any robot prefix), or ``None``."""
    _robot, _, name = key.partition("/")
    return _BY_NAME.get(name)


def published_by(service: str) -> tuple[Topic, ...]:
    """The topics ``service`` publishes, in table order."""
    return tuple(t for t in TOPICS if service in t.publishers)


def shown() -> tuple[Topic, ...]:
    """The topics ``amber record`` and ``amber view`` show."""
    return tuple(t for t in TOPICS if t.show is not None)
