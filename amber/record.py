"""``amber record``: an MCAP recording of the robot's bus traffic, viewable in Foxglove.

Subscribes to the sensor, localisation, planning and mission keys and writes them with
the foxglove-sdk MCAP writer, as Foxglove's own schemas where one fits (so the 3D, plot
and map panels understand them) and as JSON with a JSON schema otherwise:

=================================  ===============================  =====================
topic (``/`` + key)                schema                           from
=================================  ===============================  =====================
``/amber/sim/scan``                ``foxglove.LaserScan``           ``LaserScan``
``/amber/localization/map``        ``foxglove.Grid``                one ``srv/map`` query
``/amber/localization/pose``       ``foxglove.PoseInFrame``         ``PoseWithCovariance``
``/amber/localization/particles``  ``foxglove.PosesInFrame``        ``PoseArray``
``/amber/base_planner/path``       ``foxglove.PosesInFrame``        ``Path``
``/amber/sim/ground_truth``        ``foxglove.PoseInFrame``         ``Odometry`` (in map)
``/amber/sim/joint_states``        ``foxglove.JointStates``         ``JointState``
``/tf``                            ``foxglove.FrameTransforms``     odom, localisation, mounts
``/amber/sim/radiation``           ``amber.RadiationReading`` JSON  ``RadiationReading``
``/amber/scan_mission/state``      ``amber.MissionProgress`` JSON   mission progress
``/amber/scan_mission/measurements``  ``amber.MeasurementRecord`` JSON  stored rows
``/amber/scan_mission/markers``    ``foxglove.SceneUpdate``         a sphere per measured
                                                                    point, coloured by dose
``/amber/<service>/status``        ``amber.Status`` JSON            health, 1 Hz
=================================  ===============================  =====================

Log times are simulation time (ns since sim start), so a recording replays at sim speed
whatever the real-time factor was. ``/tf`` follows REP-105: ``odom→base_link`` from the
sim's wheel odometry, ``map→odom`` from the localised pose (``map→base_link ·
(odom→base_link)⁻¹``), and the fixed mounts ``base_link→lidar`` / ``depth_sensor`` /
``arm_base``.

Zenoh callbacks only enqueue; the main thread converts and writes (no blocking work on
Zenoh threads, docs/ARCHITECTURE.md, Library facts). ``--duration`` is in sim seconds on ``sim/clock``.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Self

import msgspec
import numpy as np
from numpy.typing import NDArray

from amber.common.bus import call, subscribe, subscribe_topic
from amber.common.errors import AmberError, ServiceUnavailable
from amber.common.geometry import matrix_to_quat, pose_to_matrix
from amber.common.keys import Keys
from amber.common.messages import core
from amber.common.robot import arm_base_transform, depth_sensor_transform, lidar_transform
from amber.common.session import SessionOptions, add_session_args, open_session
from amber.common.topics import Topic, shown
from amber.common.topics import topic as topic_named

log = logging.getLogger("amber.record")

MAP_RETRY_S = 2.0
"""Wall seconds between map queries until the map has been recorded once."""


def derived_channel(keys: Keys, name: str) -> str:
    """Foxglove channel of what record and view derive rather than receive: ``map`` (the
    map queried from localisation), ``markers`` (a sphere per measurement) and
    ``heatmap`` (the view's live wall image), named under their service like bus keys."""
    service = {"map": "localization", "markers": "scan_mission", "heatmap": "scan_mission"}
    return f"/{keys.robot}/{service[name]}/{name}"


def sim_ns(stamp: float) -> int:
    """Simulation seconds → integer nanoseconds (the MCAP log time)."""
    return max(0, round(stamp * 1e9))


def _fg() -> Any:
    """The foxglove-sdk message module (imported lazily: ``amber --help`` stays instant)."""
    import foxglove.messages

    return foxglove.messages


def fg_timestamp(stamp: float) -> Any:
    """A Foxglove Timestamp for a sim stamp."""
    ns = sim_ns(stamp)
    return _fg().Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def fg_pose(pose: core.Pose) -> Any:
    """Our Pose → ``foxglove.Pose``."""
    m = _fg()
    p, q = pose.position, pose.orientation
    return m.Pose(
        position=m.Vector3(x=p.x, y=p.y, z=p.z),
        orientation=m.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
    )


def transform_parts(
    matrix: NDArray[np.float64],
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A 4×4 pose → translation (m) and quaternion (x, y, z, w)."""
    t = matrix[:3, 3]
    return (float(t[0]), float(t[1]), float(t[2])), matrix_to_quat(matrix[:3, :3])


def fg_transform(parent: str, child: str, matrix: NDArray[np.float64], stamp: float) -> Any:
    """A 4×4 pose of ``child`` in ``parent`` → ``foxglove.FrameTransform``."""
    m = _fg()
    (tx, ty, tz), (qx, qy, qz, qw) = transform_parts(matrix)
    return m.FrameTransform(
        timestamp=fg_timestamp(stamp),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=m.Vector3(x=tx, y=ty, z=tz),
        rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def laser_scan(scan: core.LaserScan) -> Any:
    """``sensor_msgs/LaserScan`` layout → ``foxglove.LaserScan`` (no return → +inf kept)."""
    return _fg().LaserScan(timestamp=fg_timestamp(scan.stamp), **laser_scan_fields(scan))


def laser_scan_fields(scan: core.LaserScan) -> dict[str, Any]:
    """The ``foxglove.LaserScan`` fields (but the timestamp) of a scan.

    Foxglove spaces the ranges evenly from ``start_angle`` to ``end_angle`` inclusive, so
    the end is the angle of the last beam, not ROS's nominal ``angle_max``.
    """
    count = len(scan.ranges)
    return {
        "frame_id": scan.frame_id,
        "start_angle": scan.angle_min,
        "end_angle": scan.angle_min + scan.angle_increment * max(0, count - 1),
        "ranges": list(scan.ranges),
        "intensities": list(scan.intensities),
    }


def occupancy_grid(grid: core.OccupancyGrid) -> Any:
    """``nav_msgs/OccupancyGrid`` → ``foxglove.Grid`` with one int8 ``occupancy`` field.

    Both are row-major from cell (0, 0) at the origin pose, rows along +y: the bytes map
    one to one (−1 unknown, 0–100 occupancy %).
    """
    m = _fg()
    fields = grid_fields(grid)
    resolution = fields.pop("cell_size")
    return m.Grid(
        timestamp=fg_timestamp(grid.stamp),
        pose=fg_pose(grid.info.origin),
        cell_size=m.Vector2(x=resolution, y=resolution),
        fields=[
            m.PackedElementField(
                name="occupancy", offset=0, type=m.PackedElementFieldNumericType.Int8
            )
        ],
        **fields,
    )


def grid_fields(grid: core.OccupancyGrid) -> dict[str, Any]:
    """The plain ``foxglove.Grid`` fields of an occupancy grid (cell size in m)."""
    info = grid.info
    return {
        "frame_id": grid.frame_id or "map",
        "column_count": info.width,
        "cell_size": info.resolution,
        "row_stride": info.width,
        "cell_stride": 1,
        "data": bytes(grid.data),
    }


def pose_in_frame(stamp: float, frame_id: str, pose: core.Pose) -> Any:
    """A stamped pose → ``foxglove.PoseInFrame``."""
    return _fg().PoseInFrame(timestamp=fg_timestamp(stamp), frame_id=frame_id, pose=fg_pose(pose))


def poses_in_frame(stamp: float, frame_id: str, poses: list[core.Pose]) -> Any:
    """Poses → ``foxglove.PosesInFrame``."""
    return _fg().PosesInFrame(
        timestamp=fg_timestamp(stamp), frame_id=frame_id, poses=[fg_pose(p) for p in poses]
    )


def joint_states(state: core.JointState) -> Any:
    """``sensor_msgs/JointState`` → ``foxglove.JointStates`` (rad, rad/s, N·m)."""
    m = _fg()
    joints = []
    for i, name in enumerate(state.name):
        joints.append(
            m.JointState(
                name=name,
                position=state.position[i],
                velocity=state.velocity[i] if state.velocity else None,
                effort=state.effort[i] if state.effort else None,
            )
        )
    return m.JointStates(timestamp=fg_timestamp(state.stamp), joints=joints)


def point_cloud(cloud: core.PointCloud) -> Any:
    """``foxglove.PointCloud`` of packed little-endian float32 x, y, z points."""
    fg = _fg()
    fields = [
        fg.PackedElementField(
            name=axis, offset=4 * i, type=fg.PackedElementFieldNumericType.Float32
        )
        for i, axis in enumerate("xyz")
    ]
    return fg.PointCloud(
        timestamp=fg_timestamp(cloud.stamp),
        frame_id=cloud.frame_id,
        point_stride=12,
        fields=fields,
        data=bytes(cloud.data),
    )


def dose_color(dose_rate_usv_h: float) -> tuple[float, float, float]:
    """Blue (≤ 0.1 µSv/h) → red (≥ 100 µSv/h) on a log scale, for measurement markers."""
    level = (math.log10(max(dose_rate_usv_h, 1e-3)) + 1.0) / 3.0
    level = min(1.0, max(0.0, level))
    return level, 0.2, 1.0 - level


def measurement_marker(record: dict[str, Any]) -> Any | None:
    """A measured row (decoded as a plain map) → a ``foxglove.SceneUpdate`` sphere, or None."""
    dose = record.get("dose_rate_usv_h")
    if record.get("status") != "measured" or not isinstance(dose, int | float):
        return None
    m = _fg()
    r, g, b = dose_color(float(dose))
    # A follow-up's readings are dense (every 0.1 s along its rows): smaller spheres.
    size = 0.02 if record.get("kind") == "followup" else 0.06
    return m.SceneUpdate(
        entities=[
            m.SceneEntity(
                timestamp=fg_timestamp(float(record.get("stamp", 0.0))),
                frame_id="map",
                id=f"{record.get('mission_id', '')}/{record.get('point_id', '')}",
                spheres=[
                    m.SpherePrimitive(
                        pose=m.Pose(
                            position=m.Vector3(
                                x=float(record["x"]), y=float(record["y"]), z=float(record["z"])
                            ),
                            orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                        ),
                        size=m.Vector3(x=size, y=size, z=size),
                        color=m.Color(r=r, g=g, b=b, a=1.0),
                    )
                ],
            )
        ]
    )


def json_schema_of(message_type: type[msgspec.Struct], title: str) -> dict[str, Any]:
    """The JSON schema of a message type, titled with its Foxglove schema name."""
    schema = dict(msgspec.json.schema(message_type))
    definitions = schema.pop("$defs", {})
    ref = schema.get("$ref", "")
    if ref.startswith("#/$defs/"):
        schema = dict(definitions[ref.removeprefix("#/$defs/")])
    if definitions:
        schema["$defs"] = definitions
    schema["title"] = title
    return schema


def _json_bytes(raw: bytes) -> bytes | None:
    """A MessagePack map → JSON bytes (bytes fields as base64), or None if undecodable."""
    try:
        return msgspec.json.encode(msgspec.msgpack.decode(raw))
    except (msgspec.DecodeError, TypeError, ValueError):
        return None


DERIVED_CHANNELS = ("map", "tf", "markers")
"""Channel names the bridge makes itself (the queried map, transforms, markers)."""


def channel_names(topics: Iterable[Topic]) -> dict[str, Topic]:
    """Shown topics by channel name: the key's last part (``scan``, ``pose``), or
    ``<service>_<last part>`` when an earlier topic or a derived channel has it already
    (``mapping/pose`` next to ``localization/pose`` is ``mapping_pose``)."""
    out: dict[str, Topic] = {}
    for topic in topics:
        name = topic.short
        if name in out or name in DERIVED_CHANNELS:
            name = f"{topic.service}_{topic.short}"
        out[name] = topic
    return out


class Bridge:
    """Subscribes to the robot's keys and logs them to Foxglove channels of ``context``.

    The one channel table of the system's Foxglove output: ``amber record`` attaches an
    MCAP writer to the context (:class:`Recorder`), ``amber view`` a WebSocket server
    (:class:`amber.view.live.LiveView`), so a recording and a live view always hold the
    same channels. Use as a context manager; :meth:`pump` converts and logs what arrived.
    """

    def __init__(self, session: Any, keys: Keys, context: Any) -> None:
        import foxglove.channels as ch

        self.session = session
        self.keys = keys
        self.context = context
        ctx = self.context
        # One channel per shown topic of the topic table, named by its key's last part,
        # plus what record derives: the map (queried), transforms and measurement markers.
        self.topics = channel_names(shown())
        # Transforms all go to one /tf channel: odometry as odom → base_link, map → odom;
        # no channel of their own (a channel made and dropped stays advertised, empty).
        self.channels: dict[str, Any] = {
            name: self._channel_for(topic)
            for name, topic in self.topics.items()
            if name not in ("odom", "map_to_odom")
        }
        self._map_to_odom_seen = False
        self.channels["map"] = ch.GridChannel(derived_channel(keys, "map"), context=ctx)
        self.channels["tf"] = ch.FrameTransformsChannel("/tf", context=ctx)
        self.channels["markers"] = ch.SceneUpdateChannel(
            derived_channel(keys, "markers"), context=ctx
        )
        self._status_schema = json_schema_of(core.Status, "amber.Status")
        self._status_channels: dict[str, Any] = {}
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.counts: dict[str, int] = {}
        self.sim_time = 0.0
        self.clock_seen = threading.Event()
        self.map_recorded = False
        self._last_map_try = -math.inf
        self._odom_base: NDArray[np.float64] | None = None
        self._mounts_written = False
        self._subscribers: list[Any] = []
        self._subscribe_all()

    def _channel_for(self, topic: Topic) -> Any:
        """The Foxglove channel that shows ``topic`` (by its ``show`` kind)."""
        import foxglove
        import foxglove.channels as ch

        name, ctx = f"/{topic.key(self.keys.robot)}", self.context
        if topic.show == "json":
            schema = json_schema_of(topic.type, f"amber.{topic.type.__name__}")
            return foxglove.Channel(name, schema=schema, context=ctx)
        factories: dict[str, Any] = {
            "laser_scan": ch.LaserScanChannel,
            "pose": ch.PoseInFrameChannel,
            "poses": ch.PosesInFrameChannel,
            "joint_states": ch.JointStatesChannel,
            "frame_transform": ch.FrameTransformsChannel,
            "point_cloud": ch.PointCloudChannel,
            "grid": ch.GridChannel,
        }
        return factories[str(topic.show)](name, context=ctx)

    # ---------------------------------------------------------------- inputs
    def _subscribe_all(self) -> None:
        keys, session = self.keys, self.session

        def enqueue(name: str) -> Any:
            return lambda message: self.inbox.put((name, message))

        self._subscribers.append(
            subscribe_topic(session, keys.robot, topic_named("sim/clock"), enqueue("clock"))
        )
        self._subscribers.append(
            subscribe(session, keys.all_status, core.Status, enqueue("status"))
        )
        for name, topic in self.topics.items():
            if topic.service == "scan_mission":
                # Mission messages are recorded as they come (plain maps), so a recording
                # works whatever version of the mission service publishes them.

                def on_raw(sample: Any, name: str = name) -> None:
                    self.inbox.put((name, bytes(sample.payload.to_bytes())))

                self._subscribers.append(session.declare_subscriber(topic.key(keys.robot), on_raw))
            else:
                self._subscribers.append(subscribe_topic(session, keys.robot, topic, enqueue(name)))

    # ---------------------------------------------------------------- output
    def _log(self, name: str, message: Any, stamp: float) -> None:
        self.channels[name].log(message, log_time=sim_ns(stamp))
        self.counts[name] = self.counts.get(name, 0) + 1

    def _write_mounts(self, stamp: float) -> None:
        transforms = [
            fg_transform("base_link", "lidar", lidar_transform(), stamp),
            fg_transform("base_link", "depth_sensor", depth_sensor_transform(), stamp),
            fg_transform("base_link", "arm_base", arm_base_transform(), stamp),
        ]
        self._log("tf", _fg().FrameTransforms(transforms=transforms), stamp)
        self._mounts_written = True

    def handle(self, name: str, message: Any) -> None:
        """Convert and write one received message."""
        if name == "clock":
            self.sim_time = max(self.sim_time, message.stamp)
            self.clock_seen.set()
            if not self._mounts_written:
                self._write_mounts(message.stamp)
            return
        if name == "scan":
            self._log("scan", laser_scan(message), message.stamp)
        elif name == "odom":
            self._odom_base = pose_to_matrix(message.pose.pose)
            tf = fg_transform("odom", "base_link", self._odom_base, message.stamp)
            self._log("tf", _fg().FrameTransforms(transforms=[tf]), message.stamp)
        elif name == "pose":
            pose = message.pose.pose
            self._log("pose", pose_in_frame(message.stamp, message.frame_id, pose), message.stamp)
            if self._odom_base is not None and not self._map_to_odom_seen:
                # Until localisation's own map→odom arrives (older services do not publish
                # it): map→odom = map→base_link · (odom→base_link)⁻¹ (REP-105).
                map_odom = pose_to_matrix(pose) @ np.linalg.inv(self._odom_base)
                tf = fg_transform(message.frame_id or "map", "odom", map_odom, message.stamp)
                self._log("tf", _fg().FrameTransforms(transforms=[tf]), message.stamp)
        elif name == "map_to_odom":
            self._map_to_odom_seen = True
            t = message.transform
            tf = _fg().FrameTransform(
                timestamp=fg_timestamp(message.stamp),
                parent_frame_id=message.frame_id,
                child_frame_id=message.child_frame_id,
                translation=_fg().Vector3(x=t.translation.x, y=t.translation.y, z=t.translation.z),
                rotation=_fg().Quaternion(
                    x=t.rotation.x, y=t.rotation.y, z=t.rotation.z, w=t.rotation.w
                ),
            )
            self._log("tf", _fg().FrameTransforms(transforms=[tf]), message.stamp)
        elif name in ("particles", "path"):
            self._log(
                name, poses_in_frame(message.stamp, message.frame_id, message.poses), message.stamp
            )
        elif name == "ground_truth":
            self._log(
                "ground_truth",
                pose_in_frame(message.stamp, message.frame_id, message.pose.pose),
                message.stamp,
            )
        elif name == "joint_states":
            self._log("joint_states", joint_states(message), message.stamp)
        elif name == "points":
            self._log("points", point_cloud(message), message.stamp)
        elif name == "status":
            self._log_status(message)
        elif name in ("state", "measurements"):
            self._log_mission(name, message)
        elif name in self.topics:
            self._log_by_kind(name, self.topics[name], message)

    def _log_by_kind(self, name: str, topic: Topic, message: Any) -> None:
        """Any other shown topic, by its ``show`` kind (e.g. the mapping service's pose and
        map next to localisation's)."""
        stamp = float(getattr(message, "stamp", 0.0)) or self.sim_time
        if topic.show == "json":
            self._log(name, msgspec.json.encode(message), stamp)
        elif topic.show == "pose":
            self._log(name, pose_in_frame(stamp, message.frame_id, message.pose.pose), stamp)
        elif topic.show == "poses":
            self._log(name, poses_in_frame(stamp, message.frame_id, message.poses), stamp)
        elif topic.show == "grid":
            self._log(name, occupancy_grid(message), stamp)
        elif topic.show == "point_cloud":
            self._log(name, point_cloud(message), stamp)
        elif topic.show == "laser_scan":
            self._log(name, laser_scan(message), stamp)

    def _log_status(self, status: core.Status) -> None:
        import foxglove

        channel = self._status_channels.get(status.service)
        if channel is None:
            channel = foxglove.Channel(
                f"/{self.keys.robot}/{status.service}/status",
                schema=self._status_schema,
                context=self.context,
            )
            self._status_channels[status.service] = channel
        # Status stamps are sim time too, but 0 before the first clock: use the latest.
        channel.log(msgspec.json.encode(status), log_time=sim_ns(status.stamp or self.sim_time))
        self.counts["status"] = self.counts.get("status", 0) + 1

    def _log_mission(self, name: str, raw: bytes) -> None:
        payload = _json_bytes(raw)
        if payload is None:
            log.warning("undecodable payload on %s dropped", name)
            return
        record = msgspec.json.decode(payload)
        stamp = self.sim_time
        if isinstance(record, dict) and isinstance(record.get("stamp"), int | float):
            stamp = float(record["stamp"]) or self.sim_time
        self._log(name, payload, stamp)
        if name == "measurements" and isinstance(record, dict):
            try:
                marker = measurement_marker(record)
            except (KeyError, TypeError, ValueError):
                marker = None
            if marker is not None:
                self._log("markers", marker, stamp)

    def try_map(self, timeout_s: float = 3.0) -> bool:
        """Query the map once (retried every :data:`MAP_RETRY_S` until it succeeds)."""
        if self.map_recorded:
            return True
        now = time.monotonic()
        if now - self._last_map_try < MAP_RETRY_S:
            return False
        self._last_map_try = now
        try:
            grid = call(
                self.session,
                self.keys.localization_srv_map,
                None,
                core.OccupancyGrid,
                timeout=timeout_s,
            )
        except (ServiceUnavailable, AmberError) as exc:
            log.info("map not available yet: %s", exc)
            return False
        message, stamp = occupancy_grid(grid), grid.stamp or self.sim_time
        self._log("map", message, stamp)
        self._on_map(message, stamp)
        self.map_recorded = True
        return True

    def _on_map(self, message: Any, stamp: float) -> None:
        """Hook: the map was logged (a live view keeps it to re-send to new clients)."""

    def pump(self, wait_s: float = 0.05) -> None:
        """Write every message received so far (waits up to ``wait_s`` for the first)."""
        try:
            item = self.inbox.get(timeout=wait_s)
        except queue.Empty:
            return
        while True:
            try:
                self.handle(*item)
            except Exception:  # one odd message must not end the recording
                log.exception("failed to record %s", item[0])
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        """Undeclare subscribers and log what is queued."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        self.pump(0.0)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Recorder(Bridge):
    """The bridge's channels written to an MCAP file with the foxglove-sdk writer."""

    def __init__(self, session: Any, keys: Keys, out: Path) -> None:
        import foxglove

        self.out = out
        context = foxglove.Context()
        # The writer first, so it sees every channel from its creation on.
        self.writer = foxglove.open_mcap(out, allow_overwrite=True, context=context)
        super().__init__(session, keys, context)

    def close(self) -> None:
        """Log what is queued and finish the MCAP file."""
        super().close()
        self.writer.close()


def main(argv: list[str] | None = None) -> int:
    """``amber record --out FILE.mcap [--duration SIM_S]``."""
    from amber.common.node import setup_logging

    parser = argparse.ArgumentParser(
        prog="amber record", description="Record the robot's bus traffic to an MCAP file."
    )
    parser.add_argument("--out", type=Path, required=True, help="output .mcap file")
    parser.add_argument(
        "--duration", type=float, help="stop after this many sim seconds (default: Ctrl-C)"
    )
    parser.add_argument("--no-map", action="store_true", help="do not query localization/srv/map")
    add_session_args(parser)
    args = parser.parse_args(argv)
    setup_logging("record")
    options = SessionOptions.from_args(args)
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    start: float | None = None
    with open_session(options) as session, Recorder(session, Keys(options.robot), args.out) as rec:
        log.info("recording to %s", args.out)
        while not stop.is_set():
            rec.pump(0.05)
            if not args.no_map:
                rec.try_map()
            if rec.clock_seen.is_set():
                start = rec.sim_time if start is None else start
                if args.duration is not None and rec.sim_time - start >= args.duration:
                    break
        counts = ", ".join(f"{k} {v}" for k, v in sorted(rec.counts.items()))
    log.info("wrote %s: %s", args.out, counts or "nothing received")
    return 0
