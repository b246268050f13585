"""The arm planner's persistent collision world: a map-frame occupancy octree (OctoMap).

Depth clouds are integrated into an :class:`octomap.OcTree` (the ``octomap-python``
binding of OctoMap, Hornung et al. 2013): log-odds occupancy per voxel, the space along
each ray to its end point cleared (``insertPointCloud`` casts the rays in C++), clamped
so a cell that was seen occupied can be freed again when later rays pass through it.

Frames: the octree is in ``map``. A cloud is kept as a **keyframe**: its points in
``base_link`` (after the self-filter and floor/range cuts), the sensor origin in
``base_link`` and the base pose in ``odom`` when it was taken. Its ``map`` pose is
``map_from_odom ∘ odom pose``, with ``map_from_odom`` from the localisation
(:meth:`OccupancyWorld.set_map_from_odom`). When the localisation corrects the pose
(``map_from_odom`` moves by more than ``reanchor_m`` / ``reanchor_rad``), the octree is
rebuilt from the keyframes at their corrected poses: **re-anchored**, so walls seen
before the correction stay where the robot now believes them.

Bounded: at most ``max_keyframes`` keyframes (a new one replaces the last when the base
has not moved ``keyframe_distance_m`` / ``keyframe_angle_rad`` since it); the oldest is
dropped beyond that, and the octree is rebuilt from what is left.

Unknown space: :meth:`OccupancyWorld.collision_cells` returns the voxels a planner must
avoid inside a sphere around the arm's shoulder (its reach): the occupied ones and, with
``unknown_is_occupied``, the never-observed ones, minus the robot itself (the self-filter)
and the floor (a half-space of its own in the collision model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import msgspec
import numpy as np
import octomap
from numpy.typing import NDArray

from amber.common.geometry import SE2, se2_to_matrix3d

FloatArray = NDArray[np.float64]


class OccupancyConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tunables of the occupancy octree (m, rad, probabilities).

    Attributes:
        resolution: Leaf size, m.
        prob_hit, prob_miss: Sensor model: P(occupied | hit), P(occupied | ray passed),
            OctoMap's defaults.
        clamp_min, clamp_max: Occupancy clamping (OctoMap's defaults): a cell never gets
            more certain than this, so it can change its mind within a few observations.
        max_range: Rays are inserted up to this length, m.
        keyframe_distance_m, keyframe_angle_rad: A cloud taken farther than this from the
            last keyframe's base pose starts a new keyframe (else it replaces the last).
        max_keyframes: Keyframes kept (the bound on memory).
        drop_batch: Keyframes dropped (beyond ``max_keyframes``) before the octree is
            rebuilt without them. A rebuild re-inserts every keyframe (0.2–0.6 s each on the
            2 shared cores), and planning waits for it: rebuilding on every drop made each
            new view cost ``max_keyframes`` insertions once the bound was reached. Until the
            rebuild, the octree still holds what the dropped keyframes saw.
        reanchor_m, reanchor_rad: A localisation correction of ``map_from_odom`` larger
            than this rebuilds the octree at the corrected poses.
        unknown_is_occupied: Never-observed space within ``region_radius`` of the shoulder
            counts as occupied for planning.
        region_radius: Radius of the planning region around the arm's shoulder, m (UR5
            reach 0.85 m + the detector + a margin).
        region_top: Planning region's upper bound above the floor, m.
        floor_margin: Cells whose centre is lower than this are the floor's, m (the floor is
            its own half-space in the collision model).
    """

    resolution: float = 0.04
    prob_hit: float = 0.7
    prob_miss: float = 0.4
    clamp_min: float = 0.12
    clamp_max: float = 0.97
    max_range: float = 4.0
    keyframe_distance_m: float = 0.10
    keyframe_angle_rad: float = 0.10
    max_keyframes: int = 48
    drop_batch: int = 12
    reanchor_m: float = 0.01
    reanchor_rad: float = 0.005
    unknown_is_occupied: bool = True
    region_radius: float = 1.15
    region_top: float = 2.4
    floor_margin: float = 0.04


@dataclass
class Keyframe:
    """One integrated cloud: points and sensor origin in ``base_link``, base pose in ``odom``."""

    points_base: FloatArray
    origin_base: FloatArray
    odom_pose: SE2
    stamp: float


@dataclass
class OccupancyStats:
    """Counters of the world (what a status page or a test reads)."""

    keyframes: int = 0
    clouds: int = 0
    rebuilds: int = 0
    reanchors: int = 0
    dropped_keyframes: int = 0
    octree_nodes: int = 0
    last_cells_occupied: int = 0
    last_cells_unknown: int = 0
    last_cells_free: int = 0


@dataclass
class CollisionCells:
    """Voxel centres to avoid, in ``map``, and where the base stands (``map`` pose)."""

    centres_map: FloatArray
    base_in_map: SE2
    occupied: int
    unknown: int
    resolution: float
    stamp_version: int = field(default=0)


def _angle(a: float) -> float:
    return abs(math.remainder(a, 2.0 * math.pi))


class OccupancyWorld:
    """Persistent map-frame occupancy octree fed with depth clouds (module docstring)."""

    def __init__(self, config: OccupancyConfig | None = None) -> None:
        self.config = config or OccupancyConfig()
        self.keyframes: list[Keyframe] = []
        self.map_from_odom = SE2(0.0, 0.0, 0.0)
        self._built_with = SE2(0.0, 0.0, 0.0)
        self.stats = OccupancyStats()
        self.version = 0
        self.tree = self._new_tree()
        self._dropped_since_rebuild = 0

    def _new_tree(self) -> octomap.OcTree:
        c = self.config
        tree = octomap.OcTree(c.resolution)
        tree.setProbHit(c.prob_hit)
        tree.setProbMiss(c.prob_miss)
        tree.setClampingThresMin(c.clamp_min)
        tree.setClampingThresMax(c.clamp_max)
        return tree

    # -- inputs -----------------------------------------------------------------------

    def set_map_from_odom(self, map_from_odom: SE2) -> bool:
        """The localisation's ``map → odom``; re-anchors (rebuilds) on a correction. True if so."""
        self.map_from_odom = map_from_odom
        built = self._built_with
        moved = math.hypot(map_from_odom.x - built.x, map_from_odom.y - built.y)
        if moved > self.config.reanchor_m or _angle(map_from_odom.yaw - built.yaw) > (
            self.config.reanchor_rad
        ):
            if self.keyframes:
                self.stats.reanchors += 1
                self._rebuild()
            else:
                self._built_with = map_from_odom
            return True
        return False

    def add_cloud(
        self, points_base: FloatArray, origin_base: FloatArray, odom_pose: SE2, stamp: float
    ) -> None:
        """Integrate a filtered cloud ((N, 3) in ``base_link``) seen from ``origin_base``."""
        c = self.config
        points = np.ascontiguousarray(points_base, dtype=np.float64).reshape(-1, 3)
        keyframe = Keyframe(points, np.asarray(origin_base, dtype=np.float64), odom_pose, stamp)
        self.stats.clouds += 1
        last = self.keyframes[-1] if self.keyframes else None
        same_view = (
            last is not None
            and np.allclose(last.origin_base, keyframe.origin_base)
            and math.hypot(odom_pose.x - last.odom_pose.x, odom_pose.y - last.odom_pose.y)
            < c.keyframe_distance_m
            and _angle(odom_pose.yaw - last.odom_pose.yaw) < c.keyframe_angle_rad
        )
        if same_view:
            # Same sensor, same place: the new cloud updates the octree (a moved object
            # is cleared) and replaces the keyframe used for a rebuild.
            self.keyframes[-1] = keyframe
        else:
            self.keyframes.append(keyframe)
        if len(self.keyframes) > c.max_keyframes:
            self.keyframes.pop(0)
            self.stats.dropped_keyframes += 1
            self._dropped_since_rebuild += 1
            if self._dropped_since_rebuild >= max(1, c.drop_batch):
                self._rebuild()
                return
        self._insert(keyframe)
        self.version += 1
        self.stats.keyframes = len(self.keyframes)
        self.stats.octree_nodes = int(self.tree.size())

    def clear(self) -> None:
        """Forget everything."""
        self.keyframes.clear()
        self.tree = self._new_tree()
        self.version += 1
        self.stats.keyframes = 0

    # -- octree -----------------------------------------------------------------------

    def _insert(self, keyframe: Keyframe, *, lazy: bool = False) -> None:
        """Insert a keyframe's rays; ``lazy``: leave the inner nodes stale (the caller
        calls ``updateInnerOccupancy`` once after a batch, OctoMap's ``lazy_eval``)."""
        pose = self.map_from_odom * keyframe.odom_pose
        transform = se2_to_matrix3d(pose)
        origin = transform[:3, :3] @ keyframe.origin_base + transform[:3, 3]
        if len(keyframe.points_base):
            points = keyframe.points_base @ transform[:3, :3].T + transform[:3, 3]
            self.tree.insertPointCloud(
                np.ascontiguousarray(points),
                origin,
                maxrange=self.config.max_range,
                lazy_eval=lazy,
            )

    def _rebuild(self) -> None:
        self.tree = self._new_tree()
        # Lazy insertion with one inner-node update at the end: the leaves (what labels
        # read) are the same, in about a third of the time.
        for keyframe in self.keyframes:
            self._insert(keyframe, lazy=True)
        self.tree.updateInnerOccupancy()
        self._dropped_since_rebuild = 0
        self._built_with = self.map_from_odom
        self.stats.rebuilds += 1
        self.stats.keyframes = len(self.keyframes)
        self.stats.octree_nodes = int(self.tree.size())
        self.version += 1

    # -- queries ----------------------------------------------------------------------

    def base_in_map(self, odom_pose: SE2) -> SE2:
        """The base's ``map`` pose for its ``odom`` pose (current ``map_from_odom``)."""
        return self.map_from_odom * odom_pose

    def region_cells(self, centre_map: FloatArray) -> FloatArray:
        """Centres of the octree's cells within ``region_radius`` of ``centre_map`` (map, m),
        between ``floor_margin`` and ``region_top``, on the octree's key grid."""
        c = self.config
        res = c.resolution
        r = c.region_radius
        low = np.floor((centre_map - r) / res)
        high = np.floor((centre_map + r) / res)
        low[2] = max(low[2], math.floor(c.floor_margin / res))
        high[2] = min(high[2], math.floor(c.region_top / res))
        axes = [(np.arange(low[i], high[i] + 1) + 0.5) * res for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        keep = np.sum((grid - centre_map) ** 2, axis=1) <= r * r
        keep &= grid[:, 2] >= c.floor_margin
        return np.ascontiguousarray(grid[keep])

    def labels(self, points_map: FloatArray) -> NDArray[np.int32]:
        """Per point: 1 occupied, 0 free, −1 never observed."""
        if not len(points_map):
            return np.zeros(0, dtype=np.int32)
        return np.asarray(
            self.tree.getLabels(np.ascontiguousarray(points_map, dtype=np.float64)),
            dtype=np.int32,
        )

    def collision_cells(
        self, odom_pose: SE2, centre_base: FloatArray, on_robot_base: object
    ) -> CollisionCells:
        """The cells to avoid around ``centre_base`` (``base_link``, the shoulder) with the base
        at ``odom_pose``: occupied ones, and unknown ones if ``unknown_is_occupied``, minus
        the cells ``on_robot_base`` (a callable: (N, 3) ``base_link`` points → bool mask)
        says are the robot."""
        base = self.base_in_map(odom_pose)
        transform = se2_to_matrix3d(base)
        centre_map = transform[:3, :3] @ centre_base + transform[:3, 3]
        cells = self.region_cells(centre_map)
        labels = self.labels(cells)
        avoid = labels == 1
        unknown = labels == -1
        if self.config.unknown_is_occupied:
            avoid |= unknown
        candidates = cells[avoid]
        in_base = (candidates - transform[:3, 3]) @ transform[:3, :3]
        robot = on_robot_base(in_base)  # type: ignore[operator]
        chosen = candidates[~robot]
        occupied = int(np.count_nonzero(labels[avoid][~robot] == 1))
        stats = self.stats
        stats.last_cells_occupied = occupied
        stats.last_cells_unknown = len(chosen) - occupied
        stats.last_cells_free = int(np.count_nonzero(labels == 0))
        return CollisionCells(
            centres_map=chosen,
            base_in_map=base,
            occupied=occupied,
            unknown=len(chosen) - occupied,
            resolution=self.config.resolution,
            stamp_version=self.version,
        )
