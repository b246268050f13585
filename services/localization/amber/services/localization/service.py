"""The localization service's core, independent of the bus: message in, message out.

:class:`LocalizationCore` owns the map and the filter and turns ``LaserScan`` and
``Odometry`` messages into ``PoseWithCovariance``, ``PoseArray`` and set_pose replies. The
node (:mod:`.node`) only moves messages between Zenoh and this class.

Stamps: the published pose carries the scan's stamp. Odometry is paired with a scan by
stamp: the ``odom`` pose at the scan's stamp is interpolated from the buffered odometry
(SE(2) linear interpolation between the two bracketing messages). A scan older than the
buffer or newer than the newest odometry by more than ``max_odom_lag`` waits or is
dropped by the caller.
"""

from __future__ import annotations

import logging
import math
import threading

import msgspec
import numpy as np

from amber.common.geometry import SE2, quaternion_to_yaw
from amber.common.history import StampedHistory, interpolate_se2
from amber.common.messages.core import (
    LaserScan,
    Odometry,
    PoseArray,
    PoseWithCovariance,
    PoseWithCovarianceBody,
    Transform,
    TransformStamped,
)
from amber.common.messages.localization import SetPoseReply, SetPoseRequest
from amber.common.occupancy import OccupancyMap
from amber.common.robot import MOUNTS
from amber.services.localization.amcl import Amcl, AmclConfig, Estimate, ScanData
from amber.services.localization.errors import InvalidPoseError

log = logging.getLogger(__name__)

DEFAULT_INITIAL_STD = (0.25, 0.25, 0.15)
"""Spread used when a set_pose request carries an all-zero covariance (m, m, rad)."""

ODOM_BUFFER = 500
"""Odometry messages kept for stamp pairing (10 s at 50 Hz)."""


def lidar_in_base() -> tuple[float, float, float]:
    """Planar lidar pose (x, y, yaw) in ``base_link`` from :data:`amber.common.robot.MOUNTS`."""
    return (MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)


def odometry_buffer(capacity: int = ODOM_BUFFER) -> StampedHistory[SE2]:
    """Recent ``odom`` poses by stamp for pairing with scans (none before the oldest)."""
    return StampedHistory(interpolate_se2, capacity=capacity)


class CoreOptions(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Service options beyond the filter parameters.

    Attributes:
        max_odom_lag: A scan may be this much newer than the newest odometry (s); the
            newest odometry pose is then used as is.
        particles_published: At most this many particles go into ``PoseArray``.
    """

    max_odom_lag: float = 0.06
    particles_published: int = 1000


class LocalizationCore:
    """Map + filter + message conversion. Methods are thread-safe (one lock)."""

    def __init__(
        self,
        grid: OccupancyMap,
        config: AmclConfig | None = None,
        *,
        options: CoreOptions | None = None,
        sensor_pose: tuple[float, float, float] | None = None,
        seed: int | None = 0,
    ) -> None:
        self.grid = grid
        self.options = options or CoreOptions()
        self.filter = Amcl(grid, config, sensor_pose=sensor_pose or lidar_in_base(), seed=seed)
        self.odometry = odometry_buffer()
        self._lock = threading.Lock()
        self._range_max = 0.0
        self._odom_resets_seen = 0
        self._odom_epoch: int | None = None
        self._odom_restarted = False
        self.reinitialisations = 0
        """Times the filter was re-initialised because the odometry restarted."""
        self.scans_processed = 0
        self.scans_dropped = 0
        self.last_stamp = -1.0
        self.map_to_odom: SE2 | None = None
        """``map`` → ``odom`` at the last processed scan (REP-105), None before one."""

    def on_odometry(self, message: Odometry) -> None:
        """Buffer an ``Odometry`` (pose in ``odom``).

        A new ``epoch`` means the driver (the sim) restarted and its ``odom`` frame with
        it: the old history is dropped (never differenced against the new frame) and the
        next scan re-initialises the filter (:meth:`process_scan`).
        """
        if self._odom_epoch is not None and message.epoch != self._odom_epoch:
            log.warning(
                "odometry epoch %d -> %d: the driver restarted, dropping the old odometry",
                self._odom_epoch,
                message.epoch,
            )
            self.odometry.clear()
            # Set before the new frame's first pose is buffered: a scan that reads that
            # pose sees the flag too.
            self._odom_restarted = True
        self._odom_epoch = message.epoch
        pose = message.pose.pose
        self.odometry.add(
            message.stamp,
            SE2(pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation)),
        )

    def odom_ready(self, stamp: float) -> bool:
        """True when odometry up to ``stamp`` (within the allowed lag) has arrived."""
        return self.odometry.newest_stamp >= stamp - self.options.max_odom_lag

    def process_scan(self, scan: LaserScan) -> PoseWithCovariance | None:
        """Update the filter with ``scan``; returns the pose (stamped with the scan's
        stamp) or None when the scan cannot be used (not initialised, no odometry at its
        stamp)."""
        odom = self.odometry.at(scan.stamp, after=self.options.max_odom_lag)
        with self._lock:
            if not self.filter.initialized or odom is None:
                self.scans_dropped += 1
                return None
            if self._odom_restarted:
                self._odom_restarted = False
                self._reinitialise()
            elif self.odometry.resets != self._odom_resets_seen or scan.stamp < self.last_stamp:
                log.warning(
                    "time went backwards (odometry resets %d, scan %.3f after %.3f): "
                    "restarting odometry increments",
                    self.odometry.resets,
                    scan.stamp,
                    self.last_stamp,
                )
                self._odom_resets_seen = self.odometry.resets
                self.filter.reset_odometry()
            if scan.range_max != self._range_max:
                self.filter.model.set_range_max(scan.range_max)
                self._range_max = scan.range_max
            data = ScanData.from_laser_scan(
                scan.angle_min, scan.angle_increment, scan.ranges, scan.range_min, scan.range_max
            )
            estimate = self.filter.update(odom, data)
            self.scans_processed += 1
            self.last_stamp = scan.stamp
            # T_map_odom = T_map_base(t) · T_odom_base(t)⁻¹ at the scan's stamp
            self.map_to_odom = estimate.pose * odom.inverse()
        return pose_message(estimate, scan.stamp)

    def _reinitialise(self) -> None:
        """After an odometry restart: the particles from the last estimate (the pose the
        node also stores) with the default initial spread, and no odometry increment
        across the restart. Before any estimate the particles are still the initial ones
        (never moved by odometry): only the increment is dropped."""
        last = self.filter.last_estimate
        self.filter.reset_odometry()
        self.reinitialisations += 1
        if last is None:
            return
        pose = last.pose
        log.warning(
            "odometry restarted: re-initialising from the last pose (%.3f, %.3f, %.3f) "
            "with spread %s",
            pose.x,
            pose.y,
            pose.yaw,
            DEFAULT_INITIAL_STD,
        )
        self.filter.set_pose(pose, np.diag(np.square(DEFAULT_INITIAL_STD)))

    def set_pose(self, request: SetPoseRequest) -> SetPoseReply:
        """Handle a set_pose request.

        Raises:
            InvalidPoseError: wrong frame, non-planar orientation, bad covariance, pose
                off the map.
        """
        if request.global_:
            with self._lock:
                self.filter.set_global()
                self.filter.reset_odometry()
                n = len(self.filter.particles)
            return SetPoseReply(
                particles=n, mode="global", detail="global localisation: uniform over free space"
            )
        if request.frame_id not in ("", "map"):
            raise InvalidPoseError(f"pose must be in frame 'map', got {request.frame_id!r}")
        q = request.pose.orientation
        norm = math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2)
        if norm < 1e-6:
            raise InvalidPoseError("orientation quaternion is zero")
        if math.hypot(q.x, q.y) / norm > 1e-3:
            raise InvalidPoseError("orientation must be a rotation about z (roll and pitch 0)")
        pose = SE2(request.pose.position.x, request.pose.position.y, quaternion_to_yaw(q))
        full = np.asarray(request.covariance, dtype=np.float64).reshape(6, 6)
        cov = full[np.ix_([0, 1, 5], [0, 1, 5])]
        if not np.any(cov):
            cov = np.diag(np.square(DEFAULT_INITIAL_STD))
        with self._lock:
            self.filter.set_pose(pose, cov)
            self.filter.reset_odometry()
            n = len(self.filter.particles)
        return SetPoseReply(
            particles=n, mode="pose", detail=f"pose ({pose.x:.3f}, {pose.y:.3f}, {pose.yaw:.3f})"
        )

    def particles_message(self, stamp: float) -> PoseArray:
        """Up to ``particles_published`` particles as a ``PoseArray`` in ``map``."""
        with self._lock:
            particles = self.filter.particles.copy()
        step = max(1, math.ceil(len(particles) / self.options.particles_published))
        poses = [SE2(float(x), float(y), float(t)).to_pose() for x, y, t in particles[::step]]
        return PoseArray(stamp=max(0.0, stamp), frame_id="map", poses=poses)

    @property
    def last_estimate(self) -> Estimate | None:
        """The most recent estimate."""
        return self.filter.last_estimate


def map_to_odom_message(map_to_odom: SE2, stamp: float) -> TransformStamped:
    """``TransformStamped`` ``map`` → ``odom`` (the pose of ``odom`` in ``map``) at ``stamp``."""
    pose = map_to_odom.to_pose()
    return TransformStamped(
        stamp=stamp,
        frame_id="map",
        child_frame_id="odom",
        transform=Transform(translation=pose.position, rotation=pose.orientation),
    )


def pose_message(estimate: Estimate, stamp: float) -> PoseWithCovariance:
    """``PoseWithCovariance`` in ``map`` of ``estimate`` with the scan's ``stamp``."""
    return PoseWithCovariance(
        stamp=stamp,
        frame_id="map",
        pose=PoseWithCovarianceBody(
            pose=estimate.pose.to_pose(), covariance=estimate.covariance6()
        ),
    )
