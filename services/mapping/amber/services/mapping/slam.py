"""Online 2D lidar SLAM: scan-to-submap tracking, keyframe pose graph, loop closures,
occupancy grid from the optimised poses. No bus: feed it scans with the odometry pose
at their stamps (:meth:`Slam.process`).

Per scan:

1. **Prediction** from wheel odometry: the last tracked pose moved by the odometry
   increment since the last scan (after the odometry restarted, :meth:`Slam.restart_odometry`,
   the last tracked pose itself, searched over the keyframe window).
2. **Front end**: the scan is matched against the *local submap*, the points of the
   latest ``local_map_keyframes`` keyframes at their current estimates (Karto's running
   buffer, Cartographer's active submap). Every scan is refined (point-to-line) from the
   prediction with the odometry as a Gaussian prior; a scan that has moved
   ``keyframe_distance_m`` / ``keyframe_angle_rad`` from the last keyframe is first
   searched correlatively over a window around the prediction, then refined, and
   becomes a keyframe: a node of the pose graph with a factor to the keyframe it was
   tracked from.
3. **Mapped places add no nodes**: a keyframe-due scan whose matched pose lies within
   ``cover_distance_m`` / ``cover_angle_rad`` of an existing keyframe re-anchors the
   tracker on that keyframe instead (its submap becomes the keyframes nearest to it),
   so the graph grows with the area and the views seen, not with the path driven
   (slam_toolbox bounds its graph in its lifelong mode by removing nodes again; here
   they are never added). A fresh chain that reaches mapped space still adds that one
   node and searches loops from it at once: that closure is what corrects the chain's
   drift. Once anchored, the pose is tracked against the map; the next new node (new
   ground) gets its factor to the anchor.
4. **Loop closure**: a new keyframe is matched against older submaps (keyframes at
   least ``min_separation_keyframes`` older, within ``search_radius_m``, each with its
   ``submap_keyframes`` neighbours) over a wider window; an accepted match becomes a
   robust factor and iSAM2 re-solves the graph.
5. **Grid**: keyframe scans are integrated as they come; when the optimisation moves any
   keyframe by more than ``rebuild_shift_m`` the grid is rebuilt from every keyframe at
   its optimised pose (lazily, on the next :meth:`Slam.occupancy_map`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from amber.common.geometry import SE2
from amber.common.occupancy import OccupancyMap
from amber.common.robot import BASE, MOUNTS
from amber.services.mapping.config import MappingConfig
from amber.services.mapping.grid import LogOddsGrid
from amber.services.mapping.matcher import (
    MatchResult,
    Reference,
    scan_points,
    subsample,
    voxel_filter,
)
from amber.services.mapping.posegraph import PoseGraph, local_covariance

FloatArray = NDArray[np.float64]

MAX_MATCH_VARIANCE = 1.0
"""Cap on any eigenvalue of a match factor's covariance, m² / rad²."""
REBUILD_SHIFT_M = 0.005
"""A graph update that moves any keyframe by more than this rebuilds the grid, m."""


def lidar_mount() -> SE2:
    """Pose of the lidar in ``base_link`` (planar part of the mount)."""
    return SE2(MOUNTS.lidar_xyz[0], MOUNTS.lidar_xyz[1], MOUNTS.lidar_yaw)


@dataclass(frozen=True)
class Scan:
    """One lidar scan, as the SLAM needs it.

    Attributes:
        stamp: Sim time, s.
        ranges: Ranges, m (+inf: no return).
        angle_min, angle_increment: Beam angles in the lidar frame, rad.
        range_min, range_max: Valid range, m.
    """

    stamp: float
    ranges: FloatArray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float


@dataclass
class Keyframe:
    """A graph node: its scan (end points in the lidar frame and, thinned, in
    ``base_link``), the odometry pose it was taken at and the distance the wheels had
    travelled by then (``odometer``, m)."""

    index: int
    stamp: float
    odom: SE2
    lidar_points: FloatArray
    base_points: FloatArray
    odometer: float = 0.0


@dataclass(frozen=True)
class Update:
    """What one :meth:`Slam.process` call produced.

    Attributes:
        pose: ``base_link`` in ``map`` at the scan's stamp.
        covariance: 3×3 covariance of (x, y, yaw) in ``map`` axes, m² / rad².
        keyframe: A keyframe was added.
        loop_closed: A loop closure was accepted.
        matched: The scan match passed its checks (else the pose is odometry only).
        elapsed_ms: Wall time of the update, ms.
    """

    pose: SE2
    covariance: FloatArray
    keyframe: bool
    loop_closed: bool
    matched: bool
    elapsed_ms: float


@dataclass
class SlamStats:
    """Counters for status and benchmarks."""

    scans: int = 0
    keyframes: int = 0
    loop_closures: int = 0
    failed_matches: int = 0
    rebuilds: int = 0
    covered: int = 0
    """Keyframe-due scans that found their place mapped and re-anchored (no node)."""
    update_ms: list[float] = field(default_factory=list)


class Slam:
    """The SLAM core (see module docstring).

    Args:
        start: The operator's start pose of ``base_link`` in ``map`` (defines ``map``).
        config: All tunables.
    """

    def __init__(self, start: SE2, config: MappingConfig | None = None) -> None:
        self.config = config or MappingConfig()
        self.start = start
        self.lidar = lidar_mount()
        self.graph: PoseGraph | None = None
        self.keyframes: list[Keyframe] = []
        self.grid = LogOddsGrid(start, self.config.grid)
        self.stats = SlamStats()
        self._pose = start
        self._odom: SE2 | None = None
        self._cov = np.diag([1e-4, 1e-4, 1e-4])
        self._local: Reference | None = None
        self._local_ids: list[int] = []
        """Keyframes of the local submap, the one to drop first first."""
        self._ref: Keyframe | None = None
        """The keyframe the tracked pose is relative to: the newest node, or the mapped
        keyframe the tracker re-anchored on."""
        self._anchored = False
        """The tracker is re-anchored on mapped space (no node added since)."""
        self._odometer = 0.0
        self._kf_offset = SE2()
        """Tracked pose relative to ``_ref`` (kept through graph updates)."""
        self._grid_dirty = False
        self._integrated = 0
        self._odom_restarted = False

    # ------------------------------------------------------------------ API
    @property
    def pose(self) -> SE2:
        """The latest tracked pose of ``base_link`` in ``map``."""
        return self._pose

    def restart_odometry(self) -> None:
        """The odometry's ``odom`` frame restarted (its driver restarted: a new
        ``Odometry.epoch``): the next pose given to :meth:`process` is in the new frame
        and must not be differenced against the old one.

        The front end re-anchors there: that scan is predicted at the last tracked pose
        (a restarted driver finds the robot where it stood) and searched correlatively
        over the keyframe window with a prior as wide as that window, instead of taking
        the jump between the two frames as motion.
        """
        self._odom_restarted = True

    def process(self, scan: Scan, odom: SE2) -> Update:
        """One scan with the odometry pose (``odom`` frame) at its stamp."""
        began = time.perf_counter()
        cfg = self.config
        lidar_pts = scan_points(
            scan.ranges,
            scan.angle_min,
            scan.angle_increment,
            scan.range_min,
            min(scan.range_max, cfg.grid.max_range_m),
            SE2(),
        )
        base_pts = self.lidar.apply(lidar_pts)
        self.stats.scans += 1
        if self.graph is None:
            self._odom = odom
            self._start_graph(scan, odom, lidar_pts, base_pts)
            return self._finish(began, keyframe=True, loop=False, matched=True)
        assert self._odom is not None
        restarted, self._odom_restarted = self._odom_restarted, False
        delta = SE2() if restarted else self._odom.inverse() * odom
        self._odom = odom
        self._odometer += math.hypot(delta.x, delta.y)
        predicted = self._pose * delta
        assert self._ref is not None
        kf_pose = self.graph.poses[self._ref.index]
        since_kf = kf_pose.inverse() * predicted
        is_kf = (
            math.hypot(since_kf.x, since_kf.y) >= cfg.front.keyframe_distance_m
            or abs(since_kf.yaw) >= cfg.front.keyframe_angle_rad
        )
        match_pts = subsample(base_pts, cfg.matcher.max_points)
        info = self._restart_information() if restarted else self._odom_information(delta)
        assert self._local is not None
        if is_kf or restarted:
            result = self._local.match(
                match_pts, predicted, cfg.front.linear_window_m, cfg.front.angular_window_rad, info
            )
        else:
            result = self._local.refine(match_pts, predicted, predicted, info)
        if result.ok:
            pose, cov = result.pose, result.covariance
        else:
            self.stats.failed_matches += 1
            pose, cov = predicted, self._cov + np.linalg.inv(info)
        self._pose, self._cov = pose, cov
        self._kf_offset = kf_pose.inverse() * pose
        loop = added = False
        if is_kf:
            cover = self._covering(pose)
            if cover is not None and (self._anchored or not self._older(cover)):
                self._reanchor(cover, pose)
            else:
                self._add_keyframe(scan, odom, lidar_pts, base_pts, pose, cov, result.ok)
                added = True
                # Reaching mapped space from a fresh chain: search the loop now (not on
                # every n-th keyframe only); once closed, track against the map.
                loop = self._close_loops(force=cover is not None)
                if cover is not None and loop:
                    self._anchored = True
                    self._set_local(self._nearest(self.keyframes[-1]))
        return self._finish(began, keyframe=added, loop=loop, matched=result.ok)

    def occupancy_map(self) -> OccupancyMap:
        """The map: rebuilt from every keyframe at its optimised pose when the graph moved
        them since the last build, else the incrementally integrated grid."""
        if self._grid_dirty:
            self.rebuild_grid()
        return self.grid.to_map()

    def rebuild_grid(self) -> None:
        """Re-integrate every keyframe scan at its optimised pose."""
        assert self.graph is not None
        self.grid.clear()
        for kf in self.keyframes:
            self._integrate(kf, self.graph.poses[kf.index])
        self._grid_dirty = False
        self.stats.rebuilds += 1

    def trajectory(self) -> list[tuple[float, SE2]]:
        """(stamp, optimised pose) of every keyframe."""
        assert self.graph is not None
        return [(kf.stamp, self.graph.poses[kf.index]) for kf in self.keyframes]

    # ------------------------------------------------------------ internals
    def _finish(self, began: float, *, keyframe: bool, loop: bool, matched: bool) -> Update:
        ms = (time.perf_counter() - began) * 1000.0
        self.stats.update_ms.append(ms)
        if len(self.stats.update_ms) > 100_000:
            del self.stats.update_ms[:50_000]
        return Update(self._pose, self._cov.copy(), keyframe, loop, matched, ms)

    def _odom_information(self, delta: SE2) -> FloatArray:
        """Information (inverse covariance) of the odometry prediction over ``delta``."""
        f = self.config.front
        dist = math.hypot(delta.x, delta.y)
        sxy = 0.002 + f.odom_sigma_xy_m * dist
        syaw = math.radians(0.1) + f.odom_sigma_yaw_rad * (abs(delta.yaw) + dist)
        prior_cov = self._cov + np.diag([sxy**2, sxy**2, syaw**2])
        return np.asarray(np.linalg.inv(prior_cov), dtype=np.float64)

    def _restart_information(self) -> FloatArray:
        """Information of the prediction right after an odometry restart: std devs of
        half the front end's search window (the window must hold the true pose)."""
        f = self.config.front
        sxy, syaw = 0.5 * f.linear_window_m, 0.5 * f.angular_window_rad
        return np.diag([1.0 / sxy**2, 1.0 / sxy**2, 1.0 / syaw**2])

    def _start_graph(
        self, scan: Scan, odom: SE2, lidar_pts: FloatArray, base_pts: FloatArray
    ) -> None:
        self.graph = PoseGraph(self.start, (1e-3, 1e-3, 1e-3))
        kf = Keyframe(
            0, scan.stamp, odom, lidar_pts, voxel_filter(base_pts, self.config.front.voxel_m)
        )
        self.keyframes.append(kf)
        self._ref = kf
        self.stats.keyframes = 1
        self._integrate(kf, self.start)
        self._set_local([0])

    def _covering(self, pose: SE2) -> Keyframe | None:
        """The keyframe nearest to ``pose`` within ``cover_distance_m`` and
        ``cover_angle_rad`` of it, other than the one tracked from (None: new ground)."""
        f = self.config.front
        assert self.graph is not None and self._ref is not None
        if f.cover_distance_m <= 0.0 or len(self.keyframes) < 2:
            return None
        xyt = np.array([(p.x, p.y, p.yaw) for p in self.graph.poses])
        dist = np.hypot(xyt[:, 0] - pose.x, xyt[:, 1] - pose.y)
        turn = np.abs(np.remainder(xyt[:, 2] - pose.yaw + math.pi, 2.0 * math.pi) - math.pi)
        ok = (dist <= f.cover_distance_m) & (turn <= f.cover_angle_rad)
        ok[self._ref.index] = False
        if not ok.any():
            return None
        best = int(np.argmin(np.where(ok, dist, np.inf)))
        return self.keyframes[best]

    def _older(self, kf: Keyframe) -> bool:
        """Whether ``kf`` is old enough to be a loop candidate of the next node."""
        return kf.index <= len(self.keyframes) - self.config.loop.min_separation_keyframes

    def _nearest(self, kf: Keyframe) -> list[int]:
        """The ``local_map_keyframes`` keyframes nearest to ``kf`` (itself included),
        farthest first."""
        assert self.graph is not None
        here = self.graph.poses[kf.index]
        xy = np.array([(p.x, p.y) for p in self.graph.poses])
        dist = np.hypot(xy[:, 0] - here.x, xy[:, 1] - here.y)
        dist[kf.index] = -1.0
        order = np.argsort(dist, kind="stable")[: self.config.front.local_map_keyframes]
        return [int(i) for i in order[::-1]]

    def _reanchor(self, kf: Keyframe, pose: SE2) -> None:
        """Track from mapped keyframe ``kf`` (no node): ``pose`` becomes relative to it
        and the local submap the keyframes around it."""
        assert self.graph is not None
        self._ref = kf
        self._kf_offset = self.graph.poses[kf.index].inverse() * pose
        self._anchored = True
        self.stats.covered += 1
        self._set_local(self._nearest(kf))

    def _set_local(self, ids: list[int]) -> None:
        if ids != self._local_ids or self._local is None:
            self._local_ids = ids
            self._rebuild_local()

    def _match_covariance(self, cov: FloatArray, yaw: float) -> FloatArray:
        f = self.config.front
        local = local_covariance(cov, yaw)
        floor = np.diag([f.min_match_sigma_m**2, f.min_match_sigma_m**2, f.min_match_sigma_rad**2])
        local = 0.5 * (local + local.T) + floor
        # A direction the scan does not constrain has an enormous variance; cap it so the
        # graph stays well conditioned (the factor then carries no information there).
        vals, vecs = np.linalg.eigh(local)
        vals = np.clip(vals, 1e-10, MAX_MATCH_VARIANCE)
        return np.asarray(vecs @ np.diag(vals) @ vecs.T, dtype=np.float64)

    def _add_keyframe(
        self,
        scan: Scan,
        odom: SE2,
        lidar_pts: FloatArray,
        base_pts: FloatArray,
        pose: SE2,
        cov: FloatArray,
        matched: bool,
    ) -> None:
        assert self.graph is not None and self._ref is not None
        prev = self._ref
        prev_pose = self.graph.poses[prev.index]
        relative = prev_pose.inverse() * pose
        index = self.graph.add_node(
            pose, relative, self._match_covariance(cov, pose.yaw), previous=prev.index
        )
        kf = Keyframe(
            index,
            scan.stamp,
            odom,
            lidar_pts,
            voxel_filter(base_pts, self.config.front.voxel_m),
            self._odometer,
        )
        self.keyframes.append(kf)
        self._ref = kf
        self._anchored = False
        self.stats.keyframes = len(self.keyframes)
        self._kf_offset = SE2()
        moved = self.graph.optimize()
        self._after_optimize(moved)
        if not self._grid_dirty:
            self._integrate(kf, self.graph.poses[index])
        self._local_ids = [*self._local_ids, index][-self.config.front.local_map_keyframes :]
        self._rebuild_local()

    def _after_optimize(self, moved: float) -> None:
        assert self.graph is not None and self._ref is not None
        kf_pose = self.graph.poses[self._ref.index]
        self._pose = kf_pose * self._kf_offset
        if moved > REBUILD_SHIFT_M:
            self._grid_dirty = True

    def _integrate(self, kf: Keyframe, pose: SE2) -> None:
        self.grid.integrate(pose * self.lidar, kf.lidar_points)
        self.grid.clear_footprint(pose, BASE.length / 2, BASE.width / 2)

    def _cloud(self, indices: range | list[int], frame: SE2) -> FloatArray:
        """Points of keyframes ``indices`` at their estimates, in ``frame``."""
        assert self.graph is not None
        inv = frame.inverse()
        parts = [
            (inv * self.graph.poses[self.keyframes[i].index]).apply(self.keyframes[i].base_points)
            for i in indices
        ]
        return voxel_filter(np.vstack(parts), self.config.front.voxel_m)

    def _rebuild_local(self) -> None:
        self._local = Reference(self._cloud(self._local_ids, SE2()), self.config.matcher)

    def _travelled(self, older: int, newer: int) -> float:
        """Distance the wheels travelled between two keyframes, m (the path the drift
        between them accumulated over)."""
        return abs(self.keyframes[newer].odometer - self.keyframes[older].odometer)

    def _loop_plausible(self, result: MatchResult, guess: SE2, travelled: float) -> bool:
        """Accept a loop match only if it is good, not at the window's edge and no larger
        than the drift that ``travelled`` metres can have accumulated."""
        lc = self.config.loop
        if not result.ok or result.score < lc.min_score:
            return False
        if result.inlier_share < lc.min_inlier_share:
            return False
        delta = guess.inverse() * result.pose
        shift = math.hypot(delta.x, delta.y)
        if shift > lc.edge_share * lc.linear_window_m:
            return False
        if abs(delta.yaw) > lc.edge_share * lc.angular_window_rad:
            return False
        return shift <= lc.max_correction_m + lc.max_correction_per_m * travelled

    def _close_loops(self, *, force: bool = False) -> bool:
        """Match the newest keyframe against older submaps (on every ``every_keyframes``-th
        keyframe, or ``force``); True if a closure was added."""
        assert self.graph is not None
        lc = self.config.loop
        newest = self.keyframes[-1]
        if not force and newest.index % max(1, lc.every_keyframes) != 0:
            return False
        poses = self.graph.poses
        here = poses[newest.index]
        candidates = [
            kf.index
            for kf in self.keyframes[: max(0, newest.index - lc.min_separation_keyframes + 1)]
            if poses[kf.index].distance(here) <= lc.search_radius_m
        ]
        if not candidates:
            return False
        candidates.sort(key=lambda i: poses[i].distance(here))
        # spread the tries over the trajectory: skip candidates next to one already tried
        chosen: list[int] = []
        for i in candidates:
            if all(abs(i - j) > lc.submap_keyframes for j in chosen):
                chosen.append(i)
            if len(chosen) >= lc.max_candidates:
                break
        match_pts = subsample(newest.base_points, self.config.matcher.max_points)
        added = False
        for i in chosen:
            lo = max(0, i - lc.submap_keyframes)
            hi = min(newest.index - lc.min_separation_keyframes + 1, i + lc.submap_keyframes + 1)
            anchor = poses[i]
            try:
                ref = Reference(self._cloud(range(lo, max(hi, i + 1)), anchor), self.config.matcher)
            except ValueError:
                continue
            guess = anchor.inverse() * here
            result = ref.match(match_pts, guess, lc.linear_window_m, lc.angular_window_rad)
            if not self._loop_plausible(result, guess, self._travelled(i, newest.index)):
                continue
            self.graph.add_loop(
                i,
                newest.index,
                result.pose,
                self._match_covariance(result.covariance, result.pose.yaw),
                lc.huber_k,
            )
            added = True
        if added:
            self.stats.loop_closures += 1
            moved = self.graph.optimize(extra_iterations=2)
            self._after_optimize(moved)
            self._rebuild_local()
        return added
