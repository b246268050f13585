"""The arm planner's persistent collision world: an occupancy octree (OctoMap) in ``odom``.

Depth clouds are integrated into an :class:`octomap.OcTree` (the ``octomap-python``
binding of OctoMap, Hornung et al. 2013): log-odds occupancy per voxel, the space along
each ray to its end point cleared (``insertPointCloud`` casts the rays in C++), clamped
so a cell that was seen occupied can be freed again when later rays pass through it.

Frames: the octree is in ``odom``. A cloud is kept as a **keyframe**: its points in
``base_link`` (after the self-filter and floor/range cuts), the sensor origin in
``base_link``, the base pose in ``odom`` when it was taken and the localisation's
``map_from_odom`` then (its **anchor**), and is inserted at that ``odom`` pose. Planning
needs the cells relative to the base, and the base's ``odom`` pose places them:
:meth:`OccupancyWorld.collision_cells` returns them in ``odom`` with the base's ``odom``
pose. The octree's ``map`` pose is the localisation's current ``map_from_odom``
(:meth:`OccupancyWorld.set_map_from_odom`), applied to ``map``-frame queries
(:meth:`OccupancyWorld.labels`).

Odometry drifts (wheel slip, radius errors: several cm and tens of mrad over a few metres
and turns), so the ``odom`` pose of a keyframe taken before a long drive no longer places
it relative to where the base now is: a station revisited after a tour saw its wall
misplaced by the drift, in front of the true wall (a phantom: every IK goal at the
standoff "in collision") or behind it (the old rays had cleared the true face and one new
cloud cannot re-occupy a voxel at the free clamp: the plan drove the probe into the wall).
The localisation measures that drift (``map_from_odom`` changes by it), so when the
current ``map_from_odom`` differs from a keyframe's anchor by more than
``reanchor_distance_m`` / ``reanchor_angle_rad`` at the keyframe, the keyframe is moved to
the ``odom`` pose its ``map`` pose has now (``map_from_odom⁻¹ ∘ anchor ∘ odom pose``) and
the octree is rebuilt: what was seen stays where it is in ``map``. A correction within the
tolerance only re-anchors the octree for ``map`` queries (no re-insertion). Keyframes taken
before the first ``map_from_odom`` adopt it.

Before, the octree was kept in ``map`` and rebuilt from every keyframe on each correction
above 1 cm / 0.005 rad, each keyframe at ``map_from_odom ∘ odom pose`` with the *current*
``map_from_odom``: a rigid motion of the same octree, i.e. the same labels as this
(up to where the voxel grid falls), paid with a re-insertion of every keyframe that planning
waited for (docs/BENCHMARKS.md); and between two rebuilds the cells lagged the base by up
to the threshold.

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
            base pose of the same sensor's last keyframe starts a new keyframe (else it
            replaces that one, if the scene changed).
        max_keyframes: Keyframes kept (the bound on memory).
        drop_batch: Keyframes dropped (beyond ``max_keyframes``) before the octree is
            rebuilt without them. A rebuild re-inserts every keyframe (0.2–0.6 s each on the
            2 shared cores), and planning waits for it: rebuilding on every drop made each
            new view cost ``max_keyframes`` insertions once the bound was reached. Until the
            rebuild, the octree still holds what the dropped keyframes saw.
        unknown_is_occupied: Never-observed space within ``region_radius`` of the shoulder
            counts as occupied for planning.
        region_radius: Radius of the planning region around the arm's shoulder, m (UR5
            reach 0.85 m + the detector + a margin).
        region_top: Planning region's upper bound above the floor, m.
        floor_margin: Cells whose centre is lower than this are the floor's, m (the floor is
            its own half-space in the collision model).
        change_range_m: A cloud from the same view as the last keyframe is integrated only
            if, within this distance of the sensor, it hits a voxel that is not next to one
            the keyframe hit, or misses one the keyframe hit (the scene changed); farther
            points are not compared (their depth noise exceeds a voxel), m.
        change_min_voxels: Voxels that must differ (as above) for a same-view cloud to count
            as a change.
        same_view_period_s: A same-view cloud is integrated anyway when the sensor's
            keyframe is this old (changes beyond ``change_range_m`` reach the octree), s.
        reanchor_distance_m, reanchor_angle_rad: A keyframe whose anchor (the
            ``map_from_odom`` when it was taken) and the current ``map_from_odom`` place its
            base pose farther apart than this (the odometry drifted since) is moved to its
            ``map`` pose in the current ``odom`` and the octree rebuilt, m, rad.

    A same-view cloud of an unchanged scene is skipped only once that view has been
    integrated :attr:`OccupancyWorld.settle_clouds` times (so an object that left is
    cleared, one that arrived is occupied, as with every cloud integrated).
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
    unknown_is_occupied: bool = True
    region_radius: float = 1.15
    region_top: float = 2.4
    floor_margin: float = 0.04
    change_range_m: float = 2.0
    change_min_voxels: int = 4
    same_view_period_s: float = 10.0
    reanchor_distance_m: float = 0.01
    reanchor_angle_rad: float = 0.005


@dataclass
class Keyframe:
    """One integrated cloud: points and sensor origin in ``base_link``, base pose in ``odom``."""

    points_base: FloatArray
    origin_base: FloatArray
    odom_pose: SE2
    stamp: float
    integrations: int = 1
    """Clouds of this view integrated since the scene last changed (this one included)."""
    anchor: SE2 | None = None
    """The ``map_from_odom`` that placed ``odom_pose`` in ``map`` (None: not localised yet)."""


@dataclass
class OccupancyStats:
    """Counters of the world (what a status page or a test reads)."""

    keyframes: int = 0
    clouds: int = 0
    rebuilds: int = 0
    dropped_keyframes: int = 0
    octree_nodes: int = 0
    unchanged_clouds: int = 0
    relabels: int = 0
    reanchored_keyframes: int = 0
    last_cells_occupied: int = 0
    last_cells_unknown: int = 0
    last_cells_free: int = 0


@dataclass
class CollisionCells:
    """Voxel centres to avoid, in ``odom`` (on the octree's grid), and where the base
    stands (its ``odom`` pose)."""

    centres_odom: FloatArray
    base_in_odom: SE2
    occupied: int
    unknown: int
    resolution: float
    stamp_version: int = field(default=0)


def _angle(a: float) -> float:
    return abs(math.remainder(a, 2.0 * math.pi))


_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.int64
)


def _codes(keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """One int64 per integer voxel key (each axis within ±2²⁰ voxels)."""
    k = keys + _KEY_OFFSET
    return np.asarray((k[:, 0] << (2 * _KEY_BITS)) | (k[:, 1] << _KEY_BITS) | k[:, 2])


def _voxel_codes(points: FloatArray, resolution: float) -> NDArray[np.int64]:
    """Codes of the voxels (``resolution`` grid) the points fall in, unique."""
    return np.unique(_codes(np.floor(points / resolution).astype(np.int64)))


def _not_next_to(codes: NDArray[np.int64], other: NDArray[np.int64]) -> int:
    """How many of ``codes`` (unique) are neither in ``other`` (unique) nor next to one of
    its voxels (26-neighbourhood)."""
    alone = np.setdiff1d(codes, other, assume_unique=True)
    if not len(alone):
        return 0
    near = np.isin(_neighbours(alone), other).reshape(len(alone), -1).any(axis=1)
    return int(np.count_nonzero(~near))


def _keys(codes: NDArray[np.int64]) -> NDArray[np.int64]:
    """The integer voxel keys (N, 3) of ``codes``."""
    mask = (1 << _KEY_BITS) - 1
    return np.stack(
        [
            (codes >> (2 * _KEY_BITS)) - _KEY_OFFSET,
            ((codes >> _KEY_BITS) & mask) - _KEY_OFFSET,
            (codes & mask) - _KEY_OFFSET,
        ],
        axis=1,
    )


def _neighbours(codes: NDArray[np.int64]) -> NDArray[np.int64]:
    """The 27 codes of each voxel's 3×3×3 block, (N·27,) in voxel order."""
    return _codes((_keys(codes)[:, None, :] + _NEIGHBOURS[None, :, :]).reshape(-1, 3))


class OccupancyWorld:
    """Persistent occupancy octree in ``odom`` fed with depth clouds (module docstring)."""

    def __init__(self, config: OccupancyConfig | None = None) -> None:
        self.config = config or OccupancyConfig()
        self.keyframes: list[Keyframe] = []
        self.map_from_odom = SE2(0.0, 0.0, 0.0)
        self._anchored = False  # whether map_from_odom came from the localisation
        self.stats = OccupancyStats()
        self.version = 0
        self.obstacle_version = 0
        """Bumped by every change that may add an obstacle (a cloud, a rebuild, a clear), not
        by :meth:`mark_unknown_free`: a plan checked at one obstacle version stays
        collision-free at any later :attr:`version` of the same obstacle version."""
        self.tree = self._new_tree()
        self._dropped_since_rebuild = 0
        # Labels of the last planning region (its centre's voxel key, cells, labels, the
        # octree version they reflect): the region is relabelled only when either changes.
        self._region: tuple[tuple[int, ...], FloatArray, NDArray[np.int32], int] | None = None

    def _new_tree(self) -> octomap.OcTree:
        c = self.config
        tree = octomap.OcTree(c.resolution)
        tree.setProbHit(c.prob_hit)
        tree.setProbMiss(c.prob_miss)
        tree.setClampingThresMin(c.clamp_min)
        tree.setClampingThresMax(c.clamp_max)
        return tree

    # -- inputs -----------------------------------------------------------------------

    def set_map_from_odom(self, map_from_odom: SE2, base_odom: SE2 | None = None) -> None:
        """The localisation's ``map → odom``: where ``map``-frame queries find the octree.

        Each keyframe's content would move by ``D = map_from_odom⁻¹ ∘ anchor`` (a motion of
        ``odom``) if it were placed by the current correction. Where ``D`` moves the content
        by at most ``reanchor_distance_m`` / ``reanchor_angle_rad`` nothing is re-inserted,
        so the octree version, and with it the planning region's cached labels, stays. A
        keyframe beyond it (the odometry drifted since it was taken) is moved to where its
        ``map`` pose now lies in ``odom``, and the octree is rebuilt (module docstring).

        Args:
            map_from_odom: The localisation's current correction.
            base_odom: The base's current ``odom`` pose: the displacement is measured there,
                where planning reads the octree (a yaw jitter of the localisation turns
                ``map → odom`` about the robot, which moves a keyframe taken 7 m away by
                a centimetre at its own pose but not at all where the arm plans). None:
                measured at each keyframe's own base pose.
        """
        c = self.config
        self.map_from_odom = map_from_odom
        first = not self._anchored
        self._anchored = True
        moved = 0
        inverse = map_from_odom.inverse()
        for keyframe in self.keyframes:
            if first or keyframe.anchor is None:
                keyframe.anchor = map_from_odom  # taken before any localisation: adopt
                continue
            motion = inverse * keyframe.anchor
            at = keyframe.odom_pose if base_odom is None else base_odom
            here = np.array([[at.x, at.y]])
            displacement = float(np.linalg.norm(motion.apply(here)[0] - here[0]))
            if displacement > c.reanchor_distance_m or _angle(motion.yaw) > c.reanchor_angle_rad:
                keyframe.odom_pose = motion * keyframe.odom_pose
                keyframe.anchor = map_from_odom
                moved += 1
        if moved:
            self.stats.reanchored_keyframes += moved
            self._rebuild()

    def add_cloud(
        self, points_base: FloatArray, origin_base: FloatArray, odom_pose: SE2, stamp: float
    ) -> None:
        """Integrate a filtered cloud ((N, 3) in ``base_link``) seen from ``origin_base``."""
        c = self.config
        points = np.ascontiguousarray(points_base, dtype=np.float64).reshape(-1, 3)
        keyframe = Keyframe(
            points,
            np.asarray(origin_base, dtype=np.float64),
            odom_pose,
            stamp,
            anchor=self.map_from_odom if self._anchored else None,
        )
        self.stats.clouds += 1
        # The newest keyframe of the same sensor (several cameras take turns).
        index = next(
            (
                i
                for i in range(len(self.keyframes) - 1, -1, -1)
                if np.allclose(self.keyframes[i].origin_base, keyframe.origin_base)
            ),
            None,
        )
        last = None if index is None else self.keyframes[index]
        same_view = (
            last is not None
            and math.hypot(odom_pose.x - last.odom_pose.x, odom_pose.y - last.odom_pose.y)
            < c.keyframe_distance_m
            and _angle(odom_pose.yaw - last.odom_pose.yaw) < c.keyframe_angle_rad
        )
        if same_view:
            assert last is not None and index is not None
            if not self._changed(last, keyframe):
                if (
                    last.integrations >= self.settle_clouds
                    and stamp - last.stamp < c.same_view_period_s
                ):
                    # The same view of the same scene (up to depth noise), integrated often
                    # enough for every voxel's state to follow it: one more would change no
                    # label, and relabelling the region is what planning waits for.
                    self.stats.unchanged_clouds += 1
                    return
                keyframe.integrations = last.integrations + 1
            # Same sensor, same place: the new cloud updates the octree (a moved object is
            # cleared) and replaces the keyframe used for a rebuild.
            self.keyframes[index] = keyframe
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
        self.obstacle_version += 1
        self.stats.keyframes = len(self.keyframes)
        self.stats.octree_nodes = int(self.tree.size())

    @property
    def settle_clouds(self) -> int:
        """Integrations of one view after which every voxel it sees has its state: enough
        misses to free a voxel at ``clamp_max`` and hits to occupy one at ``clamp_min``."""
        c = self.config

        def logit(p: float) -> float:
            return math.log(p / (1.0 - p))

        frees = math.ceil(logit(c.clamp_max) / -logit(c.prob_miss))
        occupies = math.ceil(-logit(c.clamp_min) / logit(c.prob_hit))
        return max(1, frees, occupies)

    def _changed(self, last: Keyframe, new: Keyframe) -> bool:
        """Whether ``new`` (same view as ``last``) sees a different scene: within
        ``change_range_m`` of the sensor, a voxel hit by one cloud and not next to a voxel
        hit by the other (depth noise moves a point by less than a voxel there)."""
        c = self.config

        def near(points: FloatArray, origin: FloatArray) -> FloatArray:
            return points[np.linalg.norm(points - origin, axis=1) <= c.change_range_m]

        a = _voxel_codes(near(last.points_base, last.origin_base), c.resolution)
        b = _voxel_codes(near(new.points_base, new.origin_base), c.resolution)
        return _not_next_to(b, a) + _not_next_to(a, b) >= c.change_min_voxels

    def mark_unknown_free(self, points_odom: FloatArray) -> int:
        """Mark the never-observed voxels holding ``points_odom`` (``odom``, m) free; returns
        how many. Voxels already observed (free or occupied) keep their state: only what the
        sensors never saw is taken from the arm's own body."""
        if not len(points_odom):
            return 0
        res = self.config.resolution
        centres = (_keys(_voxel_codes(np.asarray(points_odom), res)) + 0.5) * res
        unknown = centres[self.labels_odom(np.ascontiguousarray(centres)) == -1]
        if not len(unknown):
            return 0
        # One miss makes an unknown voxel free (log-odds 0 → logit(prob_miss) < 0).
        self.tree.updateNodes(np.ascontiguousarray(unknown), False)
        self.version += 1
        region = self._region
        if region is not None and region[3] == self.version - 1:
            centre, cells, labels, _ = region
            cleared = _voxel_codes(unknown, res)
            hit = np.isin(_codes(np.floor(cells / res).astype(np.int64)), cleared)
            labels = labels.copy()
            labels[hit] = 0
            self._region = (centre, cells, labels, self.version)
        return len(unknown)

    def clear(self) -> None:
        """Forget everything (e.g. the odom frame restarted: the next ``map_from_odom`` is
        the new frame's, and the keyframes taken before it adopt it)."""
        self.keyframes.clear()
        self._anchored = False
        self.tree = self._new_tree()
        self._dropped_since_rebuild = 0
        self.version += 1
        self.obstacle_version += 1
        self.stats.keyframes = 0
        self.stats.octree_nodes = 0

    # -- octree -----------------------------------------------------------------------

    def _insert(self, keyframe: Keyframe, *, lazy: bool = False) -> None:
        """Insert a keyframe's rays; ``lazy``: leave the inner nodes stale (the caller
        calls ``updateInnerOccupancy`` once after a batch, OctoMap's ``lazy_eval``)."""
        transform = se2_to_matrix3d(keyframe.odom_pose)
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
        self.stats.rebuilds += 1
        self.stats.keyframes = len(self.keyframes)
        self.stats.octree_nodes = int(self.tree.size())
        self.version += 1
        self.obstacle_version += 1

    # -- queries ----------------------------------------------------------------------

    def base_in_map(self, odom_pose: SE2) -> SE2:
        """The base's ``map`` pose for its ``odom`` pose (current ``map_from_odom``)."""
        return self.map_from_odom * odom_pose

    def region_cells(self, centre_odom: FloatArray) -> FloatArray:
        """Centres of the octree's cells within ``region_radius`` (plus half a voxel diagonal)
        of the centre of ``centre_odom``'s voxel (``odom``, m), between ``floor_margin`` and
        ``region_top``, on the octree's key grid."""
        c = self.config
        res = c.resolution
        # The sphere is centred on the centre's voxel (so a region is the same for every
        # centre in one voxel, and its labels can be cached), grown by the snap.
        centre = (np.floor(np.asarray(centre_odom) / res) + 0.5) * res
        r = c.region_radius + 0.5 * math.sqrt(3.0) * res
        low = np.floor((centre - r) / res)
        high = np.floor((centre + r) / res)
        low[2] = max(low[2], math.floor(c.floor_margin / res))
        high[2] = min(high[2], math.floor(c.region_top / res))
        axes = [(np.arange(low[i], high[i] + 1) + 0.5) * res for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        keep = np.sum((grid - centre) ** 2, axis=1) <= r * r
        keep &= grid[:, 2] >= c.floor_margin
        return np.ascontiguousarray(grid[keep])

    def _region_labels(self, centre_odom: FloatArray) -> tuple[FloatArray, NDArray[np.int32]]:
        """The planning region's cells around ``centre_odom`` and their labels (cached until
        the octree or the region's centre voxel changes)."""
        key = tuple(int(k) for k in np.floor(centre_odom / self.config.resolution))
        region = self._region
        if region is not None and region[0] == key and region[3] == self.version:
            return region[1], region[2]
        cells = self.region_cells(centre_odom)
        labels = self.labels_odom(cells)
        self.stats.relabels += 1
        self._region = (key, cells, labels, self.version)
        return cells, labels

    def labels(self, points_map: FloatArray) -> NDArray[np.int32]:
        """Per point (``map``, m, (N, 3)): 1 occupied, 0 free, −1 never observed, with the
        octree where the current ``map_from_odom`` puts it."""
        points = np.asarray(points_map, dtype=np.float64).reshape(-1, 3)
        if not len(points):
            return np.zeros(0, dtype=np.int32)
        # odom = (map → odom)⁻¹ · map, a rotation about z and a translation in the plane.
        transform = se2_to_matrix3d(self.map_from_odom)
        return self.labels_odom((points - transform[:3, 3]) @ transform[:3, :3])

    def labels_odom(self, points_odom: FloatArray) -> NDArray[np.int32]:
        """Per point (``odom``, m, (N, 3)): 1 occupied, 0 free, −1 never observed."""
        if not len(points_odom):
            return np.zeros(0, dtype=np.int32)
        return np.asarray(
            self.tree.getLabels(np.ascontiguousarray(points_odom, dtype=np.float64)),
            dtype=np.int32,
        )

    def collision_cells(
        self, odom_pose: SE2, centre_base: FloatArray, on_robot_base: object
    ) -> CollisionCells:
        """The cells to avoid around ``centre_base`` (``base_link``, the shoulder) with the base
        at ``odom_pose``: occupied ones, and unknown ones if ``unknown_is_occupied``, minus
        the cells ``on_robot_base`` (a callable: (N, 3) ``base_link`` points → bool mask)
        says are the robot. In ``odom``: independent of ``map_from_odom``."""
        transform = se2_to_matrix3d(odom_pose)
        centre_odom = transform[:3, :3] @ centre_base + transform[:3, 3]
        cells, labels = self._region_labels(centre_odom)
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
            centres_odom=chosen,
            base_in_odom=odom_pose,
            occupied=occupied,
            unknown=len(chosen) - occupied,
            resolution=self.config.resolution,
            stamp_version=self.version,
        )
